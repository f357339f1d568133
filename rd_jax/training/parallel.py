"""Data parallelism: a 1-D device mesh "data", batches sharded along it, parameters replicated.

Every process draws the same global batch from an identically seeded sampler and places only
the rows its devices hold, so the trajectory (and the sampler state in a checkpoint) does not
depend on how many devices or hosts train it.
"""
from __future__ import annotations

import os
from typing import Mapping, Sequence

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from rd_jax.errors import UserError, plural

DATA_AXIS = "data"


def distributed_environment(environ: Mapping[str, str] = os.environ) -> bool:
    """True when the environment describes a multi-process job jax.distributed can join:
    an explicit JAX_COORDINATOR_ADDRESS, or a SLURM / Open MPI launch of more than one task."""
    if environ.get("JAX_COORDINATOR_ADDRESS"):
        return True
    for count_variable in ("SLURM_NTASKS", "OMPI_COMM_WORLD_SIZE"):
        count = environ.get(count_variable, "")
        if count.isdigit() and int(count) > 1:
            return True
    return False


def distributed_arguments(environ: Mapping[str, str] = os.environ) -> dict:
    """Keyword arguments for jax.distributed.initialize().

    Under SLURM / Open MPI JAX detects everything itself (an explicit JAX_COORDINATOR_ADDRESS
    still overrides the coordinator). A manual launch sets JAX_COORDINATOR_ADDRESS together with
    JAX_NUM_PROCESSES and JAX_PROCESS_ID (ours: JAX itself reads no variable for those two).
    """
    arguments = {}
    if environ.get("JAX_COORDINATOR_ADDRESS"):
        arguments["coordinator_address"] = environ["JAX_COORDINATOR_ADDRESS"]
    count, index = environ.get("JAX_NUM_PROCESSES", ""), environ.get("JAX_PROCESS_ID", "")
    if count or index:
        if not (count.isdigit() and index.isdigit() and int(index) < int(count)):
            raise UserError(f"JAX_NUM_PROCESSES={count!r} and JAX_PROCESS_ID={index!r} must be "
                            "integers with 0 <= JAX_PROCESS_ID < JAX_NUM_PROCESSES")
        arguments.update(num_processes=int(count), process_id=int(index))
    launched = any(environ.get(v, "").isdigit() and int(environ[v]) > 1
                   for v in ("SLURM_NTASKS", "OMPI_COMM_WORLD_SIZE"))
    if "coordinator_address" in arguments and "num_processes" not in arguments and not launched:
        raise UserError("JAX_COORDINATOR_ADDRESS is set outside SLURM / Open MPI: also set "
                        "JAX_NUM_PROCESSES and JAX_PROCESS_ID for this process")
    return arguments


def initialize_distributed(environ: Mapping[str, str] = os.environ) -> bool:
    """Call jax.distributed.initialize() for multi-host jobs (see distributed_arguments).
    Must run before anything touches a device. Returns whether it was called."""
    if not distributed_environment(environ):
        return False
    jax.distributed.initialize(**distributed_arguments(environ))
    return True


def make_mesh(devices: Sequence[jax.Device] | None = None) -> Mesh:
    """1-D mesh over `devices` (default: every device of every process)."""
    devices = jax.devices() if devices is None else list(devices)
    return Mesh(np.asarray(devices), (DATA_AXIS,))


def replicated(mesh: Mesh) -> NamedSharding:
    return NamedSharding(mesh, PartitionSpec())


def batch_sharded(mesh: Mesh) -> NamedSharding:
    """Leading (batch) axis split over the mesh, the rest whole."""
    return NamedSharding(mesh, PartitionSpec(DATA_AXIS))


def check_batch_size(batch_size: int, mesh: Mesh):
    if batch_size % mesh.size:
        raise UserError(f"batch size {batch_size} is not divisible by the {plural(mesh.size, 'device')} "
                         f"of the data-parallel mesh")


def place_batch(batch: Mapping[str, np.ndarray], mesh: Mesh) -> dict:
    """Global numpy batch -> dict of jax.Arrays, sharded along the batch axis when the batch
    divides evenly over the mesh, replicated otherwise (e.g. a short last validation batch)."""
    first = next(iter(batch.values()))
    sharding = batch_sharded(mesh) if first.shape[0] % mesh.size == 0 else replicated(mesh)
    return {name: jax.make_array_from_callback(value.shape, sharding, lambda index, v=value: v[index])
            for name, value in batch.items()}
