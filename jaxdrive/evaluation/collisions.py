"""What the car did before each collision, and what the expert would have done.

A NoCrash failure says that the car hit a pedestrian; it does not say whether
the driver braked late or never, or whether braking could have saved it. This
re-drives episodes on the closed loop's own scenarios and keys (those of `make
eval`; the model's outputs can differ in their last bits with the batch's
order, so over a long episode a drive can part from `make eval`'s) and
computes, on every state the driver meets, the simulator's expert's target
speed beside it. At each episode's first contact it reads, at
the hit and 1, 2 and 3 s before: the car's speed, the driver's own target speed
(for a target-speed driver) and the expert's. The expert's warning time is how
long its target had stayed under half its cruise speed before the hit: a
collision with a warning of a second or more is one that braking as the
expert brakes would have avoided.

  python -m jaxdrive.evaluation.collisions --workdir=DIR --suite=nocrash --tasks=regular --episodes=5

writes DIR/eval/<suite>/collisions.{json,md}.
"""

import functools
import json
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from jaxdrive import files
from jaxdrive import workdir as workdir_lib
from jaxdrive.evaluation import closed_loop, suites
from jaxdrive.sim import dynamics, env, expert
from jaxdrive.sim import scenarios as sim_scenarios

KINDS = ("vehicle", "pedestrian", "static")
LOOKBACK_S = (0, 1, 2, 3)  # seconds before the first contact at which the drive is read
STEPS_PER_S = round(1.0 / dynamics.DT)
BRAKING_SHARE = 0.5  # the expert brakes while its target is under this share of its cruise speed
WARNED_S = 1.0  # a warning this long or longer: braking as the expert does would have avoided it


@functools.partial(jax.jit, static_argnames=("policy", "length"))
def _drive_chunk(policy, params, states, length):
    def body(s, _):
        steer, drive, _, _ = policy(params, s)
        driver_target = jnp.full_like(s.speed, jnp.nan) if isinstance(drive, dynamics.Pedal) else drive
        record = {
            "speed": s.speed,
            "driver_target": jnp.broadcast_to(driver_target, s.speed.shape),
            "expert_target": jax.vmap(expert.target_speed)(s),
            "cruise": s.scenario.cruise_speed,
        }
        new = jax.vmap(env.step)(s, steer, drive)
        record["collisions"] = jnp.stack(
            [new.collisions_vehicle, new.collisions_pedestrian, new.collisions_other], -1
        )  # after the step: the first row that shows a contact is the step that made it
        return new, record

    return jax.lax.scan(body, states, None, length=length)


def drive_recorded(policy, params, scenarios, keys, chunk=100):
    """Drives stacked `scenarios` [B] to their end under `policy` (closed_loop's signature).

    Returns per-step records, numpy [T, B]: speed, driver_target (m/s; NaN for
    a driver that sets its own pedals), expert_target (m/s), cruise (m/s), each on the
    state before the step, and collisions [T, B, 3] (the vehicle, pedestrian and static
    counters after it).
    """
    states = jax.jit(jax.vmap(env.reset))(keys, scenarios)
    longest = int(np.max(np.asarray(scenarios.timeout_steps)))
    records, steps = [], 0
    while steps < longest and not bool(jnp.all(states.done)):
        length = min(chunk, longest - steps)
        states, record = _drive_chunk(policy, params, states, length)
        records.append(jax.device_get(record))
        steps += length
    return {name: np.concatenate([r[name] for r in records]) for name in records[0]}


def before_collisions(records, ids):
    """One dict per episode of `ids` [(task, town, weather, index)] with a contact in `records`
    (`drive_recorded`): its kind, step, and the speeds (km/h) at LOOKBACK_S before it."""
    out = []
    for b, episode in enumerate(ids):
        counts = records["collisions"][:, b]  # [T, 3], after each step
        hit = np.nonzero(counts.sum(-1) > 0)[0]
        if not len(hit):
            continue
        step = int(hit[0])  # the step that made the contact
        kind = KINDS[int(np.argmax(counts[step] > 0))]

        def read(name, step=step, b=b):  # km/h at LOOKBACK_S before the contact
            return [round(float(records[name][max(step - s * STEPS_PER_S, 0), b]) * 3.6, 2)
                    for s in LOOKBACK_S]  # fmt: skip

        braking = records["expert_target"][: step + 1, b] < BRAKING_SHARE * records["cruise"][: step + 1, b]
        calm = np.nonzero(~braking)[0]
        warning = (step + 1 - (calm[-1] + 1 if len(calm) else 0)) / STEPS_PER_S
        driver = read("driver_target")
        out.append({
            "task": episode[0], "town": episode[1], "weather": int(episode[2]), "index": int(episode[3]),
            "kind": kind,
            "step": step,
            "speed_kmh": read("speed"),
            "driver_target_kmh": None if np.isnan(driver).any() else driver,
            "expert_target_kmh": read("expert_target"),
            "expert_warning_s": round(float(warning), 1),
        })  # fmt: skip
    return out


def summarise(collisions, episodes):
    """Counts per kind over `episodes` driven: hits, the mean speed at and 3 s before the hit,
    the hits the expert was braking for at least WARNED_S before, and those where the car slowed
    (its speed at the hit under half of its speed 3 s before)."""
    summary = {"episodes": episodes, "lookback_s": list(LOOKBACK_S), "kinds": {}}
    for kind in KINDS:
        hits = [c for c in collisions if c["kind"] == kind]
        if not hits:
            continue
        speed = np.array([c["speed_kmh"] for c in hits])
        summary["kinds"][kind] = {
            "collisions": len(hits),
            "mean_speed_kmh": [round(float(v), 2) for v in speed.mean(0)],
            "expert_warned": sum(c["expert_warning_s"] >= WARNED_S for c in hits),
            "car_slowed": int((speed[:, 0] < 0.5 * speed[:, -1]).sum()),
        }
    return summary


def markdown(summary, collisions, title):
    lines = [
        f"# {title}",
        "",
        f"{summary['episodes']} episodes driven; at each first contact, the car's speed at the hit and "
        f"{', '.join(str(s) for s in LOOKBACK_S[1:])} s before, and whether the simulator's expert, on the "
        f"same states, was braking (its target under {BRAKING_SHARE:.0%} of its cruise speed) for at least "
        f"{WARNED_S:.0f} s before it.",
        "",
        "| kind | collisions | mean speed, km/h (at the hit ... 3 s before) "
        "| the expert braking 1 s or more before | the car slowed (under half its speed 3 s before) |",
        "| --- | --- | --- | --- | --- |",
    ]
    for kind, k in summary["kinds"].items():
        speeds = " / ".join(f"{v:.1f}" for v in k["mean_speed_kmh"])
        lines.append(f"| {kind} | {k['collisions']} | {speeds} | {k['expert_warned']} | {k['car_slowed']} |")
    lines += [
        "",
        "| episode | kind | step | speed, km/h | driver's target | expert's target | expert's warning |",
        "| --- | --- | --- | --- | --- | --- | --- |",
    ]
    for c in collisions:

        def row(values):
            return "-" if values is None else " / ".join(f"{v:.1f}" for v in values)

        episode = f"{c['task']} {c['town']} w{c['weather']} #{c['index']}"
        lines.append(
            f"| {episode} | {c['kind']} | {c['step']} | {row(c['speed_kmh'])} "
            f"| {row(c['driver_target_kmh'])} | {row(c['expert_target_kmh'])} "
            f"| {c['expert_warning_s']:.1f} s |"
        )
    return "\n".join(lines) + "\n"


def collisions_of(policy, params, ids, cruise_speed=None, seed=0, batch=64):
    """(collisions, summary) of episodes `ids` driven by `policy`, `batch` at a time."""
    scenarios = [sim_scenarios.with_cruise_speed(suites.episode_scenario(i, seed), cruise_speed) for i in ids]
    found = []
    for group in closed_loop.same_shapes(scenarios):
        for start in range(0, len(group), batch):
            part = group[start : start + batch]
            stacked = jax.tree.map(jnp.asarray, sim_scenarios.stack([scenarios[i] for i in part]))
            part_ids = [ids[i] for i in part]
            records = drive_recorded(policy, params, stacked, closed_loop.episode_keys(part_ids, seed))
            found += before_collisions(records, part_ids)
    found.sort(key=lambda c: (c["task"], c["town"], c["weather"], c["index"]))
    return found, summarise(found, len(ids))


def main(argv):
    from absl import flags

    from jaxdrive.evaluation import evaluate, restore

    del argv
    f = flags.FLAGS
    kwargs = evaluate.flag_kwargs()
    config, predictor, params, step = restore.load_model(f.workdir, f.checkpoint)
    groups = suites.get_suite(kwargs["suite"], kwargs["tasks"], kwargs["towns"], kwargs["weathers"],
                              kwargs["episodes"])  # fmt: skip
    seed = int(f.seed) if kwargs["suite"] == suites.RANDOM else 0
    collisions, summary = collisions_of(
        closed_loop.model_policy(predictor), params, suites.episode_ids(groups),
        evaluate.trained_cruise_speed(config), seed,
    )  # fmt: skip
    summary.update({"step": step, "workdir": str(f.workdir), "suite": kwargs["suite"]})
    out = Path(workdir_lib.eval_dir(f.workdir, kwargs["suite"]))
    out.mkdir(parents=True, exist_ok=True)
    report = {**summary, "collisions": collisions}
    files.write_text_atomic(out / "collisions.json", json.dumps(report, indent=1))
    title = f"Before each collision: {f.workdir}, step {step}, suite {kwargs['suite']}"
    files.write_text_atomic(out / "collisions.md", markdown(summary, collisions, title))
    print((out / "collisions.md").read_text())


if __name__ == "__main__":
    from absl import flags

    from jaxdrive import errors
    from jaxdrive.evaluation import evaluate

    flags.DEFINE_string("workdir", None, "Training work directory.", required=True)
    flags.DEFINE_integer("checkpoint", None, "Step (default: the latest).")
    evaluate.define_flags()
    errors.run(main)
