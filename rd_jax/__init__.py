"""rd_jax: a JAX/Flax implementation of Robust Dancer (long-term 3D dance synthesis from unpaired data)."""

__version__ = "0.1.0"
