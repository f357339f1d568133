"""The training objective against a direct composition of the model's methods and losses."""
import chex
import jax
import numpy as np

from rd_jax.model import losses
from rd_jax.model.robust_dancer import RobustDancer
from rd_jax.training import config as config_lib, objective


def random_params(model, history_frames, rng):
    """Random values in the model's parameter shapes: any parameters will do here, and this
    avoids compiling the initialisers."""
    shapes = jax.eval_shape(lambda key: objective.init_params(model, key, history_frames), jax.random.key(0))
    return jax.tree.map(lambda s: (0.2 * rng.normal(size=s.shape)).astype(s.dtype), shapes)


def test_loss_is_teacher_forced_reconstruction_plus_triplet_on_music_style():
    # One generator layer keeps compilation short; the objective does not depend on depth.
    config = config_lib.apply_overrides(config_lib.get_preset("tiny"),
                                        ["model.mag_after_layer=1", "model.generator_layers=1"])
    model = RobustDancer(config.model)
    history_frames = 24
    rng = np.random.default_rng(0)
    params = random_params(model, history_frames, rng)
    batch = objective.example_batch(config.model, history_frames, batch_size=3)
    for name, value in batch.items():
        if value.dtype == np.float32:
            batch[name] = rng.normal(size=value.shape).astype(np.float32)
    batch["beats"] = rng.integers(0, 41, size=batch["beats"].shape).astype(np.int32)
    batch["history_mask"][0, 20:] = False
    chex.assert_shape(batch["motion"], (3, 47, 221))
    loss_fn = objective.make_loss_fn(model)

    def reference():
        variables = {"params": params}
        out = model.apply(variables, batch["motion"][:, :40], batch["beats"], batch["music_exemplar"],
                          batch["motion_exemplar"], batch["history"], batch["history_mask"], deterministic=True)
        encode = lambda music: model.apply(variables, music, True, method=RobustDancer.encode_music_style)
        return losses.total_loss(out["prediction"], batch["motion"][:, 40:], out["music_style"],
                                 encode(batch["music_positive"]), encode(batch["music_negative"]))

    @jax.jit
    def everything():
        return (loss_fn(params, batch, jax.random.key(1), True), reference(),
                loss_fn(params, batch, jax.random.key(1), False)[0],
                loss_fn(params, batch, jax.random.key(2), False)[0])

    (loss, terms), (expected_loss, expected_terms), noisy_1, noisy_2 = everything()
    assert set(terms) == {"rotation", "root", "contact", "triplet"}
    np.testing.assert_allclose(loss, expected_loss, rtol=1e-5)
    for name in terms:
        np.testing.assert_allclose(terms[name], expected_terms[name], rtol=1e-5, atol=1e-6)
    assert float(terms["triplet"]) > 0 and np.isfinite(float(loss))
    # Dropout makes the training loss depend on the key.
    assert float(noisy_1) != float(noisy_2)


def test_input_noise_perturbs_pose_values_only_and_is_keyed():
    window = np.zeros((4, 40, 221), np.float32)
    window[..., 219:] = 1.0
    noisy = np.asarray(objective.noisy_window(window, jax.random.key(0), 0.05))
    chex.assert_shape(noisy, window.shape)
    np.testing.assert_array_equal(noisy[..., 219:], 1.0)  # contacts stay clean
    assert abs(noisy[..., :219].std() - 0.05) < 0.002 and abs(noisy[..., :219].mean()) < 0.002
    again = np.asarray(objective.noisy_window(window, jax.random.key(0), 0.05))
    np.testing.assert_array_equal(noisy, again)
    assert not np.array_equal(noisy, np.asarray(objective.noisy_window(window, jax.random.key(1), 0.05)))
    assert objective.noisy_window(window, jax.random.key(0), 0.0) is window
