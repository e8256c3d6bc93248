"""Small file helpers shared by the evaluation, the sweeps and the conv-algorithm cache."""

import os
import tempfile
from pathlib import Path


def write_text_atomic(path, text):
    """Writes `text` to `path` through a temporary file and a rename: a reader (or a run
    resumed after a kill) finds the old file or the new one, never half of one."""
    path = Path(path)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w") as f:
            f.write(text)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
