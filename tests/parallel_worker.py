"""Runs a tiny training in this process and dumps its losses and parameters (for test_parallel).

  python tests/parallel_worker.py OUT_DIR DATA_DIR STEPS BATCH
The device count comes from the environment (XLA_FLAGS or jax.distributed).
"""

import json
import sys
from pathlib import Path

import jax
import numpy as np


def main(out_dir, data_dir, steps, batch):
    from jaxdrive import parallel

    parallel.initialize_distributed()
    from experiments import smoke
    from jaxdrive import train

    config = smoke.get_config()
    config.data.source = "corl2017"
    config.data.corl2017_dir = data_dir
    config.data.data_dir = str(Path(out_dir) / "tfds")
    config.num_train_steps = steps
    config.batch_size = batch
    config.log_every_steps = 1
    config.eval_every_steps = 10_000
    config.checkpoint_every_steps = steps
    workdir = Path(out_dir) / "run"
    state = train.train_and_evaluate(config, workdir)
    # Parameters are replicated: this process's copy is the whole array.
    params = {
        f"p{i}": np.asarray(leaf.addressable_data(0)) for i, leaf in enumerate(jax.tree.leaves(state.params))
    }
    rank = jax.process_index()
    np.savez(Path(out_dir) / f"params_{rank}.npz", **params)
    if rank == 0:
        losses = [json.loads(line)["loss"] for line in open(workdir / "metrics.jsonl") if '"train"' in line]
        (Path(out_dir) / "losses.json").write_text(json.dumps(losses))
    print("devices", jax.device_count(), "processes", jax.process_count())


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2], int(sys.argv[3]), int(sys.argv[4]))
