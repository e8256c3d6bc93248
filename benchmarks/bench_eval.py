"""Closed-loop evaluation speed: an experiment's model (the paper's, 264 x 600, unless
`make bench ARGS=--experiment=NAME` names another) driving CoRL2017 episodes.

A batch of 64 episodes of every task, both towns and all weathers (as `make
eval` batches them) is driven for a fixed number of steps; frames/s after the
first (compiling) chunk are compared with the bare inference images/s of the
same model at the same batch (upsampling included). Prints the results as
JSON (`make bench` files them with the others).

    python -m benchmarks.bench_eval
"""

import json

import jax

from experiments import paper
from jaxdrive import models
from jaxdrive.evaluation import closed_loop, evaluate, suites


def run(config=None, batch=64, steps=150, chunk=50):
    """config: the experiment to drive (its model and resolution); None is `paper`."""
    config = config or paper.get_config()
    predictor, params = models.create(config, jax.random.PRNGKey(0))
    ids = suites.episode_ids(suites.get_suite("corl2017"))
    ids = ids[:: max(1, len(ids) // batch)][:batch]  # every task, town and weather
    groups = evaluate._groups_of(ids)
    scenarios, ids = closed_loop.build_scenarios(groups)
    policy = closed_loop.model_policy(predictor)
    keys = closed_loop.episode_keys(ids)
    _, _, stats = closed_loop.drive(policy, params, scenarios, keys, chunk=chunk, max_steps=steps)
    inference = evaluate.bare_inference_rate(predictor, params, len(ids))
    steady = stats["steady_frames_per_s"]
    result = {
        "image_hw": list(predictor.spec.image_hw),
        "episodes": len(ids),
        "tasks": sorted({i[0] for i in ids}),
        "towns": sorted({i[1] for i in ids}),
        "weathers": sorted({int(i[2]) for i in ids}),
        "steps": stats["steps"],
        "frames": stats["frames"],
        "wall_s_with_compile": stats["wall_s"],
        "frames_per_s": steady,
        "inference_images_per_s": inference,
        "closed_loop_vs_inference": steady / inference,
        # Episodes end at the goal or at their timeout: this bounds the rate from below.
        "episodes_per_s_if_all_time_out": steady / float(scenarios.timeout_steps.mean()),
        "device": jax.devices()[0].device_kind,
    }
    return result


if __name__ == "__main__":
    print(json.dumps(run(), indent=1))
