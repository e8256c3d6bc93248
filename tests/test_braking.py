"""The braking driver (`model.controls='steer_throttle_brake'`): its outputs, loss, inputs and
how the simulator applies them; the paper's steer-only model unchanged beside it."""

import functools
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from experiments import paper
from jaxdrive import commands as commands_lib
from jaxdrive import config_checks, errors, losses, models, sim_data, train
from jaxdrive.evaluation import closed_loop, suites
from jaxdrive.models import driving_model
from jaxdrive.sim import collect, dynamics, env, expert, nocrash
from jaxdrive.sim import scenarios as sim_scenarios
from jaxdrive.train_state import create_train_state

CODES = np.asarray(commands_lib.HEAD_TO_COMMAND, np.int32)


@pytest.fixture
def braking_config(smoke_config):
    smoke_config.model.controls = "steer_throttle_brake"
    return smoke_config


def _frames(n, seed=0):
    return np.random.default_rng(seed).integers(0, 255, (n, 88, 200, 3), dtype=np.uint8)


def _flat(tree, prefix=""):
    out = {}
    for key, value in tree.items():
        out.update(_flat(value, f"{prefix}{key}.") if isinstance(value, dict) else {f"{prefix}{key}": value})
    return out


def test_the_braking_experiment_is_the_look_maps_recipe_with_its_pedals_and_traffic():
    from experiments import braking, look_attention

    config = braking.get_config()
    config_checks.check_config(config)
    mine, base = _flat(config.to_dict()), _flat(look_attention.get_config().to_dict())
    changed = {k for k in base if mine[k] != base[k]}
    own = {"model.controls", "data.sim.traffic", "data.corl2017_dir", "data.dataset_name", "dagger.routes"}
    assert changed == own
    assert mine["model.controls"] == "steer_throttle_brake" and mine["data.sim.traffic"] == "regular"


def test_the_paper_steers_only_and_its_model_is_unchanged(smoke_config):
    assert paper.get_config().model.controls == "steer"
    predictor, params = models.create(smoke_config, jax.random.key(0))
    assert not predictor.spec.brakes and set(params) == {"backbone", "attention", "heads"}
    assert params["heads"][-1]["w"].shape[-1] == 1
    out = predictor(params, _frames(4), CODES)
    assert set(out) == {"steer", "steer_all", "attention", "attention_all"}


def test_a_braking_model_keeps_the_steering_models_weights_and_adds_its_own(smoke_config, braking_config):
    _, plain = models.create(smoke_config.copy_and_resolve_references(), jax.random.key(0))
    _, braking = models.create(braking_config, jax.random.key(0))
    np.testing.assert_array_equal(plain["backbone"][0]["w"], braking["backbone"][0]["w"])
    np.testing.assert_array_equal(plain["attention"]["w"], braking["attention"]["w"])
    assert set(braking) == {"backbone", "attention", "heads", "speed_in", "speed_branch"}
    assert braking["heads"][-1]["w"].shape[-1] == 3


def test_each_command_reads_its_own_heads_controls_and_the_speed_moves_them_not_the_attention(braking_config):
    predictor, params = models.create(braking_config, jax.random.key(0))
    frames = np.repeat(_frames(1), 4, axis=0)
    slow = predictor(params, frames, CODES, speed=np.zeros(4))
    fast = predictor(params, frames, CODES, speed=np.full(4, 30.0))
    for name in ("steer", "throttle", "brake"):
        picked = np.asarray(slow[f"{name}_all"])[np.arange(4), np.arange(4)]
        np.testing.assert_allclose(slow[name], picked, rtol=1e-6)
    for name in ("throttle", "brake"):
        assert np.all((np.asarray(slow[name]) > 0) & (np.asarray(slow[name]) < 1))
    assert not np.allclose(slow["throttle_all"], fast["throttle_all"])
    np.testing.assert_array_equal(slow["attention_all"], fast["attention_all"])
    np.testing.assert_array_equal(slow["speed_pred"], fast["speed_pred"])  # the branch reads the image alone


def test_a_braking_model_without_a_speed_or_with_a_bad_one_is_a_clear_error(braking_config):
    predictor, params = models.create(braking_config, jax.random.key(0))
    with pytest.raises(ValueError, match="reads the measured speed"):
        predictor(params, _frames(2), CODES[:2])
    with pytest.raises(ValueError, match=r"expected \[2\] finite km/h >= 0"):
        predictor(params, _frames(2), CODES[:2], speed=np.array([1.0, np.nan]))


def test_bad_control_values_are_one_line_errors(braking_config):
    braking_config.model.controls = "pedals"
    with pytest.raises(ValueError, match=r"config.model.controls='pedals': expected one of"):
        config_checks.check_config(braking_config)
    braking_config.model.controls = "steer_throttle_brake"
    braking_config.control_loss.brake_weight = -1.0
    with pytest.raises(
        errors.ConfigError, match=r"config.control_loss.brake_weight=-1.0: expected a value >= 0"
    ):
        config_checks.check_config(braking_config)


def test_the_region_terms_give_the_braking_models_steer(braking_config):
    """The explanations' fast path (faithfulness) reads the speed's share of the heads' first layer."""
    predictor, params = models.create(braking_config, jax.random.key(0))
    images = predictor.images(_frames(3))
    speed = jnp.asarray([0.0, 10.0, 25.0])
    spec = predictor.spec
    terms = driving_model.region_terms(spec, params, images, speed)
    ones = jnp.ones((3, 1, commands_lib.NUM_HEADS, spec.num_regions))
    steer, _ = driving_model.steer_from_region_terms(spec, params, terms, region_mask=ones)
    want = driving_model.apply(spec, params, images, CODES[:3], speed=speed)["steer_all"]
    np.testing.assert_allclose(steer[:, 0], want, rtol=1e-4, atol=1e-5)


def _batch(n, seed=0):
    """Pedals a speed controller would give at each measured speed: less throttle the faster, and
    the brake above 14 km/h."""
    rng = np.random.default_rng(seed)
    speed = rng.uniform(0, 20, n).astype(np.float32)
    return {
        "frames": jnp.asarray(_frames(n, seed)),
        "command": jnp.asarray(CODES[rng.integers(0, 4, n)]),
        "steer": jnp.asarray(rng.uniform(-0.5, 0.5, n), jnp.float32),
        "gas": jnp.asarray(np.clip(1 - speed / 20, 0, 1)),
        "brake": jnp.asarray(speed > 14, jnp.float32),
        "speed": jnp.asarray(speed),
    }


def test_the_control_terms_are_zero_on_their_own_predictions_and_weighted(braking_config):
    predictor, params = models.create(braking_config, jax.random.key(0))
    batch = _batch(8)
    out = predictor.predict(params, batch["frames"], batch["command"], speed=batch["speed"])
    exact = {**batch, "gas": out["throttle"], "brake": out["brake"], "speed": out["speed_pred"]}
    assert all(
        float(v) == 0.0 for v in losses.control_terms(braking_config, out, exact, predictor.spec).values()
    )
    terms = losses.control_terms(braking_config, out, batch, predictor.spec)
    braking_config.control_loss.brake_weight *= 2
    doubled = losses.control_terms(braking_config, out, batch, predictor.spec)
    np.testing.assert_allclose(doubled["brake"], 2 * terms["brake"], rtol=1e-6)
    assert float(terms["throttle"]) > 0 and float(terms["speed"]) > 0


@pytest.mark.slow
def test_training_learns_the_pedals_from_the_measured_speed(braking_config):
    braking_config.learning_rate = 1e-3
    for name in ("throttle_weight", "brake_weight", "speed_weight"):
        braking_config.control_loss[name] = 1.0
    batch = _batch(8)
    state = create_train_state(braking_config, jax.random.key(0))
    step = jax.jit(functools.partial(train.train_step, braking_config), donate_argnums=0)
    key = jax.random.key(1)
    state, first = step(state, batch, key)
    for _ in range(200):
        state, metrics = step(state, batch, key)
    for name in ("throttle", "brake", "speed"):
        assert float(metrics[f"loss_{name}"]) < 0.3 * float(first[f"loss_{name}"]), name
    offline = losses.eval_step(state.predictor, state.params, batch)
    assert float(jnp.mean(offline["ae_brake"])) < 0.2


def test_a_pedal_drives_the_car_and_the_speed_controllers_pedal_is_its_target_speed():
    scenario = jax.tree.map(jnp.asarray, sim_scenarios.benchmark_scenario("straight", "town1", 1, 0))
    state = env.reset(jax.random.key(0), scenario)
    for _ in range(30):
        state = env.step(state, 0.0)
    assert float(state.speed) > 2.0
    throttle, brake = dynamics.speed_control(state.speed, 0.0)
    by_target = env.step(state, 0.0, 0.0)
    by_pedal = env.step(state, 0.0, dynamics.Pedal(throttle, brake))
    np.testing.assert_array_equal(by_target.speed, by_pedal.speed)
    np.testing.assert_array_equal(by_target.position, by_pedal.position)
    stopped = state
    for _ in range(10):
        stopped = env.step(stopped, 0.0, dynamics.Pedal(jnp.float32(0.0), jnp.float32(1.0)))
    assert float(stopped.speed) == 0.0 and float(stopped.brake) == 1.0


def test_a_braking_model_drives_the_closed_loop_with_its_own_pedals(braking_config):
    predictor, params = models.create(braking_config, jax.random.key(0))
    scenarios, ids = closed_loop.build_scenarios(suites.get_suite("smoke"))
    keys = closed_loop.episode_keys(ids)
    policy = closed_loop.model_policy(predictor)
    start = jax.jit(jax.vmap(env.reset))(keys, scenarios)
    _, pedal, _, _ = jax.jit(policy)(params, start)
    assert isinstance(pedal, dynamics.Pedal)
    one, _, _ = closed_loop.drive(policy, params, scenarios, keys, max_steps=1, chunk=1)
    np.testing.assert_allclose(one.throttle, pedal.throttle, rtol=1e-6)
    np.testing.assert_allclose(one.brake, pedal.brake, rtol=1e-6)
    states, _, _ = closed_loop.drive(policy, params, scenarios, keys, max_steps=20)
    again, _, _ = closed_loop.drive(policy, params, scenarios, keys, max_steps=20)
    np.testing.assert_array_equal(states.position, again.position)


@pytest.mark.slow
def test_dagger_applies_the_models_pedals_where_it_drives_and_labels_the_experts(braking_config):
    predictor, params = models.create(braking_config, jax.random.key(0))
    scenario = sim_scenarios.benchmark_scenario("straight", "town1", 1, 0)
    pair = jax.tree.map(lambda x: jnp.stack([x, x]), scenario)
    start = jax.vmap(env.reset)(jax.random.split(jax.random.key(0), 2), pair)
    noises = jax.vmap(collect.noise_init)(jax.random.split(jax.random.key(1), 2))
    driver = sim_data.model_driver(predictor)
    _, pedal = jax.jit(driver)(params, env.observe_batch(start), start.command, start.speed)
    alone = collect.Mixing(jnp.float32(0.0), jnp.float32(100.0))  # the model drives every step
    states, _, _, rows = collect.batch_chunk(start, noises, 1, driver=driver, params=params, mixing=alone)
    assert np.all(np.asarray(rows["model_drives"]) == 1.0)
    np.testing.assert_allclose(states.throttle, pedal.throttle, rtol=1e-6)
    target = jax.vmap(lambda s: expert.policy(s)[1])(start)
    gas, brake = dynamics.speed_control(start.speed, target)
    np.testing.assert_allclose(rows["gas"][:, 0], gas, rtol=1e-6)
    np.testing.assert_allclose(rows["brake"][:, 0], brake, rtol=1e-6)


def test_nocrash_traffic_for_training_is_its_levels_with_crossers_and_a_function_of_its_seed():
    one = nocrash.training_scenario("regular", "town1", 5, 1, 150.0)
    again = nocrash.training_scenario("regular", "town1", 5, 1, 150.0)
    other = nocrash.training_scenario("regular", "town1", 6, 1, 150.0)
    vehicles, pedestrians = nocrash.TRAFFIC["regular"]["town1"]
    assert int(one.vehicle_active.sum()) == vehicles and int(one.pedestrian_active.sum()) == pedestrians
    assert int(one.pedestrian_crossing.sum()) == round(nocrash.CROSSING_SHARE * pedestrians)
    assert not bool(one.collision_ends) and bool(one.pedestrians_pass)
    np.testing.assert_array_equal(one.pedestrian_path, again.pedestrian_path)
    assert not np.array_equal(one.pedestrian_path, other.pedestrian_path)
    with pytest.raises(nocrash.UnknownTrafficLevelError):
        nocrash.training_scenario("rush_hour", "town1", 5, 1, 150.0)


def test_a_collection_records_its_traffic_and_refuses_to_mix_with_another(tmp_path):
    kw = dict(episodes=1, frames_per_file=20, files_per_episode=1, batch_size=1, progress=False)
    assert len(sim_data.collect(tmp_path, traffic="regular", **kw)) == 1
    assert json.loads((tmp_path / sim_data.COLLECTION_FILE).read_text())["traffic"] == "regular"
    with pytest.raises(ValueError, match="traffic: 'regular' there, 'corl2017' asked"):
        sim_data.collect(tmp_path, **kw)
    with pytest.raises(ValueError, match=r"traffic='rush_hour'; expected one of"):
        sim_data.collect(tmp_path / "other", traffic="rush_hour", **kw)
