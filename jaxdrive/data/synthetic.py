"""Small CoRL2017-layout files made from nothing, for tests and the `smoke` experiment.

Each frame is a grey road under a sky with a bright lane line whose horizontal
position encodes the expert's steering, so a model can learn it. All 28 target
columns are filled with plausible values.
"""

from pathlib import Path

import numpy as np

from jaxdrive import commands as commands_lib
from jaxdrive.data import corl2017

H, W, _ = corl2017.FRAME_SHAPE


def make_frames_and_targets(rng, num_frames):
    """Returns (rgb uint8 [N, 88, 200, 3], targets float32 [N, 28])."""
    steer = rng.uniform(-0.8, 0.8, num_frames).astype(np.float32)
    heads = rng.integers(0, commands_lib.NUM_HEADS, num_frames)
    codes = np.asarray(commands_lib.HEAD_TO_COMMAND)[heads]
    rgb = np.empty((num_frames, H, W, 3), np.uint8)
    rgb[:, : H // 3] = (150, 180, 220)  # sky
    rgb[:, H // 3 :] = (90, 90, 95)  # road
    noise = rng.integers(0, 12, rgb.shape, dtype=np.uint8)
    rgb = rgb + noise
    rows = np.arange(H // 3, H)
    for i in range(num_frames):
        # The lane line leans with the steer and is offset by the command, so
        # each head has its own mapping to learn.
        x = W / 2 + steer[i] * (rows - H // 3) * 1.5 + (heads[i] - 1.5) * 6
        for r, c in zip(rows, np.clip(x.astype(int), 1, W - 2), strict=False):
            rgb[i, r, c - 1 : c + 2] = (250, 250, 250)
    targets = np.zeros((num_frames, corl2017.NUM_TARGETS), np.float32)
    col = corl2017.COLUMN
    targets[:, col["steer"]] = steer
    targets[:, col["gas"]] = 0.5
    targets[:, col["speed"]] = rng.uniform(8, 12, num_frames)
    targets[:, col["position_x"]] = np.cumsum(rng.uniform(0, 0.3, num_frames))
    targets[:, col["game_time"]] = np.arange(num_frames) * 100.0
    targets[:, col["platform_time"]] = np.arange(num_frames) * 100.0
    targets[:, col["orientation_x"]] = 1.0
    targets[:, col["command"]] = codes
    targets[:, col["noise"]] = rng.random(num_frames) < 0.2
    targets[:, col["camera"]] = 1.0
    return rgb, targets


def write_dataset(folder, num_files=2, frames_per_file=16, seed=0, first_index=0):
    """Writes `num_files` files `data_NNNNN.h5` into `folder`; returns their paths."""
    rng = np.random.default_rng(seed)
    paths = []
    for k in range(num_files):
        rgb, targets = make_frames_and_targets(rng, frames_per_file)
        path = Path(folder) / corl2017.file_name(first_index + k)
        corl2017.write_file(path, rgb, targets)
        paths.append(path)
    return paths
