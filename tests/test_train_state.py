"""Learning-rate schedule, clipped Adam against a NumPy reference, and the jitted train step."""
import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from rd_jax.training import config as config_lib, parallel, state as state_lib


@pytest.fixture(scope="module")
def paper_config():
    return config_lib.get_preset("paper")


def test_schedule_drops_tenfold_at_the_absolute_boundaries(paper_config):
    schedule = state_lib.learning_rate_schedule(paper_config)
    steps = [0, 1, 34_999, 35_000, 59_999, 60_000, 99_999]
    expected = [1e-4, 1e-4, 1e-4, 1e-5, 1e-5, 1e-6, 1e-6]
    np.testing.assert_allclose([float(schedule(s)) for s in steps], expected, rtol=1e-6)
    # A shorter run keeps the same boundaries rather than rescaling them.
    short = config_lib.apply_overrides(paper_config, ["steps=1000"])
    assert float(state_lib.learning_rate_schedule(short)(999)) == pytest.approx(1e-4)


def reference_clipped_adam(params, gradients, learning_rates, clip, b1=0.9, b2=0.999, eps=1e-8):
    """Textbook Adam on globally clipped gradients, one array at a time, in float64."""
    params = {k: np.asarray(v, np.float64) for k, v in params.items()}
    m = {k: np.zeros_like(v) for k, v in params.items()}
    v2 = {k: np.zeros_like(v) for k, v in params.items()}
    for t, (grads, lr) in enumerate(zip(gradients, learning_rates), start=1):
        norm = np.sqrt(sum(np.sum(np.square(g)) for g in grads.values()))
        scale = min(1.0, clip / norm)
        for k in params:
            g = grads[k] * scale
            m[k] = b1 * m[k] + (1 - b1) * g
            v2[k] = b2 * v2[k] + (1 - b2) * g * g
            m_hat, v_hat = m[k] / (1 - b1 ** t), v2[k] / (1 - b2 ** t)
            params[k] = params[k] - lr * m_hat / (np.sqrt(v_hat) + eps)
    return params


def test_optimizer_is_globally_clipped_adam_on_the_schedule():
    config = config_lib.apply_overrides(config_lib.get_preset("tiny"),
                                        ["learning_rate=0.01", "lr_boundaries=2", "lr_decay=0.5"])
    rng = np.random.default_rng(0)
    params = {"w": rng.normal(size=(3, 4)).astype(np.float32), "b": rng.normal(size=4).astype(np.float32)}
    # Large gradients (clipped) then small ones (below the clip norm).
    gradients = [{k: (rng.normal(size=v.shape) * scale).astype(np.float32) for k, v in params.items()}
                 for scale in (10.0, 5.0, 0.01, 0.02)]
    optimizer = state_lib.make_optimizer(config)
    opt_state, current = optimizer.init(params), params
    for grads in gradients:
        updates, opt_state = optimizer.update(grads, opt_state, current)
        current = jax.tree.map(lambda p, u: p + u, current, updates)
    expected = reference_clipped_adam(params, gradients, [0.01, 0.01, 0.005, 0.005], clip=1.0)
    for k in params:
        np.testing.assert_allclose(current[k], expected[k], rtol=1e-5, atol=1e-6)


def toy_loss(params, batch, rng, deterministic):
    """Linear regression with dropout on the inputs; reports the dropout key's first uniform."""
    x = batch["x"]
    if not deterministic:
        x = x * jax.random.bernoulli(rng, 0.75, x.shape) / 0.75
    error = jnp.mean(jnp.square(x @ params["w"] + params["b"] - batch["y"]))
    return error, {"mse": error, "key_probe": jax.random.uniform(rng)}


def toy_setup(config):
    rng = np.random.default_rng(1)
    params = {"w": jnp.asarray(rng.normal(size=(5, 2)), jnp.float32), "b": jnp.zeros(2)}
    batch = {"x": rng.normal(size=(8, 5)).astype(np.float32), "y": rng.normal(size=(8, 2)).astype(np.float32)}
    optimizer = state_lib.make_optimizer(config)
    mesh = parallel.make_mesh()
    step = state_lib.make_train_step(toy_loss, optimizer, state_lib.learning_rate_schedule(config), mesh)
    return state_lib.create_train_state(params, optimizer), parallel.place_batch(batch, mesh), step


def test_train_step_updates_state_reports_metrics_and_donates():
    config = config_lib.apply_overrides(config_lib.get_preset("tiny"), ["learning_rate=0.05"])
    state, batch, train_step = toy_setup(config)
    base_rng = jax.random.key(7)
    old_params = state.params
    losses = []
    for _ in range(30):
        state, metrics = train_step(state, batch, base_rng)
        losses.append(float(metrics["loss"]))
    assert old_params["w"].is_deleted(), "the state argument should be donated"
    chex.assert_shape(state.params["w"], (5, 2))
    assert int(state.step) == 30
    assert set(metrics) == {"loss", "mse", "key_probe", "grad_norm", "learning_rate"}
    assert float(metrics["learning_rate"]) == pytest.approx(0.05)
    assert float(metrics["grad_norm"]) > 0
    assert np.mean(losses[-5:]) < 0.8 * np.mean(losses[:5])


def test_train_step_dropout_key_is_fold_in_of_base_key_and_step():
    config = config_lib.get_preset("tiny")
    state, batch, train_step = toy_setup(config)
    base_rng = jax.random.key(3)
    probes = []
    for step in range(3):
        state, metrics = train_step(state, batch, base_rng)
        expected = jax.random.uniform(state_lib.step_rng(base_rng, step))
        assert float(metrics["key_probe"]) == float(expected)
        probes.append(float(metrics["key_probe"]))
    assert len(set(probes)) == 3


def test_eval_step_is_deterministic_and_matches_the_loss():
    config = config_lib.get_preset("tiny")
    state, batch, _ = toy_setup(config)
    eval_step = state_lib.make_eval_step(toy_loss)
    first, second = eval_step(state.params, batch), eval_step(state.params, batch)
    assert float(first["loss"]) == float(second["loss"]) == float(first["mse"])
    expected = np.mean(np.square(np.asarray(batch["x"]) @ np.asarray(state.params["w"]) - np.asarray(batch["y"])))
    assert float(first["loss"]) == pytest.approx(expected, rel=1e-5)


def test_clip_is_optax_clip_by_global_norm_up_to_rounding_with_the_same_state():
    """state.clip_by_global_norm (a multiplication XLA fuses into Adam) against optax's: the
    same state tree (checkpoints of either load into the other), bitwise the same updates below
    the clip norm, the same to float rounding above it."""
    import optax

    rng = np.random.default_rng(3)
    tree = {"a": jnp.asarray(rng.standard_normal((64, 48), np.float32)),
            "b": {"c": jnp.asarray(rng.standard_normal((7,), np.float32))}}
    ours, theirs = state_lib.clip_by_global_norm(1.0), optax.clip_by_global_norm(1.0)
    assert (jax.tree_util.tree_structure(ours.init(tree)) == jax.tree_util.tree_structure(theirs.init(tree)))
    for scale, exact in ((1e-3, True), (10.0, False)):
        updates = jax.tree.map(lambda x: x * scale, tree)
        mine = jax.jit(lambda u: ours.update(u, ours.init(u))[0])(updates)
        reference = jax.jit(lambda u: theirs.update(u, theirs.init(u))[0])(updates)
        for x, y in zip(jax.tree_util.tree_leaves(mine), jax.tree_util.tree_leaves(reference)):
            if exact:
                np.testing.assert_array_equal(x, y)
            else:
                np.testing.assert_allclose(x, y, rtol=3e-7, atol=0)
        assert float(optax.global_norm(mine)) == pytest.approx(1.0 if not exact else 1e-3 * float(
            optax.global_norm(tree)), rel=1e-6)
