"""The `make train` default: the look map's recipe with the four attention levers that passed their rows.

`look_agent_straight` (experiments/look_agent_straight.py), the last row of
the attention levers (results/look_attention/attention_levers/), under the name that
`make train`, `make eval` and the README's table use. Its deviations from
`paper` are `look_attention`'s (experiments/look_attention.py: the 88 x 200
frame, the simulator's data with coverage episodes and DAgger rounds, the
warm-up and cosine schedule, oneDNN's convolutions, the look map's KL at
weight 0.1) and, each a named field:
  attention_loss.look_agent_repeat = 8.0      a frame that shows the road user on
                                              the route counts 8 times in the look loss
  data.sim.traffic = 'dense'                  the random walks among NoCrash's dense
                                              traffic: 23% of their frames show a road
                                              user on the route, against 4%
  model.tail_padding = 'same'                 the boxes pooled from an 8 x 22 map, not
                                              4 x 18 (the boxes and heads unchanged)
  attention_loss.search_weight = 0.1          the turn heads taught to search on
                                              follow-lane frames (claim (c))
  data.sim.look_ground = True                 look maps with the sidewalk and the lane
  attention_loss.straight_ground_share = 0.3  markings, 0.3 of the straight head's
                                              target on them (claim (d))
  data.corl2017_dir                           data/sim_town1_dense_ground
Every lever is a term of the training loss or of the data; the model is the
paper's (the joint logit layer, 48 boxes, a masked gather of the command's head)
on a padded backbone tail. The look map is privileged ground truth from the
simulator, read at training time only. Data without look maps (CARLA's files)
needs look_weight=0 and straight_ground_share=0.
"""

from experiments import look_agent_straight


def get_config(arg=None):
    return look_agent_straight.get_config(arg)
