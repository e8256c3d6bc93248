"""`look_agent_dense` (no entropy band) with the two levers that drove better under the band.

Deviations from `look_agent_dense` (experiments/look_agent_dense.py), each a named field:
  model.tail_padding = 'same'           the boxes pooled from an 8 x 22 map instead
                                        of 4 x 18 (`look_agent_grid`)
  attention_loss.search_weight = 0.1    the turn heads taught to search on
                                        follow-lane frames (`look_agent_search`)
On the first three routes of every corl2017 cell, `look_agent_dense` drove as well
as no attention on the same data (`look_data_no_attention`); the runs with
`look_agent_sharp`'s entropy band drove 5 to 15 points worse, the finer map and the
search term each taking back part of it. The data, the look loss with its 8
repeats, the model otherwise and the schedule are `look_agent_dense`'s.
"""

from experiments import look_agent_dense


def get_config(arg=None):
    config = look_agent_dense.get_config(arg)
    config.model.tail_padding = "same"
    config.attention_loss.search_weight = 0.1
    return config
