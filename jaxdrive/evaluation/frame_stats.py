"""Statistics over frames, shared by the explanation analyses (`faithfulness`, `pointing`).

A leaf: NumPy only. Chunked runs of a jitted function, means with their
intervals, rank correlations and arg-maxes with random tie-breaking.
"""

import numpy as np


def in_chunks(fn, params, arrays, chunk):
    """fn(params, *rows) over `chunk` rows of the arrays at a time -> its dict, concatenated.

    The last chunk is zero-padded to `chunk` rows (one compiled shape) and trimmed after.
    """
    parts = []
    for start in range(0, len(arrays[0]), chunk):
        rows = slice(start, start + chunk)
        take = len(arrays[0][rows])
        args = [np.pad(np.asarray(x[rows]), [(0, chunk - take)] + [(0, 0)] * (x.ndim - 1)) for x in arrays]
        out = fn(params, *args)
        parts.append({k: np.asarray(v)[:take] for k, v in out.items()})
    return {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}


def mean_ci(x):
    """{mean, ci95} of x [M] (1.96 standard errors; frames of one drive are not independent)."""
    x = np.asarray(x, np.float64)
    x = x[np.isfinite(x)]
    if len(x) == 0:
        return {"mean": None, "ci95": None, "n": 0}
    se = x.std(ddof=1) / np.sqrt(len(x)) if len(x) > 1 else float("nan")
    return {"mean": float(x.mean()), "ci95": float(1.96 * se), "n": int(len(x))}


def argmax_random_ties(x, rng):
    """argmax over the last axis, ties broken uniformly at random: int [M]."""
    ties = x >= x.max(axis=-1, keepdims=True)
    return np.argmax(ties * (1.0 + rng.random(x.shape)), axis=-1)


def _average_ranks(x):
    """Ranks 1..R along the last axis of [M, R], tied values sharing their mean rank."""
    out = np.empty(x.shape, np.float64)
    for i, row in enumerate(np.asarray(x)):
        _, inverse, counts = np.unique(row, return_inverse=True, return_counts=True)
        ends = np.cumsum(counts)
        out[i] = ((ends - counts + 1 + ends) / 2.0)[inverse]
    return out


def spearman_rows(a, b):
    """Spearman correlation of each row pair [M, R] -> [M]; nan where a row is constant."""
    ra, rb = _average_ranks(a), _average_ranks(b)
    ra, rb = ra - ra.mean(-1, keepdims=True), rb - rb.mean(-1, keepdims=True)
    den = np.sqrt((ra**2).sum(-1) * (rb**2).sum(-1))
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(den > 0, (ra * rb).sum(-1) / np.where(den > 0, den, 1.0), np.nan)
