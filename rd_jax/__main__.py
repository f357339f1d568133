from rd_jax.cli import run

run()
