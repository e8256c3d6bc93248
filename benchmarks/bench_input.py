"""Input pipeline speed: batches/s and images/s from built array_record shards.

Builds a corl2017 dataset from synthetic CoRL2017 files (or `--manual_dir`),
then times the training pipeline (batch 64) with 0 and 2 grain workers, with
and without CIL augmentation; augmentation is timed as the jitted function on
a batch, on whatever device JAX has. Prints the results as JSON (`make bench`
files them with the others).

    python -m benchmarks.bench_input [--manual_dir=DIR] [--batches=N]
"""

import argparse
import json
import os
import platform
import tempfile
import time
from pathlib import Path


def _config(manual_dir, data_dir, batch_size, num_workers):
    from experiments import paper

    c = paper.get_config()
    c.batch_size = batch_size
    c.data.corl2017_dir = str(manual_dir)
    c.data.data_dir = str(data_dir)
    c.data.num_workers = num_workers
    return c


def _time_pipeline(config, num_batches, augment_fn=None):
    import jax

    from jaxdrive import input_pipeline

    ds = input_pipeline.create_datasets(config)
    it = ds.train
    key = jax.random.key(0)
    try:
        t0 = time.perf_counter()
        for _ in range(3):  # worker start-up, first reads, compilation
            batch = next(it)
            if augment_fn is not None:
                augment_fn(key, batch["frames"]).block_until_ready()
        start_s = time.perf_counter() - t0
        t0 = time.perf_counter()
        for i in range(num_batches):
            batch = next(it)
            if augment_fn is not None:
                augment_fn(jax.random.fold_in(key, i), batch["frames"]).block_until_ready()
        dt = time.perf_counter() - t0
    finally:
        it.close()
    bs = config.batch_size
    return {
        "batches_per_s": num_batches / dt,
        "images_per_s": num_batches * bs / dt,
        "warmup_s": start_s,
        "num_batches": num_batches,
    }


def _time_augment(batch_size, repeats=20):
    import jax
    import numpy as np

    from jaxdrive import augment as augment_lib
    from jaxdrive.data import synthetic

    frames, _ = synthetic.make_frames_and_targets(np.random.default_rng(0), batch_size)
    frames = jax.device_put(frames)
    fn = jax.jit(augment_lib.augment)
    t0 = time.perf_counter()
    fn(jax.random.key(0), frames).block_until_ready()
    compile_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    for i in range(repeats):
        out = fn(jax.random.key(i + 1), frames)
    out.block_until_ready()
    dt = time.perf_counter() - t0
    return fn, {
        "batches_per_s": repeats / dt,
        "images_per_s": repeats * batch_size / dt,
        "compile_s": compile_s,
        "device": str(jax.devices()[0]),
    }


def _median(runs):
    """The run with the median images/s (the machine may be shared: repeat, take the middle)."""
    return sorted(runs, key=lambda r: r["images_per_s"])[len(runs) // 2]


def run(manual_dir=None, num_files=16, frames_per_file=200, batch_size=64, num_batches=60,
        workers=(0, 2), repeats=3):  # fmt: skip
    """Returns the measurements as a dict (see the module docstring)."""
    import data_pipelines.corl2017 as corl2017_tfds
    from jaxdrive.data import synthetic

    with tempfile.TemporaryDirectory(prefix="bench_input_") as tmp:
        if manual_dir is None:
            manual_dir = Path(tmp) / "src"
            synthetic.write_dataset(manual_dir, num_files, frames_per_file, seed=0)
        data_dir = Path(tmp) / "tfds"
        t0 = time.perf_counter()
        builder = corl2017_tfds.prepare(manual_dir, data_dir)
        build_s = time.perf_counter() - t0
        n = builder.info.splits["train"].num_examples
        augment_fn, augment = _time_augment(batch_size)
        result = {
            "batch_size": batch_size,
            "train_examples": n,
            "build_s": build_s,
            "build_examples_per_s": builder.info.splits.total_num_examples / build_s,
            "cpu_count": os.cpu_count(),
            "platform": platform.platform(),
            "augment_jitted": augment,
            "pipeline": {},
        }
        for w in workers:
            config = _config(manual_dir, data_dir, batch_size, w)
            runs = [_time_pipeline(config, num_batches) for _ in range(repeats)]
            result["pipeline"][f"workers_{w}"] = {
                "no_augment": _median(runs),
                "no_augment_runs_images_per_s": [r["images_per_s"] for r in runs],
                "with_augment": _time_pipeline(config, max(5, num_batches // 6), augment_fn),
            }
    return result


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--manual_dir", default=None)
    parser.add_argument("--batches", type=int, default=60)
    args = parser.parse_args()
    result = run(manual_dir=args.manual_dir, num_batches=args.batches)
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
