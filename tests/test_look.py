"""The simulator's look map, its files, and the look loss that teaches the attention where to look."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from experiments import paper
from jaxdrive import errors, input_pipeline, losses, models
from jaxdrive.data import corl2017, synthetic
from jaxdrive.sim import env, expert, look, render
from tests.sim import test_classes


def _cells(classes):
    """A class map [88, 200] -> [22, 50, 16]: each look cell's 4 x 4 pixels."""
    h, w = corl2017.LOOK_SHAPE
    return classes.reshape(h, 4, w, 4).transpose(0, 2, 1, 3).reshape(h, w, 16)


def test_look_map_marks_the_route_and_the_vehicle_on_it():
    state = test_classes.with_vehicle_ahead(test_classes.start_state("straight", "town1", 1, 0), 12.0)
    code = np.asarray(jax.jit(look.look_map)(state))
    assert code.shape == corl2017.LOOK_SHAPE and code.dtype == np.uint8
    cells = _cells(np.asarray(jax.jit(env.observe_classes)(state)))
    vehicle = (cells == render.CLASS_VEHICLE).any(-1)
    assert vehicle.sum() > 10
    assert (code[vehicle] == look.ROUTE_AGENT).all()  # every cell showing the car ahead
    assert (code == look.ROUTE_AGENT).sum() <= 1.5 * vehicle.sum()  # and little else
    road = np.isin(cells, [render.CLASS_ROAD, render.CLASS_LANE_MARKING]).mean(-1)
    near, far = code == look.ROUTE_NEAR, code == look.ROUTE_FAR
    assert near.sum() > 100 and road[near].mean() > 0.9  # the route ahead lies on the road
    assert near[-1, 20:30].all() and not (near | far)[:4].any()  # from the bottom middle, not the sky
    far_rows, near_rows = np.nonzero(far)[0], np.nonzero(near)[0]
    assert far.sum() > 5 and far_rows.max() < near_rows.min() + 1  # far above near
    # Without the car the same cells are route, and nothing is a road user.
    sc = state.scenario
    empty = state.replace(scenario=sc.replace(vehicle_active=sc.vehicle_active & False))
    code_empty = np.asarray(jax.jit(look.look_map)(empty))
    assert not (code_empty >= look.ROAD_USER).any()


def test_look_map_bends_into_a_turn():
    # one_turn episode 1 turns left 10 m after its start: once the command is 'left', the
    # route's cells lie left of the frame's middle.
    state = test_classes.start_state("one_turn", "town1", 1, 1)
    step = jax.jit(lambda s: env.step(s, *expert.policy(s)))
    code = np.asarray(jax.jit(look.look_map)(state))
    ahead = np.nonzero(code == look.ROUTE_FAR)[1]
    assert abs(ahead.mean() - corl2017.LOOK_SHAPE[1] / 2) < 3  # a straight road: the middle
    for _ in range(100):
        if int(state.command) == 3:
            break
        state = step(state)
    assert int(state.command) == 3, "no left-turn command within 10 s"
    for _ in range(30):  # 3 s into the junction
        state = step(state)
    code = np.asarray(jax.jit(look.look_map)(state))
    cols = np.nonzero(code == look.ROUTE_FAR)[1]
    assert len(cols) > 10 and np.mean(cols < corl2017.LOOK_SHAPE[1] / 2) > 0.6


def test_files_keep_the_look_map_and_reject_a_bad_one(tmp_path):
    rng = np.random.default_rng(0)
    rgb = rng.integers(0, 255, (3, *corl2017.FRAME_SHAPE), dtype=np.uint8)
    targets = np.zeros((3, corl2017.NUM_TARGETS), np.float32)
    targets[:, corl2017.COLUMN["command"]] = 2
    code = rng.integers(0, len(corl2017.LOOK_CODES), (3, *corl2017.LOOK_SHAPE), dtype=np.uint8)
    corl2017.write_file(tmp_path / "data_00000.h5", rgb, targets, look=code)
    corl2017.validate_file(tmp_path / "data_00000.h5")
    np.testing.assert_array_equal(corl2017.read_look(tmp_path / "data_00000.h5"), code)
    corl2017.write_file(tmp_path / "data_00001.h5", rgb, targets)  # the CARLA layout: none
    assert corl2017.read_look(tmp_path / "data_00001.h5") is None
    with pytest.raises(ValueError, match="look"):
        corl2017.write_file(tmp_path / "data_00002.h5", rgb, targets, look=code[:2])
    import h5py

    for name, bad in (("shape", code[:, :10]), ("codes", np.full_like(code, 7))):
        path = tmp_path / f"bad_{name}.h5"
        with h5py.File(path, "w") as f:
            f["rgb"], f["targets"], f["look"] = rgb, targets, bad
        with pytest.raises(corl2017.CorruptFileError, match=f"{path.name}: field 'look'"):
            corl2017.validate_file(path)


def _spec():
    c = paper.get_config()
    c.model.image_hw = (88, 200)
    return models.spec_from_config(c.model)


def _planted_look(batch=2):
    """The route near in the bottom middle of the frame and far above it; frame 1 also has an
    agent up right."""
    code = np.zeros((batch, *corl2017.LOOK_SHAPE), np.uint8)
    code[:, 11:, 19:31] = look.ROUTE_NEAR
    code[:, 6:9, 22:28] = look.ROUTE_FAR
    code[1, 3:8, 40:46] = look.ROUTE_AGENT
    return jnp.asarray(code)


def _only(code, keep):
    return jnp.where(code == keep, code, 0).astype(jnp.uint8)


def test_look_map_with_the_ground_marks_the_sidewalk_and_the_markings_under_the_route():
    state = test_classes.start_state("straight", "town1", 1, 0)
    plain = np.asarray(jax.jit(look.look_map)(state))
    code = np.asarray(jax.jit(lambda s: look.look_map(s, ground=True))(state))
    assert not np.isin(plain, [look.SIDEWALK, look.MARKING]).any()  # asked for only
    route = np.isin(plain, [look.ROUTE_NEAR, look.ROUTE_FAR])
    np.testing.assert_array_equal(code[route], plain[route])  # the route and road users first
    cells = _cells(np.asarray(jax.jit(env.observe_classes)(state)))
    sidewalk = (cells == render.CLASS_SIDEWALK).mean(-1)
    marking = (cells == render.CLASS_LANE_MARKING).mean(-1)
    on_sidewalk, on_marking = code == look.SIDEWALK, code == look.MARKING
    assert on_sidewalk.sum() > 50 and sidewalk[on_sidewalk].mean() > 0.6
    assert sidewalk[~on_sidewalk & ~route & (sidewalk > 0)].mean() < sidewalk[on_sidewalk].mean()
    assert on_sidewalk[:, 25:].any() and on_sidewalk[:, :25].any()  # both sides of the road
    assert on_marking.sum() > 3 and marking[on_marking].mean() > 0.4
    assert look.definition(True) != look.definition(False) == look.DEFINITION


def _planted_ground(batch=3):
    """_planted_look's route with sidewalk down both sides and a centre line left of the route;
    frame 2 shows no ground at all (a map drawn without it)."""
    code = np.array(_planted_look(batch))
    code[:2, 10:, 0:8] = look.SIDEWALK  # left: not what the straight head is asked for
    code[:2, 10:, 42:50] = look.SIDEWALK  # right
    code[:2, 10:, 15:17] = look.MARKING
    return jnp.asarray(code)


def test_the_straight_heads_ground_target_is_the_right_sidewalk_and_the_markings():
    spec = _spec()
    pooling = losses.look_pooling(spec.boxes_image, spec.image_hw)
    code = _planted_ground()
    ground, present = losses.ground_target(code, pooling, 8.0)
    assert np.asarray(present).tolist() == [True, True, False]
    g = np.asarray(ground)
    np.testing.assert_allclose(g[:2].sum(-1), 1.0, rtol=1e-5)
    assert not g[2].any()
    flat = np.asarray(code)[0].reshape(-1)
    cols = np.tile(np.arange(50), 22)
    left_only = (pooling[:, (flat == look.SIDEWALK) & (cols < 25)].sum(-1) > 0) & (
        pooling[:, (flat == look.MARKING) | ((flat == look.SIDEWALK) & (cols >= 25))].sum(-1) == 0
    )
    assert left_only.any() and not g[0, left_only].any()  # the left sidewalk gets nothing
    right = pooling[:, (flat == look.SIDEWALK) & (cols >= 25)].sum(-1) > 0
    marks = pooling[:, flat == look.MARKING].sum(-1) > 0
    assert 0.3 < g[0, right].sum() <= 1 and 0.3 < g[0, marks].sum() <= 1  # half each, about
    target, valid = losses.look_target(code, jnp.ones(3, bool), pooling, 8.0, 0.6, 0.25)
    commands = jnp.array([5, 2, 5])  # straight, follow lane, straight
    mixed, mixed_valid = losses.straight_look_target(target, valid, code, commands, pooling, 8.0, 0.4)
    np.testing.assert_allclose(mixed[0], 0.6 * target[0] + 0.4 * ground[0], atol=1e-6)
    np.testing.assert_allclose(mixed[1:], target[1:], atol=0)  # follow lane; no ground in view
    assert np.asarray(mixed_valid).tolist() == np.asarray(valid).tolist()
    same, _ = losses.straight_look_target(target, valid, code, commands, pooling, 8.0, 0.0)
    np.testing.assert_allclose(same, target, atol=1e-7)
    # A straight frame with the ground in view but no route: the ground alone.
    no_route = jnp.where(np.isin(code, [look.SIDEWALK, look.MARKING]), code, 0).astype(jnp.uint8)
    t, v = losses.look_target(no_route, jnp.ones(3, bool), pooling, 8.0, 0.6, 0.25)
    alone, alone_valid = losses.straight_look_target(t, v, no_route, commands, pooling, 8.0, 0.4)
    assert np.asarray(alone_valid).tolist() == [True, False, False]
    np.testing.assert_allclose(alone[0], ground[0], atol=1e-6)


def test_attention_terms_move_the_straight_frames_target_only_when_asked():
    spec = _spec()
    c = paper.get_config()
    c.attention_loss.look_weight = 1.0
    c.data.source, c.data.sim.look_ground = "sim", True
    c.attention_loss.straight_ground_share = 0.5
    losses.check_attention_loss(c)
    look_map = _planted_ground(2)
    batch = {"look": look_map, "has_look": jnp.ones(2, bool), "command": jnp.array([5, 5])}
    logits = jax.random.normal(jax.random.key(2), (2, 4, 48))
    alpha = jax.nn.softmax(logits)
    outputs = {"attention_all": alpha, "attention": alpha[:, 3]}
    moved = float(losses.attention_terms(c, outputs, batch, spec)["look"])
    pooling = losses.look_pooling(spec.boxes_image, spec.image_hw)
    a = c.attention_loss
    target, valid = losses.look_target(look_map, batch["has_look"], pooling, a.look_sharpness,
                                       a.look_agent_share, a.look_far_share)  # fmt: skip
    want, _ = losses.straight_look_target(target, valid, look_map, batch["command"], pooling,
                                          a.look_sharpness, 0.5)  # fmt: skip
    np.testing.assert_allclose(moved, float(losses.look_loss(alpha[:, 3], want, valid)), rtol=1e-5)
    c.attention_loss.straight_ground_share = 0.0
    plain = float(losses.attention_terms(c, outputs, batch, spec)["look"])
    np.testing.assert_allclose(plain, float(losses.look_loss(alpha[:, 3], target, valid)), rtol=1e-5)
    assert abs(plain - moved) > 1e-3
    c.attention_loss.straight_ground_share = 0.5
    c.data.sim.look_ground = False
    with pytest.raises(errors.ConfigError, match="straight_ground_share=0.5 reads .*sim.look_ground=True"):
        losses.check_attention_loss(c)
    c.data.sim.look_ground, c.attention_loss.look_weight = True, 0.0
    with pytest.raises(errors.ConfigError, match="expected look_weight > 0"):
        losses.check_attention_loss(c)
    c.attention_loss.look_weight, c.attention_loss.straight_ground_share = 0.1, 1.2
    with pytest.raises(errors.ConfigError, match="straight_ground_share=1.2: expected a share"):
        losses.check_attention_loss(c)


def test_look_target_mixes_its_parts_in_their_shares():
    spec = _spec()
    pooling = losses.look_pooling(spec.boxes_image, spec.image_hw)
    assert pooling.shape == (48, 22 * 50)
    np.testing.assert_allclose(pooling.sum(-1), 1.0, rtol=1e-6)
    code, yes = _planted_look(), jnp.ones(2, bool)
    target, valid = losses.look_target(code, yes, pooling, 2.0, agent_share=0.6, far_share=0.25)
    np.testing.assert_allclose(np.asarray(target).sum(-1), 1.0, rtol=1e-5)
    assert np.asarray(valid).all()
    part = {k: losses.look_target(_only(code, k), yes, pooling)[0] for k in (1, 2, 4)}
    np.testing.assert_allclose(target[0], 0.75 * part[1][0] + 0.25 * part[2][0], atol=1e-6)
    np.testing.assert_allclose(target[1], 0.3 * part[1][1] + 0.1 * part[2][1] + 0.6 * part[4][1], atol=1e-6)
    # Each part alone: its top box holds it; no box without its cells gets any mass.
    boxes = np.asarray(spec.boxes_image)
    centre_x, centre_y = boxes[:, [0, 2]].mean(-1) / 200, boxes[:, [1, 3]].mean(-1) / 88
    top = int(np.argmax(part[1][0]))
    assert 0.35 < centre_x[top] < 0.65 and centre_y[top] > 0.5  # the near route: bottom middle
    flat = np.asarray(code)[1].reshape(-1)
    on_agent = pooling[:, flat == look.ROUTE_AGENT].sum(-1) > 0
    np.testing.assert_allclose(np.asarray(part[4][1])[on_agent].sum(), 1.0, rtol=1e-6)
    # No look map (CARLA's files) or nothing in view: not a training target.
    _, valid = losses.look_target(code, jnp.array([True, False]), pooling)
    assert np.asarray(valid).tolist() == [True, False]
    _, valid = losses.look_target(jnp.zeros((1, 22, 50), jnp.uint8), jnp.ones(1, bool), pooling)
    assert not bool(valid[0])


def test_look_loss_is_zero_at_its_target_and_pulls_towards_it():
    spec = _spec()
    pooling = losses.look_pooling(spec.boxes_image, spec.image_hw)
    target, valid = losses.look_target(_planted_look(), jnp.ones(2, bool), pooling)

    def loss(logits, valid=valid):
        return losses.look_loss(jax.nn.softmax(logits), target, valid)

    at_target = jnp.log(jnp.maximum(target, 1e-12))
    assert float(loss(at_target)) < 1e-5
    assert float(jnp.abs(jax.grad(loss)(at_target)).max()) < 1e-5
    uniform = jnp.zeros((2, 48))
    grad = np.asarray(jax.grad(loss)(uniform))
    top = np.argmax(np.asarray(target), -1)
    assert (grad[np.arange(2), top] < 0).all()  # descent raises the target's top box
    # A frame without a look map adds nothing: no loss and no gradient.
    none = jnp.array([True, False])
    first = losses.look_loss(jax.nn.softmax(uniform[:1]), target[:1], valid[:1])
    np.testing.assert_allclose(float(loss(uniform, none)), float(first), rtol=1e-6)
    assert not np.asarray(jax.grad(lambda z: loss(z, none))(uniform))[1].any()


def test_attention_terms_use_the_look_map_only_when_asked():
    spec = _spec()
    c = paper.get_config()
    alpha = jax.nn.softmax(jnp.zeros((2, 4, 48)))
    outputs = {"attention_all": alpha, "attention": alpha[:, 0]}
    batch = {"look": _planted_look(), "has_look": jnp.ones(2, bool)}
    assert losses.attention_terms(c, outputs, batch, spec) == {}  # the paper: no term
    c.attention_loss.look_weight = 0.5
    terms = losses.attention_terms(c, outputs, batch, spec)
    pooling = losses.look_pooling(spec.boxes_image, spec.image_hw)
    a = c.attention_loss
    target, valid = losses.look_target(
        batch["look"], batch["has_look"], pooling, a.look_sharpness, a.look_agent_share, a.look_far_share
    )
    np.testing.assert_allclose(
        float(terms["look"]), 0.5 * float(losses.look_loss(alpha[:, 0], target, valid))
    )
    c.attention_loss.look_agent_share = 1.5
    with pytest.raises(errors.ConfigError, match="look_agent_share"):
        losses.check_attention_loss(c)


def test_turn_far_share_gives_the_turn_commands_frames_their_own_target():
    spec = _spec()
    c = paper.get_config()
    c.attention_loss.look_weight = 1.0
    look_map = _planted_look(3)
    commands = jnp.array([2, 3, 4])  # follow lane, left, right
    batch = {"look": look_map, "has_look": jnp.ones(3, bool), "command": commands}
    alpha = jax.nn.softmax(jax.random.normal(jax.random.key(3), (3, 4, 48)))
    outputs = {"attention_all": alpha, "attention": alpha[:, 0]}
    pooling = losses.look_pooling(spec.boxes_image, spec.image_hw)
    a = c.attention_loss

    def target(far):
        return losses.look_target(
            look_map, batch["has_look"], pooling, a.look_sharpness, a.look_agent_share, far
        )

    (base, valid), (near, _) = target(a.look_far_share), target(0.0)
    assert a.turn_far_share == -1  # the paper: look_far_share on every frame
    plain = float(losses.attention_terms(c, outputs, batch, spec)["look"])
    np.testing.assert_allclose(plain, float(losses.look_loss(alpha[:, 0], base, valid)), rtol=1e-5)
    c.attention_loss.turn_far_share = 0.0
    losses.check_attention_loss(c)
    mixed = float(losses.attention_terms(c, outputs, batch, spec)["look"])
    want = jnp.concatenate([base[:1], near[1:]])  # the follow frame keeps its target
    np.testing.assert_allclose(mixed, float(losses.look_loss(alpha[:, 0], want, valid)), rtol=1e-5)
    assert abs(mixed - plain) > 1e-3
    c.attention_loss.turn_far_share = 1.5
    with pytest.raises(errors.ConfigError, match="turn_far_share=1.5: expected a share in .0, 1., or -1"):
        losses.check_attention_loss(c)


def test_search_sharpness_sharpens_only_the_turn_heads_search_target():
    spec = _spec()
    c = paper.get_config()
    c.attention_loss.look_weight = 1.0
    c.attention_loss.search_weight = 0.5
    look_map = _planted_look(3)
    commands = jnp.array([2, 2, 3])  # follow lane twice, then left
    batch = {"look": look_map, "has_look": jnp.ones(3, bool), "command": commands}
    alpha = jax.nn.softmax(jax.random.normal(jax.random.key(5), (3, 4, 48)))
    outputs = {"attention_all": alpha, "attention": alpha[:, 0]}
    pooling = losses.look_pooling(spec.boxes_image, spec.image_hw)
    a = c.attention_loss

    def search(sharpness):
        target, valid = losses.look_target(
            look_map, batch["has_look"], pooling, sharpness, a.look_agent_share, a.search_far_share
        )
        return 0.5 * float(losses.search_loss(alpha, commands, target, valid))

    assert a.search_sharpness == -1  # the paper: the search target takes look_sharpness
    plain = losses.attention_terms(c, outputs, batch, spec)
    np.testing.assert_allclose(float(plain["search"]), search(a.look_sharpness), rtol=1e-5)
    c.attention_loss.search_sharpness = 2.0
    losses.check_attention_loss(c)
    wide = losses.attention_terms(c, outputs, batch, spec)
    np.testing.assert_allclose(float(wide["search"]), search(2.0), rtol=1e-5)
    assert abs(float(wide["search"]) - float(plain["search"])) > 1e-3
    np.testing.assert_allclose(float(wide["look"]), float(plain["look"]), rtol=1e-6)  # look unchanged
    c.attention_loss.search_sharpness = -2.0
    with pytest.raises(errors.ConfigError, match="search_sharpness=-2.0: expected a sharpness >= 0, or -1"):
        losses.check_attention_loss(c)


def test_look_agent_repeat_weighs_the_frames_that_show_the_road_user_on_the_route():
    spec = _spec()
    c = paper.get_config()
    c.attention_loss.look_weight = 1.0
    alpha = jax.nn.softmax(jax.random.normal(jax.random.key(0), (2, 4, 48)))
    outputs = {"attention_all": alpha, "attention": alpha[:, 0]}
    batch = {"look": _planted_look(), "has_look": jnp.ones(2, bool)}  # frame 1 alone shows the agent
    np.testing.assert_array_equal(np.asarray(losses.agent_frames(batch["look"])), [False, True])
    pooling = losses.look_pooling(spec.boxes_image, spec.image_hw)
    a = c.attention_loss
    target, valid = losses.look_target(
        batch["look"], batch["has_look"], pooling, a.look_sharpness, a.look_agent_share, a.look_far_share
    )
    kl = [float(losses.look_loss(alpha[i : i + 1, 0], target[i : i + 1], valid[i : i + 1])) for i in (0, 1)]
    assert kl[0] != pytest.approx(kl[1])
    for repeat in (1.0, 4.0):
        c.attention_loss.look_agent_repeat = repeat
        look = float(losses.attention_terms(c, outputs, batch, spec)["look"])
        np.testing.assert_allclose(look, (kl[0] + repeat * kl[1]) / (1 + repeat), rtol=1e-5)
    c.attention_loss.look_agent_repeat = 0.5
    with pytest.raises(errors.ConfigError, match="look_agent_repeat=0.5: expected a count >= 1"):
        losses.check_attention_loss(c)


def test_search_term_pulls_the_turn_heads_on_follow_lane_frames_only():
    spec = _spec()
    c = paper.get_config()
    c.attention_loss.search_weight = 2.0
    look, yes = _planted_look(), jnp.ones(2, bool)
    pooling = losses.look_pooling(spec.boxes_image, spec.image_hw)
    a = c.attention_loss
    target, valid = losses.look_target(look, yes, pooling, a.look_sharpness, a.look_agent_share, 0.5)
    logits = jax.random.normal(jax.random.key(1), (2, 4, 48))
    batch = {"look": look, "has_look": yes, "command": jnp.array([2, 3])}  # follow lane, then left

    def term(z):
        alpha = jax.nn.softmax(z)
        outputs = {"attention_all": alpha, "attention": alpha[:, 0]}
        return losses.attention_terms(c, outputs, batch, spec)["search"]

    alpha = jax.nn.softmax(logits)
    want = sum(float(losses.look_loss(alpha[:1, h], target[:1], valid[:1])) for h in (1, 2))
    np.testing.assert_allclose(float(term(logits)), 2.0 * want, rtol=1e-5)
    grad = np.asarray(jax.grad(term)(logits))
    assert grad[0, 1:3].any() and not grad[0, [0, 3]].any()  # the turn heads of the follow frame
    assert not grad[1].any()  # a turn frame: its turn head steers, the term leaves it alone
    # At the target the term and its gradient vanish.
    log_t = jnp.log(jnp.maximum(target[0], 1e-12))
    at = logits.at[0, 1].set(log_t).at[0, 2].set(log_t)
    assert float(term(at)) < 1e-5 and float(jnp.abs(jax.grad(term)(at)).max()) < 1e-5
    c.attention_loss.search_far_share = 1.5
    with pytest.raises(errors.ConfigError, match="search_far_share=1.5"):
        losses.check_attention_loss(c)


def test_a_look_loss_on_data_without_look_maps_is_one_clear_error(tmp_path):
    synthetic.write_dataset(tmp_path / "src", num_files=2, frames_per_file=12, seed=1)
    c = paper.get_config()
    c.batch_size = 4
    c.data.corl2017_dir = str(tmp_path / "src")
    c.data.data_dir = str(tmp_path / "tfds")
    c.attention_loss.look_weight = 0.1
    with pytest.raises(
        errors.ConfigError, match="look_weight=0.1: no training frame of .*src has a look map"
    ):
        input_pipeline.create_datasets(c)


def test_the_default_is_the_look_agent_straight_row_and_no_look_is_the_look_recipe_without_it():
    from experiments import default, look_agent_straight, look_attention, no_look

    assert default.get_config().to_dict() == look_agent_straight.get_config().to_dict()
    loss = default.get_config().attention_loss
    assert (loss.look_weight, loss.look_agent_repeat, loss.search_weight, loss.straight_ground_share) == (
        0.1, 8.0, 0.1, 0.3
    )
    base, plain = look_attention.get_config(), no_look.get_config()
    assert base.attention_loss.look_weight > 0 and plain.attention_loss.look_weight == 0
    base.attention_loss.look_weight = 0.0
    assert base.to_dict() == plain.to_dict()  # no_look differs by the look term alone


def test_look_agent_sharp_is_look_agent_dense_with_the_agent_share_and_the_entropy_band():
    from experiments import look_agent_dense, look_agent_sharp

    sharp, dense = look_agent_sharp.get_config(), look_agent_dense.get_config()
    assert dense.data.sim.traffic == "dense" and dense.attention_loss.look_agent_repeat == 8
    loss = sharp.attention_loss
    assert (loss.look_agent_share, loss.entropy_weight, loss.entropy_floor, loss.entropy_ceiling) == (
        0.8, 0.1, 0.7, 1.5
    )
    for field in ("look_agent_share", "entropy_weight", "entropy_floor", "entropy_ceiling"):
        sharp.attention_loss[field] = dense.attention_loss[field]
    assert sharp.to_dict() == dense.to_dict()


def test_look_agent_grid_is_look_agent_sharp_on_the_same_padded_tail():
    from experiments import look_agent_grid, look_agent_sharp

    grid, sharp = look_agent_grid.get_config(), look_agent_sharp.get_config()
    spec = models.spec_from_config(grid.model, measure_conv=False)
    assert spec.feature_hw == (8, 22) and spec.num_regions == 48
    assert models.spec_from_config(sharp.model, measure_conv=False).feature_hw == (4, 18)
    grid.model.tail_padding = sharp.model.tail_padding
    assert grid.to_dict() == sharp.to_dict()


def test_look_agent_search_is_look_agent_sharp_with_the_search_term():
    from experiments import look_agent_search, look_agent_sharp

    search, sharp = look_agent_search.get_config(), look_agent_sharp.get_config()
    assert sharp.attention_loss.search_weight == 0 and search.attention_loss.search_weight == 0.1
    search.attention_loss.search_weight = 0.0
    assert search.to_dict() == sharp.to_dict()


def test_look_data_no_attention_is_look_agent_search_without_attention():
    from experiments import look_agent_search, look_data_no_attention

    control, search = look_data_no_attention.get_config(), look_agent_search.get_config()
    assert control.model.variant == "no_attention"
    losses.check_attention_loss(control)  # no weights left for a variant without attention
    control.model.variant = search.model.variant
    for name in losses.SHAPING_WEIGHTS:
        control.attention_loss[name] = search.attention_loss[name]
    assert control.to_dict() == search.to_dict()


def test_look_agent_dense_grid_is_look_agent_dense_with_the_grid_and_the_search_term():
    from experiments import look_agent_dense, look_agent_dense_grid

    both, dense = look_agent_dense_grid.get_config(), look_agent_dense.get_config()
    assert both.model.tail_padding == "same" and both.attention_loss.search_weight == 0.1
    assert dense.attention_loss.entropy_weight == 0 == both.attention_loss.entropy_weight
    both.model.tail_padding = dense.model.tail_padding
    both.attention_loss.search_weight = dense.attention_loss.search_weight
    assert both.to_dict() == dense.to_dict()


def test_look_agent_straight_is_look_agent_dense_grid_with_the_ground_on_its_own_data():
    from experiments import look_agent_dense_grid, look_agent_straight

    straight, grid = look_agent_straight.get_config(), look_agent_dense_grid.get_config()
    assert straight.data.sim.look_ground and straight.attention_loss.straight_ground_share == 0.3
    assert straight.data.corl2017_dir != grid.data.corl2017_dir  # maps of two definitions never mix
    losses.check_attention_loss(straight)
    for field in ("corl2017_dir", "dataset_name"):
        straight.data[field] = grid.data[field]
    straight.data.sim.look_ground = False
    straight.attention_loss.straight_ground_share = 0.0
    assert straight.to_dict() == grid.to_dict()


def test_look_grid_no_attention_is_look_agent_dense_grid_without_attention():
    from experiments import look_agent_dense_grid, look_grid_no_attention

    control, grid = look_grid_no_attention.get_config(), look_agent_dense_grid.get_config()
    assert control.model.variant == "no_attention" and control.model.tail_padding == "same"
    assert not any(control.attention_loss[name] for name in losses.SHAPING_WEIGHTS)
    losses.check_attention_loss(control)
    control.model.variant = grid.model.variant
    for name in losses.SHAPING_WEIGHTS:
        control.attention_loss[name] = grid.attention_loss[name]
    assert control.to_dict() == grid.to_dict()
