"""Shared helpers for the model and rollout tests: small configs, random inputs, cheap params.

Parameters are drawn in numpy from the shapes of `model.init` (via jax.eval_shape), which
skips compiling the initialisers; the tests pin maths, not initial values. The draws are
large enough that every path (CLN shifts, MAG gate, history) visibly affects the output.
"""
import jax
import numpy as np

from rd_jax.model import RobustDancer, get_config

# Small enough to compile quickly, with every component of the paper model present.
SMALL = dict(model_dim=16, num_heads=2, ffn_dim=16, cln_hidden_dim=8, generator_layers=1, mag_after_layer=1,
             music_encoder_dim=16, music_encoder_heads=2, music_encoder_ffn_dim=16)


def small_config(**overrides):
    return get_config("tiny", **{**SMALL, **overrides})


def random_inputs(rng, config, batch=2, history_frames=40):
    """Keyword inputs of RobustDancer.__call__ with random values and an all-valid history."""
    return dict(
        motion_window=rng.normal(size=(batch, config.window, config.frame_dim)).astype(np.float32),
        beats=rng.integers(0, config.beat_cap + 1, size=(batch, config.tokens)).astype(np.int32),
        music_exemplar=rng.normal(size=(batch, config.window, config.music_dim)).astype(np.float32),
        motion_exemplar=rng.normal(size=(batch, config.window, config.frame_dim)).astype(np.float32),
        history=rng.normal(size=(batch, history_frames, config.frame_dim)).astype(np.float32),
        history_mask=np.ones((batch, history_frames), bool))


def random_params(model, inputs, seed=0):
    """{"params": ...} with the shapes of model.init: weights ~ N(0, 1/fan_in), norms' scales
    near 1, biases and embeddings ~ N(0, 0.1)."""
    shapes = jax.eval_shape(model.init, jax.random.key(0), **inputs)
    rng = np.random.default_rng(seed)

    def draw(path, leaf):
        name = path[-1].key
        if name in ("scale", "gamma"):
            return (1 + 0.1 * rng.normal(size=leaf.shape)).astype(np.float32)
        if len(leaf.shape) == 1 or name == "embedding":
            return (0.1 * rng.normal(size=leaf.shape)).astype(np.float32)
        fan_in = int(np.prod(leaf.shape[:-1]))
        return (rng.normal(size=leaf.shape) / np.sqrt(fan_in)).astype(np.float32)

    return jax.tree_util.tree_map_with_path(draw, shapes)


def small_model(seed=0, **overrides):
    """(RobustDancer, params) for small_config(**overrides)."""
    config = small_config(**overrides)
    model = RobustDancer(config)
    return model, random_params(model, random_inputs(np.random.default_rng(0), config, 1), seed)
