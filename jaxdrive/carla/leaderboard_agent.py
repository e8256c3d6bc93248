"""A CARLA Leaderboard agent (SENSORS track) driving a jaxdrive checkpoint.

  python leaderboard/leaderboard_evaluator.py --agent=<jaxdrive>/jaxdrive/carla/leaderboard_agent.py \
      --agent-config=<conf.json or a work directory> ...

It follows leaderboard/autoagents/autonomous_agent.py: the CoRL2017 camera, a
speedometer and a GNSS (to know where the car is along the route, whose
waypoints carry the commands). Each step: the camera's BGRA frame -> the
CoRL2017 crop at 88 x 200 -> the model's steer for the route's command; a PID
holds 10 km/h. The Leaderboard imports this file by its path, so every import
here is absolute; without the leaderboard package (tests) it stands alone.
"""

import numpy as np

from jaxdrive.carla import policy as policy_lib
from jaxdrive.carla import routes

try:
    from leaderboard.autoagents.autonomous_agent import AutonomousAgent, Track
except ImportError:  # no leaderboard checkout: the agent's own parts still work
    AutonomousAgent, Track = object, None

CAMERA_ID, SPEED_ID, GNSS_ID = "rgb", "speed", "gps"
DEFAULT_DT = 0.05  # s, the Leaderboard's 20 Hz step, until two timestamps give it


def get_entry_point():
    return "JaxdriveAgent"


class JaxdriveAgent(AutonomousAgent):
    """The Leaderboard's AutonomousAgent with a jaxdrive policy: setup, sensors, run_step, destroy."""

    def __init__(self, *args, **kwargs):
        # Set first: Leaderboard 1.x's base __init__ calls setup itself.
        self._route = None
        self._plan_gps = None
        if AutonomousAgent is not object:
            super().__init__(*args, **kwargs)

    def setup(self, path_to_conf_file):
        """Reads the conf (policy.read_conf), restores the checkpoint and compiles the policy."""
        if Track is not None:
            self.track = Track.SENSORS
        conf = policy_lib.read_conf(path_to_conf_file)
        self.policy = policy_lib.DrivingPolicy(conf)
        self.pid = policy_lib.SpeedPID(float(conf.get("target_speed_kmh", policy_lib.TARGET_SPEED_KMH)))
        self.recorder = policy_lib.ExplanationRecorder(conf["out_dir"], self.policy.spec)
        self._last_time = None
        if self._plan_gps is not None:
            self._route = routes.RouteFollower(self._plan_gps)

    def sensors(self):
        c = policy_lib.CAMERA
        return [
            {
                "type": "sensor.camera.rgb",
                "x": c["x"],
                "y": c["y"],
                "z": c["z"],
                "roll": 0.0,
                "pitch": c["pitch"],
                "yaw": 0.0,
                "width": c["width"],
                "height": c["height"],
                "fov": c["fov"],
                "id": CAMERA_ID,
            },
            {"type": "sensor.speedometer", "reading_frequency": 20, "id": SPEED_ID},
            {"type": "sensor.other.gnss", "x": 0.0, "y": 0.0, "z": 0.0, "id": GNSS_ID},
        ]

    def set_global_plan(self, global_plan_gps, global_plan_world_coord):
        """Keeps the full GPS plan for the commands (the base class keeps a downsampled copy)."""
        if AutonomousAgent is not object:
            super().set_global_plan(global_plan_gps, global_plan_world_coord)
        self._plan_gps = list(global_plan_gps)
        self._route = routes.RouteFollower(self._plan_gps)

    def command(self, input_data):
        """The route's command at the car's GNSS fix; follow lane before a plan is set."""
        if self._route is None or GNSS_ID not in input_data:
            return routes.FOLLOW
        lat, lon = np.asarray(input_data[GNSS_ID][1], np.float64)[:2]
        return self._route.command(float(lat), float(lon))

    def run_step(self, input_data, timestamp):
        """input_data: {id: (frame, data)}: BGRA uint8 [600, 800, 4], {'speed': m/s}, [lat, lon, alt]."""
        import carla

        frame = policy_lib.camera_to_frame(input_data[CAMERA_ID][1], "bgra")
        speed_kmh = 3.6 * float(input_data[SPEED_ID][1]["speed"])
        command = self.command(input_data)
        steer, attention = self.policy(frame, command)
        dt = DEFAULT_DT if self._last_time is None else max(float(timestamp) - self._last_time, 0.0)
        self._last_time = float(timestamp)
        throttle, brake = self.pid.control(speed_kmh, dt)
        self.recorder.add(frame, attention, command, steer)
        return carla.VehicleControl(
            throttle=throttle, steer=steer, brake=brake, hand_brake=False, reverse=False
        )

    def destroy(self):
        """Writes the route's attention NPZ and GIF to the conf's out_dir."""
        if getattr(self, "recorder", None) is not None:
            self.recorder.close()
