"""The braking driver with a target speed: `braking` whose heads predict the speed to hold.

Deviations from `braking` (experiments/braking.py), each a named field:
  model.controls = 'steer_target_speed'   each head predicts the steer and a
                               target speed (km/h) from the frame, the command and
                               the measured speed; the simulator's speed controller
                               holds it, as it holds the expert's. The label is the
                               expert's own target speed, which the simulator's
                               collector stores beside each frame (`target_speed`)
  data.corl2017_dir            its own folder, data/sim_town1_regular_ts: the same
                               random walks as `braking`'s, collected with the
                               target speeds (folders collected before have none)
The speed branch, the traffic, the DAgger routes, the look map, the schedule and
the budget are `braking`'s.
"""

from experiments import braking


def get_config(arg=None):
    config = braking.get_config(arg)
    config.model.controls = "steer_target_speed"
    config.data.corl2017_dir = "data/sim_town1_regular_ts"
    config.data.dataset_name = "sim_town1_regular_ts"
    return config
