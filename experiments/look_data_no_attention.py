"""The control of the look levers: `look_agent_search`'s data and schedule, with no attention.

Deviations from `look_agent_search` (experiments/look_agent_search.py), each a named field:
  model.variant = 'no_attention'         the paper's "Ours no Att.": the pooled
                                         boxes go to the heads without weights
  attention_loss.*_weight = 0            nothing to shape (the look map is still
                                         read, and unused)
The data (data/sim_town1_dense and its coverage episodes), the DAgger rounds, the
optimiser and the budget are the look levers'. A look lever drives as well as no
attention only if it drives as well as this run: the paper's comparison, with the
data held equal.
"""

from experiments import look_agent_search
from jaxdrive import losses


def without_attention(config):
    """The config with the 'no_attention' variant and no attention terms (in place; returned)."""
    config.model.variant = "no_attention"
    for name in losses.SHAPING_WEIGHTS:
        config.attention_loss[name] = 0.0
    return config


def get_config(arg=None):
    return without_attention(look_agent_search.get_config(arg))
