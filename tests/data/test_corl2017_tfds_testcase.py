"""TFDS's own builder test case on dummy_data, where TensorFlow and dill are installed.

`tfds.testing.DatasetBuilderTestCase` (tensorflow-datasets 4.9.10) cannot run
without TensorFlow: `tensorflow_datasets.testing.feature_test_case` imports
`dill`, its base `tensorflow_datasets.testing.test_case.TestCase` subclasses
`tf.test.TestCase`, and `_assertAsDataset` reads through `builder.as_dataset`
(tf.data). This project does not install TensorFlow, so here the test is
skipped; test_corl2017_builder.py checks the same with the real builder.
"""

import importlib.util
from pathlib import Path

import pytest

_HAVE_TF = all(importlib.util.find_spec(m) for m in ("tensorflow", "dill"))

if _HAVE_TF:
    import tensorflow_datasets as tfds

    from data_pipelines.corl2017 import corl2017_dataset_builder

    class Corl2017Test(tfds.testing.DatasetBuilderTestCase):
        DATASET_CLASS = corl2017_dataset_builder.Builder
        SPLITS = {"train": 4, "validation": 2}
        SKIP_CHECKSUMS = True

        @classmethod
        def setUpClass(cls):
            cls.dummy_data = Path(corl2017_dataset_builder.__file__).parent / "dummy_data"
            super().setUpClass()

else:

    @pytest.mark.skip(reason="tfds.testing.DatasetBuilderTestCase needs tensorflow and dill")
    def test_dataset_builder_test_case():
        pass
