"""The `make train` default: the paper's model at the paper's resolution, on a CPU budget.

Adam 1e-4 and batch 64 as the paper; the step budget is sized for this 2-core
machine. Point it at data with --config.data.corl2017_dir (see README).
"""

from experiments import paper


def get_config(arg=None):
    config = paper.get_config(arg)
    config.num_train_steps = 300
    config.log_every_steps = 10
    config.eval_every_steps = 100
    config.checkpoint_every_steps = 100
    config.eval_batches = 5
    return config
