"""`look_agent` with its random walks collected in dense traffic: more frames with a road user ahead.

Deviations from `look_agent` (experiments/look_agent.py), each a named field:
  data.sim.traffic = 'dense'   the random walks drive among NoCrash's dense traffic
                               (town1: 100 vehicles, 250 pedestrians, some crossing;
                               `sim.nocrash`), where CoRL2017's dynamic traffic shows a
                               road user on the route in about 4% of their frames
  data.corl2017_dir            their own folder, data/sim_town1_dense (its coverage
                               episodes, data/sim_town1_dense_coverage, are the same
                               episodes as the default's: they keep CoRL2017's traffic)
The coverage routes and the DAgger rounds (on coverage routes) keep CoRL2017's traffic;
the model, the look loss with its 8 repeats, the schedule and the budget are `look_agent`'s.
"""

from experiments import look_agent


def get_config(arg=None):
    config = look_agent.get_config(arg)
    config.data.sim.traffic = "dense"
    config.data.corl2017_dir = "data/sim_town1_dense"
    config.data.dataset_name = "sim_town1_dense"
    return config
