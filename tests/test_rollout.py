"""The jitted lax.scan rollout equals the model called step by step with a growing history.

The reference below is the plain definition of SPEC §4: at step t, call RobustDancer.__call__
on frames [t−40, t), beats [t−40, t+7), the music window [t−40, t) and the *whole* history so
far with an all-True mask, keep the first `stride` predicted frames (rotations
re-orthonormalised), append them. The rollout instead keeps fixed-capacity buffers, adds one
key per new frame and runs in bucketed jitted chunks; both must agree to float tolerance.

Keys built during the rollout (j ≥ 31) first become usable at t = 48 (their 7 value frames must
exist), so every comparison runs past that point.
"""
import dataclasses
import functools
import warnings

import chex
import jax
import numpy as np
import pytest

import numpy_corrections as ref
from model_testing import small_model
from rd_jax import motion
from rd_jax.generation import rollout as rollout_module
from rd_jax.generation.rollout import _chunk_program, rollout
from rd_jax.model import RobustDancer
from rd_jax.rollout_config import RolloutConfig

SONG_FRAMES = 49
BATCH = 2
CHUNK = 8


@pytest.fixture(scope="module")
def song():
    model, params = small_model(seed=3)
    rng = np.random.default_rng(5)
    inputs = dict(seed_frames=rng.normal(size=(BATCH, 40, 221)).astype(np.float32),
                  music_features=rng.normal(size=(BATCH, SONG_FRAMES + 15, 32)).astype(np.float32),
                  frames_to_next_beat=rng.integers(0, 41, size=(BATCH, SONG_FRAMES + 15)).astype(np.int32),
                  motion_exemplar=rng.normal(size=(BATCH, 40, 221)).astype(np.float32))
    inputs["seed_frames"] = np.asarray(motion.rigid_frames(inputs["seed_frames"]))  # genuine rotations, as in data
    # The reference calls the model once per history length; jit caches one program per length
    # (compiled without optimisation: the reference need not be fast, only plain).
    call = jax.jit(lambda params, *args: model.apply(params, *args)["prediction"],
                   compiler_options={"xla_backend_optimization_level": 0})
    return model, params, inputs, call


@pytest.fixture(scope="module")
def conditioned(song):
    """(model, params, reference call, one song's inputs, statistics) of a model with standardised,
    horizontally invariant inputs with velocities (rd_jax.model.conditioning); the seed stands 5 m
    off the origin, far outside the random statistics."""
    _, _, inputs, _ = song
    rng = np.random.default_rng(8)
    stats = dict(motion_mean=tuple(rng.normal(size=221)), motion_std=tuple(rng.uniform(0.05, 2, 221)),
                 music_mean=tuple(rng.normal(size=32)), music_std=tuple(rng.uniform(0.5, 2, 32)))
    model, params = small_model(seed=3, root_xz_relative=True, velocity_input=True, **stats)
    x = one(inputs, 0)
    x["seed_frames"] = x["seed_frames"] + np.float32(5.0) * np.eye(221, dtype=np.float32)[0]
    call = jax.jit(lambda params, *args: model.apply(params, *args)["prediction"],
                   compiler_options={"xla_backend_optimization_level": 0})
    return model, params, call, x, stats


def reference_rollout(call, params, inputs, num_frames, stride=1, music_exemplar=None, beat_cap=40,
                      constrain=None):
    """One song (batch axis of 1): one model call per step with the whole history so far;
    `constrain(new_frames, previous_frame)` (numpy, (1, stride, 221) and (1, 221)) corrects each
    step's frames before they are kept."""
    beats = np.concatenate([inputs["frames_to_next_beat"][:, :num_frames], np.full((1, 14), beat_cap, np.int32)], 1)
    music = inputs["music_features"]
    frames = inputs["seed_frames"]
    for t in range(40, num_frames, stride):
        music_window = music[:, t - 40:t] if music_exemplar is None else music_exemplar
        prediction = call(params, frames[:, t - 40:t], beats[:, t - 40:t + 7], music_window, inputs["motion_exemplar"],
                          frames[:, :t], np.ones((1, t), bool))
        new = motion.rigid_frames(prediction[:, :stride])
        if constrain is not None:
            new = constrain(new, frames[:, -1])
        frames = np.concatenate([frames, np.asarray(new)], axis=1)
    return frames[:, :num_frames]


def one(inputs, b):
    return {name: value[b:b + 1] for name, value in inputs.items()}


def test_batched_rollout_of_two_lengths_equals_step_by_step_calls(song):
    model, params, inputs, call = song
    lengths = np.array([SONG_FRAMES, 45])
    frames = rollout(model, params, **inputs, num_frames=lengths, chunk_steps=CHUNK)
    chex.assert_shape(frames, (BATCH, SONG_FRAMES, 221))
    chex.assert_type(frames, np.float32)
    np.testing.assert_array_equal(frames[:, :40], inputs["seed_frames"])
    np.testing.assert_array_equal(frames[1, 45:], 0.0)  # past the shorter dance's end
    for b, length in enumerate(lengths):
        np.testing.assert_allclose(frames[b:b + 1, :length], reference_rollout(call, params, one(inputs, b), length),
                                   rtol=1e-4, atol=1e-4)
    # Fed-back rotations are re-orthonormalised: proper rotations.
    rotations = frames[0, 40:, motion.ROTATIONS].reshape(-1, 3, 3).astype(np.float64)
    np.testing.assert_allclose(rotations @ rotations.transpose(0, 2, 1), np.broadcast_to(np.eye(3), rotations.shape),
                               atol=1e-5)
    np.testing.assert_allclose(np.linalg.det(rotations), 1.0, atol=1e-5)


def test_unbatched_songs_of_one_bucket_share_one_program(song):
    model, params, inputs, call = song
    program = _chunk_program(model.config, 1, CHUNK, False, False)
    compiled_before = program._cache_size()
    batched = rollout(model, params, **inputs, num_frames=np.array([SONG_FRAMES, 45]), chunk_steps=CHUNK)
    alone = rollout(model, params, **one(inputs, 1), num_frames=45, chunk_steps=CHUNK)  # 5 steps
    longer = rollout(model, params, **one(inputs, 0), num_frames=48, chunk_steps=CHUNK)  # 8 steps, same bucket
    chex.assert_shape([alone, longer], [(1, 45, 221), (1, 48, 221)])
    # B = 1 and B = 2 programs order their float32 reductions differently, and every step's
    # frame is fed back: the same float tolerance as against the reference.
    np.testing.assert_allclose(alone[0], batched[1, :45], rtol=1e-4, atol=1e-4)
    # (Not batched[0, :48]: a 48-frame song has no beats after frame 47, the 49-frame one has.)
    np.testing.assert_allclose(longer, reference_rollout(call, params, one(inputs, 0), 48), rtol=1e-4, atol=1e-4)
    assert program._cache_size() - compiled_before <= 1  # one program for B=1 and both lengths


def test_stride_and_fixed_music_exemplar(song):
    model, params, inputs, call = song
    # Stride 7: steps at t = 40, 47, 54; the last one attends to the 7 keys built at t = 40.
    # The music exemplar is fixed instead of the music of each step's input frames.
    exemplar = inputs["music_features"][:1, 3:43] * 0.5
    frames = rollout(model, params, **one(inputs, 0), num_frames=56, stride=7, music_exemplar=exemplar,
                     chunk_steps=CHUNK)
    chex.assert_shape(frames, (1, 56, 221))
    expected = reference_rollout(call, params, one(inputs, 0), 56, stride=7, music_exemplar=exemplar)
    np.testing.assert_allclose(frames, expected, rtol=1e-4, atol=1e-4)


def test_rollout_corrects_every_frame_as_the_numpy_reference_corrects_each_step(conditioned):
    """RolloutConfig's corrections reach each step: the rollout equals the reference whose every
    step's frames are corrected by the numpy chain of tests/numpy_corrections.py (joint limits
    from the model's statistics, upright, planted feet by contact and on the floor, the seed's
    floor), at stride 1 and at stride 3 (three frames corrected one after the other)."""
    model, params, call, x, stats = conditioned
    sigmas = 0.1
    settings = RolloutConfig(ground=True, plant_feet=True, plant_floor_feet=True, upright_deg=10.0,
                             joint_limit_sigmas=sigmas)
    limits = ref.joint_limits(stats["motion_mean"], stats["motion_std"], sigmas)
    floor = np.stack([ref.joints_of(f) for f in x["seed_frames"][0]])[..., 1].min()
    flags = dict(ground=True, plant_feet=True, plant_floor_feet=True, upright_deg=10.0, limits=limits)
    constrain = lambda new, previous: ref.constrain(np.asarray(new)[0], previous[0], floor, **flags)[None].astype(
        np.float32)
    corrected = {}
    for stride in (1, 3):
        corrected[stride] = rollout(model, params, **x, num_frames=SONG_FRAMES, stride=stride, chunk_steps=CHUNK,
                                    settings=settings)
        expected = reference_rollout(call, params, x, SONG_FRAMES, stride=stride, constrain=constrain)
        np.testing.assert_allclose(corrected[stride], expected, rtol=1e-4, atol=1e-4, err_msg=f"stride {stride}")
    free = rollout(model, params, **x, num_frames=SONG_FRAMES, chunk_steps=CHUNK)  # the program of the test below
    assert np.abs(free[0, 40:, :3] - corrected[1][0, 40:, :3]).max() > 1e-2  # the root moved
    angles = lambda f: np.stack([[np.linalg.norm(ref.log_map(mean.T @ r)) for mean, r in
                                  zip(limits[0][1:], ref.rotations_of(frame)[1:])] for frame in f[0, 40:]])
    assert (angles(free) > limits[1][1:] + 1e-2).any()  # the limits had work to do
    for frames in corrected.values():
        assert (angles(frames) <= limits[1][1:] + 1e-4).all()
        assert all(ref.tilt_deg(frame) <= 10.0 + 1e-3 for frame in frames[0, 40:])
        lowest = np.stack([ref.joints_of(f) for f in frames[0, 40:]])[..., 1].min(axis=1)
        np.testing.assert_allclose(lowest, floor, atol=1e-4)  # on the seed's floor


def test_the_settings_the_program_does_not_read_share_its_compilation(song):
    """beat_source (the caller's beats) does not key the compiled program; dropout_sampling is
    sampling with key 0 when no key is given, and the sampling rate keys only stochastic ones."""
    model, params, inputs, _ = song
    x = one(inputs, 0)
    settings = RolloutConfig(ground=True, upright_deg=10.0)
    run = lambda s, rng=None: rollout(model, params, **x, num_frames=44, chunk_steps=CHUNK, settings=s, rng=rng)
    deterministic = run(settings)
    program = _chunk_program(model.config, 1, CHUNK, False, False, settings)
    compiled = program._cache_size()
    np.testing.assert_array_equal(run(dataclasses.replace(settings, beat_source="beat_track", sampling_dropout=0.2,
                                                          motion_exemplar="seed")), deterministic)
    assert program._cache_size() == compiled
    assert settings.program_settings(False) == dataclasses.replace(settings, beat_source="beat_track",
                                                                   dropout_sampling=True).program_settings(False)
    # the motion exemplar arrives as frames: which clip it is does not key a compilation
    seeded = dataclasses.replace(settings, motion_exemplar="seed")
    assert settings.program_settings(True) == seeded.program_settings(True)
    sampled = run(dataclasses.replace(settings, dropout_sampling=True))
    np.testing.assert_array_equal(sampled, run(settings, jax.random.key(0)))
    assert np.abs(sampled - deterministic).max() > 1e-4
    np.testing.assert_array_equal(run(dataclasses.replace(settings, dropout_sampling=True), jax.random.key(2)),
                                  run(settings, jax.random.key(2)))  # the caller's key wins


def test_dropout_sampling_is_reproducible_per_key(song):
    model, params, inputs, _ = song
    x = one(inputs, 0)
    sample = lambda rng: rollout(model, params, **x, num_frames=44, rng=rng, chunk_steps=CHUNK)
    first = sample(jax.random.key(1))
    np.testing.assert_array_equal(sample(jax.random.key(1)), first)
    assert np.abs(sample(jax.random.key(2)) - first).max() > 1e-4
    assert np.abs(sample(None) - first).max() > 1e-4
    # the rate comes from the settings (0: the model's own rate)
    own_rate = dataclasses.replace(model.config, dropout=0.3)
    at_rate = lambda rate: rollout(RobustDancer(own_rate), params, **x, num_frames=44, rng=jax.random.key(1),
                                   chunk_steps=CHUNK, settings=RolloutConfig(sampling_dropout=rate))
    np.testing.assert_array_equal(at_rate(0.3), at_rate(0.0))
    assert np.abs(at_rate(0.05) - at_rate(0.3)).max() > 1e-4


def test_bad_inputs_are_rejected_with_the_reason(song):
    model, params, inputs, _ = song
    with pytest.raises(ValueError, match="seed_frames must have shape"):
        rollout(model, params, **dict(inputs, seed_frames=inputs["seed_frames"][:, :30]))
    with pytest.raises(ValueError, match="music_features contains NaN"):
        rollout(model, params, **dict(inputs, music_features=inputs["music_features"] * np.nan))
    with pytest.raises(ValueError, match="num_frames"):
        rollout(model, params, **inputs, num_frames=40)
    with pytest.raises(ValueError, match="stride"):
        rollout(model, params, **inputs, stride=8)


def test_rollout_of_a_conditioned_model_equals_step_by_step_calls(conditioned):
    """Standardised, horizontally invariant inputs with velocities (rd_jax.model.conditioning) are applied
    inside the model, so the buffered keys and values built frame by frame still match; the
    seed stands 5 m off the origin, far outside the random statistics."""
    model, params, call, x, _ = conditioned
    frames = rollout(model, params, **x, num_frames=SONG_FRAMES, chunk_steps=CHUNK)
    np.testing.assert_allclose(frames, reference_rollout(call, params, x, SONG_FRAMES), rtol=1e-4, atol=1e-4)


def test_music_window_of_step_t_is_the_paired_exemplar_of_targets_from_t(aist_cache, monkeypatch):
    """One music window convention in training, validation and generation: a prediction of
    frames from t on is conditioned on the music of its input frames, [t − 40, t) (as the
    release). The windows the rollout encodes are recorded and compared with the paired
    sampler's exemplars of windows of the same piece whose targets start at t."""
    from rd_jax.data.cache import load_cache
    from rd_jax.data.sampler import Sampler

    dataset = load_cache(aist_cache)
    piece = dataset.music["mBR0"]
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message="skipping 1 sequence")
        sampler = Sampler(dataset, batch_size=16, seed=0, paired=True, mirror=False)
    exemplars = {}  # first target frame t -> music exemplar, for the windows of mBR0's dances
    for split, batches in (("train", [sampler.next_batch() for _ in range(4)]),
                           ("val", sampler.validation_batches("val"))):
        dances = [r for r in dataset.split(split) if r.music_id == "mBR0" and not r.too_short]
        for batch in batches:
            for b in range(len(batch["motion"])):
                for record in dances:
                    match = np.flatnonzero((record.frames == batch["motion"][b, 0]).all(axis=1))
                    if len(match):
                        exemplars[int(match[0]) + 40] = batch["music_exemplar"][b]
    assert len(exemplars) >= 4 and 87 in exemplars  # training windows and validation's second

    encoded = []  # (1, 40, 32) per step, in step order
    encode = RobustDancer.music_style_term

    def recording_encode(module, music_window, deterministic=True):
        jax.debug.callback(lambda window: encoded.append(np.asarray(window)), music_window, ordered=True)
        return encode(module, music_window, deterministic)

    monkeypatch.setattr(RobustDancer, "music_style_term", recording_encode)
    # A fresh program cache, so the rollout is traced with the recording encoder.
    monkeypatch.setattr(rollout_module, "_chunk_program", functools.lru_cache(_chunk_program.__wrapped__))
    model, params = small_model()
    last = max(exemplars)
    rng = np.random.default_rng(0)
    rollout(model, params, seed_frames=np.asarray(motion.rigid_frames(rng.normal(size=(1, 40, 221)).astype(np.float32))),
            music_features=piece.features[None], frames_to_next_beat=piece.frames_to_next_beat[None],
            motion_exemplar=rng.normal(size=(1, 40, 221)).astype(np.float32), num_frames=last + 1,
            chunk_steps=last - 39)
    assert len(encoded) == last - 39  # one window per step t = 40 .. last
    for t in range(40, last + 1):
        np.testing.assert_array_equal(encoded[t - 40][0], piece.features[t - 40:t])
    for t, exemplar in exemplars.items():
        np.testing.assert_array_equal(encoded[t - 40][0], exemplar, err_msg=f"t = {t}")
