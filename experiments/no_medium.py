"""Ablation (paper Table 5): the paper's model without the 'medium' boxes."""

from experiments import paper


def get_config(arg=None):
    config = paper.get_config(arg)
    config.model.box_types = tuple(t for t in paper.BOX_TYPES if t != "medium")
    return config
