"""Two fixes to TFDS's write path, installed by the builder before it writes.

1. Byte-identical shards from run to run. TFDS serialises each example as a
   tf.train.Example proto, whose feature map protobuf writes in a hash order
   seeded per process; the same data gave different bytes in every process.
   Deterministic serialisation sorts the map: same content, same bytes.
2. Spilling to disk without TensorFlow. TFDS writes a split through
   `tensorflow_datasets.core.shuffle.Shuffler`, which keeps up to 1 GB in
   memory and then spills to temporary bucket files opened with `tf.io.gfile`
   (and catches `tf.errors.ResourceExhaustedError`). Those are its only uses
   of TensorFlow on the array_record write path, so a split over ~19,000
   CoRL2017 frames failed here with "No module named 'tensorflow'". The
   shuffler gets a stand-in with the same names over local files (`open`,
   `os.path.exists`, `os.remove`). With TensorFlow installed, it is left alone.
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


def _serialize_deterministically(self, example):
    return self.get_tf_example(example).SerializeToString(deterministic=True)


def install():
    """Deterministic example bytes; local-file spilling when TensorFlow is not installed."""
    from tensorflow_datasets.core import example_serializer, shuffle

    example_serializer.ExampleSerializer.serialize_example = _serialize_deterministically
    if importlib.util.find_spec("tensorflow") is None:
        shuffle.tf = _gfile_module()
