"""Ablation (paper Table 5): the paper's model without the 'medium' boxes (paper.py:drop=medium)."""

from experiments import paper


def get_config(arg=None):
    return paper.get_config(",".join(filter(None, ["drop=medium", arg])))
