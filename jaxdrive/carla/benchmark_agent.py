"""An agent for the CoRL2017 driving benchmark of the CARLA 0.8.4 PythonClient.

  from jaxdrive.carla.benchmark_agent import CoRL2017Agent
  run_driving_benchmark(CoRL2017Agent("conf.json"), CoRL2017(city_name), city_name, log_name)

The benchmark calls run_step(measurements, sensor_data, directions, target)
each step. Nothing of the 0.8 client is imported at module level (it is not on
the package registry): measurements are duck-typed
(player_measurements.forward_speed in m/s, game_timestamp in ms), the camera
is sensor_data['CameraRGB'].data, RGB uint8 [600, 800, 3], and the control is
carla.client.VehicleControl when that imports (a 0.8.4 PythonClient on the
path), else a `Control` with the same fields: the 0.8 client's send_control
takes only its own protobuf from an object, so benchmarks need the former.
"""

import atexit
import dataclasses

from jaxdrive.carla import policy as policy_lib
from jaxdrive.carla import routes

CAMERA_NAME = "CameraRGB"
DEFAULT_DT = 0.1  # s, the benchmark's 10 Hz step, until two timestamps give it


@dataclasses.dataclass
class Control:
    """CARLA 0.8's VehicleControl fields, for use without the 0.8 client."""

    steer: float = 0.0
    throttle: float = 0.0
    brake: float = 0.0
    hand_brake: bool = False
    reverse: bool = False


def _control_class():
    try:
        from carla.client import VehicleControl
    except ImportError:  # no 0.8 PythonClient (or CARLA 0.9's carla, which has no carla.client)
        return Control
    return VehicleControl


class CoRL2017Agent:
    """A jaxdrive checkpoint as a 0.8.4 benchmark agent; an episode's attention is written when it ends.

    An episode ends when the goal (`target`) changes or the game clock goes
    back, and at `close()` (also run at exit).
    """

    def __init__(self, path_to_conf_file):
        conf = policy_lib.read_conf(path_to_conf_file)
        self.policy = policy_lib.DrivingPolicy(conf)
        self.pid = policy_lib.SpeedPID(float(conf.get("target_speed_kmh", policy_lib.TARGET_SPEED_KMH)))
        self.recorder = policy_lib.ExplanationRecorder(conf["out_dir"], self.policy.spec)
        self._control = _control_class()
        self._last_time_ms, self._target = None, None
        atexit.register(self.close)

    def run_step(self, measurements, sensor_data, directions, target):
        time_ms = float(getattr(measurements, "game_timestamp", 0.0))
        goal = _goal_of(target)
        if self._last_time_ms is not None and (time_ms < self._last_time_ms or goal != self._target):
            self.close()  # a new episode
        dt = DEFAULT_DT if self._last_time_ms is None else (time_ms - self._last_time_ms) / 1000.0
        self._last_time_ms, self._target = time_ms, goal

        if CAMERA_NAME not in sensor_data:
            raise policy_lib.CarlaAgentError(
                f"sensor_data has no {CAMERA_NAME!r} camera (got {sorted(sensor_data)}); "
                "the CoRL2017 experiment suite adds it"
            )
        frame = policy_lib.camera_to_frame(sensor_data[CAMERA_NAME].data, "rgb")
        command = routes.direction_to_command(directions)
        steer, attention = self.policy(frame, command)
        speed_kmh = 3.6 * float(measurements.player_measurements.forward_speed)
        throttle, brake = self.pid.control(speed_kmh, dt if dt > 0 else DEFAULT_DT)
        self.recorder.add(frame, attention, command, steer)
        control = self._control()
        control.steer, control.throttle, control.brake = steer, throttle, brake
        control.hand_brake, control.reverse = False, False
        return control

    def close(self):
        """Writes the current episode's attention NPZ and GIF; returns the NPZ path."""
        self._last_time_ms = None
        self.pid = policy_lib.SpeedPID(self.pid.target_kmh)
        return self.recorder.close()


def _goal_of(target):
    """A hashable goal of the benchmark's target Transform (its location), None if it has none."""
    location = getattr(target, "location", None)
    if location is None:
        return None
    return (float(location.x), float(location.y))
