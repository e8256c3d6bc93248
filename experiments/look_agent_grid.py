"""`look_agent_sharp` on a finer feature map: the last two convolutions keep layer 3's grid.

Deviation from `look_agent_sharp` (experiments/look_agent_sharp.py), a named field:
  model.tail_padding = 'same'   the backbone's last two 3 x 3 (stride 1) layers
                                pad by one cell, so the map the boxes are pooled
                                from is 8 x 22 at 88 x 200 instead of 4 x 18: twice
                                the rows. A road user of a few pixels, far ahead,
                                falls in one cell of 4 x 18 with the road around it
The boxes, the heads' sizes (48 boxes of 4 x 4 x 64), the look loss, the data and
the schedule are `look_agent_sharp`'s; the two padded layers cost about 2x their
share of the step, a few percent of it.
"""

from experiments import look_agent_sharp


def get_config(arg=None):
    config = look_agent_sharp.get_config(arg)
    config.model.tail_padding = "same"
    return config
