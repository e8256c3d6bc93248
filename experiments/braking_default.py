"""The target-speed driver on the `default`'s recipe: its data and levers, and a speed to hold.

Deviations from `default` (experiments/default.py), each a named field:
  model.controls = 'steer_target_speed'   each head predicts the steer and a target
                               speed (km/h) from the frame, the command and the
                               measured speed, with CILRS's speed branch; the
                               simulator's speed controller holds it, as it holds
                               the expert's. The label is the expert's own target
                               speed, stored beside every frame of the default's
                               folder (data/sim_town1_dense_ground): its random walks
                               drive among NoCrash's dense traffic, so the expert
                               brakes for road users in them
  dagger.routes = 'random'     the rounds drive random walks in that traffic, where
                               the model's own target speed meets the road users
The data, the look map and its levers, the schedule and the budget are the
default's, so it needs no collection of its own.
"""

from experiments import default


def get_config(arg=None):
    config = default.get_config(arg)
    config.model.controls = "steer_target_speed"
    config.dagger.routes = "random"
    return config
