"""rd_jax.generation.guidance: beat_dip against a numpy reference, and the guided prediction's
choice among latent draws against the same choice made in numpy, with a stand-in model whose
prediction is a known function of its latent."""
import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import numpy_corrections as ref
from model_testing import small_config
from rd_jax.generation import guidance
from rd_jax.model.robust_dancer import latent_draw

LATENT = 4


def reference_beat_dip(predicted, previous, on_beat):
    """(K, S, 221) candidates after (221,) previous, (S,) bool -> (K,) mean root-relative joint
    speed on the beat frames over that of all S frames; 0 without a beat."""
    scores = []
    for candidate in predicted:
        joints = np.stack([ref.joints_of(f) for f in np.concatenate([previous[None], candidate])])
        relative = joints - joints[:, :1]
        speed = np.array([np.linalg.norm(relative[s + 1] - relative[s], axis=-1).mean() for s in range(len(candidate))])
        scores.append(speed[on_beat].mean() / speed.mean() if on_beat.any() else 0.0)
    return np.array(scores)


def elbow_frames(angles):
    """(..., S) angles -> (..., S, 221) float32 rest-pose frames at 0.9 m whose left elbow (joint
    18) is turned by each angle about the vertical (jnp, so a stand-in model can build them)."""
    c, s = jnp.cos(angles), jnp.sin(angles)
    zero, one = jnp.zeros_like(c), jnp.ones_like(c)
    elbow = jnp.stack([jnp.stack([c, zero, s], -1), jnp.stack([zero, one, zero], -1), jnp.stack([-s, zero, c], -1)], -2)
    rotations = jnp.broadcast_to(jnp.eye(3), angles.shape + (24, 3, 3)).at[..., 18, :, :].set(elbow)
    root = jnp.broadcast_to(jnp.array([0.0, 0.9, 0.0]), angles.shape + (3,))
    return jnp.concatenate([root, rotations.reshape(angles.shape + (216,)), jnp.ones(angles.shape + (2,))], -1)


def test_beat_dip_equals_the_reference_on_random_poses():
    rng = np.random.default_rng(0)
    predicted = ref.random_frames(rng, 2 * 3 * 7, spread=0.3).reshape(2, 3, 7, 221)
    previous = ref.random_frames(rng, 2, spread=0.3)
    on_beat = np.array([[False, True, False, False, True, False, False], [False] * 7])
    score = np.asarray(guidance.beat_dip(jnp.asarray(predicted), jnp.asarray(previous), jnp.asarray(on_beat)))
    chex.assert_shape(score, (2, 3))
    for b in range(2):
        np.testing.assert_allclose(score[b], reference_beat_dip(predicted[b], previous[b], on_beat[b]), rtol=1e-4)
    np.testing.assert_array_equal(score[1], 0.0)


def test_step_latent_is_one_draw_per_hold():
    config, key = small_config(latent_dim=LATENT), jax.random.key(3)
    for generated in (0, 4, 5, 11):
        np.testing.assert_array_equal(guidance.step_latent(config, key, generated, 5, 2),
                                      latent_draw(config, key, generated // 5, 2))


@pytest.mark.parametrize("t", [40, 43, 45])
def test_guided_prediction_holds_the_draw_that_slows_most_on_the_beats(t):
    """Stand-in model: candidate n's 7 frames turn the elbow by cumsum(0.05 + 0.3 |z_n[s mod 4]|),
    so each latent z has its own speed profile. At a draw (t - 40 = 0 or 5 with hold 5) the
    guided step returns the prediction and latent of the candidate of lowest numpy beat_dip;
    between draws (t = 43) the held latent's prediction."""
    config = small_config(latent_dim=LATENT)
    batch, candidates, hold, w = 2, 5, 5, config.window
    rng = np.random.default_rng(1)
    window = np.asarray(elbow_frames(jnp.asarray(rng.uniform(0, 1, (batch, w)), jnp.float32)))
    beats = np.full((batch, w + 7), 40, np.int32)
    beats[0, w + 2] = beats[1, w + 5] = 0
    context = {"rows": jnp.asarray(rng.normal(size=(batch, 3)), jnp.float32), "shared": jnp.ones((1, 2))}
    held = jnp.asarray(rng.normal(size=(batch, LATENT)), jnp.float32)

    def predict(window_rows, beat_rows, context_rows, latent):
        rows = latent.shape[0]
        chex.assert_shape([window_rows, beat_rows, context_rows["rows"], context_rows["shared"]],
                          [(rows, w, 221), (rows, w + 7), (rows, 3), (1, 2)])
        speeds = 0.05 + 0.3 * jnp.abs(latent[:, jnp.arange(7) % LATENT])
        return elbow_frames(jnp.cumsum(speeds, axis=1))

    key = jax.random.key(7)
    step = jax.jit(lambda t: guidance.guided_prediction(config, predict, jnp.asarray(window), jnp.asarray(beats),
                                                        context, key, held, t, candidates=candidates, hold=hold))
    prediction, latent = step(jnp.int32(t))
    chex.assert_shape([prediction, latent], [(batch, 7, 221), (batch, LATENT)])
    if (t - w) % hold:
        expected_latent = np.asarray(held)
    else:
        keys = [key] + [jax.random.fold_in(key, k) for k in range(1, candidates)]
        draws = np.stack([np.asarray(latent_draw(config, k, (t - w) // hold, batch)) for k in keys], axis=1)
        expected_latent, chosen = [], []
        for b in range(batch):
            futures = np.stack([np.asarray(predict(jnp.asarray(window[b:b + 1]), beats[b:b + 1],
                                                   {"rows": context["rows"][b:b + 1], "shared": context["shared"]},
                                                   jnp.asarray(draws[b, k:k + 1])))[0] for k in range(candidates)])
            scores = reference_beat_dip(futures, window[b, -1], beats[b, w:] == 0)
            assert np.ptp(scores) > 1e-2  # the candidates differ on the beat
            chosen.append(int(np.argmin(scores)))
            expected_latent.append(draws[b, chosen[-1]])
        expected_latent = np.stack(expected_latent)
        assert any(chosen), "the test should see a draw other than the unguided one chosen"
    np.testing.assert_array_equal(latent, expected_latent)
    np.testing.assert_allclose(prediction, predict(jnp.asarray(window), beats, context, jnp.asarray(expected_latent)),
                               atol=1e-6)
