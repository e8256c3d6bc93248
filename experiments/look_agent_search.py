"""`look_agent_sharp` with the turn heads taught to search on follow-lane frames (the paper's claim (c)).

Deviation from `look_agent_sharp` (experiments/look_agent_sharp.py), a named field:
  attention_loss.search_weight = 0.1   on follow-lane frames the left and right
                                       heads steer nothing; KL towards the look
                                       target with attention_loss.search_far_share
                                       (0.5) of the route's share on its far part:
                                       the road near and far alike, a wider area
                                       than the command's head's 0.25
The paper's claim (c) reads those heads as keeping to the road and widening their
area until a turning point shows. The term asks it of them with the simulator's
labels, at training time only; the claim's test reads whether they do it from the
frame. The data, the command's look loss and the schedule are `look_agent_sharp`'s.
"""

from experiments import look_agent_sharp


def get_config(arg=None):
    config = look_agent_sharp.get_config(arg)
    config.attention_loss.search_weight = 0.1
    return config
