"""Print the parameter count of model presets or of training presets' models (abstract init: no
weights are materialised).

usage: python experiments/count_params.py [preset ...]   (default: paper tiny; e.g. synthdance)
"""
from __future__ import annotations

import pathlib
import sys

import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1]))  # run from anywhere

from rd_jax.model import RobustDancer, get_config  # noqa: E402
from rd_jax.model.config import PRESETS  # noqa: E402
from rd_jax.training.config import get_preset  # noqa: E402


def model_config(preset: str):
    """A model preset (paper, tiny, released) or the model of a training preset (synthdance, ...)."""
    return get_config(preset) if preset in PRESETS else get_preset(preset).model


def example_inputs(config, batch: int = 1, history_frames: int = 120) -> dict:
    latent = dict(latent=jnp.zeros((batch, config.latent_dim))) if config.latent_dim else {}
    return dict(**latent,
        motion_window=jnp.zeros((batch, config.window, config.frame_dim)),
        beats=jnp.zeros((batch, config.tokens), jnp.int32),
        music_exemplar=jnp.zeros((batch, config.window, config.music_dim)),
        motion_exemplar=jnp.zeros((batch, config.window, config.frame_dim)),
        history=jnp.zeros((batch, history_frames, config.frame_dim)),
        history_mask=jnp.ones((batch, history_frames), bool))


def parameter_counts(config) -> dict:
    """{top-level module: parameter count} from jax.eval_shape of init."""
    shapes = jax.eval_shape(lambda: RobustDancer(config).init(jax.random.key(0), **example_inputs(config)))
    return {name: sum(int(np.prod(leaf.shape)) for leaf in jax.tree.leaves(subtree))
            for name, subtree in shapes["params"].items()}


def main(presets) -> None:
    for preset in presets:
        counts = parameter_counts(model_config(preset))
        parts = ", ".join(f"{name} {count / 1e6:.3f} M" for name, count in sorted(counts.items()))
        print(f"{preset}: {sum(counts.values()):,} parameters ({parts})")


if __name__ == "__main__":
    main(sys.argv[1:] or ["paper", "tiny"])
