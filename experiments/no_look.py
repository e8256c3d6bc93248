"""The look map's recipe without the look map: `look_attention` with attention_loss.look_weight = 0.

Every other field is `look_attention`'s (experiments/look_attention.py). Its attention
collapses: each command's head settles on one box within the first few hundred
steps and keeps it in almost every frame (results/look_attention/attention_levers/).
This was the `make train` recipe before the look map, and the recipe of the
committed `cpu_tables` sweep, the levers in results/look_attention/levers.md and the
attention levers' rows other than the look map's.
"""

from experiments import look_attention


def get_config(arg=None):
    config = look_attention.get_config(arg)
    config.attention_loss.look_weight = 0.0
    config.attention_loss.look_agent_repeat = 1.0
    return config
