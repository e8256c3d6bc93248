"""Lets TFDS spill its write buffer to disk without TensorFlow.

TFDS writes a split through `tensorflow_datasets.core.shuffle.Shuffler`, which
keeps up to 1 GB in memory and then spills to temporary bucket files opened
with `tf.io.gfile` (and catches `tf.errors.ResourceExhaustedError`). Those are
its only uses of TensorFlow on the array_record write path, so a split over
~19,000 CoRL2017 frames failed here with "No module named 'tensorflow'". This
module gives the shuffler a stand-in with the same four names over local files
(`open`, `os.path.exists`, `os.remove`). With TensorFlow installed, TFDS's own
module is left alone.
"""

import importlib.util
import os
import types


class _ResourceExhaustedError(OSError):
    """What tf.errors.ResourceExhaustedError is to the shuffler: never raised by open()."""

    message = ""


def _gfile_module():
    gfile = types.SimpleNamespace(
        GFile=lambda path, mode="r": open(os.fspath(path), mode),
        exists=lambda path: os.path.exists(os.fspath(path)),
        remove=lambda path: os.remove(os.fspath(path)),
    )
    errors = types.SimpleNamespace(ResourceExhaustedError=_ResourceExhaustedError)
    return types.SimpleNamespace(io=types.SimpleNamespace(gfile=gfile), errors=errors)


def install():
    """Points TFDS's shuffler at local-file I/O when TensorFlow is not installed."""
    if importlib.util.find_spec("tensorflow") is not None:
        return False
    from tensorflow_datasets.core import shuffle

    shuffle.tf = _gfile_module()
    return True
