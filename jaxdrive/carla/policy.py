"""What both CARLA agents share: conf file, checkpoint, camera preprocessing, speed PID, attention records.

The camera is CoRL2017's: 800 x 600, 100 degrees FOV, 2.0 m forward and 1.4 m
up, pitched 15 degrees down. Its frame is cropped to rows 115:510 and resized
to 200 x 88 with PIL's bilinear filter, as the CoRL2017 dataset and its
agents did (`scipy.misc.imresize`, which is PIL's bilinear resize).
"""

import json
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from PIL import Image

from jaxdrive import commands as commands_lib
from jaxdrive import errors
from jaxdrive.data import corl2017
from jaxdrive.evaluation import explain, restore

CAMERA = {"width": 800, "height": 600, "fov": 100.0, "x": 2.0, "y": 0.0, "z": 1.4, "pitch": -15.0}
CROP_TOP, CROP_BOTTOM = 115, 510  # rows of the 800 x 600 frame the dataset keeps
TARGET_SPEED_KMH = 10.0  # the paper's agents learn steering only; a PID holds this speed


class CarlaAgentError(errors.JaxdriveError, ValueError):
    """A conf file, checkpoint or sensor reading the CARLA agents cannot drive with."""


def read_conf(path_to_conf_file):
    """The agent's settings: a JSON file, or a work directory given directly.

    JSON keys: workdir (required), step (default: the latest checkpoint),
    variant (optional: refuse a checkpoint of another model variant), out_dir
    (default: <workdir>/carla), target_speed_kmh (default 10). Relative paths
    are relative to the conf file's folder.
    """
    path = Path(path_to_conf_file)
    if path.is_dir():
        return {"workdir": str(path), "out_dir": str(path / "carla")}
    if not path.is_file():
        raise CarlaAgentError(f"agent conf {path}: no such file (a JSON file or a work directory)")
    try:
        conf = json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise CarlaAgentError(f"agent conf {path}: not JSON ({e})") from e
    if not isinstance(conf, dict) or "workdir" not in conf:
        raise CarlaAgentError(f"agent conf {path}: expected a JSON object with a 'workdir' key")
    unknown = sorted(set(conf) - {"workdir", "step", "variant", "out_dir", "target_speed_kmh"})
    if unknown:
        raise CarlaAgentError(
            f"agent conf {path}: unknown key(s) {unknown}; "
            "expected workdir, step, variant, out_dir, target_speed_kmh"
        )
    conf = dict(conf)
    for key in ("workdir", "out_dir"):
        if key in conf and not Path(conf[key]).is_absolute():
            conf[key] = str(path.parent / conf[key])
    conf.setdefault("out_dir", str(Path(conf["workdir"]) / "carla"))
    if not Path(conf["workdir"]).is_dir():
        raise CarlaAgentError(f"agent conf {path}: work directory {conf['workdir']} does not exist")
    return conf


def camera_to_frame(image, channels):
    """A CoRL2017 camera image -> the dataset's frame, uint8 [88, 200, 3] RGB.

    image: uint8 [600, 800, 4] BGRA (CARLA 0.9.x, as the Leaderboard gives it;
    channels='bgra') or [600, 800, 3] RGB (CARLA 0.8.4's Image.data; 'rgb').
    """
    image = np.asarray(image)
    depth = {"bgra": 4, "rgb": 3}[channels]
    expected = (CAMERA["height"], CAMERA["width"], depth)
    if image.shape != expected:
        raise CarlaAgentError(
            f"camera image of shape {image.shape}, expected {expected} ({channels.upper()}): "
            f"the CoRL2017 camera is {CAMERA['width']} x {CAMERA['height']}, FOV {CAMERA['fov']:g}"
        )
    rgb = image[..., 2::-1] if channels == "bgra" else image
    crop = np.ascontiguousarray(rgb[CROP_TOP:CROP_BOTTOM], dtype=np.uint8)
    height, width, _ = corl2017.FRAME_SHAPE
    return np.asarray(Image.fromarray(crop).resize((width, height), Image.BILINEAR), np.uint8)


class SpeedPID:
    """Throttle and brake that hold a target speed: a PID on the speed error in km/h.

    control(speed_kmh, dt) -> (throttle, brake): the PID's output u gives
    throttle min(u, max_throttle) when positive, brake min(-u, 1) when negative,
    so above the target the car brakes.
    """

    def __init__(self, target_kmh=TARGET_SPEED_KMH, kp=0.25, ki=0.05, kd=0.005, max_throttle=0.75):
        self.target_kmh, self.kp, self.ki, self.kd, self.max_throttle = target_kmh, kp, ki, kd, max_throttle
        self.integral, self.previous = 0.0, None

    def control(self, speed_kmh, dt):
        error = self.target_kmh - float(speed_kmh)
        # The integral is bounded so a long stop (traffic, a red light) does not wind it up.
        self.integral = float(np.clip(self.integral + error * dt, -20.0, 20.0))
        derivative = 0.0 if self.previous is None or dt <= 0 else (error - self.previous) / dt
        self.previous = error
        u = self.kp * error + self.ki * self.integral + self.kd * derivative
        if u >= 0:
            return float(min(u, self.max_throttle)), 0.0
        return 0.0, float(min(-u, 1.0))


class ExplanationRecorder:
    """Every step's attention, command and steer; written as make eval writes them.

    `<name>_attention.npz` (attention [T, R], command [T], steer [T],
    head_names) and `<name>.gif` of every `gif_every`-th frame with the
    selected head's attention, as jaxdrive.evaluation.evaluate does; a long
    drive's GIF is split into parts of `gif_frames` frames
    (`<name>_part000.gif`, ...), which bounds the frames held in memory.
    """

    def __init__(self, out_dir, spec, gif_every=2, gif_frames=600):
        self.out_dir, self.spec = Path(out_dir), spec
        self.gif_every, self.gif_frames = gif_every, gif_frames
        self.name = None
        self._reset()

    def _reset(self):
        self.attention, self.command, self.steer = [], [], []
        self._gif, self._parts = [], 0

    def add(self, frame, attention, command, steer):
        if self.name is None:
            self.out_dir.mkdir(parents=True, exist_ok=True)
            taken = {p.name.split("_attention")[0] for p in self.out_dir.glob("episode_*_attention.npz")}
            self.name = next(
                f"episode_{i:03d}" for i in range(len(taken) + 1) if f"episode_{i:03d}" not in taken
            )
            # Claims the name at once, so agents sharing the folder do not take the same one.
            np.savez_compressed(self.out_dir / f"{self.name}_attention.npz", attention=np.zeros((0,)))
        if attention is not None:
            self.attention.append(np.asarray(attention, np.float32))
        self.command.append(int(command))
        self.steer.append(float(steer))
        if (len(self.steer) - 1) % self.gif_every == 0 and attention is not None:
            self._gif.append((frame, self.attention[-1], int(command), float(steer)))
            if len(self._gif) == self.gif_frames:
                self._write_gif(part=True)

    def _write_gif(self, part):
        if not self._gif:
            return
        suffix = f"_part{self._parts:03d}" if part or self._parts else ""
        frames, attention, command, steer = (np.asarray(x) for x in zip(*self._gif, strict=True))
        explain.episode_gif(
            self.out_dir / f"{self.name}{suffix}.gif",
            frames,
            attention,
            command,
            steer,
            self.spec.boxes_image,
            self.spec.image_hw,
        )
        self._gif, self._parts = [], self._parts + 1

    def close(self):
        """Writes the drive so far and starts a new one; returns the NPZ path (None if no step)."""
        if self.name is None or not self.steer:
            return None
        self._write_gif(part=False)
        path = self.out_dir / f"{self.name}_attention.npz"
        fields = {
            "command": np.asarray(self.command, np.int32),
            "steer": np.asarray(self.steer, np.float32),
            "head_names": np.asarray(commands_lib.HEAD_NAMES),
        }
        if self.attention:
            fields["attention"] = np.stack(self.attention)
        np.savez_compressed(path, **fields)
        self.name = None
        self._reset()
        return path


class DrivingPolicy:
    """A checkpoint as a steering policy: frame uint8 [88, 200, 3] and a command code -> steer, attention.

    The policy (resize to the model's image_hw, the model, the command's head)
    is one jitted function, compiled here once, at setup.
    """

    def __init__(self, conf):
        workdir = conf["workdir"]
        config, predictor, params, step = restore.load_model(workdir, conf.get("step"))
        self.config, self.params, self.step = config, params, step
        self.spec = predictor.spec
        if conf.get("variant") and conf["variant"] != self.spec.variant:
            raise CarlaAgentError(
                f"{workdir} step {step} is a {self.spec.variant!r} model; "
                f"the agent conf asks for variant {conf['variant']!r}"
            )
        if self.spec.brakes:
            raise CarlaAgentError(
                f"{workdir} step {step} is a braking model (model.controls={self.spec.controls!r}); "
                "the CARLA agents drive steering models at CARLA's speed control"
            )

        def policy(params, frame, command):
            out = predictor.predict(params, frame[None], command[None])
            attention = out["attention"]
            return out["steer"][0], (jnp.zeros(0) if attention is None else attention[0])

        self._policy = jax.jit(policy)
        start = time.perf_counter()
        frame = np.zeros(corl2017.FRAME_SHAPE, np.uint8)
        jax.block_until_ready(self._policy(self.params, frame, np.int32(commands_lib.HEAD_TO_COMMAND[0])))
        self.compile_s = time.perf_counter() - start

    def __call__(self, frame, command):
        """(steer in [-1, 1], attention float32 [R] or None for 'no_attention')."""
        commands_lib.check_commands(np.asarray([command]), where="agent command")
        steer, attention = self._policy(self.params, frame, np.int32(command))
        attention = np.asarray(attention)
        return float(np.clip(steer, -1.0, 1.0)), (attention if attention.size else None)
