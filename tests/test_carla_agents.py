"""The CARLA agents without a server: command tables, conf files, run_step on synthetic sensor data."""

import json
import time
import types

import numpy as np
import pytest

from jaxdrive import errors, train
from jaxdrive.carla import benchmark_agent, leaderboard_agent, routes
from jaxdrive.carla import policy as policy_lib


@pytest.fixture(scope="module")
def workdir(tmp_path_factory):
    """A tiny trained checkpoint: the smoke experiment, 6 steps on generated data."""
    from experiments import smoke

    config = smoke.get_config()
    config.num_train_steps = 6
    path = tmp_path_factory.mktemp("carla") / "smoke"
    train.train_and_evaluate(config, path)
    return path


def _conf(tmp_path, **fields):
    path = tmp_path / "agent.json"
    path.write_text(json.dumps(fields))
    return path


@pytest.mark.parametrize(
    "option, command",
    [
        ("LEFT", 3),
        ("RIGHT", 4),
        ("STRAIGHT", 5),
        ("LANEFOLLOW", 2),
        ("CHANGELANELEFT", 2),
        ("CHANGELANERIGHT", 2),
        (1, 3),
        (2, 4),
        (3, 5),
        (4, 2),
        (5, 2),
        (6, 2),
    ],
)
def test_road_option_to_command_row_by_row(option, command):
    assert routes.road_option_to_command(option) == command
    if isinstance(option, str):
        assert routes.road_option_to_command(types.SimpleNamespace(name=option)) == command


@pytest.mark.parametrize("option", ["VOID", -1, 7, "UTURN", None])
def test_unknown_road_option_is_an_error_naming_it(option):
    with pytest.raises(routes.UnknownRouteCommandError, match=repr(option).replace("'", ".")):
        routes.road_option_to_command(option)


@pytest.mark.parametrize("direction, command", [(0, 2), (2.0, 2), (3.0, 3), (4.0, 4), (5.0, 5), (0.0, 2)])
def test_direction_to_command_row_by_row(direction, command):
    assert routes.direction_to_command(direction) == command


@pytest.mark.parametrize("direction", [1.0, 6, 2.5, -1, "left"])
def test_unknown_direction_is_an_error_naming_it(direction):
    with pytest.raises(routes.UnknownRouteCommandError, match=f"direction {direction!r}"):
        routes.direction_to_command(direction)
    assert issubclass(routes.UnknownRouteCommandError, errors.JaxdriveError)


def test_route_follower_passes_waypoints_and_gives_the_next_command():
    metre = 1 / 111319.49  # degrees of latitude per metre at the equator
    plan = [
        ({"lat": i * 10 * metre, "lon": 0.0}, option)
        for i, option in enumerate(["LANEFOLLOW"] * 3 + ["LEFT"])
    ]
    follower = routes.RouteFollower(plan)
    assert follower.command(0.0, 0.0) == 2  # at waypoint 0: the next one's command
    assert follower.command(19 * metre, 0.0) == 3  # past waypoint 2


def test_camera_matches_the_simulator_and_the_dataset():
    from jaxdrive.sim import render

    c = policy_lib.CAMERA
    assert (c["width"], c["height"], c["fov"]) == (render.IMAGE_W, render.IMAGE_H, render.FOV_DEG)
    assert (c["x"], c["z"], -np.radians(c["pitch"])) == (
        render.CAMERA_FORWARD,
        render.CAMERA_UP,
        render.PITCH,
    )
    assert (policy_lib.CROP_TOP, policy_lib.CROP_BOTTOM) == (render.CROP_TOP, render.CROP_BOTTOM)
    sensors = {s["id"]: s for s in leaderboard_agent.JaxdriveAgent().sensors()}
    assert sensors["rgb"]["type"] == "sensor.camera.rgb" and sensors["rgb"]["pitch"] == -15.0
    assert sensors["speed"]["type"] == "sensor.speedometer"


def test_camera_of_the_wrong_size_is_an_error():
    with pytest.raises(policy_lib.CarlaAgentError, match=r"shape \(300, 400, 4\), expected \(600, 800, 4\)"):
        policy_lib.camera_to_frame(np.zeros((300, 400, 4), np.uint8), "bgra")
    with pytest.raises(policy_lib.CarlaAgentError, match="expected \\(600, 800, 3\\)"):
        policy_lib.camera_to_frame(np.zeros((600, 800, 4), np.uint8), "rgb")


def test_bgra_and_rgb_give_the_same_frame():
    rgb = np.random.default_rng(0).integers(0, 256, (600, 800, 3), dtype=np.uint8)
    bgra = np.concatenate([rgb[..., ::-1], np.full((600, 800, 1), 255, np.uint8)], -1)
    frame = policy_lib.camera_to_frame(bgra, "bgra")
    assert frame.shape == (88, 200, 3) and frame.dtype == np.uint8
    np.testing.assert_array_equal(frame, policy_lib.camera_to_frame(rgb, "rgb"))


def test_pid_throttles_below_and_brakes_above_the_target():
    throttle, brake = policy_lib.SpeedPID().control(0.0, 0.05)
    assert 0 < throttle <= 0.75 and brake == 0
    throttle, brake = policy_lib.SpeedPID().control(20.0, 0.05)
    assert throttle == 0 and 0 < brake <= 1


def test_conf_naming_a_missing_workdir_is_an_error(tmp_path):
    with pytest.raises(policy_lib.CarlaAgentError, match="work directory .*nowhere does not exist"):
        policy_lib.read_conf(_conf(tmp_path, workdir="nowhere"))
    with pytest.raises(policy_lib.CarlaAgentError, match="no such file"):
        policy_lib.read_conf(tmp_path / "missing.json")
    with pytest.raises(policy_lib.CarlaAgentError, match=r"unknown key\(s\) \['stepp'\]"):
        policy_lib.read_conf(_conf(tmp_path, workdir=str(tmp_path), stepp=3))


def test_checkpoint_of_another_variant_is_an_error(workdir, tmp_path):
    agent = leaderboard_agent.JaxdriveAgent()
    with pytest.raises(
        policy_lib.CarlaAgentError, match="'attention' model; the agent conf asks for variant 'no_attention'"
    ):
        agent.setup(_conf(tmp_path, workdir=str(workdir), variant="no_attention"))


def _bgra_frame(seed=0):
    return np.random.default_rng(seed).integers(0, 256, (600, 800, 4), dtype=np.uint8)


def test_leaderboard_run_step(workdir, tmp_path):
    carla = pytest.importorskip("carla", reason="the `carla` group is not installed (make install-carla)")
    out = tmp_path / "out"
    agent = leaderboard_agent.JaxdriveAgent()
    agent.setup(_conf(tmp_path, workdir=str(workdir), variant="attention", out_dir=str(out)))
    metre = 1 / 111319.49
    agent.set_global_plan([({"lat": i * 5 * metre, "lon": 0.0, "z": 0.0}, "LEFT") for i in range(4)], None)
    steps = []
    for t, speed in enumerate([0.0, 1.0, 2.0, 10.0]):
        data = {
            "rgb": (t, _bgra_frame(t)),
            "speed": (t, {"speed": speed}),
            "gps": (t, np.array([0.0, 0.0, 0.0])),
        }
        start = time.perf_counter()
        control = agent.run_step(data, 0.05 * t)
        steps.append(time.perf_counter() - start)
        assert isinstance(control, carla.VehicleControl)
        assert -1.0 <= control.steer <= 1.0
        if speed * 3.6 < 10.0:
            assert control.throttle > 0 and control.brake == 0
        else:  # 36 km/h, above the 10 km/h target
            assert control.throttle == 0 and control.brake > 0
    agent.destroy()
    print(f"Leaderboard run_step: {1000 * np.median(steps[1:]):.1f} ms (median of 3)")
    record = np.load(out / "episode_000_attention.npz")
    assert record["attention"].shape == (4, 48) and list(record["command"]) == [3] * 4
    np.testing.assert_allclose(record["attention"].sum(-1), 1.0, rtol=1e-5)
    assert (out / "episode_000.gif").exists()


def test_benchmark_agent_run_step_on_duck_typed_measurements(workdir, tmp_path):
    out = tmp_path / "out"
    agent = benchmark_agent.CoRL2017Agent(_conf(tmp_path, workdir=str(workdir), out_dir=str(out)))
    target = types.SimpleNamespace(location=types.SimpleNamespace(x=1.0, y=2.0))
    for t, (speed, direction) in enumerate([(0.0, 2.0), (1.0, 3.0), (10.0, 5.0)]):
        measurements = types.SimpleNamespace(
            game_timestamp=100 * t, player_measurements=types.SimpleNamespace(forward_speed=speed)
        )
        image = types.SimpleNamespace(data=_bgra_frame(t)[..., :3])
        control = agent.run_step(measurements, {"CameraRGB": image}, direction, target)
        for field in ("steer", "throttle", "brake", "hand_brake", "reverse"):
            assert hasattr(control, field)
        assert -1.0 <= control.steer <= 1.0
        assert (control.brake > 0) == (speed * 3.6 > 10.0)
    # A new goal starts a new episode and writes the last one.
    agent.run_step(
        measurements,
        {"CameraRGB": image},
        0.0,
        types.SimpleNamespace(location=types.SimpleNamespace(x=9.0, y=2.0)),
    )
    assert list(np.load(out / "episode_000_attention.npz")["command"]) == [2, 3, 5]
    agent.close()
    assert list(np.load(out / "episode_001_attention.npz")["command"]) == [2]
    with pytest.raises(routes.UnknownRouteCommandError, match="direction 1.0"):
        agent.run_step(measurements, {"CameraRGB": image}, 1.0, target)
