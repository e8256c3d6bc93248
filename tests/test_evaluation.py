"""The closed-loop benchmark: suites, the success rule, the expert as a policy, make eval."""

import json
import subprocess
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxdrive import checkpoint as ckpt
from jaxdrive.evaluation import closed_loop, metrics, suites
from jaxdrive.sim import dynamics, env
from jaxdrive.sim import scenarios as sim_scenarios

ROOT = Path(__file__).resolve().parents[1]


def _drive(policy, groups):
    scenarios, ids = closed_loop.build_scenarios(groups)
    states, _, _ = closed_loop.drive(policy, None, scenarios, closed_loop.episode_keys(ids))
    return closed_loop.episode_results(states, ids)


def _constant_policy(steer):
    def policy(params, states):
        del params
        n = states.step.shape[0]
        return jnp.full((n,), steer), jnp.full((n,), dynamics.CRUISE_SPEED), None, None

    return policy


def test_suite_sizes():
    assert sum(g.episodes for g in suites.get_suite("corl2017")) == 1200
    assert sum(g.episodes for g in suites.get_suite("ablation")) == 300
    assert {g.town for g in suites.get_suite("ablation")} == {"town1"}
    assert (
        sum(
            g.episodes
            for g in suites.get_suite("corl2017", tasks=["straight"], towns=["town1"], weathers=[1, 3, 6, 8])
        )
        == 100
    )


def test_unknown_suite_and_filters_are_clear_errors():
    with pytest.raises(ValueError, match="unknown suite 'carla'"):
        suites.get_suite("carla")
    with pytest.raises(ValueError, match=r"unknown weather\(s\) \[2\]"):
        suites.get_suite("corl2017", weathers=[2])


def test_continuous_batching_gives_each_episode_its_result_alone():
    """Three slots for seven episodes, short and long: refills mid-run change no episode's result."""
    ids = [
        ("navigation_dynamic", "town1", 1, 0),
        ("straight", "town2", 14, 18),
        ("straight", "town1", 1, 2),
        ("one_turn", "town1", 3, 20),
        ("navigation", "town2", 4, 1),
        ("straight", "town1", 6, 5),
        ("one_turn", "town2", 8, 3),
    ]
    scenarios = [suites.episode_scenario(i) for i in ids]
    keys = closed_loop.episode_keys(ids)
    policy = closed_loop.expert_policy()
    results, stats = closed_loop.drive_continuous(policy, None, ids, scenarios, keys, slots=3, chunk=40)
    assert stats["slots"] == 3 and stats["frames"] == sum(r["steps"] for r in results)
    alone = []
    for i, episode in enumerate(ids):
        one = jax.tree.map(lambda x: jnp.asarray(x)[None], scenarios[i])
        states, _, _ = closed_loop.drive(policy, None, one, keys[i : i + 1], shard=False)
        alone += closed_loop.episode_results(states, [episode])
    assert results == alone
    steps = [r["steps"] for r in results]
    assert max(steps) > 3 * min(steps)  # the mix of lengths that makes slots refill unevenly
    assert all(r["success"] for r in results)


def test_random_suite_is_a_function_of_its_seed_and_avoids_the_benchmark_pairs():
    groups = suites.get_suite("random", towns=["town2"], weathers=[1, 4], episodes=3)
    ids = suites.episode_ids(groups)
    assert len(ids) == 6 and {i[0] for i in ids} == {suites.RANDOM}

    def routes(seed):
        return [np.asarray(suites.episode_scenario(i, seed).route_xy) for i in ids]

    first, again, other = routes(1), routes(1), routes(2)
    assert all(np.array_equal(a, b) for a, b in zip(first, again, strict=True))
    assert not any(np.array_equal(a, b) for a, b in zip(first, other, strict=True))
    assert np.array_equal(first[0], first[3])  # route i is the same under every weather
    one = suites.episode_scenario(ids[0], 1)
    assert one.vehicle_active.sum() == sim_scenarios.TRAFFIC["town2"][0]
    assert one.vehicle_active.shape == (sim_scenarios.MAX_VEHICLES,)
    pairs = sim_scenarios.benchmark_pairs("town2")
    for seed in range(20):
        r = sim_scenarios.random_scenario("town2", seed, 1, avoid_benchmark=True)
        start, goal = np.round(r.route_xy[0], 1), np.round(r.goal, 1)
        assert not any(np.array_equal(start, p[0][1:]) and np.array_equal(goal, p[1][1:]) for p in pairs)


def test_a_random_route_on_a_benchmark_pair_is_drawn_again(monkeypatch):
    class FirstDrawIsABenchmarkPair:
        draws = 0

        def __contains__(self, pair):
            self.draws += 1
            return self.draws == 1

    plain = sim_scenarios.random_scenario("town1", 5, 1)
    monkeypatch.setattr(sim_scenarios, "benchmark_pairs", lambda town: FirstDrawIsABenchmarkPair())
    redrawn = sim_scenarios.random_scenario("town1", 5, 1, avoid_benchmark=True)
    assert not np.array_equal(plain.route_xy, redrawn.route_xy)


def test_expert_succeeds_on_smoke():
    results = _drive(closed_loop.expert_policy(), suites.get_suite("smoke"))
    assert all(r["success"] for r in results)


@pytest.mark.slow
@pytest.mark.parametrize("task", suites.TASKS)
def test_expert_succeeds_on_a_sample_of_each_task(task):
    groups = suites.get_suite("corl2017", tasks=[task], weathers=[1], episodes=6)
    results = _drive(closed_loop.expert_policy(), groups)
    assert np.mean([r["success"] for r in results]) >= 0.98


def test_straight_ahead_fails_one_turn_and_hard_left_fails_straight():
    one_turn = suites.get_suite("corl2017", tasks=["one_turn"], towns=["town1"], weathers=[1], episodes=4)
    straight = suites.get_suite("corl2017", tasks=["straight"], towns=["town1"], weathers=[1], episodes=4)
    assert not any(r["success"] for r in _drive(_constant_policy(0.0), one_turn))
    assert not any(r["success"] for r in _drive(_constant_policy(-1.0), straight))


def test_timeout_and_success_radius():
    scenario = jax.tree.map(lambda x: x[0], sim_scenarios.benchmark("straight", "town1", 1, num=1))
    length = float(scenario.route_length)
    assert int(scenario.timeout_steps) == int(np.ceil((length / (10 / 3.6) + 10.0) / 0.1))
    start = scenario.route_xy[0]
    heading = scenario.route_heading[0]
    side = jnp.stack([-jnp.sin(heading), jnp.cos(heading)])

    def stand_still(goal_offset):
        sc = scenario.replace(goal=start + goal_offset * side)
        state = env.reset(jax.random.PRNGKey(0), sc)
        state, _ = env.rollout(lambda s: (0.0, 0.0), state, int(sc.timeout_steps) + 5)
        return state

    near, far = stand_still(1.9), stand_still(2.1)
    assert bool(near.reached_goal) and not bool(far.reached_goal)
    assert int(far.step) == int(scenario.timeout_steps) and bool(far.done)


def test_conditions():
    assert metrics.condition("town1", 3) == "training"
    assert metrics.condition("town1", 14) == "new_weather"
    assert metrics.condition("town2", 8) == "new_town"
    assert metrics.condition("town2", 4) == "new_town_weather"


@pytest.mark.slow
def test_make_train_then_make_eval_on_the_smoke_checkpoint_writes_all_results(tmp_path):
    workdir = tmp_path / "smoke"
    run = subprocess.run(
        ["make", "train", "EXPERIMENT=smoke", f"WORKDIR={workdir}"], capture_output=True, text=True, cwd=ROOT
    )
    assert run.returncode == 0, run.stderr[-3000:]
    mngr = ckpt.manager(workdir, read_only=True)
    assert mngr.latest_step() == 12
    config, _ = ckpt.restore_config(mngr)
    assert config.model.variant == "attention" and tuple(config.model.image_hw) == (88, 200)
    assert (workdir / "metrics.jsonl").read_text().count('"validation"') >= 1
    run = subprocess.run(
        ["make", "eval", f"WORKDIR={workdir}", "SUITE=smoke"], capture_output=True, text=True, cwd=ROOT
    )
    assert run.returncode == 0, run.stderr[-3000:]
    out = workdir / "eval" / "smoke"
    for name in (
        "results.json",
        "results.csv",
        "results.md",
        "offline.json",
        "explanations/figure5.png",
        "explanations/figure5.npz",
        "explanations/index.html",
        "explanations/faithfulness.json",
        "explanations/closed_loop/faithfulness.json",
    ):
        assert (out / name).exists(), name
    results = json.loads((out / "results.json").read_text())
    assert len(results["episodes"]) == 4 and results["step"] == 12
    assert "Training conditions" in (out / "results.md").read_text()
    assert list(out.glob("explanations/*.gif"))
    from jaxdrive.ops import onednn

    if onednn.bf16_available():  # the bf16 closed loop: its own folder, every episode driven again
        args = "ARGS=--precision=bfloat16 --faithfulness=0 --gifs=0"
        command = ["make", "eval", f"WORKDIR={workdir}", "SUITE=smoke", args]
        run = subprocess.run(command, capture_output=True, text=True, cwd=ROOT)
        assert run.returncode == 0, run.stderr[-3000:]
        bf16 = json.loads((workdir / "eval" / "smoke_bf16" / "results.json").read_text())
        assert bf16["precision"] == "bfloat16" and len(bf16["episodes"]) == 4
        assert json.loads((out / "results.json").read_text())["precision"] == "float32"


def test_example_episodes_are_a_success_and_a_failure_per_task_shortest_first():
    from jaxdrive.evaluation import evaluate

    def e(task, index, success, steps):
        return {"task": task, "town": "town1", "weather": 1, "index": index, "success": success,
                "steps": steps}  # fmt: skip

    results = [e("one_turn", 0, True, 300), e("one_turn", 1, True, 200), e("one_turn", 2, False, 900),
               e("straight", 3, True, 100), e("straight", 4, True, 50)]  # fmt: skip
    picked = evaluate.example_episodes(results)
    assert picked == [
        ("failure", ("one_turn", "town1", 1, 2)),
        ("success", ("one_turn", "town1", 1, 1)),
        ("success", ("straight", "town1", 1, 4)),
    ]
    assert len(evaluate.example_episodes(results, per_outcome=2)) == 5


def test_an_episode_driven_in_one_suite_counts_in_every_suite_that_holds_it(tmp_path):
    from jaxdrive.evaluation import evaluate

    def e(task, index, success=True):
        return {"task": task, "town": "town1", "weather": 1, "index": index, "success": success}

    def write(suite, step, episodes, variant="attention", seed=0):
        out = tmp_path / "eval" / suite
        out.mkdir(parents=True)
        (out / "results.json").write_text(
            json.dumps({"step": step, "seed": seed, "variant": variant, "episodes": episodes})
        )

    write("ablation", 100, [e("straight", 0), e("one_turn", 3, False)])
    write("smoke", 50, [e("straight", 1)])  # another checkpoint: not this one's result
    write("random", 100, [e("random", 0)])  # random routes are not fixed episodes
    write("corl2017_expert", 100, [e("straight", 2)])  # not a suite's folder
    shared = evaluate.shared_episodes(tmp_path, 100, "corl2017")
    assert shared == [e("one_turn", 3, False), e("straight", 0)]
    assert evaluate.shared_episodes(tmp_path, 100, "ablation") == []
