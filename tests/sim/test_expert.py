"""The expert drives the benchmark's routes alone (dynamics + expert, no rendering).

Weather changes only the pictures, never the dynamics or the expert, so one
weather per town is driven.
"""

import jax
import numpy as np

from jaxdrive.sim import env, expert, scenarios


def test_expert_completes_the_benchmark_routes_without_collisions_in_empty_towns():
    towns = ("town1", "town2")
    empty = dict(max_vehicles=0, max_pedestrians=0)
    batch = scenarios.concatenate([scenarios.benchmark(task, town, 1, **empty)
                                   for town in towns for task in scenarios.TASKS])  # fmt: skip
    steps = int(batch.timeout_steps.max())

    @jax.jit
    def drive(batch):
        keys = jax.random.split(jax.random.key(0), batch.town.shape[0])
        states = jax.vmap(env.reset)(keys, batch)
        final, _ = jax.vmap(lambda s: env.rollout(expert.policy, s, steps))(states)
        return final

    final = drive(batch)
    success = np.asarray(final.reached_goal).reshape(len(towns), -1)
    assert (success.mean(1) >= 0.98).all(), success.mean(1)
    assert int(final.collisions_other.sum()) == 0
    assert int(final.collisions_vehicle.sum()) == 0 and int(final.collisions_pedestrian.sum()) == 0
    assert int(final.offroad_events.sum()) == 0 and int(final.opposite_events.sum()) == 0
    assert np.allclose(np.asarray(final.route_progress)[np.asarray(final.reached_goal)], 1.0)
    # The timeout (route at 10 km/h + 10 s) leaves the expert most of its 10 s margin.
    slack = np.asarray(batch.timeout_steps - final.step)
    assert (slack[np.asarray(final.reached_goal)] > 50).all()


def test_expert_and_traffic_drive_without_collisions():
    """Ten navigation_dynamic episodes per town, 60 s each: nobody collides, nobody jams."""
    batch = scenarios.concatenate(
        [jax.tree.map(lambda x: x[:10], scenarios.benchmark("navigation_dynamic", town, 1))
         for town in ("town1", "town2")]
    )  # fmt: skip

    @jax.jit
    def drive(batch):
        keys = jax.random.split(jax.random.key(1), batch.town.shape[0])
        states = jax.vmap(env.reset)(keys, batch)
        return jax.vmap(lambda s: env.rollout(expert.policy, s, 600)[0])(states)

    final = drive(batch)
    assert int(final.collisions_vehicle.sum()) == 0
    assert int(final.collisions_pedestrian.sum()) == 0
    assert int(final.collisions_other.sum()) == 0
    # In 60 s at 10 km/h a car covers 167 m; waiting at crossings costs some of it.
    distance = np.asarray(final.distance)
    assert (distance > 60.0).all(), distance
    assert (np.asarray(final.vehicle_s) > 0).mean() > 0.9  # the traffic moves too
