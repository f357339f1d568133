"""The `released` preset computes the authors' DanceModel: its training forward (prediction, every
loss, the intermediates of each module) and its generate_old, on the PyTorch parity vectors of
tests/data/release_parity_small/ (small config, seeded random weights, float32, README there).

Tolerance everywhere: |ours − theirs| ≤ 1e-4 · max(1, max|theirs|), float32 on the CPU (the
reference's own float32-vs-float64 floor is 1e-6 to 1e-4 of these magnitudes).
"""
import json
import pathlib

import chex
import jax
import numpy as np
import pytest

from rd_jax import released
from rd_jax.model import RobustDancer
from rd_jax.model import release_layout as layout
from rd_jax.release_import import import_release

DATA = pathlib.Path(__file__).parent / "data" / "release_parity_small"
TOLERANCE = 1e-4


def assert_close(ours, theirs, name):
    ours, theirs = np.asarray(ours, np.float64), np.asarray(theirs, np.float64)
    assert ours.shape == theirs.shape, f"{name}: shape {ours.shape}, reference {theirs.shape}"
    error = np.abs(ours - theirs).max() if ours.size else 0.0
    bound = TOLERANCE * max(1.0, float(np.abs(theirs).max()))
    assert error <= bound, f"{name}: max |difference| {error:.3g} > {bound:.3g}"


@pytest.fixture(scope="module")
def imported(tmp_path_factory):
    """(model, params) of the parity state_dict imported with its dims."""
    workdir = tmp_path_factory.mktemp("released") / "small"
    dims = json.loads((DATA / "state_dict_small.json").read_text())["dims"]
    import_release(DATA / "state_dict_small.pt", workdir, dims=dims)
    return released.load_released(workdir)


@pytest.fixture(scope="module")
def forward():
    with np.load(DATA / "forward_small.npz") as stored:
        return {key: stored[key] for key in stored.files}


@pytest.fixture(scope="module")
def captured(imported, forward):
    """Every module output (and sown value) of our forward on the reference inputs."""
    model, params = imported
    inputs = {key[3:]: value for key, value in forward.items() if key.startswith("in.")}
    batch = len(inputs["targets"])

    def run(params):
        variables = {"params": params}
        outputs, state = model.apply(
            variables, inputs["targets"][:, :40], inputs["beats"].astype(np.int32), inputs["style_music"],
            inputs["styles"], inputs["contexts"], np.ones((batch, 40), bool),
            capture_intermediates=True, mutable=["intermediates"])
        embed = lambda music: model.apply(variables, music, method=RobustDancer.encode_music_style)
        return outputs, state["intermediates"], embed(inputs["same_style_music"]), embed(inputs["other_style_music"])

    return jax.jit(run)(params)


def test_prediction_and_every_loss(imported, forward):
    model, params = imported
    batch = {key[3:]: value for key, value in forward.items() if key.startswith("in.")}
    out = released.released_forward(model, params, batch)
    chex.assert_shape(out["pred"], (3, 7, 221))
    assert_close(out["pred"], forward["run.return"], "pred")
    for name in ("loss", "l2_loss", "root_loss", "contact_loss", "triplet_loss"):
        assert out[name].shape == ()
        assert_close(out[name], forward[f"out.{name}"], name)


def test_long_history_intermediates(captured, forward):
    _, inter, _, _ = captured
    history = inter["history_encoder"]
    # Keys over the whole 40-frame context; the release convolves only the 33 frames whose
    # keys have 7 value frames: its 24 keys are our first 24 (the others are masked).
    assert_close(np.asarray(history["key_cnn"]["__call__"][0])[:, :24].transpose(0, 2, 1), forward["hook.convK.out"],
                 "convK")
    assert_close(np.asarray(history["query_cnn"]["__call__"][0]).transpose(0, 2, 1), forward["hook.convQ.out"], "convQ")
    scores, weights = np.asarray(history["scores"][0]), np.asarray(history["weights"][0])
    assert_close(scores[:, None, :24], forward["hook.softmax.in0"], "history scores")
    assert_close(weights[:, None, :24], forward["hook.softmax.out"], "history weights")
    np.testing.assert_array_equal(weights[:, 24:], 0.0)  # keys without 7 value frames
    assert_close(history["rows"][0], forward["run.hist"], "history rows (all 47 tokens)")


def test_style_intermediates(captured, forward):
    outputs, inter, positive, negative = captured
    for layer in range(3):
        assert_close(inter["music_encoder"][f"block_{layer}"]["__call__"][0],
                     forward[f"hook.music_encoder.layer_stack.{layer}.out.call0"], f"music encoder layer {layer}")
    for k, music in enumerate((outputs["music_style"], positive, negative)):
        assert_close(music, forward[f"hook.music_linear.out.call{k}"], f"music embedding {k}")
    assert_close(outputs["music_style"], forward["run.music"], "music style")
    for layer in range(2):
        assert_close(inter["motion_encoder"][f"block_{layer}"]["__call__"][0], forward[f"hook.style_stack.{layer}.out"],
                     f"style_stack {layer}")
    assert_close(np.asarray(inter["motion_encoder"]["__call__"][0])[:, 0], forward["derived.motion_style"],
                 "motion style")
    assert_close(np.asarray(inter["motion_encoder"]["__call__"][0])[:, 0] + np.asarray(outputs["music_style"]),
                 forward["derived.H_condition"], "H")


def test_generator_intermediates(captured, forward):
    outputs, inter, _, _ = captured
    generator = inter["generator"]
    embeddings = [e for e in inter["frame_embedding"]["__call__"] if e.shape[1] == 47]
    assert len(embeddings) == 1
    assert_close(embeddings[0], forward["hook.src_emb.out.call2"], "token embedding")
    for layer in range(3):  # every beat_stack layer sees e; only the last feeds the MAG
        assert_close(generator[f"acoustic_{layer}"]["__call__"][0], forward[f"hook.beat_stack.{layer}.out"],
                     f"beat_stack {layer}")
    for layer in range(4):
        assert_close(generator[f"block_{layer}"]["__call__"][0], forward[f"hook.layer_stack.{layer}.out"],
                     f"generator layer {layer}")
    mag = generator["mag"]
    assert_close(mag["h"][0], forward["derived.mag_h_m"], "MAG h")
    assert_close(np.asarray(mag["alpha"][0])[..., 0], forward["derived.mag_alpha"], "MAG alpha")
    assert_close(mag["__call__"][0], forward["hook.mag.out"], "MAG output")
    assert_close(generator["head"]["__call__"][0], forward["hook.pose_decode.out"][:, 40:], "head")


@pytest.fixture(scope="module")
def generation():
    with np.load(DATA / "generate_small.npz") as stored:
        return {key: stored[key] for key in stored.files}


def test_generate_old(imported, generation):
    model, params = imported
    g = generation
    dance = released.released_generate(model, params, g["gen.seed"], g["gen.beats"], g["gen.music"], g["gen.style"])
    chex.assert_shape(dance, (2, 40 + 20, 219))
    chex.assert_type(dance, np.float32)
    np.testing.assert_array_equal(dance[:, :40], g["gen.seed"][..., :219])
    assert_close(dance, g["gen.output"], "gen.output")


@pytest.mark.parametrize("step", [0, 9, 19])
def test_generate_old_steps(imported, generation, step):
    """Step i of generate_old as one model call on what the rollout holds then: the input
    frames [i, 40 + i) and the whole history, fed back with contacts, the music window
    [i, 40 + i), the seed as motion exemplar."""
    model, params = imported
    g = generation
    fed_back = [g[f"step{i:02d}.run.return"][:, 0] for i in range(step)]  # 221-D, contacts included
    history = np.concatenate([g["gen.seed"], np.stack(fed_back, 1)], 1) if fed_back else g["gen.seed"]
    batch = len(history)

    def run(params):
        return model.apply({"params": params}, history[:, -40:], g["gen.beats"][:, step:step + 47].astype(np.int32),
                           g["gen.music"][:, step:step + 40], g["gen.style"], history, np.ones(history.shape[:2], bool),
                           capture_intermediates=True, mutable=["intermediates"])

    outputs, state = jax.jit(run)(params)
    inter = state["intermediates"]
    valid = 24 + step
    assert_close(np.asarray(inter["history_encoder"]["key_cnn"]["__call__"][0])[:, :valid].transpose(0, 2, 1),
                 g[f"step{step:02d}.keys"], "keys")
    assert_close(np.asarray(inter["history_encoder"]["scores"][0])[:, None, :valid], g[f"step{step:02d}.score"], "scores")
    assert_close(np.asarray(inter["history_encoder"]["weights"][0])[:, None, :valid], g[f"step{step:02d}.attn"], "weights")
    assert_close(inter["history_encoder"]["rows"][0], g[f"step{step:02d}.run.hist"], "history rows")
    assert_close(outputs["music_style"], g[f"step{step:02d}.run.music"], "music embedding")
    assert_close(inter["generator"]["mag"]["__call__"][0], g[f"step{step:02d}.mag_out"], "MAG output")
    assert_close(outputs["prediction"], g[f"step{step:02d}.run.return"], "prediction")
    assert_close(np.asarray(inter["motion_encoder"]["__call__"][0])[:, 0], g["gen.motion_style"], "motion style")


def test_released_generate_rejects_bad_shapes(imported, generation):
    model, params = imported
    g = generation
    with pytest.raises(ValueError, match="music must have shape"):
        released.released_generate(model, params, g["gen.seed"], g["gen.beats"], g["gen.music"][:, :30], g["gen.style"])
    with pytest.raises(ValueError, match="beats must be"):
        released.released_generate(model, params, g["gen.seed"], g["gen.beats"][:1], g["gen.music"], g["gen.style"])
    with pytest.raises(ValueError, match="seed_frames must have shape"):
        released.released_generate(model, params, g["gen.seed"][:, :30], g["gen.beats"], g["gen.music"], g["gen.style"])


def test_released_forward_rejects_a_bad_batch(imported, forward):
    model, params = imported
    batch = {key[3:]: value for key, value in forward.items() if key.startswith("in.")}
    with pytest.raises(ValueError, match="batch lacks contexts"):
        released.released_forward(model, params, {k: v for k, v in batch.items() if k != "contexts"})
    with pytest.raises(ValueError, match="styles must have shape"):
        released.released_forward(model, params, dict(batch, styles=batch["styles"][:, :30]))
    with pytest.raises(ValueError, match="targets contains NaN"):
        released.released_forward(model, params, dict(batch, targets=batch["targets"] * np.nan))


def test_frozen_tables_are_the_computed_sinusoids():
    """The model computes the frozen position tables; they equal the release's bit for bit."""
    from rd_jax.data.torch_checkpoint import read_state_dict
    from rd_jax.model.attention import sinusoidal_positions

    state = read_state_dict(DATA / "state_dict_small.pt")
    for key, dim in (("position_enc.weight", 128), ("music_encoder.position_enc.weight", 64)):
        table = state[key]
        np.testing.assert_array_equal(table, sinusoidal_positions(len(table), dim, zero_first_row=True))
        layout.check_frozen_table(key, table, 47)
