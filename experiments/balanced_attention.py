"""`no_look` (the default without the look map) with a load balance and an entropy band on the heads.

Deviations from `no_look`, each a named field (docs/design.md, "Attention
levers against collapse"):
  attention_loss.balance_weight = 1.0   log 48 - H(batch-mean alpha) per head: no
                                        head may give every frame the same boxes
  attention_loss.entropy_weight = 0.1   max(0, 1 - H)^2 + max(0, H - 2)^2 per frame
  attention_loss.entropy_floor = 1.0    and head: each frame's attention keeps
  attention_loss.entropy_ceiling = 2.0  about 3 to 7 boxes in play
The model, its joint logit layer, the data and the schedule are the default's.
"""

from experiments import no_look


def get_config(arg=None):
    config = no_look.get_config(arg)
    config.attention_loss.balance_weight = 1.0
    config.attention_loss.entropy_weight = 0.1
    config.attention_loss.entropy_floor = 1.0
    config.attention_loss.entropy_ceiling = 2.0
    return config
