"""One writer per data folder: a second process waits (saying for what) or stops, never writes beside
the first; a build killed midway leaves an `incomplete.*` folder that the next build removes."""

import json
import os
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import filelock
import pytest

from data_pipelines.corl2017 import corl2017_dataset_builder as builder_lib
from experiments import smoke
from jaxdrive import dagger, data_sources, folder_lock, sim_data
from jaxdrive.data import corl2017, synthetic

VERSION = str(builder_lib.VERSION)

ROOT = Path(__file__).resolve().parents[1]


def _start(code, *args, piped=True):
    """Another Python process running `code` (sys.argv[1:] = args); piped: its output read here."""
    out = subprocess.PIPE if piped else subprocess.DEVNULL
    return subprocess.Popen(
        [sys.executable, "-c", textwrap.dedent(code), *map(str, args)],
        cwd=ROOT,
        stdout=out,
        stderr=out,
        text=True,
    )


def _wait_for(predicate, proc, timeout=240):
    start = time.time()
    while not predicate():
        assert proc.poll() is None, proc.communicate()
        assert time.time() - start < timeout, "timed out"
        time.sleep(0.05)


_HOLD = """
    import sys, time
    from pathlib import Path
    from jaxdrive import folder_lock
    folder, release = Path(sys.argv[1]), Path(sys.argv[2])
    with folder_lock.writer(folder, "writing the test's files"):
        folder.mkdir(parents=True, exist_ok=True)
        (folder / "held").write_text("")
        while not release.exists():
            time.sleep(0.02)
"""


def test_a_second_process_waits_saying_for_what_then_goes_on(tmp_path):
    folder, release = tmp_path / "data", tmp_path / "release"
    holder = _start(_HOLD, folder, release, piped=False)
    _wait_for((folder / "held").exists, holder)
    waiter = _start(
        """
        import sys
        from jaxdrive import folder_lock
        with folder_lock.writer(sys.argv[1], "collecting 3 episodes"):
            print("entered", flush=True)
        """,
        folder,
    )
    line = waiter.stderr.readline()
    assert line.startswith(f"waiting for process {holder.pid} (writing the test's files) to finish writing")
    assert "before collecting 3 episodes" in line and str(folder_lock.lock_path(folder)) in line
    time.sleep(1.0)
    assert waiter.poll() is None  # still waiting while the first writes
    release.write_text("")
    assert holder.wait(60) == 0
    out, err = waiter.communicate(timeout=60)
    assert waiter.returncode == 0 and out == "entered\n", err
    assert not folder_lock.owner_path(folder).exists()


def test_with_a_timeout_the_second_stops_with_one_line(tmp_path):
    folder, release = tmp_path / "data", tmp_path / "release"
    holder = _start(_HOLD, folder, release, piped=False)
    try:
        _wait_for((folder / "held").exists, holder)
        with pytest.raises(folder_lock.FolderBusyError) as info:
            with folder_lock.writer(folder, "collecting", timeout=0.2):
                pytest.fail("entered a folder another process holds")
        message = str(info.value)
        assert "\n" not in message
        assert message.startswith(f"{folder} is still being written by process {holder.pid}")
    finally:
        release.write_text("")
        holder.wait(60)


def test_a_killed_writer_frees_its_folder(tmp_path):
    folder, release = tmp_path / "data", tmp_path / "release"
    holder = _start(_HOLD, folder, release, piped=False)
    _wait_for((folder / "held").exists, holder)
    holder.kill()
    holder.wait(60)
    with folder_lock.writer(folder, "collecting", timeout=5):
        pass


def test_collection_waits_for_the_writer_and_adds_nothing_beside_it(tmp_path):
    """`data_sources.prepare` in a second process, while a first writes the same folder."""
    folder, release = tmp_path / "synthetic", tmp_path / "release"
    holder = _start(
        """
        import sys, time
        from pathlib import Path
        from jaxdrive import folder_lock
        from jaxdrive.data import synthetic
        folder, release = Path(sys.argv[1]), Path(sys.argv[2])
        with folder_lock.writer(folder, "writing synthetic files"):
            synthetic.write_dataset(folder, num_files=2, frames_per_file=4, seed=5)
            while not release.exists():
                time.sleep(0.02)
        """,
        folder,
        release,
        piped=False,
    )
    _wait_for(lambda: len(list(folder.glob(corl2017.FILE_GLOB))) == 2, holder)
    second = _start(
        """
        import sys
        from experiments import smoke
        from jaxdrive import data_sources
        config = smoke.get_config()
        config.data.corl2017_dir = sys.argv[1]
        print(data_sources.prepare(config, sys.argv[2]))
        """,
        folder,
        tmp_path / "run",
    )
    assert "waiting for process" in second.stderr.readline()
    before = {p.name: p.stat().st_mtime_ns for p in folder.iterdir()}
    release.write_text("")
    assert holder.wait(60) == 0
    out, err = second.communicate(timeout=120)
    assert second.returncode == 0, err
    # The second found the first's files complete and wrote none of its own.
    assert {p.name: p.stat().st_mtime_ns for p in folder.iterdir()} == before


def test_a_tfds_build_waits_for_the_build_in_progress(tmp_path):
    manual = tmp_path / "files"
    synthetic.write_dataset(manual, num_files=3, frames_per_file=4, seed=1)
    data_dir = tmp_path / "tfds"
    config_dir = data_dir / "corl2017" / "locked"
    with folder_lock.writer(config_dir, "building dataset corl2017/locked"):
        build = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "data_pipelines.corl2017.build",
                f"--manual_dir={manual}",
                f"--data_dir={data_dir}",
                "--name=locked",
            ],
            cwd=ROOT,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        line = ""
        while "waiting for" not in line:
            line = build.stderr.readline()
            assert line or build.poll() is None, build.communicate()
        assert f"waiting for process {os.getpid()} (building dataset corl2017/locked)" in line
        time.sleep(0.5)
        assert not (config_dir / VERSION).exists()  # nothing written while the first holds it
    out, err = build.communicate(timeout=240)
    assert build.returncode == 0, err
    assert (config_dir / VERSION / "dataset_info.json").exists()


def test_a_build_waits_for_the_collection_writing_its_source_folder(tmp_path):
    manual = tmp_path / "files"
    synthetic.write_dataset(manual, num_files=3, frames_per_file=4, seed=1)
    data_dir = tmp_path / "tfds"
    with folder_lock.writer(manual, "collecting 3 episodes"):
        build = subprocess.Popen(
            [sys.executable, "-m", "data_pipelines.corl2017.build", f"--manual_dir={manual}",
             f"--data_dir={data_dir}", "--name=growing"],
            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        )  # fmt: skip
        line = ""
        while "waiting for" not in line:
            line = build.stderr.readline()
            assert line or build.poll() is None, build.communicate()
        assert f"waiting for process {os.getpid()} (collecting 3 episodes)" in line
        synthetic.write_dataset(manual, num_files=4, frames_per_file=4, seed=1)  # the collection goes on
    out, err = build.communicate(timeout=240)
    assert build.returncode == 0, err
    manifest = json.loads((data_dir / "corl2017" / "growing" / VERSION / "source_files.json").read_text())
    assert sum(len(files) for files in manifest["splits"].values()) == 4  # all of it, none missed


def test_a_killed_builds_incomplete_folder_is_removed_by_the_next_build(tmp_path):
    manual = tmp_path / "files"
    synthetic.write_dataset(manual, num_files=3, frames_per_file=4, seed=1)
    config_dir = tmp_path / "tfds" / "corl2017" / "stale"
    stale = config_dir / f"incomplete.K1LL3D_{VERSION}"
    (stale / "corl2017-train.array_record-00000-of-00001").parent.mkdir(parents=True)
    (stale / "corl2017-train.array_record-00000-of-00001").write_bytes(b"half a shard")
    builder = builder_lib.prepare(manual, tmp_path / "tfds", validation_fraction=0.34, name="stale")
    assert not stale.exists()
    assert [p.name for p in config_dir.iterdir() if p.is_dir()] == [VERSION]
    assert builder.info.splits["train"].num_examples + builder.info.splits["validation"].num_examples == 12


def test_a_dagger_round_holds_its_folder(tmp_path, monkeypatch):
    config = smoke.get_config()
    config.dagger.rounds = 1
    rounds = dagger.rounds_of(config, tmp_path, 4)

    def dagger_round(out, *args, **kwargs):
        # Another holder (a second descriptor, as another process would have) cannot take it.
        with pytest.raises(filelock.Timeout):
            filelock.FileLock(folder_lock.lock_path(out), thread_local=False).acquire(timeout=0)
        return []

    monkeypatch.setattr(sim_data, "dagger_round", dagger_round)
    assert dagger.collect_round(config, rounds, 1, None, None, progress=False) == []
    filelock.FileLock(folder_lock.lock_path(rounds.folder(1)), thread_local=False).acquire(timeout=0)


def test_sim_collection_holds_its_folders(tmp_path, monkeypatch):
    config = smoke.get_config()
    config.data.source = "sim"
    config.data.corl2017_dir = str(tmp_path / "sim")
    config.data.sim.routes = "random+coverage"
    held = []

    def collect(out, *args, **kwargs):
        with pytest.raises(filelock.Timeout):
            filelock.FileLock(folder_lock.lock_path(out), thread_local=False).acquire(timeout=0)
        held.append(Path(out).name)

    monkeypatch.setattr(sim_data, "collect", collect)
    data_sources.prepare(config, tmp_path / "run")
    assert held == ["sim", "sim_coverage"]


def test_make_collect_waits_for_the_folders_writer(tmp_path):
    """`make collect` (jaxdrive.sim_data) into a folder another process holds: it waits, saying so."""
    folder = tmp_path / "sim"
    with folder_lock.writer(folder, "collecting 60 episodes in town1"):
        collect = subprocess.Popen(
            [sys.executable, "-m", "jaxdrive.sim_data", f"--out={folder}", "--episodes=1"],
            cwd=ROOT,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
            text=True,
        )
        try:
            line = collect.stderr.readline()
            assert f"waiting for process {os.getpid()} (collecting 60 episodes in town1)" in line
            assert "before collecting 1 episodes" in line
            assert not list(folder.glob(corl2017.FILE_GLOB))
        finally:
            collect.kill()
            collect.communicate(timeout=60)
