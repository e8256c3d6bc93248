"""`look_agent_dense` with a sharper attention and more of its target on the road user.

Deviations from `look_agent_dense` (experiments/look_agent_dense.py), each a named field:
  attention_loss.look_agent_share = 0.8   the road user on the route takes 0.8 of
                                          the look target where it is in view (0.6)
  attention_loss.entropy_weight = 0.1     max(0, 0.7 - H)^2 + max(0, H - 1.5)^2 per
  attention_loss.entropy_floor = 0.7      frame and head: each frame's attention keeps
  attention_loss.entropy_ceiling = 1.5    about 2 to 4 boxes in play (2.2 nats, about
                                          9, without the band)
The data (data/sim_town1_dense), the look loss's weight and 8 repeats, the model and
the schedule are `look_agent_dense`'s (results/look_attention/attention_levers/README.md).
"""

from experiments import look_agent_dense


def get_config(arg=None):
    config = look_agent_dense.get_config(arg)
    config.attention_loss.look_agent_share = 0.8
    config.attention_loss.entropy_weight = 0.1
    config.attention_loss.entropy_floor = 0.7
    config.attention_loss.entropy_ceiling = 1.5
    return config
