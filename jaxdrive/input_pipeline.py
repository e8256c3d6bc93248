"""Training and validation batches from the corl2017 TFDS dataset, read with grain.

Seam used by `train.py` and the evaluation:
  create_datasets(config, shard_index=0, shard_count=1) -> Datasets
  Datasets.train: an endless iterator of batches with get_state() -> dict (JSON)
      and set_state(dict), so a resumed run continues the exact example order.
  Datasets.validation(): a fresh finite iterator over the validation split in
      order (the last batch may be smaller), or None when there is none.
A batch is a dict of numpy arrays:
  frames  uint8   [B, 88, 200, 3]  camera frames as stored (upsampled on device)
  steer   float32 [B]              expert steering in [-1, 1]
  command int32   [B]              CoRL2017 command codes (0/2/3/4/5)
  noise   bool    [B]              steering noise was injected
  speed   float32 [B]              km/h
  gas, brake float32 [B]           the expert's throttle and brake in [0, 1]
  look    uint8   [B, 22, 50]      the simulator's look map (`jaxdrive.sim.look`), zeros
  has_look bool   [B]              where the source file has none (CARLA's)
  target_speed float32 [B]         km/h the simulator's expert asked for, 0 and
  has_target_speed bool [B]        False where the source file has none (CARLA's)
  file    str     [B]              source file name, frame int32 [B]: traceability

Each data folder (`config.data.corl2017_dir`, or the folders given: the
simulator's collection, DAgger rounds) is built into `config.data.data_dir`
on first use (`data_pipelines.corl2017.prepare`), then read from its
array_record shards; the splits of several folders are concatenated. The
folders' datasets are named after `config.data.dataset_name` (`dataset_names`);
empty, `carla` for the CARLA dataset and the folder's hash name otherwise.
Training order: a seeded global shuffle of the kept examples, reshuffled
every epoch (or, with `balance_commands`, one shuffled stream per head
mixed in equal shares); batch k is the same whatever `num_workers` is, so
the state is just the number of batches consumed.
"""

import dataclasses
from collections.abc import Callable, Iterator

import grain
import numpy as np

import data_pipelines.corl2017 as corl2017_tfds
from jaxdrive import commands as commands_lib
from jaxdrive.errors import ConfigError

_STATE_VERSION = 1
# Threads per process reading whole batches ahead; the buffer counts batches.
_READ_OPTIONS = grain.ReadOptions(num_threads=4, prefetch_buffer_size=4)


def _to_batch(records):
    """Records of the data source -> one batch dict (see the module docstring)."""
    return {
        "frames": np.stack([r["frame"] for r in records]),
        "steer": np.asarray([r["steer"] for r in records], np.float32),
        "command": np.asarray([r["command"] for r in records], np.int32),
        "noise": np.asarray([r["noise"] for r in records], bool),
        "speed": np.asarray([r["speed"] for r in records], np.float32),
        "gas": np.asarray([r["gas"] for r in records], np.float32),
        "brake": np.asarray([r["brake"] for r in records], np.float32),
        "look": np.stack([r["look"] for r in records]),
        "has_look": np.asarray([r["has_look"] for r in records], bool),
        "target_speed": np.asarray([r["target_speed"] for r in records], np.float32),
        "has_target_speed": np.asarray([r["has_target_speed"] for r in records], bool),
        "file": np.asarray([_text(r["file"]) for r in records]),
        "frame": np.asarray([r["frame_index"] for r in records], np.int32),
    }


def _text(value):
    return value.decode() if isinstance(value, bytes) else str(value)


@dataclasses.dataclass(frozen=True)
class _ReadBatch(grain.transforms.Map):
    """Global batch of example indices -> this process's rows as a batch dict.

    Picklable for grain workers. Rows [start, stop) of the global batch
    (all of it in a single-process run).
    """

    source: object
    start: int = 0
    stop: int | None = None

    def map(self, indices):
        return _to_batch([self.source[int(i)] for i in indices[self.start : self.stop]])


def kept_examples(index, drop_noisy):
    """Indices of the examples used: all, or those without injected noise."""
    keep = ~index["noise"] if drop_noisy else np.ones(len(index["noise"]), bool)
    return np.flatnonzero(keep).astype(np.int64)


def training_order(index, kept, seed, balance_commands):
    """MapDataset of example indices, endless, deterministic given `seed`.

    Plain: a global shuffle of `kept`, reshuffled each epoch. Balanced: one
    such stream per head present in `kept`, mixed in equal shares, so every
    window of batches holds each head's share (minor heads are oversampled).
    """
    if not balance_commands:
        return grain.MapDataset.source(kept).shuffle(seed=seed).repeat()
    heads = np.asarray(commands_lib.command_to_head(index["command"][kept]))
    streams = [
        grain.MapDataset.source(kept[heads == h]).shuffle(seed=seed + 7919 * (h + 1)).repeat()
        for h in range(commands_lib.NUM_HEADS)
        if (heads == h).any()
    ]
    return grain.MapDataset.mix(streams, weights=[1.0] * len(streams))


class TrainIterator(Iterator):
    """Endless training batches; state = batches consumed plus the pipeline's identity."""

    def __init__(self, batches, num_workers, identity):
        self._batches, self._num_workers, self._identity = batches, num_workers, identity
        self._consumed = 0
        self._it = None

    def _start(self):
        ds = self._batches[self._consumed :].to_iter_dataset(_READ_OPTIONS)
        if self._num_workers > 0:
            ds = ds.mp_prefetch(grain.MultiprocessingOptions(num_workers=self._num_workers))
        self._it = iter(ds)

    def __next__(self):
        if self._it is None:
            self._start()
        batch = next(self._it)
        self._consumed += 1
        if self._num_workers > 0:  # plain arrays, not views of grain's shared memory
            batch = {k: np.array(v) for k, v in batch.items()}
        return batch

    def get_state(self):
        return {"version": _STATE_VERSION, "batches_consumed": self._consumed, **self._identity}

    def set_state(self, state):
        saved = {k: state.get(k) for k in self._identity}
        if saved != self._identity:
            raise ValueError(
                f"input pipeline state was saved by a different pipeline: saved {saved}, "
                f"this one is {self._identity}; the example order cannot be continued"
            )
        self.close()
        self._consumed = int(state["batches_consumed"])

    def close(self):
        if self._it is not None and hasattr(self._it, "close"):
            self._it.close()
        self._it = None


@dataclasses.dataclass
class Datasets:
    """The pipelines of one process; sizes count the whole split, batch_size is global."""

    train: TrainIterator
    validation: Callable[[], Iterator] | None
    train_size: int
    validation_size: int
    batch_size: int
    builder: object = None

    @property
    def steps_per_epoch(self):
        return max(1, self.train_size // self.batch_size)


class ConcatSource:
    """Random access over several data sources, one after the other (picklable)."""

    def __init__(self, sources):
        self.sources = list(sources)
        self.offsets = np.cumsum([0] + [len(x) for x in self.sources])

    def __len__(self):
        return int(self.offsets[-1])

    def __getitem__(self, i):
        k = int(np.searchsorted(self.offsets, i, side="right")) - 1
        return self.sources[k][int(i - self.offsets[k])]


def _split(builders, split, drop_noisy):
    """(source, example index, kept indices) of a split over all builders that have it."""
    have = [b for b in builders if split in b.info.splits]
    if not have:
        return None, None, np.zeros(0, np.int64)
    parts = [corl2017_tfds.load_example_index(b, split) for b in have]
    index = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
    source = ConcatSource([b.as_data_source(split=split) for b in have])
    return source, index, kept_examples(index, drop_noisy)


def _check_looks(config, folders, has_look):
    """A look loss needs look maps: a one-line error when no training frame has one."""
    for name in ("look_weight", "search_weight"):
        weight = config.get("attention_loss", {}).get(name, 0.0)
        if weight > 0 and not has_look.any():
            raise ConfigError(
                f"config.attention_loss.{name}={weight}: no training frame of "
                f"{', '.join(map(str, folders))} "
                "has a look map (the simulator's collector writes them; the CARLA files have none): "
                f"expected {name}=0 or simulator data"
            )


def _check_target_speeds(config, folders, has_target_speed):
    """A driver that predicts a target speed needs its labels: a one-line error when no frame has one."""
    controls = config.get("model", {}).get("controls", "steer")
    if controls == "steer_target_speed" and not has_target_speed.any():
        raise ConfigError(
            f"config.model.controls={controls!r}: no training frame of {', '.join(map(str, folders))} "
            "has the expert's target speed (the simulator's collector writes it; the CARLA files and "
            "folders collected before it have none): expected simulator data collected with it"
        )


def dataset_names(name, count):
    """The TFDS config names of an experiment's `count` data folders.

    '' (derive each from its folder) for every folder when `name` is empty;
    else `name` for the first folder and `name_1`, `name_2`, ... for the
    others (the simulator's coverage routes, `data_sources.folders`).
    """
    if not name:
        return [""] * count
    return [name] + [f"{name}_{k}" for k in range(1, count)]


def create_datasets(config, shard_index=0, shard_count=1, folders=None, train_only=(), seed_offset=0):
    """Builds the datasets if missing, then returns the grain pipelines (module docstring).

    folders: the CoRL2017-layout folders to read (default: config.data.corl2017_dir),
    each split into train and validation (config.data.validation_fraction);
    train_only: more folders, all training data (DAgger rounds).
    seed_offset shifts the shuffling seed (DAgger rounds start a new order).
    With several processes, `config.batch_size` is the per-process batch: the
    global batch (batch_size * shard_count) is drawn in the same order in every
    process and process `shard_index` gets its rows; validation then keeps
    whole global batches only, so every process sees the same number of
    equal-sized batches. train_size and validation_size count the whole split.
    """
    data = config.data
    folders = [data.corl2017_dir] if folders is None else list(folders)
    if not folders or not all(str(f) for f in folders):
        raise ValueError(
            "config.data.corl2017_dir is empty: point it at a folder of CoRL2017 HDF5 files, "
            "e.g. make train "
            "ARGS='--config.data.corl2017_dir=/path/to/CORL2017ImitationLearningData'"
        )
    names = dataset_names(data.get("dataset_name", ""), len(folders))
    builders = [
        corl2017_tfds.prepare(
            folder,
            data.data_dir,
            validation_fraction=data.validation_fraction,
            skip_bad_files=data.get("skip_bad_files", False),
            name=name,
        )
        for folder, name in zip(folders, names, strict=True)
    ] + [corl2017_tfds.prepare(folder, data.data_dir, validation_fraction=0.0) for folder in train_only]
    bs = config.batch_size
    global_bs = bs * shard_count
    rows = (shard_index * bs, (shard_index + 1) * bs)
    seed = int(config.seed) + int(seed_offset)

    source, train_index, kept = _split(builders, "train", data.drop_noisy)
    if len(kept) < global_bs:
        raise ValueError(
            f"{', '.join(map(str, folders))}: {len(kept)} training frames, fewer than batch_size={bs}"
            + (f" x {shard_count} processes" if shard_count > 1 else "")
        )
    _check_looks(config, folders, train_index["has_look"][kept])
    _check_target_speeds(config, folders, train_index["has_target_speed"][kept])
    order = training_order(train_index, kept, seed, data.balance_commands)
    batches = order.batch(global_bs, drop_remainder=True).map(_ReadBatch(source, *rows))
    identity = {
        "dataset": "+".join(b.info.full_name for b in builders),
        "seed": seed,
        "batch_size": int(bs),
        "shard": [int(shard_index), int(shard_count)],
        "drop_noisy": bool(data.drop_noisy),
        "balance_commands": bool(data.balance_commands),
        "num_examples": int(len(kept)),
    }
    train = TrainIterator(batches, int(data.num_workers), identity)

    validation = None
    val_source, _, val_kept = _split(builders, "validation", data.drop_noisy)
    if len(val_kept):
        val_batches = grain.MapDataset.source(val_kept).batch(global_bs, drop_remainder=shard_count > 1)
        val_batches = val_batches.map(_ReadBatch(val_source, *rows))

        def validation():
            return iter(val_batches.to_iter_dataset(_READ_OPTIONS))

        if len(val_batches) == 0:
            validation = None
    return Datasets(train, validation, len(kept), len(val_kept), global_bs, builders[0])
