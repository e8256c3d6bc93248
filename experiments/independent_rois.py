"""Paper comparison: the 'independent_rois' variant (the paper's ablation, Table 5); all else as `paper`."""

from experiments import paper


def get_config(arg=None):
    config = paper.get_config(arg)
    config.model.variant = "independent_rois"
    return config
