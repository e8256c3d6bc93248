"""`check_config(config)`: every value a training run reads, checked before any work.

A bad value fails in seconds with a one-line error, not after the data was
collected and built. A name (an unknown model variant, schedule, data source,
town, weather, route set or dataset name) gets the error of the module that
owns it: those modules' own validators run here, so a name is valid here
exactly when it is valid where it is used. A number (a batch size, a step
count, a learning rate, a share, an image size) gets a `ConfigError` naming
the field, the value and the valid range.
"""

import math
import numbers
import sys

import data_pipelines.corl2017 as corl2017_tfds
from jaxdrive import dagger, data_sources, errors, losses, models, sim_data, train_state
from jaxdrive.models import backbone
from jaxdrive.sim import town as town_lib
from jaxdrive.sim import weather as weather_lib


def check_config(config):
    """Raises the error of the first value of `config` that training cannot use."""
    _check_numbers(config)
    # conv_impl='auto' is checked here, and measured when the model is built.
    models.spec_from_config(config.model, measure_conv=False)
    rounds = dagger.rounds_of(config, "", max(int(config.num_train_steps), 0))
    # With num_epochs the step count waits for the data: then only the schedule's
    # name and a negative warmup can be checked here.
    total_steps = rounds.total_steps if config.num_train_steps > 0 else sys.maxsize
    train_state.learning_rate(config, total_steps)
    train_state.check_attention_lr_scale(config)
    losses.check_attention_loss(config)
    losses.check_control_loss(config)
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
        traffic = data.sim.get("traffic", "corl2017")
        if traffic not in sim_data.TRAFFIC:
            raise ValueError(f"config.data.sim.traffic={traffic!r}: expected one of {sim_data.TRAFFIC}")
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


# (field, lowest, highest, kind) of the numbers every run reads. `kind`: 'int'
# or 'real', with a bound in a tuple (lo,) or (hi,) open (excluded); None: no bound.
_NUMBERS = (
    ("batch_size", 1, None, "int"),
    ("learning_rate", (0,), None, "real"),
    ("final_lr_fraction", 0, 1, "real"),
    ("warmup_steps", 0, None, "int"),
    ("log_every_steps", 1, None, "int"),
    ("eval_every_steps", 1, None, "int"),
    ("checkpoint_every_steps", 1, None, "int"),
    ("max_checkpoints_to_keep", 1, None, "int"),
    ("seed", 0, None, "int"),
    ("data.num_workers", 0, None, "int"),
    ("data.validation_fraction", 0, (1,), "real"),  # 0: no validation split
)
_SYNTHETIC_NUMBERS = (
    ("data.synthetic_files", 1, None, "int"),
    ("data.synthetic_frames_per_file", 1, None, "int"),
)
# What the simulator's expert collects: read by source='sim' and by DAgger rounds.
_SIM_NUMBERS = (
    ("data.sim.episodes", 1, None, "int"),
    ("data.sim.files_per_episode", 1, None, "int"),
    ("data.sim.frames_per_file", 1, None, "int"),
    ("data.sim.batch_episodes", 1, None, "int"),
    ("data.sim.seed", 0, None, "int"),
    ("data.sim.noise_share", 0, 1, "real"),
    ("data.sim.cruise_speed", (0,), None, "real"),  # km/h
)
_DAGGER_NUMBERS = (
    ("dagger.episodes_per_round", 1, None, "int"),
    ("dagger.frames_per_episode", 1, None, "int"),
    ("dagger.expert_share", 0, 1, "real"),
    ("dagger.expert_share_decay", 0, 1, "real"),
    ("dagger.takeover_distance", (0,), None, "real"),
    ("dagger.steps_per_round", 1, None, "int"),
)


def _check_numbers(config):
    for field, lo, hi, kind in _NUMBERS:
        _check_number(config, field, lo, hi, kind)
    steps = _get(config, "num_train_steps")
    if not _is_int(steps) or not (steps == -1 or steps >= 1):
        raise errors.ConfigError(
            f"config.num_train_steps={steps!r}: expected an integer >= 1, or -1 (num_epochs decides)"
        )
    if steps == -1:
        _check_number(config, "num_epochs", (0,), None, "real")
    eval_batches = _get(config, "eval_batches")
    if not _is_int(eval_batches) or not (eval_batches == -1 or eval_batches >= 1):
        raise errors.ConfigError(
            f"config.eval_batches={eval_batches!r}: expected an integer >= 1, or -1 (the whole split)"
        )
    _check_model_numbers(config.model)
    source = config.data.get("source", "corl2017")
    if source == "synthetic":
        for number in _SYNTHETIC_NUMBERS:
            _check_number(config, *number)
    rounds = config.get("dagger", None)
    dagger_on = rounds is not None and _is_int(rounds.rounds) and rounds.rounds > 0
    if source == "sim" or dagger_on:
        for number in _SIM_NUMBERS:
            _check_number(config, *number)
    if dagger_on:
        for number in _DAGGER_NUMBERS:
            _check_number(config, *number)


def _check_model_numbers(model):
    hw = tuple(model.image_hw)
    low = min_image_side()
    if len(hw) != 2 or not all(_is_int(v) and v >= low for v in hw):
        raise errors.ConfigError(
            f"config.model.image_hw={hw}: expected (height, width), each an integer >= {low}, "
            f"the backbone's smallest input (the paper uses (264, 600))"
        )
    for field in ("pool_size", "head_sizes"):
        values = tuple(model[field])
        if not values or not all(_is_int(v) and v >= 1 for v in values):
            raise errors.ConfigError(f"config.model.{field}={values}: expected integers >= 1")
    if len(tuple(model.pool_size)) != 2:
        raise errors.ConfigError(f"config.model.pool_size={tuple(model.pool_size)}: expected (height, width)")


def min_image_side():
    """The smallest image side the backbone's VALID convs leave a feature map of (61)."""
    side = 1
    while min(h for h, _ in backbone.layer_output_hw((side, side))) < 1:
        side += 1
    return side


def _get(config, field):
    for key in field.split("."):
        config = config[key]
    return config


def _is_int(value):
    return isinstance(value, numbers.Integral) and not isinstance(value, bool)


def _check_number(config, field, lo, hi, kind):
    value = _get(config, field)
    ok = (
        _is_int(value)
        if kind == "int"
        else (isinstance(value, numbers.Real) and not isinstance(value, bool) and math.isfinite(value))
    )
    if ok and lo is not None:
        ok = value > lo[0] if isinstance(lo, tuple) else value >= lo
    if ok and hi is not None:
        ok = value < hi[0] if isinstance(hi, tuple) else value <= hi
    if not ok:
        raise errors.ConfigError(f"config.{field}={value!r}: expected {_range(lo, hi, kind)}")


def _range(lo, hi, kind):
    noun = "an integer" if kind == "int" else "a number"
    if lo is not None and hi is not None:
        left = f"({lo[0]}" if isinstance(lo, tuple) else f"[{lo}"
        right = f"{hi[0]})" if isinstance(hi, tuple) else f"{hi}]"
        return f"{noun} in {left}, {right}"
    if lo is not None:
        return f"{noun} > {lo[0]}" if isinstance(lo, tuple) else f"{noun} >= {lo}"
    return f"{noun} < {hi[0]}" if isinstance(hi, tuple) else f"{noun} <= {hi}"
