"""`check_config(config)`: every value a training run reads, checked before any work.

A bad value (an unknown model variant, schedule, data source, town, weather,
route set or dataset name) fails in seconds with the one-line error of the
module that owns the value, not after the data was collected and built. The
checks are those modules' own validators, so a value is valid here exactly
when it is valid where it is used.
"""

import sys

import data_pipelines.corl2017 as corl2017_tfds
from jaxdrive import dagger, data_sources, errors, models, sim_data, train_state
from jaxdrive.sim import town as town_lib
from jaxdrive.sim import weather as weather_lib


def check_config(config):
    """Raises the error of the first value of `config` that training cannot use."""
    # conv_impl='auto' is checked here, and measured when the model is built.
    models.spec_from_config(config.model, measure_conv=False)
    rounds = dagger.rounds_of(config, "", max(int(config.num_train_steps), 0))
    # With num_epochs the step count waits for the data: then only the schedule's
    # name and a negative warmup can be checked here.
    total_steps = rounds.total_steps if config.num_train_steps > 0 else sys.maxsize
    train_state.learning_rate(config, total_steps)
    _check_data(config.data)
    if rounds.count:
        _check_sim(config.data.sim)
        routes = config.dagger.get("routes", "random")
        if routes not in sim_data.ROUTES:
            raise ValueError(f"config.dagger.routes={routes!r}: expected one of {sim_data.ROUTES}")


def _check_data(data):
    source = data.get("source", "corl2017")
    if source not in data_sources.SOURCES:
        raise ValueError(f"config.data.source={source!r}: expected one of {data_sources.SOURCES}")
    if data.get("dataset_name", ""):
        corl2017_tfds.check_name(data.dataset_name)
    if source == "sim":
        _check_sim(data.sim)
        routes = data.sim.get("routes", "random")
        if routes not in data_sources.SIM_ROUTES:
            raise ValueError(f"config.data.sim.routes={routes!r}: expected one of {data_sources.SIM_ROUTES}")


def _check_sim(sim):
    try:
        town_lib.town_id(sim.town)
    except town_lib.UnknownTownError as e:
        raise errors.ConfigError(f"config.data.sim.town: {e}") from e
    for number in sim.weathers:
        try:
            weather_lib.index(number)
        except weather_lib.UnknownWeatherError as e:
            raise errors.ConfigError(f"config.data.sim.weathers: {e}") from e
