"""Print the parameter count of model presets or of training presets' models (abstract init: no
weights are materialised).

usage: python experiments/count_params.py [preset ...]   (default: paper tiny; e.g. synthdance)
"""
from __future__ import annotations

import pathlib
import sys

import jax
import numpy as np

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1]))  # run from anywhere

from rd_jax.model import RobustDancer, get_config  # noqa: E402
from rd_jax.model.robust_dancer import init_params  # noqa: E402
from rd_jax.model.config import PRESETS  # noqa: E402
from rd_jax.training.config import get_preset  # noqa: E402


def model_config(preset: str):
    """A model preset (paper, tiny, released) or the model of a training preset (synthdance, ...)."""
    return get_config(preset) if preset in PRESETS else get_preset(preset).model


def parameter_counts(config) -> dict:
    """{top-level module: parameter count} from jax.eval_shape of the model's own init."""
    shapes = jax.eval_shape(lambda: init_params(RobustDancer(config), jax.random.key(0), history_frames=120))
    return {name: sum(int(np.prod(leaf.shape)) for leaf in jax.tree.leaves(subtree))
            for name, subtree in shapes.items()}


def main(presets) -> None:
    for preset in presets:
        counts = parameter_counts(model_config(preset))
        parts = ", ".join(f"{name} {count / 1e6:.3f} M" for name, count in sorted(counts.items()))
        print(f"{preset}: {sum(counts.values()):,} parameters ({parts})")


if __name__ == "__main__":
    main(sys.argv[1:] or ["paper", "tiny"])
