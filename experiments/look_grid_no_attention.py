"""The control of `look_agent_dense_grid` and `look_agent_straight`: their recipe with no attention.

Deviations from `look_agent_dense_grid` (experiments/look_agent_dense_grid.py), each a named field:
  model.variant = 'no_attention'         the paper's "Ours no Att.": the pooled
                                         boxes go to the heads without weights
  attention_loss.*_weight = 0            nothing to shape
Everything else is `look_agent_dense_grid`'s: its data (the same frames as
`look_agent_straight`'s, whose folder only adds the ground to the look maps), its
DAgger rounds and schedule, and its backbone with the padded tail
(model.tail_padding 'same'), which `look_data_no_attention` does not have.
"""

from experiments import look_agent_dense_grid, look_data_no_attention


def get_config(arg=None):
    return look_data_no_attention.without_attention(look_agent_dense_grid.get_config(arg))
