"""What the attention shows, tested on simulator drives: the measures, the pointing game and claims (a)-(d).

Frames come from closed-loop drives of the pointing game's episodes
(`pointing.episodes`: corl2017 navigation_dynamic in both towns, all six
weathers), one every `pointing.EVERY` steps, driven by the expert or by the
model itself (`drive_frames`). Each frame carries the simulator's ground
truth: its class map, the route agent's pixels, and the next junction on the
route (`next_junction`: the centre of the passage the route takes through the
next intersection, its distance along the route and its position projected
into the frame).

The paper's claims (Section 5, on its Figure 5), each measured here with the
pass line docs/design.md states:
- (a) sides: the left head looks left and the right head right, on the frames
  of their own commands (centroid x below / above the frame's middle);
- (b) junctions: on approach frames (a turn or straight command, the junction
  in view 5 to 40 m ahead) the command's head follows the junction: the
  correlation of its centroid x with the junction's projected x;
- (c) search: on follow-lane frames with no junction within LOOKAHEAD m, the
  turn heads keep looking at the road (their mass on road boxes above chance)
  and spread wider than on their approach frames;
- (d) straight: on straight-command frames the straight head looks at both
  the right sidewalk and the lane markings (its mass on each above chance).
"""

import functools

import jax
import jax.numpy as jnp
import numpy as np

from jaxdrive import commands as commands_lib
from jaxdrive.evaluation import attention_measures as am
from jaxdrive.evaluation import pointing, suites
from jaxdrive.models import preprocess
from jaxdrive.sim import dynamics, env, expert, render
from jaxdrive.sim import route as route_lib
from jaxdrive.sim import scenarios as sim_scenarios
from jaxdrive.sim import town as town_lib

LOOKAHEAD = 60  # m (waypoints) of the route searched for the next junction
# Passage lengths along the route (m), by command: route.build's arcs and straight passage.
PASSAGE_LENGTH = {
    route_lib.LEFT: town_lib.LEFT_TURN_RADIUS * np.pi / 2,
    route_lib.RIGHT: town_lib.RIGHT_TURN_RADIUS * np.pi / 2,
    route_lib.STRAIGHT: 2 * town_lib.PASSAGE,
}
APPROACH_M = (5.0, 40.0)  # claim (b): junction distances along the route that count as an approach
# Claim (b)'s pass line: the centroid's x correlates with the junction's, and moves with it by at
# least this share of the junction's own movement (a near-uniform attention correlates, barely moving).
JUNCTION_R, JUNCTION_SLOPE = 0.5, 0.2
ROAD_BOX_SHARE = 0.5  # claim (c): a road box has at least this share of road or marking pixels
SIDEWALK_BOX_SHARE = 0.2  # claim (d): a sidewalk box, of sidewalk pixels, centred right of the middle
MARKING_BOX_SHARE = 0.05  # claim (d): a marking box, of lane-marking pixels
SIDES_MIN_FRAMES = 10


def next_junction(state):
    """The next intersection passage on the route: (ahead bool, distance m, xy [2], kind code).

    kind is the passage's command (3 left, 4 right, 5 straight); ahead is False
    when no passage's end lies within LOOKAHEAD m or its centre is behind the car.
    """
    route_xy, command, waypoints, _ = env.current_route(state)
    k = jnp.arange(LOOKAHEAD)
    index = jnp.minimum(state.route_index + k, waypoints - 1)
    turn = command[index] != route_lib.FOLLOW
    start = jnp.argmax(turn)
    after = (~turn) & (k > start)
    end = jnp.argmax(after) - 1  # the passage's last waypoint
    kind = command[index[jnp.maximum(end, 0)]]
    length = jnp.select([kind == code for code in PASSAGE_LENGTH], list(PASSAGE_LENGTH.values()), 0.0)
    middle = jnp.round(end - length / 2).astype(jnp.int32)
    ahead = turn.any() & after.any() & (middle > 0)
    return ahead, middle.astype(jnp.float32), route_xy[index[jnp.clip(middle, 0, LOOKAHEAD - 1)]], kind


def project(state, xy):
    """A ground point xy [2] (m) -> (x, y) in the 88 x 200 frame, in [0, 1] when in view, and in_view."""
    cam = render.camera_pose(state.position, state.heading)
    rel = xy - cam
    c, s = jnp.cos(state.heading), jnp.sin(state.heading)
    forward, left, up = rel[0] * c + rel[1] * s, -rel[0] * s + rel[1] * c, -render.CAMERA_UP
    cp, sp = np.cos(render.PITCH), np.sin(render.PITCH)
    depth = forward * cp - up * sp
    safe = jnp.where(depth > 1e-3, depth, 1e-3)
    u = render.IMAGE_W / 2 + render.FOCAL * (-left / safe)
    v = render.IMAGE_H / 2 + render.FOCAL * ((-forward * sp - up * cp) / safe)
    x = u / render.IMAGE_W
    y = (v - render.CROP_TOP) / (render.CROP_BOTTOM - render.CROP_TOP)
    in_view = (depth > 1e-3) & (x >= 0) & (x <= 1) & (y >= 0) & (y <= 1)
    return jnp.stack([x, y]), in_view


def _sample(state):
    """pointing's sample plus the junction's ground truth."""
    out = pointing.sample(state)
    ahead, distance, xy, kind = next_junction(state)
    frame_xy, in_view = project(state, xy)
    out.update(junction_ahead=ahead, junction_distance=distance, junction_xy=frame_xy,
               junction_in_view=ahead & in_view, junction_kind=kind)  # fmt: skip
    return out


def model_policy(apply_raw, image_hw):
    """The model as a one-state policy(params, state) -> (steer, target speed), at the cruise speed."""

    def policy(params, state):
        images = preprocess.frames_to_images(env.observe(state)[None], image_hw)
        steer = apply_raw(params, images, state.command[None])["steer"][0]
        return steer, jnp.asarray(dynamics.CRUISE_SPEED, jnp.float32)

    return policy


def _expert(params, state):
    del params
    return expert.policy(state)


@functools.partial(jax.jit, static_argnames=("policy", "samples", "every"))
def _drive(policy, params, scenarios, keys, samples, every):
    def episode(key, scenario):
        def body(state, _):
            state, _ = env.rollout(functools.partial(policy, params), state, every)
            return state, _sample(state)

        return jax.lax.scan(body, env.reset(key, scenario), None, length=samples)[1]

    return jax.vmap(episode)(keys, scenarios)


def drive_frames(num_frames, seed=0, policy=None, params=None):
    """About num_frames frames of drives of the pointing game's episodes, with their ground truth.

    policy: `model_policy(...)` to let the model drive (params its weights);
    None: the expert. Returns a dict of NumPy arrays (pointing.expert_frames'
    keys plus junction_*), frames of finished episodes dropped, and the episodes.
    """
    ids = pointing.episodes(min(num_frames, 2 * len(suites.WEATHERS)))
    samples = -(-num_frames // len(ids))
    scenarios = jax.tree.map(jnp.asarray, sim_scenarios.stack([suites.episode_scenario(e) for e in ids]))
    keys = jax.random.split(jax.random.key(seed), len(ids))
    out = jax.device_get(_drive(policy or _expert, params, scenarios, keys, samples, pointing.EVERY))
    out = {k: np.asarray(v).reshape(-1, *np.shape(v)[2:]) for k, v in out.items()}
    keep = ~out.pop("done")
    return {k: v[keep][:num_frames] for k, v in out.items()}, ids


def _box_share(cover, mask):
    """[N, R] share of each box's pixels in mask [N, H, W]."""
    inside = np.einsum("nhw,rhw->nr", mask.astype(np.float32), cover.astype(np.float32))
    return inside / cover.sum((1, 2))[None]


def _above_chance(alpha, box_mask):
    """The attention's mass on box_mask's boxes minus uniform attention's (their share), per frame."""
    return am.mean_ci(am.mass_on(alpha, box_mask) - box_mask.mean(-1))


def _passes_above(entry, line=0.0):
    """True when a mean_ci entry's 95% interval lies above `line` (False when unmeasured)."""
    if not entry or entry.get("mean") is None or entry.get("ci95") is None or not np.isfinite(entry["ci95"]):
        return False
    return entry["mean"] - entry["ci95"] > line


def claims(alpha_all, data, spec):
    """Claims (a)-(d) on drive frames: {claim: {measures..., "passes": bool}}.

    alpha_all [N, heads, R]: every head's attention on the frames of `data` (drive_frames).
    """
    centres = am.box_centres(spec.boxes_image, spec.image_hw)
    head = np.asarray([commands_lib.COMMAND_TO_HEAD[int(c)] for c in data["command"]])
    left, right, straight = (commands_lib.HEAD_NAMES.index(n) for n in ("left", "right", "straight"))
    cover = pointing.frame_boxes(spec)
    classes = data["classes"]
    out = {}

    sides = {}
    for name, h in (("left", left), ("right", right)):
        frames = head == h
        c, _ = am.centroid_and_spread(alpha_all[frames, h], centres) if frames.any() else (np.zeros((0, 2)), 0)
        sides[name] = {"frames": int(frames.sum()), "centroid_x": am.mean_ci(c[:, 0]), "centroid_y": am.mean_ci(c[:, 1])}
    lx, rx = sides["left"]["centroid_x"], sides["right"]["centroid_x"]
    passes_a = bool(
        min(sides["left"]["frames"], sides["right"]["frames"]) >= SIDES_MIN_FRAMES
        and lx["mean"] + lx["ci95"] < 0.5 < rx["mean"] - rx["ci95"]
    )
    right_lower = None
    if sides["left"]["frames"] and sides["right"]["frames"]:
        right_lower = sides["right"]["centroid_y"]["mean"] - sides["left"]["centroid_y"]["mean"]
    out["a_sides"] = {**sides, "right_minus_left_y": right_lower, "passes": passes_a}

    distance = data["junction_distance"]
    approach = (head > 0) & data["junction_in_view"] & (distance >= APPROACH_M[0]) & (distance <= APPROACH_M[1])
    rows = np.flatnonzero(approach)
    c, _ = am.centroid_and_spread(alpha_all[rows, head[rows]], centres) if len(rows) else (np.zeros((0, 2)), 0)
    corr_x = am.correlation(c[:, 0], data["junction_xy"][rows, 0])
    corr_y = am.correlation(c[:, 1], data["junction_xy"][rows, 1])
    slope = am.slope(c[:, 0], data["junction_xy"][rows, 0])
    out["b_junctions"] = {
        "frames": int(len(rows)),
        "centroid_x_vs_junction_x": corr_x,
        "slope_x": slope,
        "centroid_y_vs_junction_y": corr_y,
        "passes": bool(corr_x["r"] is not None and corr_x["r"] >= JUNCTION_R and slope >= JUNCTION_SLOPE),
    }

    road = (classes == render.CLASS_ROAD) | (classes == render.CLASS_LANE_MARKING)
    road_boxes = _box_share(cover, road) >= ROAD_BOX_SHARE
    search = (head == 0) & ~data["junction_ahead"]
    search_out, passes_c = {"frames": int(search.sum())}, bool(search.sum() >= SIDES_MIN_FRAMES)
    for name, h in (("left", left), ("right", right)):
        on_road = _above_chance(alpha_all[search, h], road_boxes[search])
        _, spread_search = am.centroid_and_spread(alpha_all[search, h], centres) if search.any() else (0, np.zeros(0))
        own = approach & (head == h)
        _, spread_own = am.centroid_and_spread(alpha_all[own, h], centres) if own.any() else (0, np.zeros(0))
        wider = None
        if len(spread_search) > 1 and len(spread_own) > 1:
            diff = spread_search.mean() - spread_own.mean()
            se = np.sqrt(spread_search.var(ddof=1) / len(spread_search) + spread_own.var(ddof=1) / len(spread_own))
            wider = {"mean": float(diff), "ci95": float(1.96 * se), "n": int(len(spread_own))}
        search_out[name] = {"road_mass_minus_chance": on_road, "spread_minus_approach": wider}
        passes_c &= _passes_above(on_road) and _passes_above(wider)
    out["c_search"] = {**search_out, "passes": bool(passes_c)}

    frames = head == straight
    right_half = centres[:, 0] > 0.5
    sidewalk = (_box_share(cover, classes == render.CLASS_SIDEWALK) >= SIDEWALK_BOX_SHARE) & right_half[None]
    marking = _box_share(cover, classes == render.CLASS_LANE_MARKING) >= MARKING_BOX_SHARE
    on_sidewalk = _above_chance(alpha_all[frames, straight], sidewalk[frames])
    on_marking = _above_chance(alpha_all[frames, straight], marking[frames])
    out["d_straight"] = {
        "frames": int(frames.sum()),
        "right_sidewalk_mass_minus_chance": on_sidewalk,
        "marking_mass_minus_chance": on_marking,
        "passes": bool(_passes_above(on_sidewalk) and _passes_above(on_marking)),
    }
    return out


def drive_report(alpha_all, data, spec):
    """Per head (on its own command's frames): the measures and both pointing games, plus the claims."""
    centres = am.box_centres(spec.boxes_image, spec.image_hw)
    head = np.asarray([commands_lib.COMMAND_TO_HEAD[int(c)] for c in data["command"]])
    cover = pointing.frame_boxes(spec)
    masks = pointing.targets(data["classes"], data["agent_classes"])
    hits = {
        "road_ahead": pointing.box_hits(cover, masks["road_ahead"], min_box_share=pointing.ROAD_BOX_SHARE),
        "route_agent": pointing.box_hits(
            cover, masks["route_agent"], pointing.AGENT_BOX_SHARE, pointing.AGENT_TARGET_SHARE
        ),
    }
    valid = {t: m.sum((1, 2)) >= pointing.MIN_TARGET_PIXELS for t, m in masks.items()}
    heads = {}
    for h, name in enumerate(commands_lib.HEAD_NAMES):
        own = head == h
        alpha = alpha_all[own, h]
        entry = am.head_summary(alpha, centres)
        top = am.top_boxes(alpha) if len(alpha) else np.zeros(0, int)
        for target in pointing.TARGETS:
            entry[f"pointing_{target}"] = am.pointing(top, hits[target][own], valid[target][own])
        heads[name] = entry
    return {"frames": int(len(head)), "heads": heads, "claims": claims(alpha_all, data, spec)}


def held_out_report(alpha_all, commands, spec):
    """Per head, on the held-out frames of its own command: the scene-free measures."""
    centres = am.box_centres(spec.boxes_image, spec.image_hw)
    head = np.asarray([commands_lib.COMMAND_TO_HEAD[int(c)] for c in commands])
    return {
        "frames": int(len(head)),
        "heads": {n: am.head_summary(alpha_all[head == h, h], centres) for h, n in enumerate(commands_lib.HEAD_NAMES)},
    }


def attention_all(apply_fn, params, frames, chunk=64):
    """Every head's attention [N, heads, R] on uint8 frames [N, 88, 200, 3]."""
    spec = apply_fn.spec
    run = jax.jit(
        lambda p, f: apply_fn.raw(
            p, preprocess.frames_to_images(f, spec.image_hw), jnp.full(f.shape[:1], commands_lib.HEAD_TO_COMMAND[0])
        )["attention_all"]
    )
    out = [np.asarray(run(params, frames[i : i + chunk])) for i in range(0, len(frames), chunk)]
    return np.concatenate(out) if out else np.zeros((0, commands_lib.NUM_HEADS, spec.num_regions))


def evaluate(config, apply_fn, params, workdir, frames=300, held_out=512, seed=0, own_drives=True):
    """The attention's measures on held-out frames, the expert's drives and the model's own drives: a JSON dict."""
    from jaxdrive.evaluation import faithfulness

    spec = apply_fn.spec
    report = {"seed": seed}
    if held_out:
        f, _, commands = faithfulness.validation_frames(config, workdir, held_out)
        report["held_out"] = held_out_report(attention_all(apply_fn, params, f), commands, spec)
    drivers = [("expert_drives", None)]
    if own_drives:
        drivers.append(("own_drives", model_policy(apply_fn.raw, spec.image_hw)))
    for name, policy in drivers:
        data, ids = drive_frames(frames, seed, policy, params)
        report[name] = drive_report(attention_all(apply_fn, params, data["frame"]), data, spec)
        report[name]["episodes"] = [list(e) for e in ids]
    return report


def main(argv):
    import json
    from pathlib import Path

    from absl import flags

    from jaxdrive.evaluation import restore

    del argv
    f = flags.FLAGS
    config, apply_fn, params, step = restore.load_model(f.workdir, f.checkpoint)
    report = {"step": step, **evaluate(config, apply_fn, params, f.workdir, f.frames, f.held_out, f.seed, f.own_drives)}
    out = Path(f.out or Path(f.workdir) / "eval" / "attention.json")
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(report, indent=1))
    print(f"step {step}: wrote {out}")


if __name__ == "__main__":
    from absl import flags

    from jaxdrive import errors

    flags.DEFINE_string("workdir", None, "Training work directory.", required=True)
    flags.DEFINE_integer("checkpoint", None, "Step (default: the latest).")
    flags.DEFINE_integer("frames", 300, "Frames of each kind of drive.")
    flags.DEFINE_integer("held_out", 512, "Validation frames (0 skips them).")
    flags.DEFINE_integer("seed", 0, "Seed of the drives' traffic.")
    flags.DEFINE_bool("own_drives", True, "Also measure on the model's own closed-loop drives.")
    flags.DEFINE_string("out", None, "Output JSON (default: WORKDIR/eval/attention.json).")
    errors.run(main)
