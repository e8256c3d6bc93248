"""`look_attention` with the road user on the route weighed up: the frames that show it count 8 times.

Deviation from `look_attention`, a named field (docs/design.md, "Attention
levers against collapse"):
  attention_loss.look_agent_repeat = 8.0   a frame whose look map shows the road
                                           user on the route ahead counts 8 times
                                           in the look loss's mean
About 10% of the default data's frames show one (4% of the random walks, 12%
of the coverage episodes), so the look loss spent about 10% of its weight on
road users and the rest on the route; with 8 repeats, about half. The target
on each frame, the model, the data and the schedule are `look_attention`'s.
"""

from experiments import look_attention


def get_config(arg=None):
    config = look_attention.get_config(arg)
    config.attention_loss.look_agent_repeat = 8.0
    return config
