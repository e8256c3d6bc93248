"""The town simulator: CoRL2017-style towns, camera, weathers, expert, traffic and benchmark.

Pure JAX, functional, fixed shapes (see env.py):

    from jaxdrive.sim import env, expert, scenarios
    batch = scenarios.benchmark("navigation", "town1", weather=1)     # 25 scenarios, stacked
    states = jax.vmap(env.reset)(jax.random.split(key, 25), batch)
    frame = jax.vmap(env.observe)(states)                             # uint8 [25, 88, 200, 3]
    states = jax.vmap(env.step)(states, steer)                        # steer [25] in [-1, 1]
    final, _ = jax.vmap(lambda s: env.rollout(expert.policy, s, n))(states)

Files: town (towns as data), world (rasterised ground map, static boxes),
route (planner, waypoints, commands), render (camera), weather, dynamics
(bicycle model, speed controller), traffic (vehicles, pedestrians),
infractions (collisions, off-road, opposite lane), env (reset/step/observe),
expert (autopilot), scenarios (benchmark pairs), collect and pictures (CLIs).
"""
