"""corl2017: the CARLA CoRL2017 imitation-learning data as TFDS array_record shards.

The data of Codevilla et al., "End-to-end driving via conditional imitation
learning" (ICRA 2018), used by Cultrera et al. (CVPR-W 2020): 200 x 88 camera
frames with the expert's controls and the high-level command (docs/data.md). The
builder reads any folder in the CoRL2017 HDF5 layout (`jaxdrive.data.corl2017`),
so the user's copy of the real data and the simulator's collector feed the
same pipeline.

Source (the manual directory) and splits:
  * a folder with `SeqTrain/` (and optionally `SeqVal/`) inside: those are the
    `train` and `validation` splits;
  * any other folder of `data_*.h5` files: split by file with `split_files`
    (every k-th file counting from the last, k = round(1 / validation_fraction),
    goes to `validation`).

One example is one frame: `frame` uint8 [88, 200, 3], the named targets, the
whole 28-column `targets` row, the simulator's `look` map with `has_look`
and its expert's `target_speed` with `has_target_speed` (zeros and False for
a file without them, as CARLA's), and `file` /
`frame_index` to trace it to its source. Every file is validated before anything is written; see `Builder`.

Configs (`config_for`), each in `<data_dir>/corl2017/<config name>/<version>/`:
  * `carla`, the default: the real CoRL2017 dataset, a folder with SeqTrain/;
  * a name the experiment chooses (`prepare(..., name="sim_town1")`, i.e.
    `config.data.dataset_name`), e.g. for the simulator's collection;
  * otherwise the folder's name and a hash of its real path (`source_config`),
    so two arbitrary folders never share a dataset directory.
A config remembers the folder it was built from and refuses another one.
One process builds a config at a time: `prepare` holds the lock of its
directory (`jaxdrive.folder_lock`), and removes what a killed build left there
(TFDS's `incomplete.*` folders) before it builds. It holds the source folder's
lock too, so it never reads a folder that a collection is still writing.
Use `prepare` (or `python -m data_pipelines.corl2017.build`); read back with

    import data_pipelines.corl2017  # registers 'corl2017' with TFDS
    tfds.data_source("corl2017", data_dir=data_dir, split="train")  # carla
    tfds.data_source("corl2017/sim_town1", data_dir=data_dir, split="train")
"""

import dataclasses
import hashlib
import json
import os
import re
import shutil
from pathlib import Path

import numpy as np
import tensorflow_datasets as tfds
import tqdm
from absl import logging
from etils import epath

from data_pipelines.corl2017 import tfds_patches
from jaxdrive import errors, folder_lock
from jaxdrive.data import corl2017

VERSION = tfds.core.Version("1.2.0")
RELEASE_NOTES = {
    "1.0.0": "Initial release: one example per frame, all 28 target columns, "
    "file name and frame index; array_record shards.",
    "1.1.0": "The simulator's `look` map per frame (zeros and has_look False where a file has none).",
    "1.2.0": "The simulator's expert target speed per frame "
    "(0 and has_target_speed False where a file has none).",
}
MANUAL_DOWNLOAD_INSTRUCTIONS = """
The CoRL2017 imitation-learning dataset (24 GB, CORL2017ImitationLearningData.tar.gz)
is linked from https://github.com/carla-simulator/imitation-learning. Extract it and
pass the folder holding SeqTrain/ and SeqVal/ as the manual directory:

    make data MANUAL_DIR=/path/to/CORL2017ImitationLearningData DATA_DIR=data/tfds

Any folder of CoRL2017-layout files (data_*.h5, e.g. written by `make collect`) works too.
"""

SKIPPED_REPORT = "skipped_files.json"
SOURCE_MANIFEST = "source_files.json"
# Per split, in example order: the command code and noise flag of every example,
# so the input pipeline can filter and balance without reading frames.
EXAMPLE_INDEX = "example_index.npz"
COL = corl2017.COLUMN
CARLA = "carla"  # the default config: the real CoRL2017 dataset (SeqTrain/, SeqVal/)
_NAME = re.compile(r"[a-z0-9][a-z0-9_]*")


def split_files(folder, validation_fraction):
    """(train_files, validation_files): the split rule of this builder.

    With SeqTrain/ inside `folder`, SeqTrain and SeqVal (if present) are the
    splits. Otherwise the sorted `data_*.h5` files are split deterministically
    by file: every k-th file (k = max(2, round(1 / validation_fraction))),
    counting from the last, goes to validation; validation_fraction <= 0 or a
    single file gives no validation split.
    """
    folder = Path(folder)
    if (folder / "SeqTrain").is_dir():
        train = corl2017.list_files(folder / "SeqTrain")
        val = corl2017.list_files(folder / "SeqVal") if (folder / "SeqVal").is_dir() else []
        return train, val
    files = corl2017.list_files(folder)
    if validation_fraction <= 0 or len(files) < 2:
        return files, []
    k = max(2, round(1 / validation_fraction))
    val = {f for i, f in enumerate(reversed(files)) if i % k == 0}
    return [f for f in files if f not in val], sorted(val)


def _uses_fraction(folder):
    return not (Path(folder) / "SeqTrain").is_dir()


def check_name(name):
    """Raises ConfigError unless `name` can name a config (lower case, digits, '_')."""
    if not _NAME.fullmatch(name):
        raise errors.ConfigError(
            f"dataset name {name!r}: expected lower-case letters, digits and '_', e.g. 'sim_town1'"
        )


@dataclasses.dataclass(eq=False)
class Corl2017Config(tfds.core.BuilderConfig):
    """One source folder. `source_dir` empty: the download config's manual_dir as given."""

    source_dir: str = ""
    validation_fraction: float = 0.1


CARLA_CONFIG = Corl2017Config(
    name=CARLA,
    description="The CARLA CoRL2017 imitation-learning dataset: SeqTrain/ is train, SeqVal/ validation.",
)


def config_for(manual_dir, validation_fraction=0.1, name=""):
    """The BuilderConfig of the dataset built from `manual_dir`.

    `name` given: that config (`carla` only for a folder with SeqTrain/).
    Otherwise `carla` for a folder with SeqTrain/, else `source_config`.
    """
    if name:
        check_name(name)
    if name == CARLA or (not name and not _uses_fraction(manual_dir)):
        if _uses_fraction(manual_dir):
            raise errors.ConfigError(
                f"dataset name {CARLA!r} is the CARLA dataset, a folder with SeqTrain/ inside; "
                f"{manual_dir} has none: choose another name"
            )
        return CARLA_CONFIG
    if not name:
        return source_config(manual_dir, validation_fraction)
    real = os.path.realpath(manual_dir)
    return Corl2017Config(
        name=name,
        description=f"CoRL2017-layout files from {real}" + _fraction_note(real, validation_fraction),
        source_dir=real,
        validation_fraction=float(validation_fraction),
    )


def _fraction_note(folder, validation_fraction):
    return f" (validation_fraction={validation_fraction})" if _uses_fraction(folder) else ""


def source_config(manual_dir, validation_fraction=0.1):
    """The BuilderConfig for a source folder: name = folder slug + hash of its real path.

    The fraction is part of the identity only where it is used (no SeqTrain/).
    """
    real = os.path.realpath(manual_dir)
    key = real if not _uses_fraction(real) else f"{real}|{float(validation_fraction)!r}"
    slug = re.sub(r"[^a-z0-9]+", "_", Path(real).name.lower()).strip("_")[:40] or "root"
    name = f"{slug}_{hashlib.sha1(key.encode()).hexdigest()[:10]}"
    return Corl2017Config(
        name=name,
        description=f"CoRL2017-layout files from {real}" + _fraction_note(real, validation_fraction),
        source_dir=real,
        validation_fraction=float(validation_fraction),
    )


class Builder(tfds.core.GeneratorBasedBuilder):
    """CoRL2017 frames, one example per frame, validated before writing.

    Before any example is written every file is checked with
    `corl2017.validate_file` (keys, shapes, dtypes, finite targets, command
    codes; truncated and non-HDF5 files included). Bad files stop the build
    with one error naming each of them and what is wrong, unless
    `skip_bad_files=True`: then they are left out and listed, with the frames
    they held, in `skipped_files.json` beside the shards. The files used are
    listed in `source_files.json`. Examples are written in file and frame
    order (no TFDS shuffling), so building twice gives identical shards.
    """

    VERSION = VERSION
    RELEASE_NOTES = RELEASE_NOTES
    BUILDER_CONFIGS = [CARLA_CONFIG]  # the first is what `tfds.data_source("corl2017")` reads
    MANUAL_DOWNLOAD_INSTRUCTIONS = MANUAL_DOWNLOAD_INSTRUCTIONS
    # Where TFDS finds this code, checksums.tsv, README.md and CITATIONS.bib. Set
    # explicitly: TFDS's lookup through importlib.resources fails when the
    # package looks like a namespace package (e.g. under a stale editable install).
    code_path = epath.Path(__file__)
    pkg_dir_path = epath.Path(__file__).parent

    def __init__(self, *, skip_bad_files=False, **kwargs):
        self.skip_bad_files = skip_bad_files
        super().__init__(**kwargs)

    def _info(self):
        scalar = lambda dtype, doc: tfds.features.Tensor(shape=(), dtype=dtype, doc=doc)  # noqa: E731
        return self.dataset_info_from_configs(
            features=tfds.features.FeaturesDict(
                {
                    # Raw bytes (array_record compresses them), not TFDS's default
                    # int64 list: about 5x faster to write, 1.7x to read.
                    "frame": tfds.features.Tensor(
                        shape=corl2017.FRAME_SHAPE,
                        dtype=np.uint8,
                        encoding=tfds.features.Encoding.BYTES,
                        doc="camera frame (H, W, RGB)",
                    ),
                    "steer": scalar(np.float32, "expert steering in [-1, 1] (column 0)"),
                    "gas": scalar(np.float32, "throttle in [0, 1] (column 1)"),
                    "brake": scalar(np.float32, "brake in [0, 1] (column 2)"),
                    "speed": scalar(np.float32, "speed in km/h (column 10)"),
                    "command": scalar(np.int32, "high-level command code 0/2/3/4/5 (column 24)"),
                    "noise": scalar(np.bool_, "steering noise was injected (column 25 != 0)"),
                    "camera": scalar(np.float32, "camera id (column 26)"),
                    "camera_angle": scalar(np.float32, "camera angle (column 27)"),
                    "targets": tfds.features.Tensor(
                        shape=(corl2017.NUM_TARGETS,),
                        dtype=np.float32,
                        doc="the whole targets row, columns as corl2017.TARGET_COLUMNS",
                    ),
                    "look": tfds.features.Tensor(
                        shape=corl2017.LOOK_SHAPE,
                        dtype=np.uint8,
                        encoding=tfds.features.Encoding.BYTES,
                        doc="where the scene says to look (jaxdrive.sim.look codes); zeros without has_look",
                    ),
                    "has_look": scalar(np.bool_, "the source file has a look map (the simulator's files)"),
                    "target_speed": scalar(
                        np.float32,
                        "km/h the expert asked its speed controller for; 0 without has_target_speed",
                    ),
                    "has_target_speed": scalar(
                        np.bool_, "the source file has target speeds (the simulator's files)"
                    ),
                    "file": tfds.features.Text(doc="source file name, e.g. data_00042.h5"),
                    "frame_index": scalar(np.int32, "frame index within the source file"),
                }
            ),
            supervised_keys=None,
            homepage="https://github.com/carla-simulator/imitation-learning",
            disable_shuffling=True,
        )

    def _source_dir(self, dl_manager):
        config = self.builder_config
        manual = Path(dl_manager.manual_dir)
        if config.source_dir and os.path.realpath(manual) != config.source_dir:
            raise ValueError(
                f"config {config.name} is for {config.source_dir}, but the manual dir is "
                f"{manual}; use config_for(manual_dir) to name the dataset"
            )
        if config.name == CARLA and _uses_fraction(manual):
            raise ValueError(f"config {CARLA} is the CARLA dataset, but {manual} has no SeqTrain/ inside")
        return manual

    def _split_generators(self, dl_manager):
        source = self._source_dir(dl_manager)
        fraction = self.builder_config.validation_fraction
        train, val = split_files(source, fraction)
        splits = {"train": train, "validation": val}
        good, bad = validate_files([f for files in splits.values() for f in files])
        if bad and not self.skip_bad_files:
            raise BadFilesError(bad)
        out = Path(self.data_dir)
        out.mkdir(parents=True, exist_ok=True)
        manifest = {
            "source_dir": os.path.realpath(source),
            "splits": {
                name: [
                    {"file": Path(f).name, "size": Path(f).stat().st_size, "frames": good[str(f)]}
                    for f in files
                    if str(f) in good
                ]
                for name, files in splits.items()
            },
        }
        (out / SOURCE_MANIFEST).write_text(json.dumps(manifest, indent=1))
        _write_example_index(out / EXAMPLE_INDEX, splits, good)
        if bad:
            report = skipped_report(bad)
            (out / SKIPPED_REPORT).write_text(json.dumps(report, indent=1))
            logging.warning(
                "skip_bad_files: left out %d bad file(s) (%d frames): %s",
                len(bad),
                report["skipped_frames"],
                ", ".join(Path(p).name for p in bad),
            )
        return {
            name: self._generate_examples([f for f in files if str(f) in good])
            for name, files in splits.items()
            if any(str(f) in good for f in files)
        }

    def _generate_examples(self, files):
        for path in files:
            rgb, targets = corl2017.read_file(path, validate=False)
            look = corl2017.read_look(path)
            has_look = look is not None
            if look is None:
                look = np.zeros((len(rgb), *corl2017.LOOK_SHAPE), np.uint8)
            target_speed = corl2017.read_target_speed(path)
            has_target_speed = target_speed is not None
            if target_speed is None:
                target_speed = np.zeros(len(rgb), np.float32)
            name = Path(path).name
            for i in range(len(rgb)):
                t = targets[i]
                yield (
                    f"{name}:{i:04d}",
                    {
                        "frame": rgb[i],
                        "steer": t[COL["steer"]],
                        "gas": t[COL["gas"]],
                        "brake": t[COL["brake"]],
                        "speed": t[COL["speed"]],
                        "command": np.int32(t[COL["command"]]),
                        "noise": bool(t[COL["noise"]] != 0),
                        "camera": t[COL["camera"]],
                        "camera_angle": t[COL["camera_angle"]],
                        "targets": t,
                        "look": look[i],
                        "has_look": has_look,
                        "target_speed": np.float32(target_speed[i]),
                        "has_target_speed": has_target_speed,
                        "file": name,
                        "frame_index": np.int32(i),
                    },
                )


def _write_example_index(path, splits, good):
    arrays = {}
    for name, files in splits.items():
        kept = [f for f in files if str(f) in good]
        targets = [corl2017.read_targets(f) for f in kept]
        t = np.concatenate(targets) if targets else np.zeros((0, corl2017.NUM_TARGETS), np.float32)
        fields = [corl2017.optional_fields(f) for f in kept]
        arrays[f"{name}/command"] = t[:, COL["command"]].astype(np.int32)
        arrays[f"{name}/noise"] = t[:, COL["noise"]] != 0
        for field in corl2017.OPTIONAL_FIELDS:  # has_look, has_target_speed: per frame, from its file
            has = [np.full(len(r), field in h) for r, h in zip(targets, fields, strict=True)]
            arrays[f"{name}/has_{field}"] = np.concatenate(has) if has else np.zeros(0, bool)
    with open(path, "wb") as f:
        np.savez(f, **arrays)


def load_example_index(builder, split):
    """{'command': int32 [n], 'noise': bool [n], 'has_look' and 'has_target_speed': bool [n]}: the
    examples of `split`, in order."""
    path = Path(builder.data_dir) / EXAMPLE_INDEX
    if not path.exists():
        raise FileNotFoundError(f"{path} is missing: rebuild the dataset with this builder")
    with np.load(path) as z:
        return {
            "command": z[f"{split}/command"],
            "noise": z[f"{split}/noise"],
            "has_look": z[f"{split}/has_look"],
            "has_target_speed": z[f"{split}/has_target_speed"],
        }


class BadFilesError(errors.JaxdriveError, ValueError):
    """Some source files failed validation; the message lists each with its problem."""

    def __init__(self, bad):
        self.bad = dict(bad)
        lines = "\n".join(f"  {err}" for err in self.bad.values())
        super().__init__(
            f"{len(self.bad)} bad CoRL2017 file(s), nothing was built:\n{lines}\n"
            "Fix or remove them, or build with skip_bad_files=True "
            "(make data ... ARGS=--skip_bad_files) to leave them out."
        )


def validate_files(files):
    """({path: num_frames} of good files, {path: CorruptFileError} of bad ones)."""
    good, bad = {}, {}
    for f in tqdm.tqdm(files, desc="Validating CoRL2017 files", unit=" files", leave=False):
        try:
            good[str(f)] = corl2017.validate_file(f).num_frames
        except corl2017.CorruptFileError as e:
            bad[str(f)] = e
    return good, bad


def _frames_in(path):
    """How many frames a bad file claims to hold (0 if it cannot say)."""
    import h5py

    try:
        with h5py.File(path, "r") as f:
            return int(f["rgb"].shape[0]) if "rgb" in f and f["rgb"].ndim else 0
    except Exception:  # noqa: BLE001 - a bad file may fail in any way here
        return 0


def skipped_report(bad):
    files = [
        {"file": str(p), "field": e.field, "problem": e.problem, "frames": _frames_in(p)}
        for p, e in bad.items()
    ]
    return {"skipped_files": len(files), "skipped_frames": sum(f["frames"] for f in files), "files": files}


def dataset_dir(manual_dir, data_dir, validation_fraction=0.1, name=""):
    """Where `prepare` puts the dataset built from `manual_dir`."""
    config = config_for(manual_dir, validation_fraction, name)
    return Path(data_dir) / "corl2017" / config.name / str(VERSION)


def prepare(manual_dir, data_dir, validation_fraction=0.1, skip_bad_files=False, overwrite=False, name=""):
    """Builds (once) and returns the builder of the dataset made from `manual_dir`.

    name: the config's name (see `config_for`); '' for `carla` or the folder's hash name.
    A dataset already built under this config is reused after checking that it
    was built from this folder and that the folder's files (names and sizes)
    are still those it was built from.
    """
    split_files(manual_dir, validation_fraction)  # a clear error for a missing or empty folder
    config = config_for(manual_dir, validation_fraction, name)
    config_dir = Path(data_dir) / "corl2017" / config.name
    what = f"building dataset corl2017/{config.name} from {manual_dir}"
    with folder_lock.reader(manual_dir, what), folder_lock.writer(config_dir, what):
        remove_incomplete(config_dir)
        return _prepare(config, manual_dir, data_dir, validation_fraction, skip_bad_files, overwrite)


def remove_incomplete(config_dir):
    """Removes the `incomplete.*` folders a killed build left in `config_dir`; returns them.

    Only under the config's lock: then no build is writing one.
    """
    stale = sorted(p for p in Path(config_dir).glob("incomplete.*") if p.is_dir())
    for path in stale:
        print(f"removing {path}, left by a build that did not finish")
        shutil.rmtree(path)
    return stale


def _prepare(config, manual_dir, data_dir, validation_fraction, skip_bad_files, overwrite):
    builder = Builder(
        config=config,
        data_dir=os.fspath(data_dir),
        file_format="array_record",
        skip_bad_files=skip_bad_files,
    )
    built = (Path(builder.data_dir) / "dataset_info.json").exists()
    if built and not overwrite:
        _check_source_unchanged(builder, manual_dir, validation_fraction)
        return builder
    tfds_patches.install()  # identical bytes every run; spilling to disk without TensorFlow
    mode = tfds.download.GenerateMode.REUSE_DATASET_IF_EXISTS
    if overwrite:
        mode = tfds.download.GenerateMode.REUSE_CACHE_IF_EXISTS
    builder.download_and_prepare(
        download_config=tfds.download.DownloadConfig(manual_dir=os.fspath(manual_dir), download_mode=mode),
    )
    return builder


def _check_source_unchanged(builder, manual_dir, validation_fraction):
    path = Path(builder.data_dir) / SOURCE_MANIFEST
    if not path.exists():
        return
    manifest = json.loads(path.read_text())
    built_from, real = manifest["source_dir"], os.path.realpath(manual_dir)
    if built_from != real:
        raise ValueError(
            f"dataset corl2017/{builder.builder_config.name} in {builder.data_dir} was built from "
            f"{built_from}, not {real}: give this folder another dataset name "
            "(config.data.dataset_name, build.py --name) or rebuild it with --overwrite"
        )
    recorded = manifest["splits"]
    skipped = Path(builder.data_dir) / SKIPPED_REPORT
    skipped = (
        {Path(f["file"]).name for f in json.loads(skipped.read_text())["files"]}
        if (skipped.exists())
        else set()
    )
    train, val = split_files(manual_dir, validation_fraction)
    now = {
        name: [(Path(f).name, Path(f).stat().st_size) for f in files if Path(f).name not in skipped]
        for name, files in (("train", train), ("validation", val))
    }
    then = {name: [(f["file"], f["size"]) for f in recorded.get(name, [])] for name in now}
    if now != then:
        raise ValueError(
            f"{manual_dir} changed since its dataset was built in {builder.data_dir} "
            "(files added, removed or resized); rebuild it with "
            "`python -m data_pipelines.corl2017.build --overwrite ...`"
        )
