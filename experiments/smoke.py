"""A tiny run of the paper's model for tests and CPU checks: minutes become seconds.

Its own small CoRL2017-layout files are generated when no data is configured,
and frames stay at the stored 88 x 200 (no 3x upsampling), so it runs anywhere.
"""

from experiments import paper


def get_config(arg=None):
    config = paper.get_config(arg)
    config.model.image_hw = (88, 200)
    config.data.source = "synthetic"
    config.data.synthetic_files = 3
    config.data.synthetic_frames_per_file = 16
    config.data.validation_fraction = 0.34
    config.batch_size = 8
    config.num_train_steps = 12
    config.log_every_steps = 4
    config.eval_every_steps = 6
    config.checkpoint_every_steps = 6
    config.eval_batches = 2
    return config
