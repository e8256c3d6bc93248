"""Ablation (paper Table 5): the paper's model without the 'big_h' boxes (paper.py:drop=big_h)."""

from experiments import paper


def get_config(arg=None):
    return paper.get_config(",".join(filter(None, ["drop=big_h", arg])))
