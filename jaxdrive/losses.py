"""The steering loss, the braking model's control terms and the per-sample evaluation step,
shared by training and evaluation."""

import jax.numpy as jnp
import numpy as np

from jaxdrive import commands as commands_lib
from jaxdrive import errors, look_codes
from jaxdrive.models import roi

BATCH_KEYS = ("frames", "steer", "command")  # what the device needs of a batch
LOOK_KEYS = ("look", "has_look")  # and, where the batch has them, the look maps
# and the expert's pedals, the measured speed (km/h) and the expert's target speed (km/h)
CONTROL_KEYS = ("gas", "brake", "speed", "target_speed", "has_target_speed")
LOOK_PARTS = ("route_near", "route_far", "route_agent")  # the look map's codes a target is made of
LOOK_SHAPE = look_codes.SHAPE


def device_batch(batch):
    """The arrays of an input-pipeline batch that go to the device."""
    return {k: batch[k] for k in (*BATCH_KEYS, *LOOK_KEYS, *CONTROL_KEYS) if k in batch}


def steer_loss(outputs, steer):
    """MSE between the selected head's steer and the expert's: scalar."""
    return jnp.mean((outputs["steer"] - steer) ** 2)


def control_terms(config, outputs, batch, spec):
    """A braking model's terms of the loss: {name: weighted scalar}, empty for the paper's model.

    MSE of the command's throttle and brake against the expert's (gas, brake
    columns), scaled by config.control_loss.throttle_weight and brake_weight
    (or, for controls 'steer_target_speed', of its target speed against the
    expert's, in units of spec.speed_scale, over the frames that have one,
    scaled by target_speed_weight; a frame whose label is under slow_below_kmh
    while the measured speed is not, the expert braking, counts slow_repeat
    times in that mean, 1: as any frame), and of CILRS's speed branch against the
    measured speed in units of spec.speed_scale, scaled by speed_weight. The
    steer's term stays the paper's, weight 1.
    """
    if not spec.brakes:
        return {}
    cfg = config.control_loss
    scale = spec.speed_scale
    terms = {"speed": cfg.speed_weight * jnp.mean(((outputs["speed_pred"] - batch["speed"]) / scale) ** 2)}
    if spec.controls == "steer_target_speed":
        valid = batch["has_target_speed"].astype(jnp.float32)
        below = cfg.get("slow_below_kmh", 5.0)
        slow = (batch["target_speed"] < below) & (batch["speed"] >= below)  # km/h both
        valid = valid * (1.0 + (cfg.get("slow_repeat", 1.0) - 1.0) * slow)
        se = ((outputs["target_speed"] - batch["target_speed"]) / scale) ** 2
        terms["target_speed"] = (
            cfg.get("target_speed_weight", 1.0) * jnp.sum(se * valid) / jnp.maximum(valid.sum(), 1.0)
        )
    else:
        terms["throttle"] = cfg.throttle_weight * jnp.mean((outputs["throttle"] - batch["gas"]) ** 2)
        terms["brake"] = cfg.brake_weight * jnp.mean((outputs["brake"] - batch["brake"]) ** 2)
    return terms


def eval_step(predictor, params, batch):
    """Per-sample squared and absolute steering errors, and head indices: [B] each.

    A braking model adds the absolute errors of its throttle and brake (or its
    target speed, ae_target_speed in km/h) and of its speed branch (ae_speed in
    km/h).
    """
    spec = predictor.spec
    speed = batch["speed"] if spec.brakes else None
    out = predictor.predict(params, batch["frames"], batch["command"], speed=speed)
    err = out["steer"] - batch["steer"]
    result = {"se": err**2, "ae": jnp.abs(err), "head": commands_lib.command_to_head(batch["command"])}
    if spec.controls == "steer_throttle_brake":
        result["ae_throttle"] = jnp.abs(out["throttle"] - batch["gas"])
        result["ae_brake"] = jnp.abs(out["brake"] - batch["brake"])
    if spec.controls == "steer_target_speed":
        result["ae_target_speed"] = jnp.abs(out["target_speed"] - batch["target_speed"])
    if spec.brakes:
        result["ae_speed"] = jnp.abs(out["speed_pred"] - batch["speed"])
    return result


def entropy(alpha):
    """Per-row entropy of attention weights [..., R] in nats: [...]."""
    return -jnp.sum(alpha * jnp.log(jnp.maximum(alpha, 1e-12)), axis=-1)


def attention_balance(alpha):
    """Load balance (as mixture-of-experts routers use): log R - H(batch-mean alpha), per head, summed.

    alpha [B, heads, R]. Zero, with zero gradient, when each head's attention
    averaged over the batch is uniform; it forbids one favourite box for every
    frame and still lets each frame's attention be sharp.
    """
    mean = jnp.mean(alpha, axis=0)  # [heads, R]
    return jnp.sum(jnp.log(alpha.shape[-1]) - entropy(mean))


def entropy_hinge(alpha, floor, ceiling=None):
    """Mean over frames of max(0, floor - H)^2 + max(0, H - ceiling)^2, per head, summed.

    Zero while every frame's entropy H(alpha) stays in [floor, ceiling] nats
    (no ceiling: None): the floor keeps a head from collapsing onto one box,
    the ceiling from spreading over all of them.
    """
    h = entropy(alpha)
    penalty = jnp.maximum(0.0, floor - h) ** 2
    if ceiling is not None:
        penalty = penalty + jnp.maximum(0.0, h - ceiling) ** 2
    return jnp.sum(jnp.mean(penalty, axis=0))


def look_pooling(boxes_image, image_hw):
    """float32 [R, 22 * 50]: each box's mean over the look cells whose centres it holds."""
    cover = roi.box_coverage(boxes_image, LOOK_SHAPE, image_hw).astype(np.float32)
    cover = cover.reshape(len(cover), -1)
    return cover / np.maximum(cover.sum(-1, keepdims=True), 1.0)


def look_target(look, has_look, pooling, sharpness=2.0, agent_share=0.6, far_share=0.5):
    """The attention the look map asks for: (target [B, R], valid [B]).

    look uint8 [B, 22, 50] (jaxdrive.sim.look codes), pooling [R, 22 * 50]
    (`look_pooling`). Each part (the route near, the route far, the road user on
    the route) scores a box by the share of its cells on the part, raised to
    `sharpness` and normalised over the boxes. The parts are mixed in shares
    (1 - agent_share) (1 - far_share), (1 - agent_share) far_share and
    agent_share, renormalised over the parts in view. valid: the frame has a
    look map with some part in view.
    """
    flat = look.reshape(look.shape[0], -1)
    shares = [(1 - agent_share) * (1 - far_share), (1 - agent_share) * far_share, agent_share]
    masks = [flat == look_codes.CODES.index(name) for name in LOOK_PARTS]
    target, present = _mixed_parts(masks, shares, pooling, sharpness)
    return target, has_look & present


def _mixed_parts(masks, shares, pooling, sharpness):
    """Parts of a look target mixed: (target [B, R], some part in view [B]).

    Each part, cells masks[k] bool [B, 22 * 50], scores a box by the share of its
    cells on the part, raised to `sharpness` and normalised over the boxes; the
    parts are mixed in `shares`, renormalised over the parts in view.
    """
    parts, present = [], []
    for mask in masks:
        weight = (mask.astype(jnp.float32) @ jnp.asarray(pooling).T) ** sharpness  # [B, R]
        total = weight.sum(-1, keepdims=True)
        parts.append(weight / jnp.maximum(total, 1e-12))
        present.append(total[:, 0] > 0)
    mix = jnp.where(jnp.stack(present, -1), jnp.asarray(shares, jnp.float32), 0.0)  # [B, parts]
    mix = mix / jnp.maximum(mix.sum(-1, keepdims=True), 1e-12)
    return jnp.einsum("bk,kbr->br", mix, jnp.stack(parts)), mix.sum(-1) > 0


STRAIGHT = commands_lib.HEAD_NAMES.index("straight")


def ground_target(look, pooling, sharpness=2.0):
    """What the paper's straight head looks at (its claim (d)), from the look map's ground codes:
    (target [B, R], present [B]).

    Two parts, each scoring a box as `look_target`'s do: the sidewalk cells of the frame's
    right half, and the lane-marking cells; mixed equally over the parts in view. present:
    the frame's map shows either part (a map drawn without the ground shows none).
    """
    flat = look.reshape(look.shape[0], -1)
    right = np.zeros(LOOK_SHAPE, bool)
    right[:, LOOK_SHAPE[1] // 2 :] = True
    masks = [(flat == look_codes.SIDEWALK) & jnp.asarray(right.reshape(-1)), flat == look_codes.MARKING]
    return _mixed_parts(masks, [0.5, 0.5], pooling, sharpness)


def straight_look_target(target, valid, look, commands, pooling, sharpness, share):
    """The look target with `share` of it moved, on straight-command frames, onto
    `ground_target`: (target [B, R], valid [B]). Elsewhere, and where the frame shows no
    ground part, the target is unchanged; share 0 is `look_target`'s."""
    ground, present = ground_target(look, pooling, sharpness)
    straight = commands_lib.command_to_head(commands) == STRAIGHT
    own = jnp.where(valid, 1.0 - share, 0.0)[:, None]  # no route in view: the ground alone
    mixed = own * target + share * ground
    mixed = mixed / jnp.maximum(mixed.sum(-1, keepdims=True), 1e-12)
    use = (straight & present)[:, None]
    return jnp.where(use, mixed, target), valid | (straight & present)


def look_loss(alpha, target, valid, weight=None):
    """Weighted mean KL(target || alpha) over the valid frames, nats: alpha [B, R] is the command's head.

    weight [B] (None: 1 each) is each frame's weight in the mean.
    """
    kl = jnp.sum(target * (jnp.log(jnp.maximum(target, 1e-12)) - jnp.log(jnp.maximum(alpha, 1e-12))), -1)
    weight = jnp.where(valid, 1.0 if weight is None else weight, 0.0)
    return jnp.sum(weight * kl) / jnp.maximum(weight.sum(), 1e-12)


SEARCH_HEADS = (commands_lib.HEAD_NAMES.index("left"), commands_lib.HEAD_NAMES.index("right"))


def search_loss(alpha_all, commands, target, valid):
    """Sum over the turn heads (left, right) of the mean KL(target || alpha_h), nats, over the
    follow-lane frames with a valid target: alpha_all [B, heads, R], commands [B] codes.

    On those frames the turn heads steer nothing; the paper reads them (its claim (c)) as
    keeping to the road and widening their area until a turning point shows.
    """
    follow = (commands_lib.command_to_head(commands) == commands_lib.HEAD_NAMES.index("follow")) & valid
    return sum(look_loss(alpha_all[:, head], target, follow) for head in SEARCH_HEADS)


def agent_frames(look):
    """bool [B]: the frames whose look map [B, 22, 50] shows the road user on the route."""
    return (look == look_codes.ROUTE_AGENT).any((1, 2))


def attention_terms(config, outputs, batch=None, spec=None):
    """The optional attention terms of the loss: {name: weighted scalar}, empty for the paper.

    config.attention_loss.balance_weight scales `attention_balance`;
    entropy_weight the `entropy_hinge` between entropy_floor and
    entropy_ceiling (nats; a ceiling of 0 is none). Both read every head on
    every frame of the batch. look_weight scales `look_loss` on the command's
    head towards `look_target` (look_sharpness, look_agent_share, look_far_share) of the
    batch's look maps, boxes from `spec`: privileged labels, training only; on
    turn-command frames the far share is turn_far_share where that is >= 0
    (absent or -1: look_far_share). A
    frame that shows the road user on the route counts look_agent_repeat times
    in that loss's mean (1: as any frame); on straight-command frames,
    straight_ground_share of that target is `ground_target`'s (the right sidewalk
    and the lane markings). search_weight scales `search_loss`: on
    follow-lane frames, the turn heads towards the look target with search_far_share
    of the route's share on its far part and search_sharpness as its sharpness (absent or
    -1: look_sharpness; a lower one spreads the target wider, the paper's claim (c)).
    """
    terms = {}
    cfg = config.get("attention_loss")
    alpha = outputs["attention_all"]
    if cfg is None or alpha is None:
        return terms
    if any(cfg.get(name, 0.0) > 0 for name in ("look_weight", "search_weight")):
        pooling = look_pooling(spec.boxes_image, spec.image_hw)

    def target_with(far_share, sharpness=-1.0):  # this far-route share; sharpness -1: look_sharpness
        sharpness = cfg.look_sharpness if sharpness < 0 else sharpness
        return look_target(
            batch["look"], batch["has_look"], pooling, sharpness, cfg.look_agent_share, far_share
        )

    if cfg.get("look_weight", 0.0) > 0:
        target, valid = target_with(cfg.look_far_share)
        turn_far_share = cfg.get("turn_far_share", -1.0)
        if turn_far_share >= 0:  # the turn commands' frames: their own share on the far route
            turn_target, turn_valid = target_with(turn_far_share)
            turn = jnp.isin(commands_lib.command_to_head(batch["command"]), jnp.asarray(SEARCH_HEADS))
            target = jnp.where(turn[:, None], turn_target, target)
            valid = jnp.where(turn, turn_valid, valid)
        if cfg.get("straight_ground_share", 0.0) > 0:
            target, valid = straight_look_target(
                target, valid, batch["look"], batch["command"], pooling, cfg.look_sharpness,
                cfg.straight_ground_share,
            )  # fmt: skip
            valid &= batch["has_look"]
        weight = 1.0 + (cfg.get("look_agent_repeat", 1.0) - 1.0) * agent_frames(batch["look"])
        terms["look"] = cfg.look_weight * look_loss(outputs["attention"], target, valid, weight)
    if cfg.get("search_weight", 0.0) > 0:
        target, valid = target_with(cfg.search_far_share, cfg.get("search_sharpness", -1.0))
        terms["search"] = cfg.search_weight * search_loss(alpha, batch["command"], target, valid)
    if cfg.get("balance_weight", 0.0) > 0:
        terms["balance"] = cfg.balance_weight * attention_balance(alpha)
    if cfg.get("entropy_weight", 0.0) > 0:
        ceiling = cfg.get("entropy_ceiling", 0.0) or None
        terms["entropy_hinge"] = cfg.entropy_weight * entropy_hinge(alpha, cfg.entropy_floor, ceiling)
    return terms


def _check_not_negative(cfg, section, names):
    """A one-line ConfigError for the first of config.<section>.<names> below 0 (absent: 0)."""
    for name in names:
        value = float(cfg.get(name, 0.0))
        if not value >= 0:
            raise errors.ConfigError(f"config.{section}.{name}={value}: expected a value >= 0")


def check_control_loss(config):
    """Raises a one-line ConfigError for a bad config.control_loss value."""
    cfg = config.get("control_loss")
    if cfg is None:
        return
    weights = ("throttle_weight", "brake_weight", "speed_weight", "target_speed_weight", "slow_below_kmh")
    _check_not_negative(cfg, "control_loss", weights)
    slow_repeat = float(cfg.get("slow_repeat", 1.0))
    if not slow_repeat >= 1:
        raise errors.ConfigError(
            f"config.control_loss.slow_repeat={slow_repeat}: expected a count >= 1 "
            "(1: a frame of the expert slowing counts as any frame)"
        )


# The config.attention_loss weights of the terms that shape the attention (`attention_terms`).
SHAPING_WEIGHTS = ("balance_weight", "entropy_weight", "look_weight", "search_weight")


def check_attention_loss(config):
    """Raises a one-line ConfigError for a bad config.attention_loss value."""
    cfg = config.get("attention_loss")
    if cfg is None:
        return
    weights = ("balance_weight", "entropy_weight", "entropy_floor", "entropy_ceiling", "look_weight",
               "look_sharpness", "search_weight")  # fmt: skip
    _check_not_negative(cfg, "attention_loss", weights)
    floor, ceiling = float(cfg.get("entropy_floor", 0.0)), float(cfg.get("entropy_ceiling", 0.0))
    if cfg.get("entropy_weight", 0.0) > 0 and not (0 < floor <= 3.9 or ceiling > 0):
        raise errors.ConfigError(
            f"config.attention_loss.entropy_floor={floor}, entropy_ceiling={ceiling}: expected a floor in "
            "(0, 3.9] nats (log 48 = 3.87 is uniform) or a ceiling > 0 when entropy_weight > 0"
        )
    if ceiling and ceiling < floor:
        raise errors.ConfigError(
            f"config.attention_loss.entropy_ceiling={ceiling}: expected 0 (none) or at least "
            f"entropy_floor={floor}"
        )
    agent_repeat = float(cfg.get("look_agent_repeat", 1.0))
    if not agent_repeat >= 1:
        raise errors.ConfigError(
            f"config.attention_loss.look_agent_repeat={agent_repeat}: expected a count >= 1 "
            "(1: a frame with the road user on the route counts as any frame)"
        )
    for name in ("look_agent_share", "look_far_share", "search_far_share", "straight_ground_share"):
        share = float(cfg.get(name, 0.0))
        if not 0 <= share <= 1:
            raise errors.ConfigError(f"config.attention_loss.{name}={share}: expected a share in [0, 1]")
    search_sharpness = float(cfg.get("search_sharpness", -1.0))
    if not (search_sharpness == -1 or search_sharpness >= 0):
        raise errors.ConfigError(
            f"config.attention_loss.search_sharpness={search_sharpness}: expected a sharpness >= 0, "
            "or -1 (the search target takes look_sharpness)"
        )
    turn_far_share = float(cfg.get("turn_far_share", -1.0))
    if not (turn_far_share == -1 or 0 <= turn_far_share <= 1):
        raise errors.ConfigError(
            f"config.attention_loss.turn_far_share={turn_far_share}: expected a share in [0, 1], "
            "or -1 (the turn commands' frames take look_far_share)"
        )
    ground = float(cfg.get("straight_ground_share", 0.0))
    if ground > 0 and not cfg.get("look_weight", 0.0) > 0:
        raise errors.ConfigError(
            f"config.attention_loss.straight_ground_share={ground} shapes the look loss's target: "
            "expected look_weight > 0"
        )
    data = config.get("data", {})
    if ground > 0 and data.get("source") == "sim" and not data.get("sim", {}).get("look_ground", False):
        raise errors.ConfigError(
            f"config.attention_loss.straight_ground_share={ground} reads the look maps' sidewalk and "
            "lane-marking codes: expected config.data.sim.look_ground=True (and its own data folder)"
        )
    shaped = any(cfg.get(name, 0.0) for name in SHAPING_WEIGHTS)
    if shaped and config.model.variant == "no_attention":
        raise errors.ConfigError(
            "config.attention_loss: the 'no_attention' variant has no attention to shape; expected 0 weights"
        )
