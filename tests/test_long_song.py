"""A 10-minute dance (12000 frames) from the bundled model, rolled out without corrections:
finite, its body never frozen, rigid rotations fed back, and memory that is the history buffers
plus a small constant.

The bundled model (the size of the `tiny` preset) and not the tests' 20-step tiny run: that
run's body nearly stops within 40 s (root-relative joint speed 0.065 -> 0.003 m/s) while its
root glides on, which only a criterion on world joints let pass.

The song is a fixture track repeated to 10 minutes, as the paper's long-term experiment
repeats its test music (and as `generate --seconds` does).
"""
import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from rd_jax import motion, workdir
from rd_jax.bundled import BUNDLED_MODEL
from rd_jax.data import music, seeds
from rd_jax.generation import inputs, rollout
from rd_jax.model import RobustDancer

MINUTES = 10
FRAMES = MINUTES * 60 * motion.FPS
WINDOW_FRAMES = 20 * motion.FPS


@pytest.fixture(scope="module")
def long_run(aist_tree):
    """{"run": the prepared RolloutRun, "compiled": its chunk program, "dance": (1, 12000, 221),
    "config": the ModelConfig} for one 10-minute dance."""
    loaded = workdir.load_checkpoint_for_inference(BUNDLED_MODEL)
    model = RobustDancer(loaded.model_config)
    analysis = music.analyze_music(aist_tree.music_dir / "mBR1.wav")
    song = inputs.loop_music(analysis, FRAMES, "onset", loaded.model_config.beat_cap)
    seed, exemplar = seeds.load_style_seeds(BUNDLED_MODEL / seeds.STYLE_SEEDS_FILE).for_genre("BR")
    variables = {"params": loaded.params}
    args = (model, variables, seed[:1], song.features[None], song.frames_to_next_beat[None], exemplar[:1])
    run = rollout.prepare_rollout(*args)
    # compiled once here; the rollout call below finds it in the jit cache
    compiled = run.run_chunk.lower(variables, run.state, run.inputs, jnp.int32(loaded.model_config.window)).compile()
    return {"run": run, "compiled": compiled, "dance": rollout.rollout(*args), "config": loaded.model_config,
            "seed": seed[0]}


def test_ten_minutes_are_finite_and_the_seed_comes_first(long_run):
    dance = long_run["dance"]
    chex.assert_shape(dance, (1, FRAMES, motion.FRAME_DIM))
    assert np.isfinite(dance).all()
    np.testing.assert_allclose(dance[0, :40], long_run["seed"], atol=1e-6)


def test_fed_back_rotations_are_rigid(long_run):
    # the rollout returns its history buffer: exactly the frames it fed back
    _, rotations, _ = motion.unpack_frames(long_run["dance"][0, 40:].astype(np.float64))
    identity = np.broadcast_to(np.eye(3), rotations.shape)
    np.testing.assert_allclose(rotations @ np.swapaxes(rotations, -1, -2), identity, atol=1e-5)
    np.testing.assert_allclose(np.linalg.det(rotations), 1.0, atol=1e-5)


# Mean root-relative joint speed (m/s) below which a 20 s window counts as a frozen body: a body
# held still is 0 to float rounding, the bundled model dances at 0.13-0.19 m/s (seed excluded).
FROZEN_M_S = 0.02


def body_window_speeds(joints):
    """(T, 24, 3) joints -> mean root-relative joint speed (m/s) of each 20 s window, the last one
    ending at T: the body's own motion, without the root's travel (a gliding statue scores 0)."""
    body = joints - joints[:, :1]
    speed = np.linalg.norm(np.diff(body, axis=0), axis=-1).mean(axis=-1) * motion.FPS  # (T - 1,)
    windows = speed[:(len(joints) // WINDOW_FRAMES - 1) * WINDOW_FRAMES].reshape(-1, WINDOW_FRAMES).mean(axis=1)
    return np.append(windows, speed[-WINDOW_FRAMES:].mean())


def body_keeps_moving(joints) -> bool:
    """The issue's criterion on the body: every 20 s window's mean root-relative joint speed is
    above FROZEN_M_S and within 3x of the first window's."""
    windows = body_window_speeds(joints)
    ratio = windows / max(windows[0], 1e-12)
    return bool(windows.min() > FROZEN_M_S and ratio.min() > 1 / 3 and ratio.max() < 3)


def test_joint_speed_never_dies_out(long_run):
    """On the generated frames (after the seed): the body keeps moving at the pace it starts with."""
    joints = motion.frames_to_joints(long_run["dance"][0, long_run["config"].window:].astype(np.float64))
    windows = body_window_speeds(joints)
    chex.assert_shape(windows, (len(joints) // WINDOW_FRAMES,))
    assert body_keeps_moving(joints), np.round(windows, 4)


def test_the_criterion_fails_a_frozen_body_that_glides_and_passes_a_dancing_one():
    """A statue carried across the floor (every joint moving at 1 m/s, the body still) fails;
    the same pose with a limb swinging at a steady pace passes."""
    t = np.arange(FRAMES) / motion.FPS
    pose = np.random.default_rng(0).normal(scale=0.3, size=(24, 3))
    glide = pose[None] + np.stack([t, 0 * t, 0 * t], axis=-1)[:, None, :]
    assert np.linalg.norm(np.diff(glide, axis=0), axis=-1).mean() * motion.FPS == pytest.approx(1.0)
    assert not body_keeps_moving(glide)
    dancing = glide.copy()
    dancing[:, 20] += 0.5 * np.stack([np.sin(2 * np.pi * t), np.cos(2 * np.pi * t), 0 * t], axis=-1)
    assert body_keeps_moving(dancing)


def test_memory_is_the_history_buffers_plus_a_small_constant(long_run):
    run, config = long_run["run"], long_run["config"]
    memory = long_run["compiled"].memory_analysis()
    state_bytes = sum(leaf.nbytes for leaf in jax.tree.leaves(run.state))
    capacity = run.state["frames"].shape[1]
    assert FRAMES <= capacity < FRAMES + 100 * 1 + config.window  # one 100-step bucket of slack at most
    # frames, keys and values of the whole history, float32: nothing else grows with the song
    assert state_bytes <= 4 * capacity * (config.frame_dim + 2 * config.model_dim)
    # the buffers are updated in place (donated) and a chunk's scratch memory is small beside them
    assert memory.alias_size_in_bytes >= state_bytes
    assert memory.temp_size_in_bytes < 0.05 * state_bytes
