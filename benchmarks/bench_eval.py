"""Closed-loop evaluation speed: the paper's model (264 x 600) driving the smoke suite.

Episodes/s and frames/s of policy + simulator (after compilation), against the
bare inference images/s of the same model at the same batch.
"""

import json
from pathlib import Path

import jax

from experiments import paper
from jaxdrive import models
from jaxdrive.evaluation import closed_loop, evaluate, suites

RESULTS = Path(__file__).parent / "results" / "eval.json"


def run(suite="smoke", episodes_per_group=None):
    config = paper.get_config()
    apply_fn, params = models.create(config, jax.random.PRNGKey(0))
    groups = suites.get_suite(suite, episodes=episodes_per_group)
    scenarios, ids = closed_loop.build_scenarios(groups)
    policy = closed_loop.model_policy(apply_fn.raw, apply_fn.spec.image_hw)
    keys = closed_loop.episode_keys(ids)
    closed_loop.drive(policy, params, scenarios, keys, chunk=50)  # compile
    _, _, stats = closed_loop.drive(policy, params, scenarios, keys, chunk=50)
    inference = evaluate.bare_inference_rate(apply_fn, params, len(ids))
    result = {
        "suite": suite,
        "episodes": len(ids),
        "frames": stats["frames"],
        "wall_s": stats["wall_s"],
        "episodes_per_s": len(ids) / stats["wall_s"],
        "frames_per_s": stats["frames"] / stats["wall_s"],
        "inference_images_per_s": inference,
        "closed_loop_vs_inference": stats["frames"] / stats["wall_s"] / inference,
        "device": jax.devices()[0].device_kind,
    }
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text(json.dumps(result, indent=1))
    return result


if __name__ == "__main__":
    print(json.dumps(run(), indent=1))
