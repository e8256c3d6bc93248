"""Data parallelism with JAX's own SPMD machinery: one mesh axis, 'data'.

The global batch (config.batch_size) is split across every device of every
process; parameters and optimiser state are replicated (or the optimiser state
sharded along 'data' with `config.shard_optimizer_state`); the compiler
inserts the gradient reduction. Nothing here writes a collective by hand.

Multi-host: `initialize_distributed()` calls `jax.distributed.initialize` when
the environment describes a cluster:
  JAX_COORDINATOR_ADDRESS=host:port JAX_NUM_PROCESSES=N JAX_PROCESS_ID=i
or a SLURM allocation with more than one task (JAX detects it).
"""

import os

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding
from jax.sharding import PartitionSpec as P

DATA_AXIS = "data"


def initialize_distributed():
    """Starts jax.distributed from the environment; returns True when it did."""
    address = os.environ.get("JAX_COORDINATOR_ADDRESS")
    slurm = int(os.environ.get("SLURM_NTASKS", "1")) > 1
    if not address and not slurm:
        return False
    # CPU collectives across processes need gloo (harmless where the devices are GPUs).
    # Asking for the backend here would initialise it too early.
    jax.config.update("jax_cpu_collectives_implementation", "gloo")
    if address:
        jax.distributed.initialize(
            coordinator_address=address,
            num_processes=int(os.environ["JAX_NUM_PROCESSES"]),
            process_id=int(os.environ["JAX_PROCESS_ID"]),
        )
    else:
        jax.distributed.initialize()  # SLURM auto-detection
    return True


def data_mesh(devices=None):
    return Mesh(np.asarray(devices if devices is not None else jax.devices()), (DATA_AXIS,))


def per_device_batch(global_batch, mesh):
    n = mesh.devices.size
    if global_batch % n:
        raise ValueError(
            f"config.batch_size={global_batch} does not divide over {n} devices "
            f"({jax.process_count()} process(es)); use a multiple of {n}"
        )
    return global_batch // n


def process_batch_size(global_batch, mesh):
    """Examples each process loads per step: its devices' share of the global batch."""
    return per_device_batch(global_batch, mesh) * jax.local_device_count()


def replicated(mesh):
    return NamedSharding(mesh, P())


def batch_sharding(mesh):
    return NamedSharding(mesh, P(DATA_AXIS))


def state_shardings(state, mesh, shard_optimizer_state=False):
    """Shardings for a TrainState: replicated, or Adam moments split along 'data'."""
    n = mesh.devices.size
    repl = replicated(mesh)

    def split(leaf):
        for axis, size in enumerate(getattr(leaf, "shape", ())):
            if size % n == 0 and size >= n:
                spec = [None] * len(leaf.shape)
                spec[axis] = DATA_AXIS
                return NamedSharding(mesh, P(*spec))
        return repl

    shardings = jax.tree.map(lambda _: repl, state)
    if shard_optimizer_state and n > 1:
        shardings = shardings.replace(opt_state=jax.tree.map(split, state.opt_state))
    return shardings


def shard_batch(batch, mesh):
    """Process-local numpy batch -> global jax.Arrays split along 'data'."""
    sharding = batch_sharding(mesh)
    return {k: jax.make_array_from_process_local_data(sharding, np.asarray(v)) for k, v in batch.items()}


def is_main_process():
    return jax.process_index() == 0
