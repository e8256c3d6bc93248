"""The high-level command table: dataset codes -> attention/steering heads.

This is the one place that knows the order of the heads (docs/design.md, "Attention and heads"). Codes are
those of column 24 of the CARLA CoRL2017 `targets` array.
"""

import jax.numpy as jnp
import numpy as np

from jaxdrive import errors

# code -> head index. Code 0 appears in some CoRL2017 files and means follow lane.
COMMAND_TO_HEAD = {0: 0, 2: 0, 3: 1, 4: 2, 5: 3}
HEAD_NAMES = ("follow", "left", "right", "straight")
# The paper's Figure 5 colours, per head.
HEAD_COLOURS = ("green", "red", "cyan", "yellow")
NUM_HEADS = len(HEAD_NAMES)
VALID_CODES = tuple(sorted(COMMAND_TO_HEAD))
# The code the simulator and tools emit for each head (the canonical one).
HEAD_TO_COMMAND = (2, 3, 4, 5)

_LOOKUP = np.full(max(VALID_CODES) + 1, -1, dtype=np.int32)
for _code, _head in COMMAND_TO_HEAD.items():
    _LOOKUP[_code] = _head


class UnknownCommandError(errors.JaxdriveError, ValueError):
    """A command code outside the CoRL2017 table."""


def check_commands(codes, where="commands"):
    """Raises UnknownCommandError naming `where` if any code is not in the table."""
    codes = np.asarray(codes)
    bad = ~np.isin(codes, VALID_CODES)
    if bad.any():
        found = sorted({float(c) for c in codes[bad].ravel()})[:10]
        raise UnknownCommandError(
            f"{where}: unknown high-level command code(s) {found}; "
            f"expected one of {list(VALID_CODES)} (2/0 follow lane, 3 left, 4 right, 5 straight)"
        )


def command_to_head(codes):
    """Maps command codes [...] to head indices [...] (int32), traceable.

    Inside jit there is no way to raise, so codes outside the table map to -1,
    whose one-hot row is all zeros (no head selected). Callers with concrete
    arrays validate first with `check_commands`.
    """
    codes = jnp.asarray(codes).astype(jnp.int32)
    lookup = jnp.asarray(_LOOKUP)
    in_range = (codes >= 0) & (codes < lookup.shape[0])
    return jnp.where(in_range, lookup[jnp.clip(codes, 0, lookup.shape[0] - 1)], -1)


def command_one_hot(codes):
    """[...] codes -> [..., NUM_HEADS] float32 one-hot head mask."""
    heads = command_to_head(codes)
    return (heads[..., None] == jnp.arange(NUM_HEADS)).astype(jnp.float32)
