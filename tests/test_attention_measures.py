"""The attention's measures, the claims and the levers against collapse, on planted answers."""

import json

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from experiments import default, paper, smoke
from jaxdrive import commands as commands_lib
from jaxdrive import config_checks, errors, losses, models, train_state
from jaxdrive.evaluation import attention_game, attention_table, pointing
from jaxdrive.evaluation import attention_measures as am
from jaxdrive.models import attention
from jaxdrive.sim import render

R = 48


def _spec():
    return models.spec_from_config(default.get_config().model, measure_conv=False)


def _one_hot(boxes, r=R, sharp=30.0):
    logits = sharp * (np.arange(r)[None] == np.asarray(boxes)[:, None])
    e = np.exp(logits - logits.max(-1, keepdims=True))
    return e / e.sum(-1, keepdims=True)


def test_uniform_attention_has_entropy_log_48_and_no_input_dependence():
    summary = am.head_summary(np.full((20, R), 1 / R), am.box_centres(_spec().boxes_image, _spec().image_hw))
    assert summary["entropy"]["mean"] == pytest.approx(np.log(48))
    assert summary["input_dependence"] == pytest.approx(0.0, abs=1e-9)


def test_a_head_that_moves_has_input_dependence_and_a_low_top_share():
    boxes = np.arange(40) % 8
    summary = am.head_summary(_one_hot(boxes), am.box_centres(_spec().boxes_image, _spec().image_hw))
    assert summary["input_dependence"] == pytest.approx(np.log(8), abs=1e-3)
    assert summary["top_share"] == pytest.approx(1 / 8)
    assert summary["entropy"]["mean"] < 1e-3


def test_a_constant_road_box_beats_chance_yet_fails_input_dependence_and_the_misses():
    rng = np.random.default_rng(0)
    n = 200
    hits = rng.random((n, R)) < 0.3
    hits[:, 7] = rng.random(n) < 0.8  # box 7: on the road in most frames
    constant = am.pointing(np.full(n, 7), hits, np.ones(n, bool))
    assert constant["best_constant_box"] == 7
    assert constant["attention"]["mean"] > constant["chance"]["mean"] + 0.3
    assert constant["attention_where_constant_misses"]["mean"] == 0.0
    assert am.head_summary(_one_hot(np.full(n, 7)), np.zeros((R, 2)))["input_dependence"] < 1e-6
    # A head that always finds a hitting box passes where the constant box misses.
    seeing = np.asarray([np.flatnonzero(h)[0] if h.any() else 0 for h in hits])
    moving = am.pointing(seeing, hits, np.ones(n, bool))
    assert moving["attention_where_constant_misses"]["mean"] > 0.95


def test_a_big_box_over_the_road_user_wins_its_pointing_game_but_not_its_mass():
    spec = _spec()
    cover = pointing.frame_boxes(spec)
    sizes = cover.sum((1, 2))
    rng = np.random.default_rng(1)
    n = 40
    agent = np.zeros((n, 88, 200), bool)
    small = np.flatnonzero(sizes == sizes.min())
    inside = rng.choice(small, n)  # each frame's road user: a 6 x 6 patch inside one small box
    for i, box in enumerate(inside):
        ys, xs = np.nonzero(cover[box])
        y, x = ys.min() + 10, xs.min() + 10
        agent[i, y : y + 6, x : x + 6] = True
    share = np.einsum("nhw,rhw->nr", agent.astype(np.float32), cover.astype(np.float32)) / sizes[None]
    valid = np.ones(n, bool)
    hits = pointing.box_hits(cover, agent, pointing.AGENT_BOX_SHARE, pointing.AGENT_TARGET_SHARE)
    big = np.asarray([np.flatnonzero(hits[i] & (sizes == sizes.max()))[0] for i in range(n)])
    lenient = am.pointing(big, hits, valid)
    assert lenient["attention"]["mean"] == 1.0  # the pointing game counts a big box that holds it
    for boxes, passes in ((big, False), (inside, True)):
        mass = attention_game.route_agent_mass(_one_hot(boxes), share, valid)
        assert mass["passes"] is passes and mass["frames"] == n
    found = attention_game.route_agent_mass(_one_hot(inside), share, valid)
    assert found["times_chance"] > 5 and found["mass"]["mean"] > found["best_constant"]["mean"]
    assert attention_game.route_agent_mass(_one_hot(inside), share, np.zeros(n, bool)) == {"frames": 0}


def _junction_data(n, rng):
    """Drive-like frames: left-command approach frames with a junction at a random x in view."""
    classes = np.full((n, 88, 200), render.CLASS_ROAD, np.uint8)
    return {
        "command": np.full(n, 3),
        "classes": classes,
        "junction_ahead": np.ones(n, bool),
        "junction_in_view": np.ones(n, bool),
        "junction_distance": np.full(n, 20.0, np.float32),
        "junction_xy": np.stack([rng.uniform(0.1, 0.9, n), np.full(n, 0.45)], -1),
    }


def test_claim_b_passes_for_a_head_that_follows_the_junction_and_fails_for_a_constant_box():
    spec = _spec()
    rng = np.random.default_rng(1)
    data = _junction_data(60, rng)
    centres = am.box_centres(spec.boxes_image, spec.image_hw)
    nearest = np.abs(centres[None, :, 0] - data["junction_xy"][:, :1]).argmin(-1)
    follow = np.broadcast_to(_one_hot(nearest)[:, None], (60, 4, R)).copy()
    constant = np.broadcast_to(_one_hot(np.full(60, 5))[:, None], (60, 4, R)).copy()
    assert attention_game.claims(follow, data, spec)["b_junctions"]["passes"]
    assert attention_game.claims(follow, data, spec)["b_junctions"]["centroid_x_vs_junction_x"]["r"] > 0.9
    assert not attention_game.claims(constant, data, spec)["b_junctions"]["passes"]


def test_claim_a_sides_reads_each_turn_head_on_its_own_frames():
    spec = _spec()
    centres = am.box_centres(spec.boxes_image, spec.image_hw)
    n = 40
    data = _junction_data(n, np.random.default_rng(2))
    data["command"] = np.asarray([3, 4] * (n // 2))
    left_box, right_box = int(centres[:, 0].argmin()), int(centres[:, 0].argmax())
    alpha = np.zeros((n, 4, R))
    alpha[:, 1] = _one_hot(np.full(n, left_box))
    alpha[:, 2] = _one_hot(np.full(n, right_box))
    alpha[:, [0, 3]] = 1 / R
    assert attention_game.claims(alpha, data, spec)["a_sides"]["passes"]
    alpha[:, [1, 2]] = alpha[:, [2, 1]]
    assert not attention_game.claims(alpha, data, spec)["a_sides"]["passes"]


def test_the_junction_projects_to_the_frame_where_the_renderer_sees_it():
    """A ground point straight ahead lands on the middle column, below the horizon, nearer lower."""
    from jaxdrive.sim import env

    state = env.reset(jax.random.key(0), attention_game_scenario())
    car = np.asarray(state.position)
    ahead = np.asarray([np.cos(state.heading), np.sin(state.heading)])
    near, in_near = pointing.project(state, jnp.asarray(car + 8 * ahead))
    far, in_far = pointing.project(state, jnp.asarray(car + 30 * ahead))
    assert bool(in_near) and bool(in_far)
    assert float(near[0]) == pytest.approx(0.5, abs=1e-4) and float(far[0]) == pytest.approx(0.5, abs=1e-4)
    horizon = (render.horizon_row() + 0.5) / render.OUT_H
    assert horizon < float(far[1]) < float(near[1])
    behind, in_behind = pointing.project(state, jnp.asarray(car - 10 * ahead))
    assert not bool(in_behind)


def attention_game_scenario():
    from jaxdrive.evaluation import suites

    return jax.tree.map(jnp.asarray, suites.episode_scenario(pointing.episodes(1)[0]))


def test_balance_is_zero_with_zero_gradient_when_balanced_and_pushes_down_the_favourite():
    f = lambda logits: losses.attention_balance(jax.nn.softmax(logits, -1))  # noqa: E731
    # Four frames, each head's favourite a different box per frame: the batch mean is uniform over 4 boxes.
    logits = jnp.asarray(5.0 * np.eye(4)[:, None, :].repeat(2, 1))  # [B=4, heads=2, R=4]
    assert float(f(logits)) == pytest.approx(0.0, abs=1e-2)
    assert float(jnp.abs(jax.grad(f)(jnp.zeros((4, 2, 4)))).max()) < 1e-6
    collapsed = jnp.zeros((4, 2, 4)).at[:, :, 0].set(3.0)
    g = jax.grad(f)(collapsed)
    assert float(f(collapsed)) > 0.5 and bool((g[:, :, 0] > 0).all())  # descent lowers the favourite


def test_entropy_hinge_is_inactive_above_its_floor_and_raises_entropy_below_it():
    h = lambda logits: losses.entropy_hinge(jax.nn.softmax(logits, -1), 1.0)  # noqa: E731
    assert float(h(jnp.zeros((3, 2, 48)))) == 0.0
    assert float(jnp.abs(jax.grad(h)(jnp.zeros((3, 2, 48)))).max()) == 0.0
    sharp = jnp.zeros((3, 2, 48)).at[..., 0].set(10.0)
    g = jax.grad(h)(sharp)
    assert float(h(sharp)) > 0.5 and bool((g[..., 0] > 0).all())
    capped = lambda logits: losses.entropy_hinge(jax.nn.softmax(logits, -1), 1.0, 2.0)  # noqa: E731
    broad = jax.random.normal(jax.random.key(0), (3, 2, 48)) * 0.1  # H near log 48, above the ceiling
    top = jnp.argmax(broad, -1)
    g = jax.grad(capped)(broad)
    assert float(capped(broad)) > 1.0
    assert bool((jnp.take_along_axis(g, top[..., None], -1) < 0).all())  # descent raises the top box: sharper
    assert float(capped(jnp.zeros((3, 2, 48)).at[..., 0].set(5.0))) == 0.0  # H about 1.5: inside the band


def test_top_box_dropout_removes_the_top_box_and_renormalises():
    alpha = jnp.asarray(_one_hot(np.asarray([3, 9]), sharp=2.0))[:, None]  # [2, 1, 48]
    dropped = attention.drop_top_box(jax.random.key(0), alpha, 0.999999)
    assert np.allclose(np.asarray(dropped).sum(-1), 1.0)
    assert float(dropped[0, 0, 3]) == 0.0 and float(dropped[1, 0, 9]) == 0.0
    kept = attention.drop_top_box(jax.random.key(0), alpha, 0.0)
    assert np.allclose(np.asarray(kept), np.asarray(alpha))


def test_the_logit_layer_gets_its_own_learning_rate():
    config = smoke.get_config()
    config.attention_lr_scale = 0.01
    state = train_state.create_train_state(config, jax.random.PRNGKey(0), 10)
    grads = jax.tree.map(jnp.ones_like, state.params)
    new = state.apply_gradients(grads)
    step = jax.tree.map(lambda a, b: float(jnp.abs(a - b).max()), new.params, state.params)
    assert step["attention"]["w"] == pytest.approx(0.01 * step["heads"][0]["w"], rel=1e-3)


def test_paper_config_turns_every_lever_off():
    config = paper.get_config()
    spec = models.spec_from_config(config.model, measure_conv=False)
    assert spec.attention_temperature == 1.0 and spec.top_box_dropout == 0.0
    assert spec.tail_padding == "valid" and spec.feature_hw == (26, 68)
    assert config.attention_lr_scale == 1.0
    assert {k: v for k, v in config.attention_loss.items() if k.endswith("_weight") and v} == {}
    assert losses.attention_terms(config, {"attention_all": jnp.ones((2, 4, 48)) / 48}) == {}
    tx = train_state.create_optimizer(config)
    params = {"attention": {"w": jnp.ones(3)}, "heads": {"w": jnp.ones(3)}}
    assert jax.tree.structure(tx.init(params)) == jax.tree.structure(optax.adam(1e-4).init(params))


@pytest.mark.parametrize(
    "field, value",
    [
        ("attention_lr_scale", 0.0),
        ("attention_loss.balance_weight", -1.0),
        ("model.attention_temperature", 0.0),
        ("model.top_box_dropout", 1.0),
        ("model.tail_padding", "reflect"),
    ],
)
def test_bad_lever_values_fail_with_one_line(field, value):
    config = default.get_config()
    node = config
    *path, last = field.split(".")
    for key in path:
        node = node[key]
    node[last] = value
    with pytest.raises((ValueError, errors.ConfigError)) as e:
        config_checks.check_config(config)
    assert field.split(".")[-1] in str(e.value) and "\n" not in str(e.value)


@pytest.mark.slow
def test_measures_on_the_models_own_drives_are_deterministic():
    config = smoke.get_config()
    predictor, params = models.create(config, jax.random.PRNGKey(0))
    policy = attention_game.model_policy(predictor)
    a, _ = pointing.game_frames(12, seed=3, policy=policy, params=params)
    b, _ = pointing.game_frames(12, seed=3, policy=policy, params=params)
    assert len(a["frame"]) > 0
    for key in a:
        np.testing.assert_array_equal(a[key], b[key])
    alpha = attention_game.attention_all(predictor, params, a["frame"])
    report = attention_game.drive_report(alpha, a, predictor.spec)
    assert set(report["heads"]) == set(commands_lib.HEAD_NAMES)
    # The look loss's own target, scored as an attention, on the same frames.
    ceiling = attention_game.look_target_report(a, predictor.spec, default.get_config().attention_loss)
    assert set(ceiling["heads"]) == set(commands_lib.HEAD_NAMES) and "b_junctions" in ceiling["claims"]


def test_no_pointing_frames_measures_the_held_out_frames_only():
    config = smoke.get_config()
    predictor, params = models.create(config, jax.random.PRNGKey(0))
    frames = np.random.default_rng(0).integers(0, 255, (6, 88, 200, 3), dtype=np.uint8)
    held = (frames, np.asarray([2, 2, 3, 4, 5, 2]))
    look = default.get_config().attention_loss
    report = attention_game.evaluate(predictor, params, held, frames=0, look=look)
    assert set(report) == {"seed", "held_out"}
    assert report["held_out"]["heads"]["follow"]["frames"] == 3
    assert "held-out" in "\n".join(attention_table.markdown(report)).lower()


def test_the_lever_table_reads_a_runs_measures_and_training(tmp_path):
    spec = _spec()
    rng = np.random.default_rng(4)
    n = 40
    data = _junction_data(n, rng)
    data["command"] = np.asarray([2, 3, 4, 5] * (n // 4))
    data["agent_classes"] = np.zeros((n, 88, 200), np.uint8)
    alpha = np.full((n, 4, R), 1 / R)
    report = {
        "held_out": attention_game.held_out_report(alpha, data["command"], spec),
        "expert_drives": attention_game.drive_report(alpha, data, spec),
    }
    (tmp_path / "eval").mkdir()
    (tmp_path / "eval" / "attention.json").write_text(json.dumps(report))
    lines = [
        {"kind": "train", "step": 10 * k, "loss": 0.01 * k, "steps_per_s": 2.0, "images_per_s": 128.0}
        for k in (1, 2)
    ]
    (tmp_path / "metrics.jsonl").write_text("\n".join(json.dumps(x) for x in lines))
    assert attention_table.training(tmp_path) == pytest.approx((1280, 10.0, 0.015))
    text = attention_table.table([("uniform", str(tmp_path), "uniform attention")])
    row = text.splitlines()[-1]
    assert row.startswith(
        "| uniform | uniform attention | - | 1k | 0 min | 0.0150 | 3.87 / 3.87 / 3.87 / 3.87 | 0.00 / 0.00"
    )
    # Driven on the development set: its successes beside the measures.
    (tmp_path / "dev").mkdir()
    cells = {"straight": {"episodes": 12, "success": 100.0}, "one_turn": {"episodes": 12, "success": 75.0}}
    (tmp_path / "dev" / "results.json").write_text(json.dumps({"conditions": {"training": cells}}))
    row = attention_table.table([("uniform", str(tmp_path), "uniform attention")]).splitlines()[-1]
    assert row.startswith("| uniform | uniform attention | 21 / 24 | 1k |")
