"""The Multimodal Adaptation Gate, against a numpy reference of SPEC §2:

    g = ReLU(W_g [z; e] + b_g)         gate in [0, inf): a ReLU, so it can shut channels off
    h = g ⊙ (W_h e) + b_h              gated history, plus a learned bias b_h
b_g and b_h are one number each (mag_bias="scalar", the paper's) or (d,) vectors ("vector", the
release's Linear biases; the default of stored configs).
    α = min(‖z‖ / (‖h‖ + 1e-6) · β, 1)  the history term is at most β times the token's norm
    out = LN(z + α h)                   (then dropout in training)
"""
import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from rd_jax.model.config import get_config
from rd_jax.model.mag import MultimodalAdaptationGate, mag_scale

DIM = 8
CONFIG = get_config("tiny", model_dim=DIM)
BATCH, TIME = 2, 5


def numpy_affine_layer_norm(x, p, eps=1e-5):
    mean = x.mean(-1, keepdims=True)
    return (x - mean) / np.sqrt(((x - mean) ** 2).mean(-1, keepdims=True) + eps) * p["scale"] + p["bias"]


def numpy_gate(p, z, e):
    return np.maximum(np.concatenate([z, e], -1) @ p["gate"]["kernel"] + p["gate"]["bias"], 0)


def numpy_mag(p, z, e, beta=0.1):
    h = numpy_gate(p, z, e) * (e @ p["history"]["kernel"]) + p["history_bias"]
    alpha = np.minimum(np.linalg.norm(z, axis=-1, keepdims=True)
                       / (np.linalg.norm(h, axis=-1, keepdims=True) + 1e-6) * beta, 1)
    return numpy_affine_layer_norm(z + alpha * h, p["norm"])


def setup_mag():
    rng = np.random.default_rng(0)
    z = rng.normal(size=(BATCH, TIME, DIM)).astype(np.float32)
    e = rng.normal(size=(BATCH, TIME, DIM)).astype(np.float32)
    module = MultimodalAdaptationGate(CONFIG)
    params = module.init(jax.random.key(0), z, e, deterministic=True)["params"]
    params = jax.tree.map(lambda a: jnp.asarray(rng.normal(size=a.shape), jnp.float32), params)
    apply = jax.jit(lambda params, z, e: module.apply({"params": params}, z, e, deterministic=True))
    return z, e, params, apply


def test_alpha_is_beta_times_norm_ratio_clipped_at_one():
    z = jnp.array([[3.0, 4.0], [3.0, 4.0], [3.0, 4.0], [0.0, 0.0], [3.0, 4.0]])  # ‖z‖ = 5 (0 in row 3)
    h = jnp.array([[0.0, 1.0], [30.0, 40.0], [0.0, 0.1], [1.0, 0.0], [0.0, 0.0]])  # ‖h‖ = 1, 50, 0.1, 1, 0
    alpha = np.asarray(mag_scale(z, h, beta=0.1, eps=1e-6))
    chex.assert_shape(alpha, (5, 1))
    np.testing.assert_allclose(alpha[:, 0], [0.5 / (1 + 1e-6), 0.01, 1.0, 0.0, 1.0], rtol=1e-6)
    # Clipping: 5 / 0.1 · 0.1 = 5 and 5 / 1e-6 · 0.1 both become exactly 1.
    assert alpha[2, 0] == 1.0 and alpha[4, 0] == 1.0


def test_mag_matches_numpy_reference():
    z, e, params, apply = setup_mag()
    out = apply(params, z, e)
    chex.assert_shape(out, (BATCH, TIME, DIM))
    chex.assert_type(out, jnp.float32)
    np.testing.assert_allclose(out, numpy_mag(jax.tree.map(np.asarray, params), z, e), atol=1e-4)


def test_mag_is_layer_norm_of_z_when_history_projection_is_zero():
    z, e, params, apply = setup_mag()
    params["history"]["kernel"] = jnp.zeros_like(params["history"]["kernel"])
    params["history_bias"] = jnp.zeros_like(params["history_bias"])
    expected = numpy_affine_layer_norm(z, jax.tree.map(np.asarray, params["norm"]))
    np.testing.assert_allclose(apply(params, z, e), expected, atol=1e-5)


def test_gate_is_a_relu():
    z, e, params, apply = setup_mag()
    p = jax.tree.map(np.asarray, params)
    pre_activation = np.concatenate([z, e], -1) @ p["gate"]["kernel"] + p["gate"]["bias"]
    gate = numpy_gate(p, z, e)
    # Where the pre-activation is negative the gate is exactly 0, elsewhere it passes unchanged.
    assert (pre_activation < 0).any() and (pre_activation > 0).any()
    np.testing.assert_array_equal(gate[pre_activation < 0], 0.0)
    np.testing.assert_array_equal(gate[pre_activation > 0], pre_activation[pre_activation > 0])
    # A gate bias far below zero shuts every channel: h = b_h whatever e is.
    params["gate"]["bias"] = jnp.full_like(params["gate"]["bias"], -1e4)
    closed = np.asarray(apply(params, z, e))
    np.testing.assert_allclose(closed, np.asarray(apply(params, z, e * 5 + 1)), atol=1e-6)
    h = np.broadcast_to(p["history_bias"], z.shape)
    alpha = np.minimum(np.linalg.norm(z, axis=-1, keepdims=True) / (np.linalg.norm(h, axis=-1, keepdims=True) + 1e-6)
                       * 0.1, 1)
    np.testing.assert_allclose(closed, numpy_affine_layer_norm(z + alpha * h, p["norm"]), atol=1e-5)


TWO_BRANCH = get_config("released", model_dim=DIM, num_heads=2, head_dim=4)


def numpy_two_branch_mag(p, z, v, a, beta=0.1):
    """The release's MAG (SPEC §2b): h = ReLU(W_hv [v; z]) ⊙ W_v v + ReLU(W_ha [a; z]) ⊙ W_a a."""
    dense = lambda q, x: x @ q["kernel"] + q["bias"]
    h = (np.maximum(dense(p["history_gate"], np.concatenate([v, z], -1)), 0) * dense(p["history"], v)
         + np.maximum(dense(p["acoustic_gate"], np.concatenate([a, z], -1)), 0) * dense(p["acoustic"], a))
    h_norm = np.linalg.norm(h, axis=-1, keepdims=True)
    alpha = np.minimum(np.linalg.norm(z, axis=-1, keepdims=True) / (np.where(h_norm == 0, 1, h_norm) + 1e-6)
                       * beta, 1)
    return numpy_affine_layer_norm(z + alpha * h, p["norm"]), h, alpha


def test_two_branch_mag_matches_numpy_and_its_corners():
    rng = np.random.default_rng(3)
    z, v, a = (rng.normal(size=(BATCH, TIME, DIM)).astype(np.float32) for _ in range(3))
    module = MultimodalAdaptationGate(TWO_BRANCH)
    params = module.init(jax.random.key(0), z, v, a, deterministic=True)["params"]
    assert sorted(params) == ["acoustic", "acoustic_gate", "history", "history_gate", "norm"]
    params = jax.tree.map(lambda x: jnp.asarray(rng.normal(size=x.shape), jnp.float32), params)
    apply = jax.jit(lambda p, z, v, a: module.apply({"params": p}, z, v, a, deterministic=True,
                                                    mutable=["intermediates"]))
    # A token with nearly zero history and acoustic inputs (and unbiased value projections):
    # tiny h, so α clamps at 1 there.
    params["history"]["bias"] = jnp.zeros_like(params["history"]["bias"])
    params["acoustic"]["bias"] = jnp.zeros_like(params["acoustic"]["bias"])
    v[0, 1] *= 1e-4
    a[0, 1] *= 1e-4
    out, state = apply(params, z, v, a)
    expected, h, alpha = numpy_two_branch_mag(jax.tree.map(np.asarray, params), z, v, a)
    np.testing.assert_allclose(out, expected, atol=1e-4)
    np.testing.assert_allclose(state["intermediates"]["h"][0], h, rtol=1e-4, atol=1e-4)
    np.testing.assert_allclose(state["intermediates"]["alpha"][0], alpha, rtol=1e-5)
    assert alpha[0, 1, 0] == 1.0 and (alpha < 1).any()
    # ‖h‖ = 0 (both value projections zero): α is ‖z‖ β / (1 + eps), as the release computes it.
    silent = jax.tree.map(jnp.zeros_like, params)
    silent["norm"] = params["norm"]
    _, state = apply(silent, z, v, a)
    np.testing.assert_allclose(state["intermediates"]["alpha"][0],
                               np.minimum(np.linalg.norm(z, axis=-1, keepdims=True) * 0.1 / (1 + 1e-6), 1), rtol=1e-6)


PAPER_SENTENCE = "where W_g, W_h are weight matrices and b_g, b_h are scalar biases"


def test_paper_preset_has_the_papers_scalar_mag_biases():
    """The paper (Sec. 3.2, Long-history Embedding Fusion), after its equations for g and h:
    "where $\\vect{W}_g, \\vect{W}_h$ are weight matrices and $b_g, b_h$ are scalar biases."
    The `paper` preset follows it; the release (and every config stored before the switch, the
    bundled model's included) has (d,) vectors."""
    import pathlib
    import re

    paper = pathlib.Path(__file__).resolve().parents[2] / "shared" / "paper" / "robust_dancer_paper.tex"
    if paper.exists():  # the sentence quoted above is the paper's own
        text = re.sub(r"\$|\\vect\{([^}]*)\}", lambda m: m.group(1) or "", paper.read_text())
        assert PAPER_SENTENCE in " ".join(text.split())
    from rd_jax.model.config import ModelConfig
    assert get_config("paper").mag_bias == "scalar"
    assert get_config("tiny").mag_bias == get_config("released").mag_bias == ModelConfig().mag_bias == "vector"
    assert ModelConfig.from_dict({k: v for k, v in get_config("tiny").to_dict().items() if k != "mag_bias"}
                                 ).mag_bias == "vector"


def numpy_scalar_mag(p, z, e, beta=0.1):
    """SPEC §2 with b_g, b_h scalars: g = ReLU(W_g [z; e] + b_g), h = g ⊙ (W_h e) + b_h."""
    gate = np.maximum(np.concatenate([z, e], -1) @ p["gate"]["kernel"] + p["gate_bias"], 0)
    h = gate * (e @ p["history"]["kernel"]) + p["history_bias"]
    alpha = np.minimum(np.linalg.norm(z, axis=-1, keepdims=True)
                       / (np.linalg.norm(h, axis=-1, keepdims=True) + 1e-6) * beta, 1)
    return numpy_affine_layer_norm(z + alpha * h, p["norm"])


@pytest.mark.parametrize("mag_bias, shapes", [
    ("scalar", {"gate_bias": (), "history_bias": (), "gate": {"kernel": (2 * DIM, DIM)}}),
    ("vector", {"history_bias": (DIM,), "gate": {"kernel": (2 * DIM, DIM), "bias": (DIM,)}}),
])
def test_mag_biases_are_scalars_or_vectors_as_the_switch_says(mag_bias, shapes):
    config = get_config("tiny", model_dim=DIM, mag_bias=mag_bias)
    rng = np.random.default_rng(4)
    z, e = (rng.normal(size=(BATCH, TIME, DIM)).astype(np.float32) for _ in range(2))
    module = MultimodalAdaptationGate(config)
    params = module.init(jax.random.key(0), z, e, deterministic=True)["params"]
    found = jax.tree.map(lambda x: x.shape, {k: v for k, v in params.items() if k in shapes})
    assert found == shapes
    params = jax.tree.map(lambda x: jnp.asarray(rng.normal(size=x.shape), jnp.float32), params)
    out = module.apply({"params": params}, z, e, deterministic=True)
    reference = numpy_scalar_mag if mag_bias == "scalar" else numpy_mag
    np.testing.assert_allclose(out, reference(jax.tree.map(np.asarray, params), z, e), atol=1e-4)
    if mag_bias == "scalar":  # one number added to every channel: a zero gate leaves h = b_h everywhere
        params["gate"]["kernel"] = jnp.zeros_like(params["gate"]["kernel"])
        params["gate_bias"] = jnp.asarray(-1.0)
        _, state = module.apply({"params": params}, z, e, deterministic=True, mutable=["intermediates"])
        np.testing.assert_allclose(state["intermediates"]["h"][0], np.full(z.shape, float(params["history_bias"])),
                                   rtol=1e-6)


def test_scalar_biases_are_refused_with_the_releases_two_branch_mag():
    with pytest.raises(ValueError, match="two-branch MAG has its Linear layers' vector biases"):
        get_config("released", mag_bias="scalar")
