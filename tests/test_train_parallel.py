"""Multi-host detection, the data mesh and batch placement (the 4-device training run is in
test_train_loop.py)."""
import chex
import jax
import numpy as np
import pytest

from rd_jax.errors import UserError
from rd_jax.training import parallel


@pytest.mark.parametrize("environ, expected", [
    ({}, False),
    ({"JAX_COORDINATOR_ADDRESS": "10.0.0.1:1234"}, True),
    ({"SLURM_JOB_ID": "7", "SLURM_NTASKS": "1"}, False),
    ({"SLURM_JOB_ID": "7", "SLURM_NTASKS": "8"}, True),
    ({"OMPI_COMM_WORLD_SIZE": "4"}, True),
    ({"OMPI_COMM_WORLD_SIZE": "1", "JAX_COORDINATOR_ADDRESS": ""}, False),
])
def test_distributed_initialisation_only_for_multi_process_environments(environ, expected):
    assert parallel.distributed_environment(environ) is expected
    if not expected:
        assert parallel.initialize_distributed(environ) is False


@pytest.mark.parametrize("environ, expected", [
    ({"SLURM_NTASKS": "8"}, {}),
    ({"SLURM_NTASKS": "8", "JAX_COORDINATOR_ADDRESS": "h:1"}, {"coordinator_address": "h:1"}),
    ({"JAX_COORDINATOR_ADDRESS": "h:1", "JAX_NUM_PROCESSES": "2", "JAX_PROCESS_ID": "1"},
     {"coordinator_address": "h:1", "num_processes": 2, "process_id": 1}),
])
def test_distributed_arguments_reach_jax(environ, expected, monkeypatch):
    calls = []
    monkeypatch.setattr(jax.distributed, "initialize", lambda **kwargs: calls.append(kwargs))
    assert parallel.initialize_distributed(environ) is True
    assert calls == [expected]


@pytest.mark.parametrize("environ", [
    {"JAX_COORDINATOR_ADDRESS": "h:1"},
    {"JAX_COORDINATOR_ADDRESS": "h:1", "JAX_NUM_PROCESSES": "2", "JAX_PROCESS_ID": "2"},
    {"JAX_COORDINATOR_ADDRESS": "h:1", "JAX_NUM_PROCESSES": "two", "JAX_PROCESS_ID": "0"},
])
def test_manual_multi_host_launch_needs_process_count_and_id(environ, monkeypatch):
    monkeypatch.setattr(jax.distributed, "initialize", lambda **kwargs: pytest.fail("must not be called"))
    with pytest.raises(UserError, match="JAX_NUM_PROCESSES"):
        parallel.initialize_distributed(environ)


def test_place_batch_shards_the_batch_axis_and_keeps_values():
    mesh = parallel.make_mesh()
    batch = {"motion": np.arange(4 * 3 * 2, dtype=np.float32).reshape(4, 3, 2),
             "style": np.array([1, 2, 3, 4], np.int32)}
    placed = parallel.place_batch(batch, mesh)
    chex.assert_shape(placed["motion"], (4, 3, 2))
    assert placed["style"].dtype == np.int32
    assert placed["motion"].sharding == parallel.batch_sharded(mesh)
    for name in batch:
        np.testing.assert_array_equal(np.asarray(placed[name]), batch[name])
    assert mesh.axis_names == ("data",) and mesh.size == len(jax.devices())


def test_batch_size_must_divide_over_the_devices():
    mesh = parallel.make_mesh()
    parallel.check_batch_size(mesh.size * 3, mesh)
    fake = type("FakeMesh", (), {"size": 4})()
    with pytest.raises(UserError, match="batch size 6 is not divisible by the 4 devices"):
        parallel.check_batch_size(6, fake)
