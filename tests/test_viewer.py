"""The episode viewer (evaluation/viewer.py): the files it writes, and the page in headless Chromium."""

import json
import re
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from jaxdrive.evaluation import viewer

CHROMIUM = Path("/usr/bin/chromium")
FRAME_COLOUR = (200, 40, 200)  # magenta: found nowhere else on the page
STEPS = 6
# Two boxes in a 2x model image (176 x 400): the left and the right half of the frame's lower half.
BOXES_IMAGE = np.array([[0, 88, 200, 176], [200, 88, 400, 176]], np.float64)
IMAGE_HW = (176, 400)


def _result(success, **counts):
    result = {"task": "one_turn", "town": "town1", "weather": 1, "index": 0, "success": success}
    result.update(completion=1.0 if success else 0.4, distance_m=80.0, route_length_m=82.0, steps=STEPS)
    return {**result, **{name: 0 for name in viewer.INFRACTION_NAMES}, **counts}


def _episode(name="ep", attention=True, success=True, **counts):
    frames = np.zeros((STEPS, 88, 200, 3), np.uint8)
    frames[...] = FRAME_COLOUR
    # All the weight on the right box (follow command: green boxes).
    alpha = np.tile([0.0, 1.0], (STEPS, 1)) if attention else None
    return viewer.Episode(
        name=name,
        frames=frames,
        attention=alpha,
        command=np.full(STEPS, 2),
        steer=np.linspace(-0.5, 0.5, STEPS),
        expert_steer=np.linspace(0.5, -0.5, STEPS),
        result=_result(success, **counts),
    )


def _page_data(path):
    page = Path(path).read_text()
    return json.loads(re.search(r'<script type="application/json" id="data">(.*?)</script>', page, re.S)[1])


def test_outcome_text_says_why_an_episode_failed():
    assert viewer.outcome_text(_result(True)).startswith("Success: reached the goal")
    text = viewer.outcome_text(_result(False, collision_vehicle=2, offroad=1))
    assert text.startswith("Failure: timed out")
    assert "40% of the route" in text
    assert "vehicle collisions: 2" in text and "off-road events: 1" in text
    assert "pedestrian" not in text


def test_write_viewer_files(tmp_path):
    episodes = [_episode("good"), _episode("bad", success=False, collision_other=1)]
    path = viewer.write_viewer(tmp_path, episodes, BOXES_IMAGE, IMAGE_HW)
    assert path == tmp_path / "index.html"
    data = _page_data(path)
    assert [e["name"] for e in data["episodes"]] == ["good", "bad"]
    assert [e["success"] for e in data["episodes"]] == [True, False]
    assert "collisions with other objects: 1" in data["episodes"][1]["outcome"]
    # Boxes in frame pixels (the model image is twice the frame), attention relative to the largest.
    assert data["boxes"] == [[0, 44, 100, 88], [100, 44, 200, 88]]
    assert data["episodes"][0]["attention"][0] == [0, 100]
    assert data["stride"] == 1 and data["episodes"][0]["shown"] == list(range(STEPS))
    for episode in data["episodes"]:
        assert len(episode["steer"]) == len(episode["expert_steer"]) == STEPS
        for sheet in episode["sheets"]:
            assert (tmp_path / sheet).is_file()
    assert "http" not in path.read_text()  # nothing fetched from the network


def test_write_viewer_subsamples_long_episodes(tmp_path, monkeypatch):
    monkeypatch.setattr(viewer, "MAX_FRAMES", STEPS // 2)
    data = _page_data(viewer.write_viewer(tmp_path, [_episode()], BOXES_IMAGE, IMAGE_HW))
    assert data["stride"] == 2
    assert data["episodes"][0]["shown"] == [0, 2, 4]
    assert len(data["episodes"][0]["attention"]) == 3
    assert len(data["episodes"][0]["steer"]) == STEPS  # the timeline keeps every step


def test_write_viewer_without_attention(tmp_path):
    data = _page_data(viewer.write_viewer(tmp_path, [_episode(attention=False)]))
    assert data["boxes"] is None and data["episodes"][0]["attention"] is None
    assert _page_data(viewer.write_viewer(tmp_path / "none", []))["episodes"] == []


def _chromium(url, profile, *args):
    """Runs headless Chromium on `url`; returns (stdout, stderr)."""
    command = [
        str(CHROMIUM),
        "--headless",
        "--no-sandbox",
        "--disable-gpu",
        "--disable-quic",
        "--no-first-run",
        "--disable-background-networking",
        "--disable-component-update",
        "--disable-sync",
        f"--user-data-dir={profile}",
        "--enable-logging=stderr",
        "--v=0",
        "--virtual-time-budget=5000",  # lets the page load its frames and draw before the dump
        "--window-size=1200,900",
        *args,
        url,
    ]
    done = subprocess.run(command, capture_output=True, text=True, timeout=120, check=True)
    return done.stdout, done.stderr


def _near(pixels, colour, tolerance=40):
    return np.all(np.abs(pixels.astype(int) - np.asarray(colour)) <= tolerance, axis=-1)


@pytest.mark.skipif(not CHROMIUM.exists(), reason="needs /usr/bin/chromium (make install-browser)")
@pytest.mark.parametrize("attention", [True, False], ids=["attention", "no_attention"])
def test_page_renders_in_chromium(tmp_path, attention):
    from PIL import Image

    path = viewer.write_viewer(tmp_path / "page", [_episode(attention=attention)], BOXES_IMAGE, IMAGE_HW)
    url = path.resolve().as_uri()
    dom, log = _chromium(url, tmp_path / "profile-dom", "--dump-dom")
    assert 'data-viewer="ok"' in dom, re.search(r"data-viewer=\"[^\"]*\"", dom)
    errors = [line for line in log.splitlines() if "Uncaught" in line or "CONSOLE" in line]
    assert not errors, errors

    shot = tmp_path / "shot.png"
    _chromium(url, tmp_path / "profile-shot", f"--screenshot={shot}")
    pixels = np.asarray(Image.open(shot).convert("RGB"))
    # The frame: 600 x 264 on screen, its lower right quarter under the green box when attention is on.
    assert _near(pixels, FRAME_COLOUR).sum() > (0.4 if attention else 0.9) * 600 * 264
    tinted = _near(pixels, (0.65 * 200 + 0.35 * 0, 0.65 * 40 + 0.35 * 128, 0.65 * 200 + 0.35 * 0), 25)
    assert (tinted.sum() > 0.2 * 300 * 132) == attention
    # The timeline: the model's (blue) and the expert's (orange) steer, and the current-frame marker.
    for colour in ((0x1F, 0x5F, 0xBF), (0xE0, 0x70, 0x00), (0xD0, 0x00, 0x6F)):
        assert _near(pixels, colour, 30).sum() > 100, colour


@pytest.mark.skipif(not CHROMIUM.exists(), reason="needs /usr/bin/chromium (make install-browser)")
def test_page_reports_a_missing_frame_sheet(tmp_path):
    path = viewer.write_viewer(tmp_path / "page", [_episode()], BOXES_IMAGE, IMAGE_HW)
    shutil.rmtree(tmp_path / "page" / "frames")
    dom, _ = _chromium(path.resolve().as_uri(), tmp_path / "profile", "--dump-dom")
    assert 'data-viewer="error: cannot load frames/episode0_0.jpg"' in dom
