"""Paper comparison: the 'no_attention' variant (the paper's "Ours no Att."); all else as `paper`."""

from experiments import paper


def get_config(arg=None):
    config = paper.get_config(arg)
    config.model.variant = "no_attention"
    return config
