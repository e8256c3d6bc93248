"""Paper comparison: the 'no_attention' variant (SPEC §1 Variants); all else as `paper`."""

from experiments import paper


def get_config(arg=None):
    config = paper.get_config(arg)
    config.model.variant = "no_attention"
    return config
