"""Data side: AIST++ reading, per-frame labels, music features, the training cache and sampler, stored style seeds."""
