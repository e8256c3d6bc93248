"""Training and validation batches from CoRL2017-layout data.

Seam used by `train.py` and the evaluation:
  create_datasets(config) -> Datasets
  Datasets.train: an iterator of batches with get_state() -> dict (JSON) and
      set_state(dict), so a resumed run continues the exact example order.
  Datasets.validation(): a fresh iterator over validation batches.
A batch is a dict of numpy arrays:
  frames  uint8   [B, 88, 200, 3]  camera frames as stored (upsampled on device)
  steer   float32 [B]              expert steering in [-1, 1]
  command int32   [B]              CoRL2017 command codes (0/2/3/4/5)
  file    str     [B]              source file name, frame int32 [B]: traceability
"""

import dataclasses
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np

from jaxdrive.data import corl2017

COL = corl2017.COLUMN


def split_files(folder, validation_fraction):
    """(train_files, validation_files) for a CoRL2017 folder.

    With SeqTrain/ and SeqVal/ inside, those are the splits. Otherwise the
    files are split deterministically: every k-th file (k = round(1 /
    validation_fraction)), counting from the last, goes to validation.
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
    val = [f for i, f in enumerate(reversed(files)) if i % k == 0]
    return [f for f in files if f not in val], sorted(val)


def _load(files, drop_noisy):
    frames, targets, names, idx = [], [], [], []
    for path in files:
        rgb, t = corl2017.read_file(path)
        keep = np.ones(len(t), bool) if not drop_noisy else t[:, COL["noise"]] == 0
        frames.append(rgb[keep])
        targets.append(t[keep])
        names += [Path(path).name] * int(keep.sum())
        idx.append(np.nonzero(keep)[0])
    return np.concatenate(frames), np.concatenate(targets), np.asarray(names), np.concatenate(idx)


class _ArrayIterator:
    """Seeded epoch shuffles over in-memory arrays; state = (epoch, position)."""

    def __init__(self, arrays, batch_size, seed, shuffle=True, repeat=True):
        self.arrays, self.batch_size, self.seed = arrays, batch_size, seed
        self.shuffle, self.repeat = shuffle, repeat
        self.n = len(arrays[0])
        self.epoch, self.position = 0, 0

    def _order(self):
        if not self.shuffle:
            return np.arange(self.n)
        return np.random.default_rng([self.seed, self.epoch]).permutation(self.n)

    def __iter__(self):
        return self

    def __next__(self):
        if self.position + self.batch_size > self.n:
            if not self.repeat:
                raise StopIteration
            self.epoch, self.position = self.epoch + 1, 0
        sel = self._order()[self.position : self.position + self.batch_size]
        self.position += self.batch_size
        frames, targets, names, idx = (a[sel] for a in self.arrays)
        return {
            "frames": frames,
            "steer": targets[:, COL["steer"]].astype(np.float32),
            "command": targets[:, COL["command"]].astype(np.int32),
            "file": names,
            "frame": idx.astype(np.int32),
        }

    def get_state(self):
        return {"epoch": self.epoch, "position": self.position, "seed": self.seed}

    def set_state(self, state):
        self.epoch, self.position = int(state["epoch"]), int(state["position"])


@dataclasses.dataclass
class Datasets:
    train: Iterator
    validation: Callable[[], Iterator] | None
    train_size: int
    validation_size: int

    @property
    def steps_per_epoch(self):
        return max(1, self.train_size // self._batch_size)

    _batch_size: int = 1


def create_datasets(config):
    if not config.data.corl2017_dir:
        raise ValueError(
            "config.data.corl2017_dir is empty: point it at a folder of CoRL2017 HDF5 files, "
            "e.g. make train ARGS='--config.data.corl2017_dir=/path/to/CORL2017ImitationLearningData'"
        )
    train_files, val_files = split_files(config.data.corl2017_dir, config.data.validation_fraction)
    train = _load(train_files, config.data.drop_noisy)
    if len(train[0]) < config.batch_size:
        raise ValueError(
            f"{config.data.corl2017_dir}: {len(train[0])} training frames, fewer than "
            f"config.batch_size={config.batch_size}"
        )
    train_it = _ArrayIterator(train, config.batch_size, config.seed)
    validation, val_size = None, 0
    if val_files:
        val = _load(val_files, config.data.drop_noisy)
        val_size = len(val[0])
        bs = min(config.batch_size, val_size)

        def validation():
            return _ArrayIterator(val, bs, 0, shuffle=False, repeat=False)

    return Datasets(train_it, validation, len(train[0]), val_size, config.batch_size)
