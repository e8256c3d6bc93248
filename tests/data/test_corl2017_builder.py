"""The corl2017 TFDS builder: splits, traceability, identical rebuilds, bad files, sources.

TFDS's own `tfds.testing.DatasetBuilderTestCase` needs TensorFlow (its base
class is `tf.test.TestCase` and it reads back through `as_dataset`, i.e.
tf.data) and `dill`; see test_corl2017_tfds_testcase.py. These tests check
the same things (splits and counts on dummy_data, reload from files, no split
overlap, keys without local paths) with the real builder on a tmp dir.
"""

import hashlib
import json
from pathlib import Path

import h5py
import numpy as np
import pytest
import tensorflow_datasets as tfds

import data_pipelines.corl2017 as corl2017_tfds
from data_pipelines.corl2017 import corl2017_dataset_builder as builder_lib
from jaxdrive.data import corl2017, synthetic

DUMMY_DATA = Path(builder_lib.__file__).parent / "dummy_data"


def _build(manual_dir, data_dir, **kw):
    return corl2017_tfds.prepare(manual_dir, data_dir, **kw)


def _shard_hashes(builder):
    return {
        p.name: hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(Path(builder.data_dir).glob("*.array_record*"))
    }


@pytest.fixture(scope="module")
def dummy_built(tmp_path_factory):
    return _build(DUMMY_DATA, tmp_path_factory.mktemp("tfds"))


def test_dummy_data_splits_and_counts(dummy_built):
    splits = dummy_built.info.splits
    assert {k: v.num_examples for k, v in splits.items()} == {"train": 4, "validation": 2}
    assert dummy_built.info.file_format.value == "array_record"
    assert dummy_built.info.version == builder_lib.VERSION


def test_reads_back_with_data_source_after_import(dummy_built):
    name = dummy_built.builder_config.name
    data_dir = Path(dummy_built.data_dir).parents[2]
    train = tfds.data_source(f"corl2017/{name}", data_dir=data_dir, split="train")
    val = tfds.data_source(f"corl2017/{name}", data_dir=data_dir, split="validation")
    assert len(train) == 4 and len(val) == 2
    ex = train[0]
    assert ex["frame"].shape == (88, 200, 3) and ex["frame"].dtype == np.uint8
    assert ex["targets"].shape == (28,) and ex["targets"].dtype == np.float32
    for key in (
        "steer",
        "gas",
        "brake",
        "speed",
        "command",
        "noise",
        "camera",
        "camera_angle",
        "file",
        "frame_index",
    ):
        assert key in ex
    train_ids = {(train[i]["file"], train[i]["frame_index"]) for i in range(len(train))}
    val_ids = {(val[i]["file"], val[i]["frame_index"]) for i in range(len(val))}
    assert not train_ids & val_ids
    assert {f for f, _ in val_ids} == {b"data_00100.h5"}


def test_examples_equal_source_and_are_in_file_order(tmp_path):
    synthetic.write_dataset(tmp_path / "src", num_files=3, frames_per_file=5, seed=3)
    builder = _build(tmp_path / "src", tmp_path / "tfds", validation_fraction=0.34)
    train, val = corl2017_tfds.split_files(tmp_path / "src", 0.34)
    for split, files in (("train", train), ("validation", val)):
        ds = builder.as_data_source(split=split)
        i = 0
        for path in files:
            rgb, targets = corl2017.read_file(path)
            for j in range(len(rgb)):
                ex = ds[i]
                assert ex["file"].decode() == path.name and ex["frame_index"] == j
                np.testing.assert_array_equal(ex["frame"], rgb[j])
                np.testing.assert_array_equal(ex["targets"], targets[j])
                assert np.float32(ex["steer"]) == targets[j, corl2017.COLUMN["steer"]]
                assert ex["command"] == int(targets[j, corl2017.COLUMN["command"]])
                i += 1
        assert i == len(ds)


def test_building_twice_gives_identical_shards(tmp_path):
    a = _build(DUMMY_DATA, tmp_path / "a")
    b = _build(DUMMY_DATA, tmp_path / "b")
    assert _shard_hashes(a) and _shard_hashes(a) == _shard_hashes(b)
    again = _build(DUMMY_DATA, tmp_path / "a", overwrite=True)
    assert _shard_hashes(again) == _shard_hashes(b)


def test_split_by_file_when_one_folder(tmp_path):
    files = synthetic.write_dataset(tmp_path, num_files=10, frames_per_file=1)
    train, val = corl2017_tfds.split_files(tmp_path, 0.2)
    assert val == [files[4], files[9]]
    assert train == [f for f in files if f not in val]
    assert corl2017_tfds.split_files(tmp_path, 0.0) == (files, [])


def test_each_source_gets_its_own_dataset(tmp_path):
    synthetic.write_dataset(tmp_path / "sim" / "run", num_files=2, frames_per_file=2, seed=0)
    synthetic.write_dataset(tmp_path / "carla" / "run", num_files=2, frames_per_file=2, seed=1)
    a = _build(tmp_path / "sim" / "run", tmp_path / "tfds")
    b = _build(tmp_path / "carla" / "run", tmp_path / "tfds")
    assert a.data_dir != b.data_dir
    assert a.data_dir == str(corl2017_tfds.dataset_dir(tmp_path / "sim" / "run", tmp_path / "tfds"))
    assert a.as_data_source("train")[0]["frame"].tobytes() != b.as_data_source("train")[0]["frame"].tobytes()
    # Different validation fractions of a plain folder are different datasets too.
    c = _build(tmp_path / "sim" / "run", tmp_path / "tfds", validation_fraction=0.0)
    assert c.data_dir != a.data_dir and "validation" not in c.info.splits


def test_prepared_dataset_is_reused_and_a_changed_source_is_an_error(tmp_path):
    synthetic.write_dataset(tmp_path / "src", num_files=2, frames_per_file=2)
    a = _build(tmp_path / "src", tmp_path / "tfds")
    shards = _shard_hashes(a)
    assert _shard_hashes(_build(tmp_path / "src", tmp_path / "tfds")) == shards
    synthetic.write_dataset(tmp_path / "src", num_files=1, frames_per_file=2, first_index=7)
    with pytest.raises(ValueError, match="changed since its dataset was built"):
        _build(tmp_path / "src", tmp_path / "tfds")
    rebuilt = _build(tmp_path / "src", tmp_path / "tfds", overwrite=True)
    assert rebuilt.info.splits.total_num_examples == 6


# --- Bad files: each class gives a clear error naming the file and the problem.


def _good(rng, n=3):
    return synthetic.make_frames_and_targets(rng, n)


def _write_raw(path, **datasets):
    with h5py.File(path, "w") as f:
        for key, value in datasets.items():
            f.create_dataset(key, data=value)


def _missing_key(path, rgb, targets):
    _write_raw(path, rgb=rgb)


def _wrong_shape(path, rgb, targets):
    _write_raw(path, rgb=rgb[:, :, :199], targets=targets)


def _wrong_dtype(path, rgb, targets):
    _write_raw(path, rgb=rgb.astype(np.float32), targets=targets)


def _nan_target(path, rgb, targets):
    targets[1, corl2017.COLUMN["steer"]] = np.nan
    _write_raw(path, rgb=rgb, targets=targets)


def _bad_command(path, rgb, targets):
    targets[2, corl2017.COLUMN["command"]] = 7
    _write_raw(path, rgb=rgb, targets=targets)


def _truncated(path, rgb, targets):
    corl2017.write_file(path, rgb, targets)
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])


def _not_hdf5(path, rgb, targets):
    path.write_text("this is not an HDF5 file\n")


BAD_FILES = {
    "missing_key": (_missing_key, "targets", "missing"),
    "wrong_shape": (_wrong_shape, "rgb", r"shape \(3, 88, 199, 3\)"),
    "wrong_dtype": (_wrong_dtype, "rgb", "dtype float32, expected uint8"),
    "nan_target": (_nan_target, "targets", "non-finite value at frame 1, column 0 \\(steer\\)"),
    "bad_command": (_bad_command, "targets", r"unknown high-level command code\(s\) \[7.0\]"),
    "truncated": (_truncated, "", "truncated|not a readable HDF5 file"),
    "not_hdf5": (_not_hdf5, "<file>", "not a readable HDF5 file"),
}


@pytest.mark.parametrize("kind", sorted(BAD_FILES))
def test_bad_file_stops_the_build_with_a_clear_error(tmp_path, kind):
    make, field, problem = BAD_FILES[kind]
    src = tmp_path / "src"
    synthetic.write_dataset(src, num_files=2, frames_per_file=3)
    bad = src / "data_00005.h5"
    make(bad, *_good(np.random.default_rng(0)))
    with pytest.raises(corl2017.CorruptFileError, match=problem) as info:
        corl2017.validate_file(bad)
    assert info.value.path == str(bad)
    if field:
        assert info.value.field == field
    with pytest.raises(corl2017_tfds.BadFilesError, match=problem) as info:
        _build(src, tmp_path / "tfds", validation_fraction=0.0)
    assert str(bad) in str(info.value) and "skip_bad_files" in str(info.value)
    assert not list((tmp_path / "tfds").glob("**/dataset_info.json"))


def test_skip_bad_files_lists_them_and_builds_the_rest(tmp_path):
    src = tmp_path / "src"
    good = synthetic.write_dataset(src, num_files=2, frames_per_file=3)
    rng = np.random.default_rng(1)
    bad = {}
    for i, kind in enumerate(sorted(BAD_FILES)):
        bad[kind] = src / corl2017.file_name(10 + i)
        BAD_FILES[kind][0](bad[kind], *_good(rng))
    builder = _build(src, tmp_path / "tfds", validation_fraction=0.0, skip_bad_files=True)
    assert builder.info.splits["train"].num_examples == 3 * len(good)
    report = json.loads((Path(builder.data_dir) / builder_lib.SKIPPED_REPORT).read_text())
    assert sorted(f["file"] for f in report["files"]) == sorted(str(p) for p in bad.values())
    assert report["skipped_files"] == len(BAD_FILES)
    # Files whose frames can be counted report them (3 each); unreadable ones count 0.
    assert report["skipped_frames"] == sum(f["frames"] for f in report["files"]) >= 3 * 4
    used = json.loads((Path(builder.data_dir) / builder_lib.SOURCE_MANIFEST).read_text())
    assert [f["file"] for f in used["splits"]["train"]] == [p.name for p in good]
    # The same source, unchanged, is reused (skipped files do not count as a change).
    assert _build(src, tmp_path / "tfds", validation_fraction=0.0).data_dir == builder.data_dir


def test_build_cli_reports_skipped_files(tmp_path, capsys):
    from data_pipelines.corl2017 import build

    src = tmp_path / "src"
    synthetic.write_dataset(src, num_files=2, frames_per_file=2)
    _not_hdf5(src / "data_00009.h5", None, None)
    flags = build.flags.FLAGS
    flags(
        [
            "build",
            f"--manual_dir={src}",
            f"--data_dir={tmp_path / 'tfds'}",
            "--skip_bad_files",
            "--validation_fraction=0",
        ]
    )
    try:
        build.main([])
    finally:
        flags.unparse_flags()
    out = capsys.readouterr().out
    assert "train: 4 examples" in out
    assert "skipped 1 bad file(s)" in out and "data_00009.h5" in out
    assert "tfds.data_source('corl2017/src_" in out


def test_missing_or_empty_folder_is_a_clear_error(tmp_path):
    with pytest.raises(FileNotFoundError, match="does not exist"):
        _build(tmp_path / "nowhere", tmp_path / "tfds")
    (tmp_path / "empty").mkdir()
    with pytest.raises(FileNotFoundError, match="holds no 'data_\\*.h5' files"):
        _build(tmp_path / "empty", tmp_path / "tfds")


def test_split_larger_than_the_write_buffer_builds_without_tensorflow(tmp_path, monkeypatch):
    """TFDS spills splits over its in-memory buffer (1 GB) to disk; here forced at 64 KB."""
    from tensorflow_datasets.core import shuffle

    monkeypatch.setattr(shuffle, "MAX_MEM_BUFFER_SIZE", 64 << 10)
    synthetic.write_dataset(tmp_path / "src", num_files=3, frames_per_file=8, seed=4)
    builder = _build(tmp_path / "src", tmp_path / "tfds", validation_fraction=0.34)
    in_memory = tmp_path / "in_memory"
    monkeypatch.undo()
    reference = _build(tmp_path / "src", in_memory, validation_fraction=0.34)
    train, _ = corl2017_tfds.split_files(tmp_path / "src", 0.34)
    ds, ref = builder.as_data_source(split="train"), reference.as_data_source(split="train")
    rgb = np.concatenate([corl2017.read_file(p)[0] for p in train])
    assert len(ds) == len(rgb) == 16
    for i in range(len(ds)):
        np.testing.assert_array_equal(ds[i]["frame"], rgb[i])
        np.testing.assert_array_equal(ds[i]["frame"], ref[i]["frame"])


# --- Config names: carla (the default), an experiment's name, a folder's hash name.


def test_the_carla_dataset_is_the_default_config(dummy_built, tmp_path):
    data_dir = Path(dummy_built.data_dir).parents[2]
    assert dummy_built.builder_config.name == corl2017_tfds.CARLA
    assert Path(dummy_built.data_dir) == data_dir / "corl2017" / "carla" / str(builder_lib.VERSION)
    assert len(tfds.data_source("corl2017", data_dir=data_dir, split="train")) == 4
    # Another copy of the CARLA dataset is refused there, naming both folders.
    (tmp_path / "copy").symlink_to(DUMMY_DATA.resolve(), target_is_directory=True)
    other = tmp_path / "other"
    (other / "SeqTrain").mkdir(parents=True)
    for f in (DUMMY_DATA / "SeqTrain").iterdir():
        (other / "SeqTrain" / f.name).write_bytes(f.read_bytes())
    with pytest.raises(ValueError, match=f"built from {DUMMY_DATA.resolve()}, not {other.resolve()}"):
        _build(other, data_dir)
    assert _build(tmp_path / "copy", data_dir).data_dir == dummy_built.data_dir  # same real folder
    with pytest.raises(ValueError, match="SeqTrain/"):
        _build(DUMMY_DATA / "SeqTrain", tmp_path / "tfds", name="carla")


def test_a_named_config_reads_by_its_name_and_refuses_another_folder(tmp_path):
    synthetic.write_dataset(tmp_path / "a", num_files=2, frames_per_file=2, seed=0)
    synthetic.write_dataset(tmp_path / "b", num_files=2, frames_per_file=2, seed=1)
    built = _build(tmp_path / "a", tmp_path / "tfds", name="sim_town1")
    want = tmp_path / "tfds" / "corl2017" / "sim_town1" / str(builder_lib.VERSION)
    assert Path(built.data_dir) == want
    assert corl2017_tfds.dataset_dir(tmp_path / "a", tmp_path / "tfds", name="sim_town1") == want
    ds = tfds.data_source("corl2017/sim_town1", data_dir=tmp_path / "tfds", split="train")
    assert ds[0]["frame"].tobytes() == built.as_data_source("train")[0]["frame"].tobytes()
    with pytest.raises(ValueError, match=f"built from {tmp_path / 'a'}, not {tmp_path / 'b'}"):
        _build(tmp_path / "b", tmp_path / "tfds", name="sim_town1")
    with pytest.raises(ValueError, match="dataset name 'Sim/Town1'"):
        _build(tmp_path / "b", tmp_path / "tfds", name="Sim/Town1")


def test_build_cli_prints_what_reads_the_dataset_back(tmp_path, capsys):
    from data_pipelines.corl2017 import build

    synthetic.write_dataset(tmp_path / "src", num_files=2, frames_per_file=3)
    flags = build.flags.FLAGS
    cases = ((DUMMY_DATA, "", "'corl2017'", 4), (tmp_path / "src", "sim_x", "'corl2017/sim_x'", 3))
    for manual_dir, name, want, train_examples in cases:
        flags(["build", f"--manual_dir={manual_dir}", f"--data_dir={tmp_path / 'tfds'}", f"--name={name}"])
        try:
            build.main([])
        finally:
            flags.unparse_flags()
        line = next(x for x in capsys.readouterr().out.splitlines() if x.startswith("read with: "))
        snippet = line.removeprefix("read with: ").split(" after ")[0]
        assert snippet.startswith(f"tfds.data_source({want},")
        assert len(eval(snippet, {"tfds": tfds})) == train_examples
