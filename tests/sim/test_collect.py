"""The collector writes valid CoRL2017 files, resumably and deterministically."""

import json

import jax
import numpy as np
import pytest

from jaxdrive import sim_data
from jaxdrive.data import corl2017
from jaxdrive.errors import ConfigError
from jaxdrive.sim import collect, coverage, look, scenarios
from jaxdrive.sim import route as route_lib
from jaxdrive.sim import town as town_lib


def test_collected_files_are_valid_and_resumable(tmp_path):
    kw = dict(episodes=2, frames_per_file=12, files_per_episode=2, batch_size=2, progress=False)
    written = sim_data.collect(tmp_path, **kw)
    written = sorted(written)
    assert [p.name for p in written] == [corl2017.file_name(k) for k in range(4)]
    for p in written:
        assert corl2017.validate_file(p).num_frames == 12
    rgb, targets = corl2017.read_file(written[2])
    c = corl2017.COLUMN
    assert rgb.shape == (12, 88, 200, 3) and rgb.std() > 10
    assert set(np.unique(targets[:, c["command"]])) <= {2.0, 3.0, 4.0, 5.0}
    assert (targets[:, c["camera"]] == 1).all()
    assert np.all(np.diff(targets[:, c["game_time"]]) == 100.0)  # 10 Hz, in ms
    assert np.abs(targets[:, c["steer"]]).max() <= 1.0
    # Noise rows carry the perturbation; the others none.
    noise = targets[:, c["noise"]] > 0
    assert (targets[~noise, c["steer_noise"]] == 0).all()

    # Resume: nothing to do; a lost file comes back identical, the others untouched.
    assert sim_data.collect(tmp_path, **kw) == []
    mtime = written[0].stat().st_mtime_ns
    written[3].unlink()
    again = sim_data.collect(tmp_path, **kw)
    assert [p.name for p in again] == [written[3].name]
    assert written[0].stat().st_mtime_ns == mtime
    rgb3, targets3 = corl2017.read_file(written[3])
    fresh = sim_data.collect(tmp_path / "fresh", **kw)
    rgb3b, targets3b = corl2017.read_file(fresh[3])
    assert np.array_equal(rgb3, rgb3b) and np.array_equal(targets3, targets3b)
    # Each frame's look map comes with it, as deterministic: the route ahead is in every frame.
    look3 = corl2017.read_look(written[3])
    assert look3.shape == (12, *corl2017.LOOK_SHAPE) and np.array_equal(look3, corl2017.read_look(fresh[3]))
    assert (look3 == corl2017.LOOK_CODES.index("route_near")).any((1, 2)).all()


def test_a_folder_collected_with_other_parameters_is_refused(tmp_path):
    kw = dict(episodes=1, frames_per_file=4, files_per_episode=1, batch_size=1, progress=False)
    assert len(sim_data.collect(tmp_path, **kw)) == 1
    made_with = json.loads((tmp_path / sim_data.COLLECTION_FILE).read_text())
    assert made_with["noise_share"] == collect.NOISE_SHARE and made_with["weathers"] == [1, 3, 6, 8]
    assert len(sim_data.collect(tmp_path, **{**kw, "episodes": 2})) == 1  # more episodes extend it
    with pytest.raises(ConfigError, match=r"noise_share: 0.2 there, 0.4 asked.*another folder") as refused:
        sim_data.collect(tmp_path, noise_share=0.4, **kw)
    assert str(tmp_path) in str(refused.value)
    with pytest.raises(ConfigError, match=r"weathers: \[1, 3, 6, 8\] there, \[1\] asked"):
        sim_data.collect(tmp_path, weathers=(1,), **kw)
    assert len(list(tmp_path.glob(corl2017.FILE_GLOB))) == 2  # nothing written, nothing lost
    # Look maps drawn with the ground are another dataset: their own folder.
    with pytest.raises(ConfigError, match=r"look_map: .*road users within 40 m' there, .*lane markings"):
        sim_data.collect(tmp_path, look_ground=True, **kw)
    ground = tmp_path / "ground"
    (written,) = sim_data.collect(ground, look_ground=True, **kw)
    assert json.loads((ground / sim_data.COLLECTION_FILE).read_text())["look_map"] == look.definition(True)
    codes = corl2017.read_look(written)
    assert (codes == corl2017.LOOK_CODES.index("sidewalk")).any((1, 2)).all()
    plain = corl2017.read_look(sorted(tmp_path.glob(corl2017.FILE_GLOB))[0])
    assert plain.max() <= corl2017.LOOK_CODES.index("route_agent")
    route = np.isin(plain, [1, 2])
    np.testing.assert_array_equal(codes[route], plain[route])  # the same frames, the route first


def test_noise_keeps_about_its_share():
    n = collect.noise_init(jax.random.key(3))

    def body(n, _):
        n, p, a = collect.noise_step(n, 0.2)
        return n, (p, a)

    _, (p, a) = jax.lax.scan(body, n, None, length=5000)
    share = float(a.mean())
    assert 0.12 < share < 0.3, share
    assert float(abs(p).max()) <= 0.35
    assert float(abs(np.diff(np.asarray(p))).max()) < 0.2  # smooth: temporally correlated


def test_coverage_routes_pass_every_manoeuvre_of_town1_in_each_weather():
    town = town_lib.get_town("town1")
    moves = coverage.manoeuvres(town)
    # 3 four-way junctions x 12, 8 T junctions x 6, 4 corners x 2.
    assert len(moves) == 3 * 12 + 8 * 6 + 4 * 2
    rng = np.random.default_rng(0)
    for lane_in, lane_out, turn in moves:
        r = coverage.coverage_route(town, lane_in, lane_out, rng)
        assert r.lanes == (lane_in, lane_out)
        kinds = [p[1] for p in r.passages]
        assert kinds == [turn]
        # At an intersection the command switches on after the start and covers the turn.
        if town.is_intersection(lane_in[1]):
            on = np.flatnonzero(r.command == route_lib.TURN_COMMAND[turn])
            assert on.size and on[0] > 5
    ends = coverage._benchmark_ends("town1")
    for r in (coverage.coverage_route(town, a, b, rng) for a, b, _ in moves[:10]):
        assert not coverage._is_benchmark_pair(r, ends)
    assert set(scenarios.TRAFFIC) >= {"town1"}
