"""The look map's lever as its row of the lever table ran it: `no_look` with attention_loss.look_weight = 0.1.

The same config as `default`, which took it up (tests/test_look.py holds the
two equal). Deviation from `no_look`, a named field (docs/design.md,
"Attention levers against collapse"):
  attention_loss.look_weight = 0.1       KL(target || alpha) on the command's head,
                                         target from each frame's look map
                                         (`jaxdrive.sim.look`): the route near and
                                         far ahead, and the road user on it
with the target's shape at the config's defaults (experiments/paper.py):
  attention_loss.look_sharpness = 8.0    box scores (share of a part's cells)^8
  attention_loss.look_agent_share = 0.6  of the target on the road user ahead
  attention_loss.look_far_share = 0.25   of the route's share on its far part,
                                         8-30 m ahead (the rest: 0-8 m)
The look map is privileged ground truth from the simulator, read at training
time only: the model sees the camera frame and the command, as in `paper`.
"""

from experiments import no_look


def get_config(arg=None):
    config = no_look.get_config(arg)
    config.attention_loss.look_weight = 0.1
    return config
