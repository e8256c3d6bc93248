"""The pointing game: does an explanation's top box cover what the simulator says matters?

Ground truth comes from the simulator's class maps (`env.observe_classes`,
pixel for pixel the frame `env.observe` renders) on frames of the expert's
closed-loop drives (`expert_frames`: corl2017 navigation_dynamic episodes in
both towns and all six weathers, one frame every EVERY steps). Two targets:

- road_ahead: the road (road or lane-marking pixels) in the corridor ahead,
  the pixels whose ray meets the ground at most AHEAD_DISTANCE m ahead of the
  camera and at most AHEAD_HALF_WIDTH m (half a lane) left or right of the
  car's axis: the lower middle of the frame, a trapezoid narrowing to the
  horizon (`ahead_mask`). A box hits it when at least ROAD_BOX_SHARE of the
  box's pixels are road ahead.
- route_agent: the nearest vehicle or pedestrian on the route, the first
  one along the next ROUTE_AHEAD m of the car's current route within
  ON_ROUTE m (half a lane) of the lane centre (`look.route_agent`); its pixels are
  those where the frame rendered with it as the only road user shows it and
  the real frame shows a road user too (so buildings in front hide it; a
  second road user of the same class in front of it would be counted as it).
  A box hits it when at least AGENT_TARGET_SHARE of the agent's pixels lie in
  the box, or at least AGENT_BOX_SHARE of the box's pixels are the agent.

A frame counts for a target when the target has at least MIN_TARGET_PIXELS
pixels. Methods, each under the frame's own command (the state's): attention
(the most attended box), each saliency baseline pooled into the boxes
(`saliency.box_scores`), ties broken at random; `random` is the
chance level, the expected hit of a uniformly drawn box (the share of the
boxes that hit, per frame). Boxes are the model's (`spec.boxes_image`),
scaled from its input size to the 88 x 200 frame.
"""

import functools
import math
import time

import jax
import jax.numpy as jnp
import numpy as np

from jaxdrive import commands as commands_lib
from jaxdrive.evaluation import frame_stats, saliency, suites
from jaxdrive.models import driving_model, roi
from jaxdrive.sim import env, expert, look, render
from jaxdrive.sim import route as route_lib
from jaxdrive.sim import scenarios as sim_scenarios
from jaxdrive.sim import town as town_lib

FRAMES = 300  # default number of frames of the pointing game
EVERY = 10  # steps (1 s) between the frames of a drive, the first after EVERY steps
TASK = "navigation_dynamic"  # the corl2017 task with traffic, and turns
AHEAD_DISTANCE = 20.0  # m ahead of the camera
AHEAD_HALF_WIDTH = town_lib.LANE_WIDTH / 2  # m either side of the car's axis
ROUTE_AHEAD, ON_ROUTE = look.ROUTE_AHEAD, look.ON_ROUTE  # the route agent's search (`look.route_agent`)
MIN_TARGET_PIXELS = 10
ROAD_BOX_SHARE = 0.5
AGENT_TARGET_SHARE, AGENT_BOX_SHARE = 0.5, 0.25
TARGETS = ("road_ahead", "route_agent")
METHODS = ("attention", *saliency.BASELINES, "random")
GROUPS = (*commands_lib.HEAD_NAMES, "all")


@functools.cache
def ahead_mask():
    """bool [88, 200]: pixels whose ray meets the ground in the corridor ahead (module docstring)."""
    forward, left, up = np.moveaxis(render.camera_rays().astype(np.float64), -1, 0)
    t = np.where(up < 0, render.CAMERA_UP / np.maximum(-up, 1e-9), np.inf)
    return (up < 0) & (t * forward <= AHEAD_DISTANCE) & (np.abs(t * left) <= AHEAD_HALF_WIDTH)


# The next junction (claims (b) and (c) of `attention_game`): the first intersection passage whose
# end lies within JUNCTION_LOOKAHEAD m of the route ahead; its centre is the waypoint half the
# passage's length (`route.PASSAGE_LENGTH`) before that end.
JUNCTION_LOOKAHEAD = 60


def next_junction(state):
    """The next intersection passage on the route: (ahead bool, distance m, xy [2], kind code).

    kind is the passage's command (3 left, 4 right, 5 straight); ahead is False
    when no passage ends within JUNCTION_LOOKAHEAD m or its centre is behind the car.
    """
    route_xy, command, waypoints, _ = env.current_route(state)
    k = jnp.arange(JUNCTION_LOOKAHEAD)
    index = jnp.minimum(state.route_index + k, waypoints - 1)
    turn = command[index] != route_lib.FOLLOW
    start = jnp.argmax(turn)
    after = (~turn) & (k > start)
    end = jnp.argmax(after) - 1  # the passage's last waypoint
    kind = command[index[jnp.maximum(end, 0)]]
    lengths = {route_lib.TURN_COMMAND[k]: v for k, v in route_lib.PASSAGE_LENGTH.items()}
    length = jnp.select([kind == code for code in lengths], list(lengths.values()), 0.0)
    middle = jnp.round(end - length / 2).astype(jnp.int32)
    ahead = turn.any() & after.any() & (middle > 0)
    centre = route_xy[index[jnp.clip(middle, 0, JUNCTION_LOOKAHEAD - 1)]]
    return ahead, middle.astype(jnp.float32), centre, kind


def project(state, xy):
    """A ground point xy [2] (m) -> ((x, y) in the 88 x 200 frame, in [0, 1] when in view; in_view).

    x to the right and y down, in frame widths and heights (`look.project`).
    """
    frame_xy, depth = look.project(look.camera_frame(state, jnp.append(xy, 0.0)))
    x, y = frame_xy[0], frame_xy[1]
    in_view = (depth > 1e-3) & (x >= 0) & (x <= 1) & (y >= 0) & (y <= 1)
    return frame_xy, in_view


def junction_truth(state):
    """The next junction of one state: junction_ahead, junction_distance (m along the route),
    junction_xy (in the frame), junction_in_view, junction_kind."""
    ahead, distance, xy, kind = next_junction(state)
    frame_xy, in_view = project(state, xy)
    return {
        "junction_ahead": ahead,
        "junction_distance": distance,
        "junction_xy": frame_xy,
        "junction_in_view": ahead & in_view,
        "junction_kind": kind,
    }


def sample(state):
    """What the game reads of one state: frame, class map, the route agent's class map, command."""
    vehicle, pedestrian = look.route_agent(state)
    sc = state.scenario
    alone = state.replace(
        scenario=sc.replace(
            vehicle_active=sc.vehicle_active & vehicle, pedestrian_active=sc.pedestrian_active & pedestrian
        )
    )
    both = jax.tree.map(lambda a, b: jnp.stack([a, b]), state, alone)
    classes = jax.vmap(env.observe_classes)(both).astype(jnp.uint8)
    return {
        "frame": env.observe(state),
        "classes": classes[0],
        "agent_classes": classes[1],
        "command": state.command,
        "speed": state.speed * 3.6,  # km/h, what a braking model reads
        "cruise_speed": sc.cruise_speed,  # m/s, the speed the drive's controller holds
        "expert_steer": expert.policy(state)[0],
        "done": state.done,
        "look": look.look_map(state, ground=True),  # a straight target's ground codes too
        **junction_truth(state),
    }


def _expert(params, state):
    del params
    return expert.policy(state)


@functools.partial(jax.jit, static_argnames=("policy", "samples", "every"))
def _drive(policy, params, scenarios, keys, samples, every):
    def episode(key, scenario):
        def body(state, _):
            state, _ = env.rollout(functools.partial(policy, params), state, every)
            return state, sample(state)

        return jax.lax.scan(body, env.reset(key, scenario), None, length=samples)[1]

    return jax.vmap(episode)(keys, scenarios)


def episodes(count):
    """`count` corl2017 TASK episodes spread over both towns and all six weathers: [(task, town, w, i)]."""
    pairs = [(town, w) for w in suites.WEATHERS for town in suites.TOWNS]
    return [
        (TASK, town, w, (7 * k + 3) % sim_scenarios.NUM_EPISODES)
        for k, (town, w) in enumerate(pairs[i % len(pairs)] for i in range(count))
    ]


def drive_frames(ids, samples, every=EVERY, seed=0, policy=None, params=None):
    """Drives of episodes ids, `samples` frames each, with their ground truth.

    policy(params, state) -> (steer, target speed) drives (None: the expert;
    `attention_game.model_policy` lets the model drive). Returns a dict of
    NumPy arrays: frame uint8 [N, 88, 200, 3]; classes and agent_classes
    uint8 [N, 88, 200] (render.CLASSES; agent_classes with the route agent as
    the only road user); command int32 [N]; speed float32 [N] (km/h);
    expert_steer float32 [N] (the
    expert's steer in that state, the label); and `junction_truth`'s keys.
    Frames of finished episodes are dropped.
    """
    scenarios = jax.tree.map(jnp.asarray, sim_scenarios.stack([suites.episode_scenario(e) for e in ids]))
    keys = jax.random.split(jax.random.key(seed), len(ids))
    out = jax.device_get(_drive(policy or _expert, params, scenarios, keys, samples, every))
    out = {k: np.asarray(v).reshape(-1, *np.shape(v)[2:]) for k, v in out.items()}
    keep = ~out.pop("done")
    return {k: v[keep] for k, v in out.items()}


def targets(classes, agent_classes):
    """Target masks bool [N, 88, 200] per TARGETS name, from class maps [N, 88, 200]."""
    road = (classes == render.CLASS_ROAD) | (classes == render.CLASS_LANE_MARKING)
    users = (render.CLASS_VEHICLE, render.CLASS_PEDESTRIAN)
    return {
        "road_ahead": road & ahead_mask(),
        "route_agent": np.isin(agent_classes, users) & np.isin(classes, users),
    }


def frame_boxes(spec):
    """bool [R, 88, 200]: the pixels of the 88 x 200 frame each of the model's boxes covers."""
    return roi.box_coverage(spec.boxes_image, (render.OUT_H, render.OUT_W), spec.image_hw)


def box_hits(cover, target, min_box_share=None, min_target_share=None):
    """bool [N, R]: box r hits frame n's target [N, H, W] by either share rule (None: not used).

    cover: bool [R, H, W] (frame_boxes). min_box_share: of the box's pixels
    that are target; min_target_share: of the target's pixels inside the box.
    """
    inside = np.einsum("nhw,rhw->nr", target.astype(np.float32), cover.astype(np.float32))
    hit = np.zeros(inside.shape, bool)
    if min_box_share is not None:
        hit |= inside >= min_box_share * cover.sum((1, 2))[None]
    if min_target_share is not None:
        hit |= inside >= min_target_share * target.sum((1, 2))[:, None]
    return hit


def _scores_fn(predictor):
    spec = predictor.spec
    means = saliency.box_means(spec.boxes_image, spec.image_hw)

    def run(params, frames):
        images = predictor.images(frames)
        commands = jnp.full(frames.shape[:1], commands_lib.HEAD_TO_COMMAND[0], jnp.int32)
        scores = saliency.box_scores(spec, params, images, means)
        if spec.variant != "no_attention":
            speed = driving_model.explain_speed(spec, images.shape[0])
            scores["attention"] = predictor.apply(params, images, commands, speed=speed)["attention_all"]
        return scores

    return jax.jit(run)


def box_scores(predictor, params, frames, chunk=32):
    """Every head's box scores per method but random: {method: [N, heads, R]} for uint8 frames.

    A model without attention has the saliency baselines only (pooled into the
    same boxes), so attention and no-attention models compare on them.
    """
    return frame_stats.in_chunks(_scores_fn(predictor), params, (np.asarray(frames),), chunk)


def summarise(scores, hits, valid, commands, seed=0):
    """Hit rates per target, method and group: {target: {"frames": {group: n}, "methods": ...}}.

    scores: {method: [N, heads, R]}; hits and valid: {target: bool [N, R] and [N]};
    commands [N] codes. Each rate is `frame_stats.mean_ci`'s {mean, ci95, n} over the frames.
    """
    own = np.asarray([commands_lib.COMMAND_TO_HEAD[int(c)] for c in commands])
    rows = np.arange(len(own))
    rng = np.random.default_rng(seed)
    top = {m: frame_stats.argmax_random_ties(s[rows, own], rng) for m, s in scores.items()}
    out = {}
    for target in TARGETS:
        hit = hits[target]
        per_frame = {m: hit[rows, t].astype(np.float64) for m, t in top.items()}
        per_frame["random"] = hit.mean(-1)
        groups = {g: valid[target] & (own == h) for h, g in enumerate(commands_lib.HEAD_NAMES)}
        groups["all"] = valid[target]
        out[target] = {
            "frames": {g: int(m.sum()) for g, m in groups.items()},
            "methods": {
                m: {g: frame_stats.mean_ci(x[mask]) for g, mask in groups.items()}
                for m, x in per_frame.items()
            },
        }
    return out


def game_frames(num_frames=FRAMES, seed=0, policy=None, params=None):
    """About num_frames frames of drives (`drive_frames`; the expert's by default) and their episodes."""
    ids = episodes(min(num_frames, 2 * len(suites.WEATHERS)))
    data = drive_frames(ids, math.ceil(num_frames / len(ids)), seed=seed, policy=policy, params=params)
    return {k: v[:num_frames] for k, v in data.items()}, ids


def pointing_game(predictor, params, num_frames=FRAMES, seed=0, frames=None):
    """The pointing game on about num_frames expert frames: the JSON dict of faithfulness.json.

    frames: `game_frames`'s result, when the caller drove them already.
    """
    start = time.perf_counter()
    data, ids = frames if frames is not None else game_frames(num_frames, seed)
    drive_seconds = time.perf_counter() - start
    scores = box_scores(predictor, params, data["frame"])
    cover = frame_boxes(predictor.spec)
    masks = targets(data["classes"], data["agent_classes"])
    hits = {
        "road_ahead": box_hits(cover, masks["road_ahead"], min_box_share=ROAD_BOX_SHARE),
        "route_agent": box_hits(cover, masks["route_agent"], AGENT_BOX_SHARE, AGENT_TARGET_SHARE),
    }
    valid = {t: m.sum((1, 2)) >= MIN_TARGET_PIXELS for t, m in masks.items()}
    return {
        "frames": int(len(data["frame"])),
        "episodes": [list(e) for e in ids],
        "every_steps": EVERY,
        "rules": {
            "ahead_distance_m": AHEAD_DISTANCE,
            "ahead_half_width_m": AHEAD_HALF_WIDTH,
            "route_ahead_m": ROUTE_AHEAD,
            "on_route_m": ON_ROUTE,
            "min_target_pixels": MIN_TARGET_PIXELS,
            "road_box_share": ROAD_BOX_SHARE,
            "agent_target_share": AGENT_TARGET_SHARE,
            "agent_box_share": AGENT_BOX_SHARE,
        },
        "methods": [m for m in METHODS if m in scores or m == "random"],
        "targets": summarise(scores, hits, valid, data["command"], seed=seed),
        "seconds": float(time.perf_counter() - start),
        "drive_seconds": float(drive_seconds),
    }
