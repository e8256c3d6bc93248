"""The CARLA CoRL2017 imitation-learning HDF5 layout (docs/data.md): one reader, one format.

Files are named `data_NNNNN.h5`, each with
  rgb:     uint8   [N, 88, 200, 3]  frames (H, W, C), N <= 200
  targets: float32 [N, 28]          the columns of `TARGET_COLUMNS`
and, in the simulator's files only (the CARLA files have none),
  look:    uint8   [N, 22, 50]      where the scene says to look (`jaxdrive.sim.look`):
                                    codes 0..4 per 4 x 4-pixel cell
  target_speed: float32 [N]         km/h: the speed the expert asked its speed
                                    controller for at that frame (a braking
                                    driver's label, `model.controls`)
The simulator's collector writes this layout and the TFDS builder reads it.
"""

import dataclasses
import os
import tempfile
from pathlib import Path

import numpy as np

from jaxdrive import commands as commands_lib
from jaxdrive import errors, look_codes

FRAME_SHAPE = (88, 200, 3)
NUM_TARGETS = 28
FRAMES_PER_FILE = 200
FILE_GLOB = "data_*.h5"
LOOK_SHAPE, LOOK_CODES = look_codes.SHAPE, look_codes.CODES  # the `look` dataset's cells and codes

TARGET_COLUMNS = (
    "steer",
    "gas",
    "brake",
    "hand_brake",
    "reverse",
    "steer_noise",
    "gas_noise",
    "brake_noise",
    "position_x",
    "position_y",
    "speed",
    "collision_other",
    "collision_pedestrians",
    "collision_cars",
    "opposite_lane",
    "sidewalk",
    "acceleration_x",
    "acceleration_y",
    "acceleration_z",
    "platform_time",
    "game_time",
    "orientation_x",
    "orientation_y",
    "orientation_z",
    "command",
    "noise",
    "camera",
    "camera_angle",
)
COLUMN = {name: i for i, name in enumerate(TARGET_COLUMNS)}
assert len(TARGET_COLUMNS) == NUM_TARGETS


class CorruptFileError(errors.JaxdriveError, ValueError):
    """A CoRL2017 file that cannot be used; the message names file, field and expectation."""

    def __init__(self, path, field, problem):
        self.path, self.field, self.problem = str(path), field, problem
        super().__init__(f"{path}: field '{field}': {problem}")


@dataclasses.dataclass(frozen=True)
class FileInfo:
    path: str
    num_frames: int


def list_files(folder):
    """Sorted CoRL2017 files (`data_*.h5`) in `folder`; a clear error when there are none."""
    folder = Path(folder)
    if not folder.is_dir():
        raise FileNotFoundError(f"CoRL2017 data folder {folder} does not exist")
    files = sorted(folder.glob(FILE_GLOB))
    if not files:
        raise FileNotFoundError(
            f"CoRL2017 data folder {folder} holds no '{FILE_GLOB}' files "
            "(expected the layout of SeqTrain/ or SeqVal/: data_00000.h5, ...)"
        )
    return files


def _open(path):
    import h5py

    try:
        return h5py.File(path, "r")
    except (OSError, ValueError) as e:
        raise CorruptFileError(path, "<file>", f"not a readable HDF5 file ({e})") from e


def validate_file(path):
    """Checks one file fully (keys, shapes, dtypes, finite targets, command codes).

    Returns FileInfo; raises CorruptFileError naming what is wrong.
    """
    with _open(path) as f:
        for key in ("rgb", "targets"):
            if key not in f:
                raise CorruptFileError(
                    path, key, f"missing; file has keys {sorted(f.keys())}, expected 'rgb' and 'targets'"
                )
        rgb, targets = f["rgb"], f["targets"]
        n = rgb.shape[0] if rgb.ndim else 0
        if rgb.ndim != 4 or tuple(rgb.shape[1:]) != FRAME_SHAPE or n == 0:
            raise CorruptFileError(path, "rgb", f"shape {rgb.shape}, expected (N, 88, 200, 3) with N >= 1")
        if rgb.dtype != np.uint8:
            raise CorruptFileError(path, "rgb", f"dtype {rgb.dtype}, expected uint8")
        if targets.shape != (n, NUM_TARGETS):
            raise CorruptFileError(path, "targets", f"shape {targets.shape}, expected ({n}, {NUM_TARGETS})")
        if targets.dtype.kind != "f":
            raise CorruptFileError(path, "targets", f"dtype {targets.dtype}, expected float32")
        try:
            t = targets[()]
            rgb[()]  # reads every chunk: a truncated file fails here
        except (OSError, ValueError) as e:
            raise CorruptFileError(path, "rgb/targets", f"data unreadable, file truncated? ({e})") from e
    _validate_look(path, n)
    _validate_target_speed(path, n)
    finite = np.isfinite(t)
    if not finite.all():
        row, col = np.argwhere(~finite)[0]
        raise CorruptFileError(
            path,
            "targets",
            f"non-finite value at frame {row}, column {col} ({TARGET_COLUMNS[col]}); "
            f"{int((~finite).sum())} such values, expected finite floats",
        )
    try:
        commands_lib.check_commands(t[:, COLUMN["command"]], where="column 24 (command)")
    except commands_lib.UnknownCommandError as e:
        raise CorruptFileError(path, "targets", str(e)) from e
    return FileInfo(str(path), int(n))


def _validate_look(path, n):
    with _open(path) as f:
        if "look" not in f:
            return
        look = f["look"]
        if tuple(look.shape) != (n, *LOOK_SHAPE) or look.dtype != np.uint8:
            raise CorruptFileError(
                path,
                "look",
                f"{look.dtype} {look.shape}, expected uint8 ({n}, {LOOK_SHAPE[0]}, {LOOK_SHAPE[1]})",
            )
        top = int(look[()].max())
    if top >= len(LOOK_CODES):
        raise CorruptFileError(
            path, "look", f"code {top}, expected codes 0..{len(LOOK_CODES) - 1} {LOOK_CODES}"
        )


def _validate_target_speed(path, n):
    with _open(path) as f:
        if "target_speed" not in f:
            return
        ts = f["target_speed"]
        if tuple(ts.shape) != (n,) or ts.dtype != np.float32:
            raise CorruptFileError(path, "target_speed", f"{ts.dtype} {ts.shape}, expected float32 ({n},)")
        values = ts[()]
    bad = ~_valid_speeds(values)
    if bad.any():
        i = int(np.argmax(bad))
        raise CorruptFileError(
            path,
            "target_speed",
            f"{values[i]} at frame {i}; {int(bad.sum())} such values, expected finite km/h >= 0",
        )


def read_file(path, validate=True):
    """Returns (rgb uint8 [N, 88, 200, 3], targets float32 [N, 28]) after validation.

    validate=False skips the check for callers that have just validated the file.
    """
    if validate:
        validate_file(path)
    with _open(path) as f:
        return f["rgb"][()], f["targets"][()].astype(np.float32)


def read_targets(path):
    """Returns targets float32 [N, 28] of a file already validated (no frames read)."""
    with _open(path) as f:
        return f["targets"][()].astype(np.float32)


def read_look(path):
    """The `look` maps uint8 [N, 22, 50] of a file already validated, or None when it has none."""
    with _open(path) as f:
        return f["look"][()] if "look" in f else None


def _valid_speeds(values):
    """bool, per value: a speed a file may hold (finite km/h >= 0)."""
    return np.isfinite(values) & (values >= 0)


def read_target_speed(path):
    """The `target_speed` float32 [N] km/h of a file already validated, or None when it has none."""
    with _open(path) as f:
        return f["target_speed"][()] if "target_speed" in f else None


OPTIONAL_FIELDS = ("look", "target_speed")  # the simulator's datasets beside rgb and targets


def optional_fields(path):
    """The set of OPTIONAL_FIELDS a file holds, read from its index alone (no data read)."""
    with _open(path) as f:
        return {name for name in OPTIONAL_FIELDS if name in f}


def write_file(path, rgb, targets, look=None, target_speed=None):
    """Writes one file atomically (temporary name, then rename): never a half file.

    look: uint8 [N, 22, 50] or None (the CARLA layout has no `look`);
    target_speed: [N] km/h or None (nor a `target_speed`).
    """
    rgb = np.asarray(rgb)
    targets = np.asarray(targets, dtype=np.float32)
    if look is not None and (
        np.shape(look) != (rgb.shape[0], *LOOK_SHAPE) or np.asarray(look).dtype != np.uint8
    ):
        raise ValueError(f"look: got {np.asarray(look).dtype} {np.shape(look)}, expected uint8 (N, 22, 50)")
    if target_speed is not None:
        target_speed = np.asarray(target_speed, np.float32)
        if target_speed.shape != (rgb.shape[0],) or not _valid_speeds(target_speed).all():
            raise ValueError(
                f"target_speed: got {target_speed.shape}, expected ({rgb.shape[0]},) finite km/h >= 0"
            )
    if rgb.dtype != np.uint8 or rgb.ndim != 4 or rgb.shape[1:] != FRAME_SHAPE:
        raise ValueError(f"rgb: got {rgb.dtype} {rgb.shape}, expected uint8 (N, 88, 200, 3)")
    if targets.shape != (rgb.shape[0], NUM_TARGETS):
        raise ValueError(f"targets: got {targets.shape}, expected ({rgb.shape[0]}, {NUM_TARGETS})")
    import h5py

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    os.close(fd)
    try:
        with h5py.File(tmp, "w") as f:
            f.create_dataset("rgb", data=rgb, chunks=(1, *FRAME_SHAPE))
            f.create_dataset("targets", data=targets)
            if look is not None:
                f.create_dataset("look", data=look)
            if target_speed is not None:
                f.create_dataset("target_speed", data=target_speed)
        os.replace(tmp, path)
    except OSError as e:
        Path(tmp).unlink(missing_ok=True)
        raise OSError(
            e.errno,
            f"{path}: could not write the file ({e.strerror or e}); nothing was left "
            "half-written and earlier files are intact",
        ) from e
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def file_name(index):
    return f"data_{index:05d}.h5"
