"""Training: configs, the jitted train step, orbax checkpoints, data-parallel sharding."""
