"""Driving a jaxdrive checkpoint in real CARLA (docs/carla.md).

`leaderboard_agent` is a CARLA Leaderboard agent (CARLA 0.9.x, `pip install
-e '.[carla]'`); `benchmark_agent` is an agent for the CoRL2017 driving
benchmark of the CARLA 0.8.4 PythonClient. Both share `policy` (conf file,
checkpoint, camera preprocessing, speed PID, attention records) and `routes`
(route options and 0.8 directions -> command codes). Importing this package
imports neither CARLA client.
"""
