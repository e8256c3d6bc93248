"""Builds the corl2017 dataset from a folder of CoRL2017 HDF5 files (TFDS Python API, no TF).

    python -m data_pipelines.corl2017.build --manual_dir=DIR --data_dir=OUT [--name=NAME] [--skip_bad_files]
    make data MANUAL_DIR=DIR DATA_DIR=OUT [ARGS='--name=NAME --skip_bad_files']

The dataset lands in OUT/corl2017/<config>/<version>/ (printed at the end, with
how to read it back). The config is `carla`, the default, for the CARLA
dataset (a folder with SeqTrain/), else --name, else the folder's name plus a
hash of its real path, so two unnamed sources never share a directory:

    import data_pipelines.corl2017  # registers 'corl2017'
    tfds.data_source("corl2017", data_dir=OUT, split="train")  # carla
    tfds.data_source("corl2017/NAME", data_dir=OUT, split="train")

(`tfds build` also works where TensorFlow is installed; it is not needed here.)
"""

import json
from pathlib import Path

from absl import app, flags

from data_pipelines.corl2017 import corl2017_dataset_builder as builder_lib
from jaxdrive import errors

_MANUAL_DIR = flags.DEFINE_string(
    "manual_dir", None, "Folder of data_*.h5 files, or one with SeqTrain/ and SeqVal/ inside."
)
_DATA_DIR = flags.DEFINE_string("data_dir", "data/tfds", "Where built datasets go.")
_VALIDATION_FRACTION = flags.DEFINE_float(
    "validation_fraction", 0.1, "Share of files held out for validation when there is no SeqVal/."
)
_SKIP_BAD_FILES = flags.DEFINE_bool(
    "skip_bad_files", False, "Leave out files that fail validation (listed in skipped_files.json)."
)
_NAME = flags.DEFINE_string(
    "name", "", "The dataset's config name, e.g. sim_town1; empty: carla for SeqTrain/, else a hash name."
)
_OVERWRITE = flags.DEFINE_bool("overwrite", False, "Rebuild even if the dataset exists.")


def main(argv):
    del argv
    if not _MANUAL_DIR.value:
        raise app.UsageError("--manual_dir is required (make data MANUAL_DIR=DIR DATA_DIR=OUT)")
    try:
        builder = builder_lib.prepare(
            _MANUAL_DIR.value,
            _DATA_DIR.value,
            validation_fraction=_VALIDATION_FRACTION.value,
            skip_bad_files=_SKIP_BAD_FILES.value,
            overwrite=_OVERWRITE.value,
            name=_NAME.value,
        )
    except (builder_lib.BadFilesError, FileNotFoundError, ValueError) as e:
        # Also those raised inside TFDS for a folder it cannot build from.
        raise errors.JaxdriveError(str(e)) from e
    out = Path(builder.data_dir)
    for name, split in builder.info.splits.items():
        print(f"{name}: {split.num_examples} examples in {split.num_shards} shard(s)")
    report = out / builder_lib.SKIPPED_REPORT
    if report.exists():
        r = json.loads(report.read_text())
        print(f"skipped {r['skipped_files']} bad file(s), {r['skipped_frames']} frames; see {report}")
        for f in r["files"]:
            print(f"  {f['file']}: field '{f['field']}': {f['problem']}")
    print(f"dataset: {out}")
    print(f"read with: {read_snippet(builder.builder_config.name, _DATA_DIR.value)}")


def read_snippet(config_name, data_dir):
    """The line that reads the `train` split of config `config_name` under `data_dir`."""
    name = "corl2017" if config_name == builder_lib.CARLA else f"corl2017/{config_name}"
    return (
        f"tfds.data_source({name!r}, data_dir={str(data_dir)!r}, split='train') "
        "after `import data_pipelines.corl2017`"
    )


if __name__ == "__main__":
    errors.run(main)
