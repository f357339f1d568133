"""`python -m rd_jax import-release`: the release's checkpoint as an ordinary workdir (generate,
train --init-from), its parameter count at the paper size, and bad inputs (one error line,
exit 2, no workdir left)."""
import json
import pathlib
import re
import subprocess
import sys

import imageio_ffmpeg
import jax
import numpy as np
import pytest

from rd_jax import cli, motion, workdir
from rd_jax.data import seeds
from rd_jax.data.torch_checkpoint import read_state_dict
from rd_jax.model import RobustDancer
from rd_jax.model import release_layout as layout
from rd_jax.model.robust_dancer import init_params
from rd_jax.release_import import checked_state_dict, import_release
from rd_jax.released import load_released

DATA = pathlib.Path(__file__).parent / "data" / "release_parity_small"
DIMS = json.loads((DATA / "state_dict_small.json").read_text())["dims"]
SMALL_TRAINABLE = 2_851_933  # the release's count for the small config


def run_cli(capsys, *args):
    status = cli.main([str(a) for a in args])
    captured = capsys.readouterr()
    return status, captured.out, captured.err


@pytest.fixture(scope="module")
def dims_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("dims") / "dims.json"
    path.write_text(json.dumps(DIMS))
    return path


@pytest.fixture(scope="module")
def state():
    return read_state_dict(DATA / "state_dict_small.pt")


@pytest.fixture(scope="module")
def imported(tmp_path_factory, dims_file, aist_cache):
    """A workdir imported from the .pt with --seeds-from (via the command line)."""
    out = tmp_path_factory.mktemp("imports") / "small"
    assert cli.main(["import-release", str(DATA / "state_dict_small.pt"), "--out", str(out), "--dims", str(dims_file),
                     "--seeds-from", str(aist_cache)]) == 0
    return out


def test_import_writes_an_ordinary_workdir(imported, state):
    assert sorted(p.name for p in imported.iterdir()) == ["checkpoints", "config.json", "release.json",
                                                          "style_seeds.npz"]
    record = json.loads((imported / "release.json").read_text())
    assert record["trainable_parameters"] == SMALL_TRAINABLE
    assert record["frozen_values_checked"] == 100 * 128 + 101 * 64
    assert record["unexpected_keys"] == [] and record["absent_unused_keys"] == []
    model, params = load_released(imported)
    assert sum(leaf.size for leaf in jax.tree.leaves(params)) == SMALL_TRAINABLE
    c = model.config
    assert (c.model_dim, c.num_heads, c.head_dim, c.generator_layers, c.music_encoder_dim, c.music_encoder_head_dim) \
        == (128, 4, 32, 4, 64, 16)
    # The parameters are the file's, in Flax layout.
    np.testing.assert_array_equal(params["frame_embedding"]["kernel"], state["src_emb.weight"].T)
    np.testing.assert_array_equal(params["history_encoder"]["key_cnn"]["conv_1"]["kernel"],
                                  state["convK.2.weight"].transpose(2, 1, 0))
    qkv = params["generator"]["block_3"]["attention"]["qkv"]["kernel"]
    np.testing.assert_array_equal(qkv[:, 128:256], state["layer_stack.3.slf_attn.w_ks.weight"].T)
    # Stored seeds follow the release's convention: each seed is its own motion exemplar.
    stored = seeds.load_style_seeds(imported / seeds.STYLE_SEEDS_FILE)
    assert stored.genres == ["BR", "PO", "HO"]
    np.testing.assert_array_equal(stored.exemplar_frames, stored.seed_frames)


def test_generate_uses_the_imported_workdir(imported, aist_tree, aist_cache, tmp_path, capsys):
    song = aist_tree.music_dir / "mPO1.wav"
    status, _, err = run_cli(capsys, "generate", "--checkpoint", imported, "--music", song, "--seconds", 2.5,
                             "--out", tmp_path / "dances", "--formats", "npy")
    assert status == 0, err
    frames = np.load(tmp_path / "dances" / "mPO1.npy")
    assert frames.shape == (50, motion.POSE_DIM) and np.isfinite(frames).all()
    stored = seeds.load_style_seeds(imported / seeds.STYLE_SEEDS_FILE)
    np.testing.assert_allclose(frames[:40], stored.for_genre("PO")[0][0][:, :motion.POSE_DIM], atol=1e-6)
    # The workdir is a model, not a run to resume: train says how to fine-tune from it.
    status, _, err = run_cli(capsys, "train", "--config", "released", "--data", aist_cache, "--workdir", imported)
    assert status == 2 and f"--init-from {imported}" in err


def test_train_init_from_starts_at_the_given_parameters_and_model(imported, tiny_checkpoint, aist_cache, tmp_path,
                                                                    capsys):
    """--init-from takes the source's model config (here the imported release's dimensions) and
    starts from its parameters (shown on the tiny run, whose train step is compiled anyway)."""
    from rd_jax.training.train import build_config

    config = build_config("released", ["batch_size=2"], init_from=imported)
    assert config.model == load_released(imported)[0].config and config.init_from == str(imported.absolute())
    assert config.loss.triplet_eps == 1e-6 and config.data.history_frames == 40
    run = tmp_path / "finetune"
    status, _, err = run_cli(capsys, "train", "--config", "tiny", "--data", aist_cache, "--workdir", run,
                             "--init-from", tiny_checkpoint, "--steps", 1)
    assert status == 0, err
    assert json.loads((run / "config.json").read_text())["init_from"] == str(tiny_checkpoint.absolute())
    tuned, start = workdir.load_params(run)[0], workdir.load_params(tiny_checkpoint)[0]
    moved = [float(np.abs(np.asarray(a) - np.asarray(b)).max()) for a, b in
             zip(jax.tree.leaves(tuned), jax.tree.leaves(start))]
    assert 0 < max(moved) < 1e-3  # one Adam step of lr 1e-4 away from the source
    status, _, err = run_cli(capsys, "train", "--config", "tiny", "--data", aist_cache, "--workdir", tmp_path / "x",
                             "--init-from", tmp_path / "nowhere")
    assert status == 2 and "--init-from" in err and "holds no checkpoints" in err


def test_generate_without_stored_seeds_asks_for_a_seed_motion(state, dims_file, aist_tree, tmp_path, capsys):
    out = tmp_path / "plain"
    status, printed, err = run_cli(capsys, "import-release", DATA / "state_dict_small.pt", "--out", out,
                                   "--dims", dims_file)
    assert status == 0, err
    assert f"{SMALL_TRAINABLE:,} trainable parameters" in printed and "--seed-motion" in printed
    status, _, err = run_cli(capsys, "generate", "--checkpoint", out, "--music", aist_tree.music_dir / "mPO1.wav",
                             "--out", tmp_path / "dances")
    assert status == 2 and "--seed-motion" in err


def test_npz_import_lists_unexpected_keys_and_zeroes_absent_unused_ones(state, dims_file, tmp_path, capsys):
    edited = {k: v for k, v in state.items() if not k.startswith("beat_stack.0.")}
    edited["module.extra.weight"] = np.ones(3, np.float32)
    np.savez(tmp_path / "edited.npz", **edited)
    status, printed, err = run_cli(capsys, "import-release", tmp_path / "edited.npz", "--out", tmp_path / "w",
                                   "--dims", dims_file)
    assert status == 0, err
    assert "module.extra.weight" in printed and "beat_stack.0.slf_attn.w_qs.weight" in printed
    _, params = load_released(tmp_path / "w")
    np.testing.assert_array_equal(params["generator"]["acoustic_0"]["ffn_in"]["kernel"], 0.0)
    np.testing.assert_array_equal(params["generator"]["acoustic_2"]["ffn_in"]["kernel"],
                                  state["beat_stack.2.pos_ffn.w_1.weight"][:, :, 0].T)


def _bad_npz(state, tmp_path, edit):
    edited = dict(state)
    edit(edited)
    np.savez(tmp_path / "bad.npz", **edited)
    return tmp_path / "bad.npz"


def _pickle_exploit(tmp_path):
    import os
    import pickle
    import zipfile

    class Exploit:
        def __reduce__(self):
            return os.system, (f"touch {tmp_path / 'pwned'}",)

    with zipfile.ZipFile(tmp_path / "evil.pt", "w") as archive:
        archive.writestr("evil/data.pkl", pickle.dumps({"weight": Exploit()}, protocol=2))
    return tmp_path / "evil.pt"


@pytest.mark.parametrize("case, message", [
    ("truncated", r"truncated\.pt: truncated or damaged archive"),
    ("legacy", r"legacy format"),
    ("pickle_calls_a_function", r"evil\.pt: not a plain state_dict, the pickle would call other code"),
    ("npz_missing_keys", r"bad\.npz: missing 2 keys the model needs: mag\.W_ha\.weight, pose_decode\.bias"),
    ("wrong_dims", r"the dims imply other shapes for \d+ keys \(beat_stack\.0\.slf_attn\.w_qs\.weight "
                   r"\(128, 128\), dims imply \(256, 128\).*pass --dims"),
    ("default_dims_for_a_small_file", r"layer counts differ \(layer_stack: 4 in the checkpoint, 12 in the dims; "
                                      r"style_stack: 2 in the checkpoint, 3 in the dims\); pass --dims"),
    ("layer_count", r"layer counts differ \(layer_stack: 4 in the checkpoint, 3 in the dims\)"),
    ("nan_weight", r"NaN or infinite values in convQ\.0\.weight"),
    ("dims_not_json", r"dims\.json: dims are not valid JSON"),
    ("dims_missing_keys", r"dims lack n_head, music_encoder\.d_k"),
    ("changed_frozen_table", r"position_enc\.weight differs from the release's sinusoid table"),
    ("out_exists", r"--out .* already exists"),
    ("missing_file", r"nowhere\.pt: checkpoint file not found"),
    ("bad_seed_cache", r"no_cache"),
])
def test_bad_inputs_give_one_error_line_and_leave_no_workdir(state, dims_file, tmp_path, capsys, case, message):
    checkpoint_file, dims = DATA / "state_dict_small.pt", dims_file
    out = tmp_path / "new" / "workdir"
    extra = []
    if case == "truncated":
        checkpoint_file = tmp_path / "truncated.pt"
        checkpoint_file.write_bytes((DATA / "state_dict_small.pt").read_bytes()[:3_000_000])
    elif case == "legacy":
        checkpoint_file = DATA / "torch_legacy.pt"
    elif case == "pickle_calls_a_function":
        checkpoint_file = _pickle_exploit(tmp_path)
    elif case == "npz_missing_keys":
        checkpoint_file = _bad_npz(state, tmp_path, lambda s: (s.pop("mag.W_ha.weight"), s.pop("pose_decode.bias")))
    elif case == "wrong_dims":
        dims = tmp_path / "dims.json"
        dims.write_text(json.dumps({**DIMS, "n_head": 8}))
    elif case == "default_dims_for_a_small_file":
        dims = None
    elif case == "layer_count":
        dims = tmp_path / "dims.json"
        dims.write_text(json.dumps({**DIMS, "num_generator_layers": 3}))
    elif case == "nan_weight":
        checkpoint_file = _bad_npz(state, tmp_path, lambda s: s.update({"convQ.0.weight": s["convQ.0.weight"] * np.nan}))
    elif case == "dims_not_json":
        dims = tmp_path / "dims.json"
        dims.write_text("{d_model: 128")
    elif case == "dims_missing_keys":
        dims = tmp_path / "dims.json"
        dims.write_text(json.dumps({k: v for k, v in DIMS.items() if k != "n_head"}
                                   | {"music_encoder": {k: v for k, v in DIMS["music_encoder"].items() if k != "d_k"}}))
    elif case == "changed_frozen_table":
        checkpoint_file = _bad_npz(state, tmp_path, lambda s: s.update({"position_enc.weight": s["position_enc.weight"]
                                                                          + 1e-3}))
    elif case == "out_exists":
        out.mkdir(parents=True)
        (out / "something").write_text("keep me")
    elif case == "missing_file":
        checkpoint_file = tmp_path / "nowhere.pt"
    elif case == "bad_seed_cache":
        extra = ["--seeds-from", tmp_path / "no_cache"]
    status, printed, err = run_cli(capsys, "import-release", checkpoint_file, "--out", out,
                                   *([] if dims is None else ["--dims", dims]), *extra)
    assert status == 2, (printed, err)
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and re.search(message, lines[0]), err
    if case == "out_exists":
        assert sorted(p.name for p in out.iterdir()) == ["something"]
    else:
        assert not (tmp_path / "new").exists()  # nor any parent made for it
    assert not (tmp_path / "pwned").exists()


def paper_size_state_dict() -> dict:
    """A synthetic state_dict with the release's default shapes, derived from the small file's
    keys: widths scaled to the paper sizes (SPEC §2b) and layers repeated up to 12 / 3."""
    small = read_state_dict(DATA / "state_dict_small.pt")
    generator = {128: 640, 384: 1920, 256: 1280}             # d, FFN, MAG's [V; E]
    music = {64: 200, 256: 1024}                              # d_me, FFN
    music_attention = {"w_qs": 0, "w_ks": 0, "w_vs": 0, "fc": 1}  # axis of the 8 x 64 = 512 width
    shapes = {}
    for key, array in small.items():
        shape = list(array.shape)
        if key.startswith("music_encoder."):
            shape = [music.get(n, n) if n != 32 else n for n in shape]
            attention = re.search(r"slf_attn\.(w_qs|w_ks|w_vs|fc)\.(weight|bias)", key)
            if attention and not (attention.group(1) == "fc" and attention.group(2) == "bias"):
                shape[music_attention[attention.group(1)]] = 512
        elif key.startswith("music_linear."):
            shape = [640, 200][:len(shape)] if key.endswith("weight") else [640]
        else:
            shape = [generator.get(n, n) for n in shape]
        shapes[key] = tuple(shape)
    for key in list(shapes):
        for stack, have, want in (("layer_stack", 4, 12), ("style_stack", 2, 3)):
            match = re.match(rf"{stack}\.{have - 1}\.(.*)", key)
            if match:
                shapes.update({f"{stack}.{i}.{match.group(1)}": shapes[key] for i in range(have, want)})
    from rd_jax.model.attention import sinusoidal_positions
    state = {key: np.broadcast_to(np.float32(0.01), shape) for key, shape in shapes.items()}
    state["position_enc.weight"] = sinusoidal_positions(100, 640, zero_first_row=True)
    state["music_encoder.position_enc.weight"] = sinusoidal_positions(101, 200, zero_first_row=True)
    return state


def test_a_paper_size_state_dict_imports_with_the_release_parameter_count():
    state = paper_size_state_dict()
    assert sum(int(np.prod(a.shape)) for a in state.values()) == 124_573_981  # the release's total
    dims = layout.ReleaseDims()  # the defaults: no --dims needed
    complete, unexpected, absent, frozen = checked_state_dict(state, dims, "paper.pt")
    assert unexpected == () and absent == () and frozen == 100 * 640 + 101 * 200
    params = layout.to_params(complete, dims)
    assert sum(leaf.size for leaf in jax.tree.leaves(params)) == 124_489_781  # the release's trainable count
    model = RobustDancer(dims.model_config())
    wanted = jax.eval_shape(lambda rng: init_params(model, rng, 40), jax.random.key(0))
    assert jax.tree.map(lambda x: x.shape, wanted) == jax.tree.map(lambda x: x.shape, params)


def test_import_is_atomic_when_a_late_step_fails(state, dims_file, tmp_path, monkeypatch):
    """A failure while writing (here the checkpoint) removes everything written so far."""
    def fail(*args, **kwargs):
        raise OSError("disk full")

    monkeypatch.setattr(workdir, "save_model", fail)
    with pytest.raises(OSError, match="disk full"):
        import_release(DATA / "state_dict_small.pt", tmp_path / "w", dims=DIMS)
    assert list(tmp_path.iterdir()) == []


def test_without_torch_an_imported_model_dances_in_an_mp4(aist_tree, aist_cache, dims_file, tmp_path):
    """The whole path a user without torch takes: import the .pt, then `demo --model`; any
    `import torch` on the way fails (a finder that refuses it, first on sys.meta_path)."""
    no_torch = ("import sys\n"
                "class NoTorch:\n"
                "    def find_spec(self, name, path=None, target=None):\n"
                "        if name.split('.')[0] == 'torch':\n"
                "            raise ImportError('torch is not installed')\n"
                "sys.meta_path.insert(0, NoTorch())\n")

    def python(code, *args):
        return subprocess.run([sys.executable, "-c", no_torch + code, *map(str, args)], capture_output=True,
                              text=True, timeout=600)

    def rd_jax(*args):
        return python("from rd_jax.cli import run\nrun()\n", *args)

    refused = python("import torch\n")
    assert refused.returncode == 1 and "torch is not installed" in refused.stderr  # the block works
    imported = tmp_path / "imported"
    result = rd_jax("import-release", DATA / "state_dict_small.pt", "--out", imported, "--dims", dims_file,
                    "--seeds-from", aist_cache)
    assert result.returncode == 0, result.stderr
    out = tmp_path / "dance"
    result = rd_jax("demo", "--model", imported, "--music", aist_tree.music_dir / "mPO1.wav", "--seconds", 3,
                    "--out", out)
    assert result.returncode == 0, result.stderr
    assert "in style PO (Pop)" in result.stdout
    frame_count, seconds = imageio_ffmpeg.count_frames_and_secs(str(out / "mPO1.mp4"))
    assert frame_count == 3 * motion.FPS and abs(seconds - 3) < 0.1
    dance = np.load(out / "mPO1_joints.npy")
    assert dance.shape == (3 * motion.FPS, 24, 3) and np.isfinite(dance).all()
    assert np.abs(np.diff(dance[40:], axis=0)).max() > 1e-4  # it moves after the seed
