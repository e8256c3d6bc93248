"""The braking driver: `look_attention` with CIL's throttle and brake and CILRS's speed branch.

Deviations from `look_attention` (experiments/look_attention.py), each a named field:
  model.controls = 'steer_throttle_brake'   each head predicts steer, throttle and
                               brake from the frame, the command and the measured
                               speed; a speed branch regresses the speed from the
                               image (docs/design.md, "The braking driver")
  data.sim.traffic = 'regular' the random walks and the DAgger rounds drive among
                               NoCrash's regular traffic and crossing pedestrians,
                               so the expert brakes in the data (its own folder,
                               data/sim_town1_regular, and its coverage beside it)
  dagger.routes = 'random'     the rounds drive random walks in that traffic, where
                               the model's own pedals meet the road users
The steering loss, the look map, the schedule and the budget are `look_attention`'s.
"""

from experiments import look_attention


def get_config(arg=None):
    config = look_attention.get_config(arg)
    config.model.controls = "steer_throttle_brake"
    config.data.sim.traffic = "regular"
    config.data.corl2017_dir = "data/sim_town1_regular"
    config.data.dataset_name = "sim_town1_regular"
    config.dagger.routes = "random"
    return config
