"""`python -m rd_jax`: rd_jax.cli.run (signals before it takes them: rd_jax/__init__.py)."""
from rd_jax.cli import run

run()
