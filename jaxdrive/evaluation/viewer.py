"""The episode viewer: one static page to step through recorded drives (explanations/index.html).

For each episode: its frames with the attention boxes drawn over them (each
box's opacity is its weight, relative to the frame's largest), the command, a
scrubber over the frames, and a timeline of the model's steer against the
expert's with a marker at the current frame; above them, the episode's success
or why it failed. The page needs no server and nothing from the network: it
opens from disk (file://). The frames are JPEG sprite sheets in frames/ beside
it; the numbers are JSON inside the page, drawn by the plain JavaScript of
viewer.html.
"""

import html
import json
import math
from importlib import resources
from pathlib import Path
from typing import NamedTuple

import numpy as np
from PIL import Image

from jaxdrive import commands as commands_lib

# Frames shown over all episodes at most: beyond it 1 frame in 2 (3, ...) is shown. A
# simulator frame is ~2.8 kB of JPEG at quality 70, so the page stays under ~17 MB
# (8 episodes of 2,000 steps: 1 frame in 3).
MAX_FRAMES = 6000
SHEET_COLUMNS = 16
SHEET_FRAMES = 256  # frames per sprite sheet: 3,200 x 1,408 px decoded, not one huge image
JPEG_QUALITY = 70
STEPS_PER_SECOND = 10  # the simulator's 0.1 s step

# What the result's infraction counts (metrics.py) are called on the page.
INFRACTION_NAMES = {
    "collision_pedestrian": "pedestrian collisions",
    "collision_vehicle": "vehicle collisions",
    "collision_other": "collisions with other objects",
    "offroad": "off-road events",
    "opposite_lane": "opposite-lane events",
}


class Episode(NamedTuple):
    """A recorded drive, T steps.

    frames: uint8 [T, 88, 200, 3]; attention: [T, R] alpha of the command's head
    (None for a model without attention); command: [T] codes (commands.py);
    steer, expert_steer: [T] in [-1, 1], the model's and the expert's on the
    same state; result: the episode's result dict (metrics.py).
    """

    name: str
    frames: np.ndarray
    attention: np.ndarray | None
    command: np.ndarray
    steer: np.ndarray
    expert_steer: np.ndarray
    result: dict


def outcome_text(result):
    """'Success: ...' or 'Failure: ...' with why, from a result dict (metrics.py)."""
    steps = int(result["steps"])
    seconds = steps / STEPS_PER_SECOND
    counts = {name: int(result.get(key, 0)) for key, name in INFRACTION_NAMES.items()}
    infractions = ", ".join(f"{name}: {n}" for name, n in counts.items() if n) or "no infractions"
    if result["success"]:
        head = f"Success: reached the goal in {seconds:.0f} s"
    else:
        head = f"Failure: timed out after {seconds:.0f} s at {100 * result['completion']:.0f}% of the route"
    return f"{head} ({result['distance_m']:.0f} m driven; {infractions})"


def frame_boxes(boxes_image, image_hw, frame_hw):
    """Boxes (x0, y0, x1, y1) [R, 4] from the model's image pixels to the frame's."""
    scale_y, scale_x = frame_hw[0] / image_hw[0], frame_hw[1] / image_hw[1]
    return np.asarray(boxes_image, np.float64) * np.array([scale_x, scale_y, scale_x, scale_y])


def _write_sheets(frames, folder, name):
    """frames [N, h, w, 3] -> JPEG sheets of SHEET_FRAMES frames, row-major; their file names."""
    height, width = frames.shape[1:3]
    names = []
    for k, start in enumerate(range(0, len(frames), SHEET_FRAMES)):
        part = frames[start : start + SHEET_FRAMES]
        columns = min(SHEET_COLUMNS, len(part))
        rows = math.ceil(len(part) / columns)
        sheet = np.zeros((rows * height, columns * width, 3), np.uint8)
        for i, frame in enumerate(part):
            r, c = divmod(i, columns)
            sheet[r * height : (r + 1) * height, c * width : (c + 1) * width] = frame
        file = f"{name}_{k}.jpg"
        Image.fromarray(sheet).save(folder / file, quality=JPEG_QUALITY)
        names.append(f"frames/{file}")
    return names


def _relative(attention):
    """alpha [N, R] -> int percent [N, R] of each frame's largest weight (0 where all are 0)."""
    attention = np.asarray(attention, np.float64)
    top = np.maximum(attention.max(axis=1, keepdims=True), 1e-12)
    return np.rint(100 * attention / top).astype(int).tolist()


def _episode_data(episode, stride, folder, index):
    steps = len(episode.frames)
    shown = np.arange(0, steps, stride)
    heads = [commands_lib.COMMAND_TO_HEAD.get(int(c), 0) for c in episode.command]
    return {
        "name": episode.name,
        "success": bool(episode.result["success"]),
        "outcome": outcome_text(episode.result),
        "steps": steps,
        "shown": shown.tolist(),
        "sheets": _write_sheets(np.asarray(episode.frames)[shown], folder, f"episode{index}"),
        "head": heads,
        "steer": np.round(np.asarray(episode.steer, np.float64), 3).tolist(),
        "expert_steer": np.round(np.asarray(episode.expert_steer, np.float64), 3).tolist(),
        "attention": None if episode.attention is None else _relative(np.asarray(episode.attention)[shown]),
    }


def write_viewer(out_dir, episodes, boxes_image=None, image_hw=None, title="Recorded episodes"):
    """Writes out_dir/index.html and its frames/ for `episodes` (Episode); returns the page's path.

    boxes_image [R, 4] (x0, y0, x1, y1) in pixels of a model image of size
    image_hw (height, width); scaled to the frames. Without boxes (a model
    without attention) the page shows no boxes.
    """
    out_dir = Path(out_dir)
    folder = out_dir / "frames"
    folder.mkdir(parents=True, exist_ok=True)
    for old in folder.glob("episode*.jpg"):
        old.unlink()
    episodes = [Episode(*e) for e in episodes]
    frame_hw = episodes[0].frames.shape[1:3] if episodes else (88, 200)
    total = sum(len(e.frames) for e in episodes)
    stride = max(1, math.ceil(total / MAX_FRAMES))
    boxes = None
    if boxes_image is not None:
        boxes = np.round(frame_boxes(boxes_image, image_hw, frame_hw), 2).tolist()
    data = {
        "stride": stride,
        "frame_hw": [int(v) for v in frame_hw],
        "sheet_columns": SHEET_COLUMNS,
        "sheet_frames": SHEET_FRAMES,
        "steps_per_second": STEPS_PER_SECOND,
        "boxes": boxes,
        "head_names": list(commands_lib.HEAD_NAMES),
        "head_colours": list(commands_lib.HEAD_COLOURS),
        "episodes": [_episode_data(e, stride, folder, i) for i, e in enumerate(episodes)],
    }
    template = resources.files("jaxdrive.evaluation").joinpath("viewer.html").read_text()
    # "</" cannot appear inside a <script> element; JSON reads "<\/" as "</".
    page = template.replace("__TITLE__", html.escape(title)).replace(
        "__DATA__", json.dumps(data, separators=(",", ":")).replace("</", "<\\/")
    )
    path = out_dir / "index.html"
    path.write_text(page)
    return path
