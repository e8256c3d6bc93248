"""The `make train` recipe without the look map: `default` with attention_loss.look_weight = 0.

Every other field is `default`'s (experiments/default.py). Its attention
collapses: each command's head settles on one box within the first few hundred
steps and keeps it in almost every frame (results/default/attention_levers/).
This was the default recipe before the look map, and the recipe of the
committed `cpu_tables` sweep, the levers in results/default/levers.md and the
attention levers' rows other than the look map's.
"""

from experiments import default


def get_config(arg=None):
    config = default.get_config(arg)
    config.attention_loss.look_weight = 0.0
    config.attention_loss.look_agent_repeat = 1.0
    return config
