"""`look_agent_dense_grid` with the straight head taught to look at the right sidewalk and the lane markings.

The paper says its straight head looks at both sides of the road at once: the
right sidewalk and the road markings (its claim (d), docs/design.md). The look
map has no such part, so no earlier lever asked for it, and every one failed the
claim. Deviations from `look_agent_dense_grid` (experiments/look_agent_dense_grid.py),
each a named field:
  data.sim.look_ground = True                 the look maps also carry the sidewalk and
                                              the lane markings within 30 m ahead
                                              (sim.look.look_map's ground codes)
  data.corl2017_dir                           their own folder (data/sim_town1_dense_ground):
                                              the same episodes, collected again with them
  attention_loss.straight_ground_share = 0.3  on straight-command frames, 0.3 of the look
                                              target on the right half's sidewalk and the
                                              markings (losses.ground_target), half each
Scored as if it were the attention on 1,188 frames of the expert's drives (91 of
them straight), the target passes claim (d) at 0.3 (right sidewalk +0.012 +/- 0.007
over uniform attention, markings +0.045 +/- 0.029) and keeps its top box on the road
ahead as often as without it (0.90); at 0.4 the top box leaves the road ahead
(0.37). Privileged labels at training time only, as the rest of the look map.
"""

from experiments import look_agent_dense_grid


def get_config(arg=None):
    config = look_agent_dense_grid.get_config(arg)
    config.data.sim.look_ground = True
    config.data.corl2017_dir = "data/sim_town1_dense_ground"
    config.data.dataset_name = "sim_town1_dense_ground"
    config.attention_loss.straight_ground_share = 0.3
    return config
