"""Ablation (paper Table 5): the paper's model without the 'small' boxes (paper.py:drop=small)."""

from experiments import paper


def get_config(arg=None):
    return paper.get_config(",".join(filter(None, ["drop=small", arg])))
