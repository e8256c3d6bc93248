"""The grain input pipeline over the built corl2017 dataset."""

import json
from collections import Counter
from pathlib import Path

import numpy as np
import pytest

import data_pipelines.corl2017 as corl2017_tfds
from experiments import paper
from jaxdrive import commands as commands_lib
from jaxdrive import input_pipeline
from jaxdrive.data import corl2017, synthetic

COL = corl2017.COLUMN


def _config(src, data_dir, batch_size=8, **data):
    c = paper.get_config()
    c.batch_size = batch_size
    c.data.corl2017_dir = str(src)
    c.data.data_dir = str(data_dir)
    c.data.validation_fraction = 0.25
    for k, v in data.items():
        c.data[k] = v
    return c


@pytest.fixture(scope="module")
def source(tmp_path_factory):
    """4 files x 12 frames: 3 for training (36 frames), 1 for validation (12)."""
    root = tmp_path_factory.mktemp("pipeline")
    synthetic.write_dataset(root / "src", num_files=4, frames_per_file=12, seed=5)
    return root / "src", root / "tfds"


def _take(it, n):
    return [next(it) for _ in range(n)]


def _assert_same_batches(a, b):
    assert len(a) == len(b)
    for x, y in zip(a, b, strict=True):
        assert x.keys() == y.keys()
        for k in x:
            np.testing.assert_array_equal(np.asarray(x[k]), np.asarray(y[k]), err_msg=k)


def test_builds_on_first_use_and_batch_layout(source):
    src, data_dir = source
    ds = input_pipeline.create_datasets(_config(src, data_dir))
    assert (ds.train_size, ds.validation_size, ds.steps_per_epoch) == (36, 12, 4)
    assert list(Path(data_dir).glob(f"corl2017/*/{corl2017_tfds.Builder.VERSION}/dataset_info.json"))
    batch = next(ds.train)
    assert batch["frames"].shape == (8, 88, 200, 3) and batch["frames"].dtype == np.uint8
    for key, dtype in (
        ("steer", np.float32),
        ("command", np.int32),
        ("frame", np.int32),
        ("speed", np.float32),
        ("noise", np.bool_),
    ):
        assert batch[key].shape == (8,) and batch[key].dtype == dtype, key
    assert batch["file"].shape == (8,) and batch["file"].dtype.kind == "U"
    json.dumps(ds.train.get_state())


def test_round_trip_equals_the_hdf5_source_byte_for_byte(source):
    src, data_dir = source
    ds = input_pipeline.create_datasets(_config(src, data_dir, batch_size=6))
    train_files, val_files = corl2017_tfds.split_files(src, 0.25)
    sources = {p.name: corl2017.read_file(p) for p in train_files + val_files}

    def check(batches, expected):
        seen = []
        for b in batches:
            for i in range(len(b["file"])):
                rgb, t = sources[str(b["file"][i])]
                j = int(b["frame"][i])
                assert b["frames"][i].tobytes() == rgb[j].tobytes()
                assert b["steer"][i].tobytes() == t[j, COL["steer"]].tobytes()
                assert b["speed"][i].tobytes() == t[j, COL["speed"]].tobytes()
                assert b["command"][i] == t[j, COL["command"]]
                assert b["noise"][i] == (t[j, COL["noise"]] != 0)
                seen.append((str(b["file"][i]), j))
        assert sorted(seen) == sorted(expected)
        return seen

    # One epoch of training batches holds every training frame once.
    check(_take(ds.train, ds.steps_per_epoch), [(p.name, j) for p in train_files for j in range(12)])
    # Validation: every frame, in file and frame order, last batch smaller if need be.
    seen = check(ds.validation(), [(p.name, j) for p in val_files for j in range(12)])
    assert seen == [(p.name, j) for p in val_files for j in range(12)]
    assert [len(b["file"]) for b in ds.validation()] == [6, 6]


def test_same_seed_same_batches_other_seed_other_order(source):
    src, data_dir = source
    a = _take(input_pipeline.create_datasets(_config(src, data_dir)).train, 6)
    b = _take(input_pipeline.create_datasets(_config(src, data_dir)).train, 6)
    _assert_same_batches(a, b)
    c = paper.get_config()
    other = _config(src, data_dir)
    other.seed = c.seed + 1
    d = _take(input_pipeline.create_datasets(other).train, 6)
    assert not all(np.array_equal(x["frame"], y["frame"]) for x, y in zip(a, d, strict=True))
    # Each epoch (6 batches of 6) holds every frame once, and epochs are reshuffled.
    two_epochs = _take(input_pipeline.create_datasets(_config(src, data_dir, 6)).train, 12)
    ids = [
        [(f, int(i)) for b in bs for f, i in zip(b["file"], b["frame"], strict=True)]
        for bs in (two_epochs[:6], two_epochs[6:])
    ]
    assert sorted(ids[0]) == sorted(ids[1]) and ids[0] != ids[1]


def test_restored_state_continues_the_exact_order(source):
    src, data_dir = source
    config = _config(src, data_dir, drop_noisy=False)
    straight = input_pipeline.create_datasets(config).train
    expected = _take(straight, 10)

    first = input_pipeline.create_datasets(config).train
    _take(first, 7)  # crosses an epoch boundary (4 batches per epoch)
    state = json.loads(json.dumps(first.get_state()))  # as a checkpoint stores it
    resumed = input_pipeline.create_datasets(config).train
    resumed.set_state(state)
    _assert_same_batches(_take(resumed, 3), expected[7:])
    # The iterator that was saved goes on the same way.
    _assert_same_batches(_take(first, 3), expected[7:])


def test_state_from_another_pipeline_is_refused(source):
    src, data_dir = source
    state = input_pipeline.create_datasets(_config(src, data_dir)).train.get_state()
    other = input_pipeline.create_datasets(_config(src, data_dir, batch_size=4)).train
    with pytest.raises(ValueError, match="different pipeline"):
        other.set_state(state)


def test_grain_workers_give_the_same_batches(source):
    src, data_dir = source
    in_process = _take(input_pipeline.create_datasets(_config(src, data_dir)).train, 5)
    ds = input_pipeline.create_datasets(_config(src, data_dir, num_workers=2))
    try:
        _assert_same_batches(_take(ds.train, 5), in_process)
        state = ds.train.get_state()
    finally:
        ds.train.close()
    # A state saved with workers resumes in-process (and the other way round).
    resumed = input_pipeline.create_datasets(_config(src, data_dir)).train
    resumed.set_state(state)
    expected = _take(input_pipeline.create_datasets(_config(src, data_dir)).train, 7)[5:]
    _assert_same_batches(_take(resumed, 2), expected)


def test_drop_noisy(source):
    src, data_dir = source
    train_files, _ = corl2017_tfds.split_files(src, 0.25)
    clean = sum(int((corl2017.read_file(p)[1][:, COL["noise"]] == 0).sum()) for p in train_files)
    ds = input_pipeline.create_datasets(_config(src, data_dir, batch_size=4, drop_noisy=True))
    assert ds.train_size == clean < 36
    batches = _take(ds.train, ds.steps_per_epoch)
    assert not any(b["noise"].any() for b in batches)
    ids = {(f, i) for b in batches for f, i in zip(b["file"], b["frame"], strict=True)}
    assert len(ids) == 4 * len(batches)
    assert all(not b["noise"].any() for b in ds.validation())


def test_balance_commands_on_a_skewed_dataset(tmp_path):
    rng = np.random.default_rng(0)
    # 80% follow lane (codes 2 and 0), 12% left, 6% right, 2% straight.
    shares = {2: 0.6, 0: 0.2, 3: 0.12, 4: 0.06, 5: 0.02}
    for k in range(5):
        rgb, targets = synthetic.make_frames_and_targets(rng, 40)
        targets[:, COL["command"]] = rng.choice(list(shares), 40, p=list(shares.values()))
        corl2017.write_file(tmp_path / "src" / corl2017.file_name(k), rgb, targets)
    plain = input_pipeline.create_datasets(
        _config(tmp_path / "src", tmp_path / "tfds", batch_size=16, validation_fraction=0.0)
    )
    balanced = input_pipeline.create_datasets(
        _config(
            tmp_path / "src", tmp_path / "tfds", batch_size=16, validation_fraction=0.0, balance_commands=True
        )
    )

    def head_shares(it, n):
        heads = np.concatenate([np.asarray(commands_lib.command_to_head(b["command"])) for b in _take(it, n)])
        return np.bincount(heads, minlength=commands_lib.NUM_HEADS) / len(heads)

    assert head_shares(plain.train, 12)[0] > 0.6
    shares = head_shares(balanced.train, 12)
    np.testing.assert_allclose(shares, 0.25, atol=0.03)
    # Each batch on its own is balanced too.
    per_batch = Counter(
        tuple(np.bincount(np.asarray(commands_lib.command_to_head(b["command"])), minlength=4))
        for b in _take(balanced.train, 5)
    )
    assert all(min(c) >= 3 for c in per_batch)


def test_empty_config_and_small_dataset_errors(source, tmp_path):
    src, data_dir = source
    with pytest.raises(ValueError, match="corl2017_dir is empty"):
        input_pipeline.create_datasets(_config("", data_dir))
    with pytest.raises(ValueError, match="fewer than batch_size"):
        input_pipeline.create_datasets(_config(src, data_dir, batch_size=64))


def test_process_shards_together_make_the_global_batches(source):
    src, data_dir = source
    whole = input_pipeline.create_datasets(_config(src, data_dir, batch_size=8))
    parts = [input_pipeline.create_datasets(_config(src, data_dir, batch_size=4), i, 2) for i in range(2)]
    assert parts[0].steps_per_epoch == whole.steps_per_epoch
    expected = _take(whole.train, 5)
    got = [_take(p.train, 5) for p in parts]
    for k in range(5):
        for key in ("frames", "file", "frame", "steer"):
            joined = np.concatenate([got[0][k][key], got[1][k][key]])
            np.testing.assert_array_equal(joined, expected[k][key])
    # Validation: 12 frames as whole global batches of 8 -> one batch of 4 rows each.
    val = [
        [(str(f), int(i)) for b in p.validation() for f, i in zip(b["file"], b["frame"], strict=True)]
        for p in parts
    ]
    assert len(val[0]) == len(val[1]) == 4 and not set(val[0]) & set(val[1])


def test_dataset_name_names_each_folders_dataset(source):
    src, data_dir = source
    assert input_pipeline.dataset_names("", 2) == ["", ""]
    assert input_pipeline.dataset_names("sim_town1", 2) == ["sim_town1", "sim_town1_1"]
    ds = input_pipeline.create_datasets(_config(src, data_dir, dataset_name="pipeline_test"))
    assert (Path(data_dir) / "corl2017" / "pipeline_test").is_dir()
    assert next(ds.train)["frames"].shape == (8, 88, 200, 3)
