"""The braking driver that predicts a target speed (`model.controls='steer_target_speed'`): its
labels (the expert's target speed, stored beside each frame), its loss, and how the simulator's
speed controller holds what it predicts, in the closed loop and in DAgger."""

import functools

import h5py
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxdrive import config_checks, errors, input_pipeline, losses, models, sim_data, train
from jaxdrive.data import corl2017
from jaxdrive.evaluation import closed_loop, suites
from jaxdrive.sim import collect, dynamics, env, expert
from jaxdrive.sim import scenarios as sim_scenarios
from jaxdrive.train_state import create_train_state
from tests.test_braking import CODES, _flat, _frames


@pytest.fixture
def target_config(smoke_config):
    smoke_config.model.controls = "steer_target_speed"
    return smoke_config


def test_the_experiment_is_braking_with_a_target_speed_and_its_own_folder():
    from experiments import braking, braking_target_speed

    config = braking_target_speed.get_config()
    config_checks.check_config(config)
    mine, base = _flat(config.to_dict()), _flat(braking.get_config().to_dict())
    assert {k for k in base if mine[k] != base[k]} == {
        "model.controls",
        "data.corl2017_dir",
        "data.dataset_name",
    }
    assert mine["model.controls"] == "steer_target_speed"


def test_each_head_predicts_the_steer_and_a_target_speed_that_reads_the_speed(target_config):
    predictor, params = models.create(target_config, jax.random.key(0))
    assert predictor.spec.brakes and params["heads"][-1]["w"].shape[-1] == 2
    frames = _frames(4)
    slow = predictor(params, frames, CODES, speed=np.zeros(4, np.float32))
    fast = predictor(params, frames, CODES, speed=np.full(4, 30.0, np.float32))
    assert {"steer", "target_speed", "target_speed_all", "speed_pred"} <= set(slow)
    assert not {"throttle", "brake"} & set(slow)
    heads = np.arange(4)
    np.testing.assert_allclose(
        slow["target_speed"], np.asarray(slow["target_speed_all"])[heads, heads], rtol=1e-6
    )
    assert not np.allclose(slow["target_speed"], fast["target_speed"])
    np.testing.assert_array_equal(slow["attention"], fast["attention"])  # the attention reads no speed


def test_the_target_speed_term_counts_only_frames_with_a_label_and_is_weighted(target_config):
    predictor, params = models.create(target_config, jax.random.key(0))
    rng = np.random.default_rng(0)
    batch = {
        "frames": jnp.asarray(_frames(6)),
        "command": jnp.asarray(CODES[rng.integers(0, 4, 6)]),
        "speed": jnp.asarray(rng.uniform(0, 12, 6), jnp.float32),
    }
    out = predictor.predict(params, batch["frames"], batch["command"], speed=batch["speed"])
    label = np.asarray(out["target_speed"]).copy()
    label[:3] += 8.0  # wrong by 8 km/h on the first three frames, which have no label
    has = np.array([False] * 3 + [True] * 3)
    unlabelled = {**batch, "target_speed": jnp.asarray(label), "has_target_speed": jnp.asarray(has)}
    terms = losses.control_terms(target_config, out, unlabelled, predictor.spec)
    assert set(terms) == {"target_speed", "speed"} and float(terms["target_speed"]) == 0.0
    has[:] = True
    labelled = {**batch, "target_speed": jnp.asarray(label), "has_target_speed": jnp.asarray(has)}
    terms = losses.control_terms(target_config, out, labelled, predictor.spec)
    np.testing.assert_allclose(terms["target_speed"], 0.5 * (8.0 / 40.0) ** 2, rtol=1e-5)
    target_config.control_loss.target_speed_weight = 3.0
    np.testing.assert_allclose(
        losses.control_terms(target_config, out, labelled, predictor.spec)["target_speed"],
        3 * 0.5 * (8.0 / 40.0) ** 2, rtol=1e-5,
    )  # fmt: skip
    target_config.control_loss.target_speed_weight = -1.0
    with pytest.raises(errors.ConfigError, match=r"config.control_loss.target_speed_weight=-1.0: expected"):
        config_checks.check_config(target_config)


def test_slow_repeat_counts_the_frames_of_the_expert_slowing_more_in_the_target_speed(target_config):
    predictor, params = models.create(target_config, jax.random.key(1))
    rng = np.random.default_rng(1)
    batch = {
        "frames": jnp.asarray(_frames(6)),
        "command": jnp.asarray(CODES[rng.integers(0, 4, 6)]),
        "speed": jnp.asarray([8.0, 6.0, 5.0, 3.0, 10.0, 10.0]),  # km/h, measured
    }
    out = predictor.predict(params, batch["frames"], batch["command"], speed=batch["speed"])
    # Under 5 km/h while the car is not: the first three (the fourth is slow already).
    label = np.array([0.0, 2.0, 4.9, 0.0, 9.0, 10.0], np.float32)
    batch |= {"target_speed": jnp.asarray(label), "has_target_speed": jnp.ones(6, bool)}
    se = ((np.asarray(out["target_speed"]) - label) / predictor.spec.speed_scale) ** 2

    def term():
        return float(losses.control_terms(target_config, out, batch, predictor.spec)["target_speed"])

    assert target_config.control_loss.slow_repeat == 1  # the paper's: every frame alike
    np.testing.assert_allclose(term(), se.mean(), rtol=1e-5)
    target_config.control_loss.slow_repeat = 4.0
    weight = np.array([4, 4, 4, 1, 1, 1], np.float32)
    np.testing.assert_allclose(term(), (weight * se).sum() / weight.sum(), rtol=1e-5)
    target_config.control_loss.slow_below_kmh = 9.5  # only the 9 km/h label at 10 km/h is under it
    weight = np.array([1, 1, 1, 1, 4, 1], np.float32)  # the others drive under 9.5 already
    np.testing.assert_allclose(term(), (weight * se).sum() / weight.sum(), rtol=1e-5)
    target_config.control_loss.slow_repeat = 0.5
    with pytest.raises(errors.ConfigError, match=r"control_loss.slow_repeat=0.5: expected a count >= 1"):
        config_checks.check_config(target_config)


@pytest.mark.slow
def test_training_learns_the_target_speed_from_the_measured_speed(target_config):
    target_config.learning_rate = 1e-3
    rng = np.random.default_rng(0)
    speed = rng.uniform(0, 20, 8).astype(np.float32)
    batch = {
        "frames": jnp.asarray(_frames(8)),
        "command": jnp.asarray(CODES[rng.integers(0, 4, 8)]),
        "steer": jnp.asarray(rng.uniform(-0.5, 0.5, 8), jnp.float32),
        "speed": jnp.asarray(speed),
        "target_speed": jnp.asarray(np.where(speed > 14, 0.0, 10.0), jnp.float32),  # stop when fast
        "has_target_speed": jnp.ones(8, bool),
    }
    state = create_train_state(target_config, jax.random.key(0))
    step = jax.jit(functools.partial(train.train_step, target_config), donate_argnums=0)
    key = jax.random.key(1)
    state, first = step(state, batch, key)
    for _ in range(200):
        state, metrics = step(state, batch, key)
    assert float(metrics["loss_target_speed"]) < 0.1 * float(first["loss_target_speed"])
    offline = losses.eval_step(state.predictor, state.params, batch)
    assert float(jnp.mean(offline["ae_target_speed"])) < 1.5  # km/h


def test_the_speed_controller_holds_the_models_target_speed_in_the_closed_loop(target_config):
    predictor, params = models.create(target_config, jax.random.key(0))
    scenarios, ids = closed_loop.build_scenarios(suites.get_suite("smoke"))
    keys = closed_loop.episode_keys(ids)
    policy = closed_loop.model_policy(predictor)
    start = jax.jit(jax.vmap(env.reset))(keys, scenarios)
    steer, target, _, _ = jax.jit(policy)(params, start)
    assert not isinstance(target, dynamics.Pedal) and np.all(np.asarray(target) >= 0)
    out = predictor.predict(params, env.observe_batch(start), start.command, speed=start.speed * 3.6)
    np.testing.assert_allclose(target, np.maximum(out["target_speed"], 0) / 3.6, rtol=1e-5)
    one, _, _ = closed_loop.drive(policy, params, scenarios, keys, max_steps=1, chunk=1)
    throttle, brake = dynamics.speed_control(start.speed, target)
    np.testing.assert_allclose(one.throttle, throttle, rtol=1e-5, atol=1e-7)
    np.testing.assert_allclose(one.brake, brake, rtol=1e-5, atol=1e-7)


def test_dagger_holds_the_models_target_where_it_drives_and_labels_the_experts(target_config):
    predictor, params = models.create(target_config, jax.random.key(0))
    params["heads"][-1]["b"] = params["heads"][-1]["b"].at[:, 1].set(0.5)  # 20 km/h: not the expert's 10
    scenario = sim_scenarios.benchmark_scenario("straight", "town1", 1, 0)
    pair = jax.tree.map(lambda x: jnp.stack([x, x]), scenario)
    start = jax.vmap(env.reset)(jax.random.split(jax.random.key(0), 2), pair)
    for _ in range(20):
        start = jax.vmap(env.step)(start, jnp.zeros(2))
    noises = jax.vmap(collect.noise_init)(jax.random.split(jax.random.key(1), 2))
    driver = sim_data.model_driver(predictor)
    _, target = jax.jit(driver)(params, env.observe_batch(start), start.command, start.speed)
    alone = collect.Mixing(jnp.float32(0.0), jnp.float32(100.0))  # the model drives every step
    states, _, _, rows = collect.batch_chunk(start, noises, 1, driver=driver, params=params, mixing=alone)
    assert np.all(np.asarray(rows["model_drives"]) == 1.0)
    np.testing.assert_allclose(states.throttle, dynamics.speed_control(start.speed, target)[0], rtol=1e-5)
    experts = jax.vmap(lambda s: expert.policy(s)[1])(start)
    np.testing.assert_allclose(rows["target_speed"][:, 0], experts * 3.6, rtol=1e-6)
    assert not np.allclose(np.asarray(target), np.asarray(experts))


def test_the_collector_stores_the_experts_target_speeds_and_the_dataset_reads_them(tmp_path, smoke_config):
    kw = dict(episodes=2, frames_per_file=40, files_per_episode=1, batch_size=2, progress=False)
    written = sim_data.collect(tmp_path / "sim", traffic="regular", **kw)
    speeds = [corl2017.read_target_speed(p) for p in written]
    assert all(s is not None and s.shape == (40,) and s.dtype == np.float32 for s in speeds)
    assert np.all(np.concatenate(speeds) <= dynamics.CRUISE_SPEED * 3.6 + 1e-4)
    assert np.any(np.concatenate(speeds) > 9.9)
    smoke_config.data.corl2017_dir = str(tmp_path / "sim")
    smoke_config.data.data_dir = str(tmp_path / "tfds")
    smoke_config.data.validation_fraction = 0.5
    smoke_config.model.controls = "steer_target_speed"
    batch = next(iter(input_pipeline.create_datasets(smoke_config).train))
    assert batch["has_target_speed"].all()
    stored = {(p.name, i): s for p, ss in zip(written, speeds, strict=True) for i, s in enumerate(ss)}
    want = [stored[(f, int(i))] for f, i in zip(batch["file"], batch["frame"], strict=True)]
    np.testing.assert_allclose(batch["target_speed"], want, rtol=1e-6)


def test_data_without_target_speeds_is_a_clear_error_for_a_target_speed_driver(
    target_config, corl2017_folder, tmp_path
):
    target_config.data.corl2017_dir = str(corl2017_folder)
    target_config.data.data_dir = str(tmp_path / "tfds")
    with pytest.raises(
        errors.ConfigError, match=r"controls='steer_target_speed': no training frame of .*target speed"
    ):
        input_pipeline.create_datasets(target_config)


def test_a_bad_target_speed_in_a_file_names_the_file_the_field_and_the_frame(tmp_path):
    rgb, targets = _frames(3), np.zeros((3, corl2017.NUM_TARGETS), np.float32)
    targets[:, corl2017.COLUMN["command"]] = 2
    path = tmp_path / "data_00000.h5"
    corl2017.write_file(path, rgb, targets, target_speed=np.array([10, 10, 0], np.float32))
    corl2017.validate_file(path)
    with h5py.File(path, "a") as f:
        f["target_speed"][1] = np.nan
    with pytest.raises(
        corl2017.CorruptFileError, match=r"data_00000.h5: field 'target_speed': nan at frame 1"
    ):
        corl2017.validate_file(path)
    with h5py.File(path, "a") as f:
        del f["target_speed"]
        f.create_dataset("target_speed", data=np.zeros(2, np.float32))
    with pytest.raises(
        corl2017.CorruptFileError, match=r"field 'target_speed': float32 \(2,\), expected float32 \(3,\)"
    ):
        corl2017.validate_file(path)
    with pytest.raises(ValueError, match="target_speed: got"):
        corl2017.write_file(
            tmp_path / "data_00001.h5", rgb, targets, target_speed=np.array([1, -1, 0], np.float32)
        )


def test_the_braking_attention_measure_is_the_mass_on_the_road_users_pixels(target_config):
    from jaxdrive.evaluation import attention_game, pointing
    from jaxdrive.sim import render

    predictor, params = models.create(target_config, jax.random.key(0))
    spec = predictor.spec
    cover = pointing.frame_boxes(spec)
    sizes = cover.sum((1, 2))
    box = int(np.argmin(sizes))  # the smallest box: the road user fills it
    apart = [r for r in np.argsort(sizes) if not (cover[r] & cover[box]).any()]
    other = int(apart[0])  # another, not overlapping it: the road user moves there in frame 2
    where = [box, box, other, box]
    classes = np.full((4, 88, 200), render.CLASS_ROAD, np.uint8)
    for n, r in enumerate(where):
        classes[n, cover[r]] = render.CLASS_VEHICLE
    data = {"classes": classes, "agent_classes": classes.copy(), "command": CODES}
    # Each box's share of road-user pixels, per frame.
    share = np.stack([cover[:, cover[r]].sum(1) / sizes for r in where])
    uniform = np.full((4, 4, spec.num_regions), 1.0 / spec.num_regions)
    follows = np.zeros_like(uniform)
    for n, r in enumerate(where):
        follows[n, :, r] = 1.0
    slows = np.array([True, True, True, False])
    report = attention_game.braking_report(follows, data, spec, slows)
    assert report["slowing"]["frames"] == 3 and report["not_slowing"]["frames"] == 1
    np.testing.assert_allclose(report["slowing"]["mass"]["mean"], 1.0, rtol=1e-6)
    np.testing.assert_allclose(report["slowing"]["chance"]["mean"], share[:3].mean(), rtol=1e-6)
    assert report["slowing"]["best_constant_box"] == box
    np.testing.assert_allclose(report["slowing"]["best_constant"]["mean"], share[:3, box].mean(), rtol=1e-6)
    assert report["passes"]
    flat = attention_game.braking_report(uniform, data, spec, slows)
    np.testing.assert_allclose(flat["slowing"]["mass"]["mean"], share[:3].mean(), rtol=1e-6)
    assert not flat["passes"] and flat["slowing"]["times_chance"] == pytest.approx(1.0)
    # A model that asks for 0 km/h everywhere slows on every frame; one that asks for 20 on none
    # of a drive that cruises at 10 km/h, and on every frame of one that cruises at 50.
    frames = {"frame": _frames(3), "command": CODES[:3], "speed": np.full(3, 10.0, np.float32)}
    for bias, cruise_kmh, want in ((0.0, 10.0, True), (0.5, 10.0, False), (0.5, 50.0, True)):
        params["heads"][-1]["w"] = params["heads"][-1]["w"].at[..., 1].set(0.0)
        params["heads"][-1]["b"] = params["heads"][-1]["b"].at[:, 1].set(bias)
        frames["cruise_speed"] = np.full(3, cruise_kmh / 3.6, np.float32)
        assert np.all(attention_game.braking_frames(predictor, params, frames) == want)


def test_the_default_braking_experiment_is_the_default_with_a_target_speed_on_its_data():
    from experiments import braking_default, default

    config = braking_default.get_config()
    config_checks.check_config(config)
    mine, base = _flat(config.to_dict()), _flat(default.get_config().to_dict())
    assert {k for k in base if mine[k] != base[k]} == {"model.controls", "dagger.routes"}
    assert mine["model.controls"] == "steer_target_speed" and mine["data.sim.traffic"] == "dense"
