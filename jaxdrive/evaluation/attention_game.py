"""What the attention shows, tested on simulator drives: the measures, the pointing game and claims (a)-(d).

Frames come from closed-loop drives of the pointing game's episodes
(`pointing.episodes`: corl2017 navigation_dynamic in both towns, all six
weathers), one every `pointing.EVERY` steps, driven by the expert or by the
model itself (`pointing.game_frames` with `model_policy`). Each frame
carries the simulator's ground truth: its class map, the route agent's
pixels, and the next junction on the route (`pointing.junction_truth`: the
centre of the passage the route takes through the next intersection, its
distance along the route and its position projected into the frame).

The paper's claims (Section 5, on its Figure 5), each measured here with the
pass line docs/design.md states:
- (a) sides: the left head looks left and the right head right, on the frames
  of their own commands (centroid x below / above the frame's middle);
- (b) junctions: on approach frames (a turn or straight command, the junction
  in view 5 to 40 m ahead) the command's head follows the junction: the
  correlation of its centroid x with the junction's projected x;
- (c) search: on follow-lane frames with no junction within
  pointing.JUNCTION_LOOKAHEAD m, the
  turn heads keep looking at the road (their mass on road boxes above chance)
  and spread wider than on their approach frames;
- (d) straight: on straight-command frames the straight head looks at both
  the right sidewalk and the lane markings (its mass on each above chance).
"""

import jax
import jax.numpy as jnp
import numpy as np

from jaxdrive import commands as commands_lib
from jaxdrive import losses, sim_data
from jaxdrive.evaluation import attention_measures as am
from jaxdrive.evaluation import closed_loop, frame_stats, pointing
from jaxdrive.models import driving_model
from jaxdrive.sim import dynamics, env, render

APPROACH_M = (5.0, 40.0)  # claim (b): junction distances along the route that count as an approach
# Claim (b)'s pass line: the centroid's x correlates with the junction's, and moves with it by at
# least this share of the junction's own movement (a near-uniform attention correlates, barely moving).
JUNCTION_R, JUNCTION_SLOPE = 0.5, 0.2
ROAD_BOX_SHARE = 0.5  # claim (c): a road box has at least this share of road or marking pixels
SIDEWALK_BOX_SHARE = 0.2  # claim (d): a sidewalk box, of sidewalk pixels, centred right of the middle
MARKING_BOX_SHARE = 0.05  # claim (d): a marking box, of lane-marking pixels
SIDES_MIN_FRAMES = 10


def model_policy(predictor):
    """The model as a one-state policy(params, state) -> (steer, target speed or Pedal), as it drives
    the closed loop (`closed_loop.model_drive`)."""

    def policy(params, state):
        inputs = sim_data.model_inputs(predictor, state.speed[None])
        out = predictor.predict(params, env.observe(state)[None], state.command[None], **inputs)
        drive = closed_loop.model_drive(predictor, out, state.scenario.cruise_speed[None])
        return out["steer"][0], jax.tree.map(lambda x: x[0], drive)

    return policy


def _own_heads(commands):
    """[N] head index of each frame's command code (the codes of drives and datasets are valid)."""
    return np.asarray(commands_lib.command_to_head(np.asarray(commands)))


def _above_chance(alpha, box_mask):
    """The attention's mass on box_mask's boxes minus uniform attention's (their share), per frame."""
    return am.mean_ci(am.mass_on(alpha, box_mask) - box_mask.mean(-1))


def _passes_above(entry, line=0.0):
    """True when a mean_ci entry's 95% interval lies above `line` (False when unmeasured)."""
    if not entry or entry.get("mean") is None or entry.get("ci95") is None or not np.isfinite(entry["ci95"]):
        return False
    return entry["mean"] - entry["ci95"] > line


LEFT, RIGHT, STRAIGHT = (commands_lib.HEAD_NAMES.index(n) for n in ("left", "right", "straight"))


def _centroids(alpha, centres):
    """(centroid [N, 2], spread [N]) of alpha [N, R]; empty arrays for no frames."""
    if len(alpha) == 0:
        return np.zeros((0, 2)), np.zeros(0)
    return am.centroid_and_spread(alpha, centres)


def claims(alpha_all, data, spec):
    """Claims (a)-(d) on drive frames: {claim: {measures..., "passes": bool}}.

    alpha_all [N, heads, R]: every head's attention on the frames of `data` (`pointing.game_frames`).
    """
    centres = am.box_centres(spec.boxes_image, spec.image_hw)
    head = _own_heads(data["command"])
    distance = data["junction_distance"]
    near = (distance >= APPROACH_M[0]) & (distance <= APPROACH_M[1])
    approach = (head > 0) & data["junction_in_view"] & near
    cover = pointing.frame_boxes(spec)
    return {
        "a_sides": _sides(alpha_all, head, centres),
        "b_junctions": _junctions(alpha_all, head, centres, approach, data["junction_xy"]),
        "c_search": _search(alpha_all, head, centres, approach, data, cover),
        "d_straight": _straight(alpha_all, head, centres, data["classes"], cover),
    }


def _sides(alpha_all, head, centres):
    """(a): the left head's centroid x on left-command frames below 0.5, the right head's above."""
    sides = {}
    for name, h in (("left", LEFT), ("right", RIGHT)):
        c, _ = _centroids(alpha_all[head == h, h], centres)
        sides[name] = {"frames": len(c), "centroid_x": am.mean_ci(c[:, 0]), "centroid_y": am.mean_ci(c[:, 1])}
    left, right = sides["left"], sides["right"]
    enough = min(left["frames"], right["frames"]) >= SIDES_MIN_FRAMES
    lx, rx = left["centroid_x"], right["centroid_x"]
    passes = bool(enough and lx["mean"] + lx["ci95"] < 0.5 < rx["mean"] - rx["ci95"])
    lower = None
    if left["frames"] and right["frames"]:
        lower = right["centroid_y"]["mean"] - left["centroid_y"]["mean"]
    return {**sides, "right_minus_left_y": lower, "passes": passes}


def _junctions(alpha_all, head, centres, approach, junction_xy):
    """(b): on approach frames the command head's centroid x follows the junction's projected x."""
    rows = np.flatnonzero(approach)
    c, _ = _centroids(alpha_all[rows, head[rows]], centres)
    corr_x = am.correlation(c[:, 0], junction_xy[rows, 0])
    slope = am.slope(c[:, 0], junction_xy[rows, 0])
    return {
        "frames": int(len(rows)),
        "centroid_x_vs_junction_x": corr_x,
        "slope_x": slope,
        "centroid_y_vs_junction_y": am.correlation(c[:, 1], junction_xy[rows, 1]),
        "passes": bool(corr_x["r"] is not None and corr_x["r"] >= JUNCTION_R and slope >= JUNCTION_SLOPE),
    }


def _difference(a, b):
    """mean(a) - mean(b) of two independent samples, with 1.96 standard errors (None below 2 each)."""
    if len(a) < 2 or len(b) < 2:
        return None
    se = np.sqrt(a.var(ddof=1) / len(a) + b.var(ddof=1) / len(b))
    return {"mean": float(a.mean() - b.mean()), "ci95": float(1.96 * se), "n": int(len(b))}


def _search(alpha_all, head, centres, approach, data, cover):
    """(c): with no junction ahead, the turn heads keep to the road and spread wider than on approach."""
    classes = data["classes"]
    road = (classes == render.CLASS_ROAD) | (classes == render.CLASS_LANE_MARKING)
    road_boxes = pointing.box_hits(cover, road, min_box_share=ROAD_BOX_SHARE)
    search = (head == 0) & ~data["junction_ahead"]
    out, passes = {"frames": int(search.sum())}, bool(search.sum() >= SIDES_MIN_FRAMES)
    for name, h in (("left", LEFT), ("right", RIGHT)):
        on_road = _above_chance(alpha_all[search, h], road_boxes[search])
        _, spread_search = _centroids(alpha_all[search, h], centres)
        _, spread_own = _centroids(alpha_all[approach & (head == h), h], centres)
        wider = _difference(spread_search, spread_own)
        out[name] = {"road_mass_minus_chance": on_road, "spread_minus_approach": wider}
        passes &= _passes_above(on_road) and _passes_above(wider)
    return {**out, "passes": bool(passes)}


def _straight(alpha_all, head, centres, classes, cover):
    """(d): the straight head's mass on the right sidewalk and on the lane markings, each above chance."""
    frames = head == STRAIGHT
    right_half = centres[:, 0] > 0.5
    sidewalk = pointing.box_hits(cover, classes == render.CLASS_SIDEWALK, min_box_share=SIDEWALK_BOX_SHARE)
    sidewalk &= right_half[None]
    marking = pointing.box_hits(cover, classes == render.CLASS_LANE_MARKING, min_box_share=MARKING_BOX_SHARE)
    on_sidewalk = _above_chance(alpha_all[frames, STRAIGHT], sidewalk[frames])
    on_marking = _above_chance(alpha_all[frames, STRAIGHT], marking[frames])
    return {
        "frames": int(frames.sum()),
        "right_sidewalk_mass_minus_chance": on_sidewalk,
        "marking_mass_minus_chance": on_marking,
        "passes": bool(_passes_above(on_sidewalk) and _passes_above(on_marking)),
    }


def drive_report(alpha_all, data, spec):
    """Per head (on its own command's frames): the measures and both pointing games, plus the claims."""
    centres = am.box_centres(spec.boxes_image, spec.image_hw)
    head = _own_heads(data["command"])
    cover = pointing.frame_boxes(spec)
    masks = pointing.targets(data["classes"], data["agent_classes"])
    hits = {
        "road_ahead": pointing.box_hits(cover, masks["road_ahead"], min_box_share=pointing.ROAD_BOX_SHARE),
        "route_agent": pointing.box_hits(
            cover, masks["route_agent"], pointing.AGENT_BOX_SHARE, pointing.AGENT_TARGET_SHARE
        ),
    }
    valid = {t: m.sum((1, 2)) >= pointing.MIN_TARGET_PIXELS for t, m in masks.items()}
    agent_share = _agent_shares(masks["route_agent"], cover)
    heads = {}
    for h, name in enumerate(commands_lib.HEAD_NAMES):
        own = head == h
        alpha = alpha_all[own, h]
        entry = am.head_summary(alpha, centres)
        top = am.top_boxes(alpha) if len(alpha) else np.zeros(0, int)
        for target in pointing.TARGETS:
            entry[f"pointing_{target}"] = am.pointing(top, hits[target][own], valid[target][own])
        entry["route_agent_mass"] = route_agent_mass(alpha, agent_share[own], valid["route_agent"][own])
        heads[name] = entry
    return {"frames": int(len(head)), "heads": heads, "claims": claims(alpha_all, data, spec)}


# A frame where a braking model's target speed is under this share of the cruise
# speed (or its brake is past sim_data.BRAKE_DEADBAND) is one where it slows down.
SLOW_SHARE = 0.5
# The pass line of a mass on the road user (`braking_report`, `route_agent_mass`): at least this
# many times chance, and above the best constant box.
MASS_RATIO = 3.0


def braking_frames(predictor, params, data, chunk=64):
    """bool [N]: the drive frames `data` where a braking model slows down, reading each frame's
    command and measured speed: its brake past the deadband, or its target speed under
    SLOW_SHARE of the drive's cruise speed (data["cruise_speed"], m/s)."""

    @jax.jit
    def run(p, frames, commands, speed, cruise):
        drive = sim_data.model_drive(predictor, predictor.predict(p, frames, commands, speed=speed))
        if isinstance(drive, dynamics.Pedal):  # its brake, 0 under the deadband
            return {"slows": drive.brake > 0}
        return {"slows": drive < SLOW_SHARE * cruise}  # m/s

    arrays = (
        np.asarray(data["frame"]),
        np.asarray(data["command"]),
        np.asarray(data["speed"], np.float32),
        np.asarray(data["cruise_speed"], np.float32),
    )
    if len(arrays[0]) == 0:
        return np.zeros(0, bool)
    return frame_stats.in_chunks(run, params, arrays, chunk)["slows"]


def _agent_mass(alpha, share):
    mass, chance = (alpha * share).sum(-1), share.mean(-1)
    best = int(share.mean(0).argmax())
    return {
        "frames": int(len(share)),
        "mass": am.mean_ci(mass),
        "chance": am.mean_ci(chance),
        "best_constant_box": best,
        "best_constant": am.mean_ci(share[:, best]),
        "times_chance": float(mass.mean() / max(chance.mean(), 1e-12)),
    }


def _agent_shares(agent, cover):
    """float [N, R]: the share of each box's pixels (cover, bool [R, H, W]) that are the agent's
    (agent, bool [N, H, W])."""
    box_pixels = np.asarray(cover, np.float32)
    return np.einsum("nhw,rhw->nr", np.asarray(agent, np.float32), box_pixels) / box_pixels.sum((1, 2))[None]


def _mass_passes(entry):
    """`_agent_mass`'s entry passes: its mass at least MASS_RATIO times chance and above the best box."""
    mass = entry["mass"]["mean"]
    return bool(mass >= MASS_RATIO * entry["chance"]["mean"] and mass > entry["best_constant"]["mean"])


def route_agent_mass(alpha, share, valid):
    """The attention's mass on the route agent's pixels, a stricter measure than its pointing game.

    alpha [N, R]; share [N, R] the fraction of each box's pixels that are the
    route agent's; valid bool [N], the frames that show it. Each box's weight
    spreads evenly over its pixels, so a big box that holds the agent gets
    little of it: the measure rewards attention on boxes the agent fills.
    Chance is uniform attention's, the best constant box the one box with the
    highest mean share on the same frames; it passes at MASS_RATIO times
    chance or more and above the best constant box (`_mass_passes`).
    """
    valid = np.asarray(valid, bool)
    if not valid.any():
        return {"frames": 0}
    entry = _agent_mass(np.asarray(alpha, np.float64)[valid], np.asarray(share, np.float64)[valid])
    entry["passes"] = _mass_passes(entry)
    return entry


def braking_report(alpha_all, data, spec, slows):
    """Where the attention lies when a braking model slows down for the road user on its route.

    The frames: those where the model slows (`braking_frames`) and the road user
    on the route is in view (`pointing.targets`' route_agent, at least
    MIN_TARGET_PIXELS pixels), each read by its own command's head. A box's
    share is the fraction of its pixels that are that road user's; the mass is
    sum_r alpha_r share_r, the share of the attention on the road user's pixels
    when each box's weight spreads evenly over its pixels. Chance is uniform
    attention's (the mean share), the best constant box the one box whose
    share is highest over the same frames. The frames with the road user in
    view where the model does not slow are measured beside them.
    """
    agent = pointing.targets(data["classes"], data["agent_classes"])["route_agent"]
    valid = agent.sum((1, 2)) >= pointing.MIN_TARGET_PIXELS
    slows = np.asarray(slows, bool)
    cover = pointing.frame_boxes(spec)
    head = _own_heads(data["command"])
    report = {
        "slowing_frames": int(slows.sum()),
        "route_agent_frames": int(valid.sum()),
        "pass_times_chance": MASS_RATIO,
    }
    for name, keep in (("slowing", slows & valid), ("not_slowing", ~slows & valid)):
        if not keep.any():
            report[name] = {"frames": 0}
            continue
        share = _agent_shares(agent[keep], cover)
        report[name] = _agent_mass(np.asarray(alpha_all, np.float64)[keep, head[keep]], share)
    s = report["slowing"]
    report["passes"] = bool(s["frames"] > 0 and _mass_passes(s))
    return report


def look_target_report(data, spec, cfg):
    """The look loss's target (`losses.look_target`, config.attention_loss `cfg`) scored as if it
    were every head's attention, on drive frames `data`: what a model that learnt it exactly would
    score, the ceiling of the look lever on these frames."""
    pooling = losses.look_pooling(spec.boxes_image, spec.image_hw)
    look = jnp.asarray(data["look"])
    target, valid = losses.look_target(
        look, jnp.ones(len(look), bool), pooling, cfg.look_sharpness, cfg.look_agent_share,
        cfg.look_far_share,
    )  # fmt: skip
    heads = [target] * commands_lib.NUM_HEADS
    if cfg.get("straight_ground_share", 0.0) > 0:  # the straight head's own target
        straight = jnp.full(len(look), commands_lib.HEAD_TO_COMMAND[losses.STRAIGHT])
        heads[losses.STRAIGHT], _ = losses.straight_look_target(
            target, valid, look, straight, pooling, cfg.look_sharpness, cfg.straight_ground_share
        )
    alpha = np.stack([np.asarray(t, np.float64) for t in heads], 1) + 1e-9  # no target: uniform
    return drive_report(alpha / alpha.sum(-1, keepdims=True), data, spec)


def held_out_report(alpha_all, commands, spec):
    """Per head, on the held-out frames of its own command: the scene-free measures."""
    centres = am.box_centres(spec.boxes_image, spec.image_hw)
    head = _own_heads(commands)
    return {
        "frames": int(len(head)),
        "heads": {
            n: am.head_summary(alpha_all[head == h, h], centres)
            for h, n in enumerate(commands_lib.HEAD_NAMES)
        },
    }


def attention_all(predictor, params, frames, chunk=64):
    """Every head's attention [N, heads, R] on uint8 frames [N, 88, 200, 3]."""

    if len(frames) == 0:
        return np.zeros((0, commands_lib.NUM_HEADS, predictor.spec.num_regions))

    @jax.jit
    def run(p, f):
        commands = jnp.full(f.shape[:1], commands_lib.HEAD_TO_COMMAND[0])
        speed = driving_model.explain_speed(predictor.spec, f.shape[0])
        return {"alpha": predictor.predict(p, f, commands, speed=speed)["attention_all"]}

    return frame_stats.in_chunks(run, params, (np.asarray(frames),), chunk)["alpha"]


def evaluate(
    predictor, params, held_out=None, expert_drives=None, own_drives=True, frames=pointing.FRAMES, seed=0,
    look=None,
):  # fmt: skip
    """The attention's measures, per head: a JSON dict with held_out, expert_drives and own_drives.

    held_out: (frames, commands) of validation frames, or None; expert_drives:
    `pointing.game_frames`'s result when the caller drove them already (else
    driven here, about `frames` of them; 0 and none given: no drives, only
    held_out); own_drives: also let the model drive the same episodes.
    look: the run's config.attention_loss when it trained with the look loss:
    its target's own measures on the expert's drives go in "look_target".
    A braking model's drives add "braking" (`braking_report`).
    """
    spec = predictor.spec
    report = {"seed": seed}
    if held_out is not None:
        report["held_out"] = held_out_report(attention_all(predictor, params, held_out[0]), held_out[1], spec)
    drives = {}
    if expert_drives is not None or frames > 0:
        drives["expert_drives"] = expert_drives or pointing.game_frames(frames, seed)
        if own_drives:
            drives["own_drives"] = pointing.game_frames(frames, seed, model_policy(predictor), params)
    for name, (data, ids) in drives.items():
        alpha = attention_all(predictor, params, data["frame"])
        report[name] = drive_report(alpha, data, spec)
        report[name]["episodes"] = [list(e) for e in ids]
        if spec.brakes:
            slows = braking_frames(predictor, params, data)
            report[name]["braking"] = braking_report(alpha, data, spec, slows)
    if look is not None and drives:
        report["look_target"] = look_target_report(drives["expert_drives"][0], spec, look)
    return report
