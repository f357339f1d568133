"""Dance generation: the autoregressive rollout, seed motions, stored style seeds, `generate`."""
