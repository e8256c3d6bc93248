"""Confidence intervals for closed-loop success: bootstrap over episodes and seeds, paired by episode.

A variant is one or more runs (seeds) driven on the same episodes. Its
success on a set of episodes is a 0/1 matrix [seeds, episodes]. A table cell
is the mean over seeds and episodes; a table's average is the mean of its
cells, as the paper averages its Table 4.

The interval is a percentile bootstrap. Each replicate resamples, with
replacement, the episodes within each cell (stratified, so every cell keeps
its size) and, where there are several, the seeds: the interval holds both
the luck of the routes and the seed-to-seed spread of imitation learning.
A comparison of two variants is paired: one replicate draws the same episodes
for both (they drove the same routes, weathers and traffic) and each
variant's seeds on its own. The difference is distinguishable from zero when
its interval does not hold zero.
"""

import dataclasses

import numpy as np

LEVEL = 0.95
REPLICATES = 4000


@dataclasses.dataclass(frozen=True)
class Estimate:
    """A success rate (or a difference of two), in %, with its bootstrap interval."""

    mean: float
    low: float
    high: float
    episodes: int  # episodes per seed
    seeds: int

    @property
    def excludes_zero(self):
        return self.low > 0 or self.high < 0

    def text(self, signed=False):
        sign = "+" if signed else ""
        return f"{self.mean:{sign}.0f} [{self.low:{sign}.0f}, {self.high:{sign}.0f}]"


def _cell_replicates(success, episode_draws, rng, replicates):
    """[replicates] bootstrap means of one cell: success [seeds, n], episode_draws [replicates, n]."""
    seeds = success.shape[0]
    per_seed = success[:, episode_draws].mean(-1)  # [seeds, replicates]
    if seeds == 1:
        return per_seed[0]
    seed_draws = rng.integers(0, seeds, size=(replicates, seeds))
    return np.take_along_axis(per_seed.T, seed_draws, axis=1).mean(1)


def _check(success, cells):
    success = np.asarray(success, np.float64)
    if success.ndim != 2 or success.shape[1] == 0:
        raise ValueError(f"success must be [seeds, episodes] with episodes > 0, got shape {success.shape}")
    cells = np.zeros(success.shape[1], int) if cells is None else np.asarray(cells)
    if cells.shape != (success.shape[1],):
        raise ValueError(
            f"cells must give one cell per episode: {cells.shape} for {success.shape[1]} episodes"
        )
    return success, cells


def _interval(point, values, episodes, seeds):
    tail = 100 * (1 - LEVEL) / 2
    low, high = np.percentile(values, [tail, 100 - tail])
    return Estimate(100 * point, 100 * low, 100 * high, episodes, seeds)


def success_interval(success, cells=None, replicates=REPLICATES, seed=0):
    """Estimate of the mean over cells of a variant's success.

    success: 0/1 [seeds, episodes]; cells: [episodes] cell labels (None: one cell).
    """
    success, cells = _check(success, cells)
    rng = np.random.default_rng(seed)
    total, point = np.zeros(replicates), 0.0
    labels = np.unique(cells)
    for label in labels:
        column = success[:, cells == label]
        draws = rng.integers(0, column.shape[1], size=(replicates, column.shape[1]))
        total += _cell_replicates(column, draws, rng, replicates)
        point += column.mean()
    n = len(labels)
    return _interval(point / n, total / n, success.shape[1], success.shape[0])


def paired_difference(success_a, success_b, cells=None, replicates=REPLICATES, seed=0):
    """Estimate of (a - b), paired by episode: column e of both matrices is the same episode."""
    count_a, count_b = np.shape(success_a)[-1], np.shape(success_b)[-1]
    if count_a != count_b:
        raise ValueError(f"a paired difference needs the same episodes: {count_a} against {count_b}")
    success_a, cells = _check(success_a, cells)
    success_b, _ = _check(success_b, cells)
    rng = np.random.default_rng(seed)
    total, point = np.zeros(replicates), 0.0
    labels = np.unique(cells)
    for label in labels:
        a, b = success_a[:, cells == label], success_b[:, cells == label]
        draws = rng.integers(0, a.shape[1], size=(replicates, a.shape[1]))  # the same episodes for both
        total += _cell_replicates(a, draws, rng, replicates) - _cell_replicates(b, draws, rng, replicates)
        point += a.mean() - b.mean()
    n = len(labels)
    seeds = min(success_a.shape[0], success_b.shape[0])
    return _interval(point / n, total / n, success_a.shape[1], seeds)
