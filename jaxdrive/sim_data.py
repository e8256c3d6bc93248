"""CoRL2017-layout files from the simulator: expert collection and DAgger rounds.

    python -m jaxdrive.sim_data --out=DIR --episodes=N [--town=town1] [--weathers=1,3,6,8]
        [--routes=random|coverage] [--traffic=corl2017|regular|dense]

Both write `data_NNNNN.h5` files through `corl2017.write_file` (atomic), so
they go through the same TFDS build as the CARLA dataset; beside the CARLA
layout's `rgb` and `targets` each file holds `look`, every frame's
`sim.look.look_map` (privileged ground truth for an optional attention loss).

Collection (`collect`): the expert drives with CIL noise. routes='random':
episode i drives a random route with traffic (CoRL2017's dynamic tasks', or
a NoCrash level's with its crossing pedestrians) under weather weathers[i % len]
and writes files i * F .. i * F + F - 1 (F = files_per_episode).
routes='coverage': one episode of one file per (manoeuvre, weather) of
`sim.coverage`, every junction turn and corner of the town in each weather;
`episodes` is then ignored. File contents are a deterministic function of
(seed, episode), so an interrupted run continues where it stopped: episodes
whose files all exist are skipped, a half-written one is driven again and
only its missing files written. The parameters that decide the files' contents
(town, weathers, seed, noise share, routes, file sizes) are kept in the
folder's `collection.json`; a collection into a folder made with other values
is refused with an error that names them, instead of mixing the two (more
episodes into the same folder is fine: they extend it).

DAgger (`dagger_round`): the model drives random routes, the expert taking
over a share of the steps and whenever the car leaves its lane; every frame
is labelled with the expert's steering for the state the model brought the
car to (Ross et al. 2011).
"""

import functools
import json
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from tqdm import tqdm

from jaxdrive import files, folder_lock
from jaxdrive.data import corl2017
from jaxdrive.errors import ConfigError
from jaxdrive.sim import collect as sim_collect
from jaxdrive.sim import coverage, dynamics, env, look, nocrash, scenarios
from jaxdrive.sim import town as town_lib
from jaxdrive.sim import weather as weather_lib

ROUTES = ("random", "coverage")
# The random walks' traffic: CoRL2017's dynamic tasks', or a NoCrash level's (`sim.nocrash`).
TRAFFIC = ("corl2017", "regular", "dense")
COLLECTION_FILE = "collection.json"  # what a collected folder's files were made with


def targets(measurements):
    """Named measurements (float32 [..., T] each) -> CoRL2017 targets float32 [..., T, 28]."""
    some = next(iter(measurements.values()))
    out = np.zeros((*np.shape(some), corl2017.NUM_TARGETS), np.float32)
    for name, value in measurements.items():
        if name in corl2017.COLUMN:
            out[..., corl2017.COLUMN[name]] = np.asarray(value)
    return out


def episode_scenario(
    town, seed, episode, weathers=weather_lib.TRAIN_WEATHERS, frames=400, traffic="corl2017",
    cruise_speed=None,
):  # fmt: skip
    """Episode `episode`'s scenario: a random route long enough for `frames` steps at
    `cruise_speed` km/h (None: dynamics.CRUISE_SPEED, 10 km/h), with traffic: CoRL2017's dynamic
    tasks' ('corl2017'), or a NoCrash level's with its crossing pedestrians."""
    weather = weathers[episode % len(weathers)]
    cruise = dynamics.CRUISE_SPEED if cruise_speed is None else cruise_speed / 3.6
    min_length = frames * cruise * dynamics.DT * 1.3 + 30.0
    if traffic != "corl2017":
        scenario = nocrash.training_scenario(traffic, town, seed * 1_000_003 + episode, weather, min_length)
    else:
        scenario = scenarios.random_scenario(town, seed * 1_000_003 + episode, weather, min_length)
    return scenarios.with_cruise_speed(scenario, cruise_speed)


def _check(town, weathers, frames_per_file, routes="random", traffic="corl2017"):
    town_lib.town_id(town)
    if traffic not in TRAFFIC:
        raise ValueError(f"traffic={traffic!r}; expected one of {TRAFFIC}")
    weathers = tuple(int(w) for w in weathers)
    for w in weathers:
        weather_lib.index(w)
    if not 1 <= frames_per_file <= corl2017.FRAMES_PER_FILE:
        raise ValueError(f"frames_per_file={frames_per_file}; expected 1..{corl2017.FRAMES_PER_FILE}")
    if routes not in ROUTES:
        raise ValueError(f"routes={routes!r}; expected one of {ROUTES}")
    return weathers


def _check_collection(out, made_with):
    """Refuses to add frames made with other parameters to `out`; records them for a new folder.

    A folder of files without a record (collected before records were kept) is taken as made
    with these parameters, and the record written.
    """
    record = out / COLLECTION_FILE
    if record.exists():
        before = json.loads(record.read_text())
        before.setdefault("traffic", "corl2017")  # recorded before the traffic could be chosen
        before.setdefault("cruise_speed", dynamics.CRUISE_KMH)  # and before the cruise speed
        changed = {k: (before.get(k), v) for k, v in made_with.items() if before.get(k) != v}
        if changed:
            told = "; ".join(f"{k}: {old!r} there, {new!r} asked" for k, (old, new) in changed.items())
            raise ConfigError(
                f"{out} holds frames collected with other parameters ({told}; see {record}): adding "
                "these would mix two datasets. Collect into another folder (config.data.corl2017_dir) "
                "or delete this one to collect it again."
            )
        return
    out.mkdir(parents=True, exist_ok=True)
    files.write_text_atomic(record, json.dumps(made_with, indent=1))


def _drive_and_write(out, episodes, make_scenario, frames_per_file, files_per_episode, batch_size,
                     seed, desc, chunk_kw, progress=True):  # fmt: skip
    """Drives episodes in batches and writes their missing files; returns the paths written."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)

    def path(episode, f):
        return out / corl2017.file_name(episode * files_per_episode + f)

    todo = [i for i in range(episodes) if not all(path(i, f).exists() for f in range(files_per_episode))]
    written = []
    bar = tqdm(
        total=len(todo) * files_per_episode * frames_per_file, unit="frame", desc=desc,
        disable=not progress, dynamic_ncols=True,
    )  # fmt: skip
    for b in range(0, len(todo), batch_size):
        ids = todo[b : b + batch_size]
        padded = ids + [ids[-1]] * (batch_size - len(ids))  # fixed batch shape: one compilation
        batch = scenarios.stack([make_scenario(i) for i in padded])
        keys = jnp.stack([episode_key(seed, i) for i in padded])
        states = jax.vmap(env.reset)(keys, jax.tree.map(jnp.asarray, batch))
        noises = jax.vmap(sim_collect.noise_init)(jax.vmap(lambda k: jax.random.fold_in(k, 1))(keys))
        for f in range(files_per_episode):
            states, noises, rgb, rows = sim_collect.batch_chunk(states, noises, frames_per_file, **chunk_kw)
            rgb, rows = np.asarray(rgb), jax.device_get(rows)
            looks, target_speeds = rows.pop("look"), rows.pop("target_speed")
            table = targets(rows)
            for j, i in enumerate(ids):
                p = path(i, f)
                if not p.exists():
                    corl2017.write_file(p, rgb[j], table[j], look=looks[j], target_speed=target_speeds[j])
                    written.append(p)
            bar.update(len(ids) * frames_per_file)
    bar.close()
    return written


def _coverage_maker(town, weathers, seed, picked, cruise_speed=None):
    """make(i) -> the coverage scenario picked[i] at `cruise_speed` km/h (None: the default);
    all are built at the first call, and only if one is needed (building them takes a while, a
    resumed run may need none)."""
    built = {}

    def make(i):
        if not built:
            todo = [int(n) for n in picked]
            built.update(enumerate(coverage.coverage_scenarios(town, weathers, seed, only=todo)[0]))
        return scenarios.with_cruise_speed(built[i], cruise_speed)

    return make


def collect(
    out,
    episodes,
    town="town1",
    weathers=weather_lib.TRAIN_WEATHERS,
    seed=0,
    frames_per_file=200,
    files_per_episode=2,
    batch_size=8,
    noise_share=sim_collect.NOISE_SHARE,
    supersample=1,
    routes="random",
    progress=True,
    traffic="corl2017",
    cruise_speed=None,
    look_ground=False,
):
    """Writes the expert's files to `out` (module docstring); returns the paths written this run.

    traffic: the random walks' (`TRAFFIC`); the coverage episodes keep their own.
    cruise_speed: the expert's speed on a clear road, km/h (None: 10, dynamics.CRUISE_SPEED).
    look_ground: the look maps carry the sidewalk and lane-marking codes (`look.look_map`).
    """
    weathers = _check(town, weathers, frames_per_file, routes, traffic)
    cruise_speed = scenarios.check_cruise_speed(cruise_speed)
    chunk_kw = {"noise_share": float(noise_share), "supersample": supersample}
    chunk_kw["look_ground"] = bool(look_ground)
    made_with = dict(town=town, weathers=list(weathers), seed=int(seed), routes=routes,
                     noise_share=float(noise_share), supersample=int(supersample),
                     frames_per_file=int(frames_per_file),
                     files_per_episode=1 if routes == "coverage" else int(files_per_episode),
                     look_map=look.definition(look_ground))  # fmt: skip
    made_with["traffic"] = "corl2017" if routes == "coverage" else traffic
    made_with["cruise_speed"] = dynamics.CRUISE_KMH if cruise_speed is None else cruise_speed
    _check_collection(Path(out), made_with)
    if routes == "coverage":
        count = len(coverage.manoeuvres(town_lib.get_town(town))) * len(weathers)
        make = _coverage_maker(town, weathers, seed, range(count), cruise_speed)
        return _drive_and_write(out, count, make, frames_per_file, 1, batch_size, seed,
                                "collect (coverage)", chunk_kw, progress)  # fmt: skip
    frames = frames_per_file * files_per_episode

    def make(i):
        return episode_scenario(town, seed, i, weathers, frames, traffic, cruise_speed)

    return _drive_and_write(out, episodes, make, frames_per_file, files_per_episode, batch_size, seed,
                            "collect", chunk_kw, progress)  # fmt: skip


# A braking model's brake below this is applied as 0: its sigmoid never reaches
# 0, and a constant light brake would hold the car under its cruise speed.
BRAKE_DEADBAND = 0.05


def model_inputs(predictor, speed):
    """What a model reads besides the frame and the command, from the car's speed [B] (m/s):
    predict's keyword arguments (a braking model reads the speed in km/h)."""
    return {"speed": speed * 3.6} if predictor.spec.brakes else {}


def model_drive(predictor, out):
    """How the car's speed follows a model's outputs `out`: None for the paper's model
    (it learns the steer only: the speed controller holds the cruise speed, or the
    expert's target), or, for a braking model, its own throttle and brake
    (`dynamics.Pedal`), or its own target speed [B] (m/s, at least 0) for the
    speed controller to hold."""
    if not predictor.spec.brakes:
        return None
    if predictor.spec.controls == "steer_target_speed":
        return jnp.maximum(out["target_speed"], 0.0) / 3.6
    brake = jnp.where(out["brake"] < BRAKE_DEADBAND, 0.0, out["brake"])
    return dynamics.Pedal(out["throttle"], brake)


def model_driver(predictor):
    """driver(params, frames uint8 [B, 88, 200, 3], commands [B], speed [B] m/s) ->
    (steer [B], `model_drive`) of a `models.Predictor`."""

    def driver(params, frames, commands, speed):
        out = predictor.predict(params, frames, commands, **model_inputs(predictor, speed))
        return out["steer"], model_drive(predictor, out)

    return driver


def dagger_round(
    out,
    predictor,
    params,
    round_index,
    episodes,
    frames_per_episode,
    expert_share,
    takeover_distance,
    town="town1",
    weathers=weather_lib.TRAIN_WEATHERS,
    seed=0,
    batch_size=8,
    routes="random",
    progress=True,
    traffic="corl2017",
    cruise_speed=None,
    look_ground=False,
):
    """One DAgger round into `out`: the model drives, the expert labels; returns the paths written.

    routes='random': random walks (with `traffic`, as `collect`'s); 'coverage': `episodes` of the town's
    (manoeuvre, weather) episodes of `sim.coverage`, drawn without repeats.
    Both are drawn from (seed, round_index), new every round, so a round
    resumed with the same parameters writes the same files. The
    file's 'steer' is the expert's label; 'steer_noise' is how far the applied
    steering was from it (0 where the expert drove).
    """
    frames_per_file = min(frames_per_episode, corl2017.FRAMES_PER_FILE)
    files_per_episode = max(1, -(-frames_per_episode // frames_per_file))
    weathers = _check(town, weathers, frames_per_file, routes, traffic)
    cruise_speed = scenarios.check_cruise_speed(cruise_speed)
    round_seed = dagger_seed(seed, round_index)
    frames = frames_per_file * files_per_episode
    make = functools.partial(
        episode_scenario, town, round_seed, weathers=weathers, frames=frames, traffic=traffic,
        cruise_speed=cruise_speed,
    )  # fmt: skip
    if routes == "coverage":
        count = len(coverage.manoeuvres(town_lib.get_town(town))) * len(weathers)
        picked = np.random.default_rng(round_seed).permutation(count)[:episodes]
        episodes = len(picked)
        make = _coverage_maker(town, weathers, round_seed, picked, cruise_speed)

    chunk_kw = {
        "driver": _cached_driver(predictor),
        "params": params,
        "mixing": sim_collect.Mixing(jnp.float32(expert_share), jnp.float32(takeover_distance)),
        "look_ground": bool(look_ground),
    }
    return _drive_and_write(out, episodes, make, frames_per_file, files_per_episode, batch_size,
                            round_seed, f"dagger round {round_index}", chunk_kw, progress)  # fmt: skip


def dagger_seed(seed, round_index):
    """The route and traffic seed of a DAgger round: new routes every round."""
    return seed * 7919 + 104_729 * (round_index + 1)


def episode_key(seed, episode):
    """The simulator's PRNG key of an episode (traffic jitter): as `collect` and `dagger_round` use."""
    return jax.random.fold_in(jax.random.key(seed), episode)


@functools.cache
def _cached_driver(predictor):
    # One driver object per model, so batch_chunk (static in `driver`) compiles once per model.
    return model_driver(predictor)


def main(argv):
    del argv
    from absl import flags

    f = flags.FLAGS
    with folder_lock.writer(f.out, f"collecting {f.episodes} episodes"):
        _collect_flags(f)


def _collect_flags(f):
    collect(
        f.out,
        f.episodes,
        town=f.town,
        weathers=[int(w) for w in f.weathers],
        seed=f.seed,
        frames_per_file=f.frames_per_file,
        files_per_episode=f.files_per_episode,
        batch_size=f.batch,
        noise_share=f.noise_share,
        supersample=f.supersample,
        routes=f.routes,
        traffic=f.traffic,
    )


def _define_flags():
    from absl import flags

    flags.DEFINE_string("out", None, "Folder for the data_NNNNN.h5 files.", required=True)
    flags.DEFINE_integer("episodes", 10, "Episodes to collect (each files_per_episode files).")
    flags.DEFINE_string("town", "town1", f"One of {list(town_lib.TOWN_NAMES)}.")
    flags.DEFINE_list("weathers", [str(w) for w in weather_lib.TRAIN_WEATHERS], "CARLA weather numbers.")
    flags.DEFINE_integer("seed", 0, "File k is a deterministic function of (seed, k).")
    flags.DEFINE_integer("frames_per_file", corl2017.FRAMES_PER_FILE, "Frames per file (200 in CoRL2017).")
    flags.DEFINE_integer("files_per_episode", 2, "Files per episode.")
    flags.DEFINE_integer("batch", 8, "Episodes simulated together.")
    flags.DEFINE_float("noise_share", sim_collect.NOISE_SHARE, "Share of the time with steering noise.")
    flags.DEFINE_integer("supersample", 1, "Rays per pixel side (anti-aliasing).")
    flags.DEFINE_enum("routes", "random", list(ROUTES), "Random walks, or every manoeuvre of the town.")
    flags.DEFINE_enum("traffic", "corl2017", list(TRAFFIC), "The random walks' traffic (NoCrash's levels).")


if __name__ == "__main__":
    from absl import app

    _define_flags()
    app.run(main)
