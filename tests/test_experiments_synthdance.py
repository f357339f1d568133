"""The SynthDance experiment helpers (experiments/synthdance/common.py) on a small world: the
paired subset, the ground-truth and random-pairing files, table rows, training arguments; and
the committed bundled model."""
import dataclasses
import json
import pathlib
import re
import sys

import numpy as np
import pytest

EXPERIMENTS = pathlib.Path(__file__).resolve().parents[1] / "experiments" / "synthdance"
sys.path.insert(0, str(EXPERIMENTS))

import common  # noqa: E402

from rd_jax.cli.synthdance import add_arguments, run  # noqa: E402


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    import argparse
    work = tmp_path_factory.mktemp("synthdance_work")
    parser = argparse.ArgumentParser()
    add_arguments(parser)
    run(parser.parse_args(["--out", str(work / "world"), "--styles", "2", "--minutes", "1"]))
    return common.Paths(work)


def _split(aist, split):
    return (aist / "splits" / f"crossmodal_{split}.txt").read_text().split()


def test_paired_world_keeps_only_the_paired_dances_of_train_and_val(world):
    common.build_paired_world(world)
    listing = json.loads((world.world / "synthdance.json").read_text())["sequences"]
    for split in ("train", "val"):
        names = _split(world.paired_aist, split)
        expected = [n for n in _split(world.aist, split) if listing[n]["paired"]]
        assert names == expected, split
        assert all("_sBM_" in name for name in names)
    assert _split(world.paired_aist, "train")
    assert _split(world.paired_aist, "test") == _split(world.aist, "test")
    first = _split(world.paired_aist, "train")[0]
    assert (world.paired_aist / "motions" / f"{first}.pkl").read_bytes() == \
        (world.aist / "motions" / f"{first}.pkl").read_bytes()


def test_ground_truth_and_random_pairing_files(world):
    common.link_ground_truth(world)
    test = _split(world.aist, "test")
    own = sorted(path.stem for path in world.gt_test.iterdir())
    assert own == sorted(test)
    music_of = lambda name: re.search(r"_(m[A-Z]{2}\d)_", name).group(1)
    random = {path.resolve().stem: path.stem for path in world.gt_random.iterdir()}
    assert sorted(random) == sorted(test)
    for original, renamed in random.items():
        # every held-out dance is filed under another test song, and only its music id changes
        assert music_of(renamed) != music_of(original)
        assert music_of(renamed) in {music_of(n) for n in test}
        assert renamed.replace(music_of(renamed), music_of(original)) == original
    assert [song.stem for song in common.test_songs(world)] == sorted({music_of(n) for n in test})


def test_table_rows_and_markdown():
    result = {"FID_k": 12.345, "FID_g": 3.1e19, "Dist_k": 7.5, "Dist_g": 6.25, "BeatAlign": 0.2345,
              "Acc_S": 0.5, "counts": {"generated": 4, "ground_truth": 8}}
    varying = {"FID_g_varying": 4.5, "Dist_g_varying": 5.0}
    model = common.table_row("model", result, varying)
    gt = common.table_row("GT", result, varying, ground_truth=True)
    assert model["FID_k"] == 12.345 and model["FID_g_varying"] == 4.5
    assert gt["FID_k"] is None and gt["FID_g"] is None and gt["FID_g_varying"] is None
    assert gt["Dist_k"] == 7.5 and gt["Dist_g_varying"] == 5.0 and gt["counts"] == result["counts"]
    lines = common.markdown_table([model, gt]).splitlines()
    assert lines[0] == ("| | FID_k | FID_g | Dist_k | Dist_g | BeatAlign | Acc_S | FID_g* | Dist_g* | "
                        "root travel (m) | root lowest (m) |")
    assert lines[2] == "| model | 12.35 | 3.1e+19 | 7.50 | 6.25 | 0.234 | 0.500 | 4.50 | 5.00 | – | – |"
    assert lines[3] == "| GT | – | – | 7.50 | 6.25 | 0.234 | 0.500 | – | 5.00 | – | – |"


def test_held_out_dances_get_the_long_dance_measures_of_their_own_music(world):
    from rd_jax.data import aist
    from rd_jax.evaluation import inputs
    from rd_jax.skeleton import smpl_poses_to_joints

    rows = common.held_out_long_dance(world)
    assert [row["dance"] for row in rows] == sorted(_split(world.aist, "test"))
    for row in rows:
        # the slowest window from the .pkl by another route: 60 fps SMPL poses, every third frame
        smpl = aist.load_motion_pkl(world.aist / "motions" / f"{row['dance']}.pkl")
        joints = np.asarray(smpl_poses_to_joints(smpl["smpl_poses"][::3], smpl["smpl_trans"][::3] / smpl["smpl_scaling"]))
        relative = joints[39:] - joints[39:, :1]
        steps = np.linalg.norm(np.diff(relative, axis=0), axis=-1).mean(axis=1) * 20
        windows = steps[:len(steps) // 400 * 400].reshape(-1, 400).mean(axis=1) if len(steps) >= 400 else steps.mean()[None]
        m = row["measures"]
        np.testing.assert_allclose(m["window_speed_min_m_s"], windows.min(), rtol=1e-4)
        assert m["seconds"] == pytest.approx(len(joints) / 20)
        music_id = re.search(r"_(m[A-Z]{2}\d)_", row["dance"]).group(1)
        beats = np.flatnonzero(inputs.load_music_beats(world.music, music_id, 20))
        assert m["music_beats"] == np.count_nonzero((beats >= 40) & (beats < len(joints))) > 0
        assert row["passes"]["window_speed"] == (windows.min() >= 0.15 and windows.min() / windows[0] >= 0.5)
    model = {"music": "x/mBR0.wav", "measures": rows[0]["measures"], "passes": rows[0]["passes"]}
    lines = common.long_dance_table([model], rows).splitlines()
    assert lines[0].startswith("| song | dance | slowest 20 s (m/s) |") and len(lines) == 3 + len(rows)
    assert lines[2].startswith(f"| mBR0 | model ({rows[0]['measures']['seconds']:.0f} s) |")
    assert lines[3].startswith(f"| {pathlib.Path(rows[0]['music']).stem} | {rows[0]['dance']} (")


def test_geometric_scores_drop_the_constant_relations(world):
    """Against a reference computed here: FID_g / Dist_g over the varying columns only."""
    from rd_jax.evaluation import features, inputs, protocols

    common.link_ground_truth(world)
    protocol = protocols.get_protocol(common.PROTOCOL)
    files = inputs.list_motion_files(world.gt_test)
    manual = np.stack([inputs.sequence_features(f, inputs.load_joints(f, 20), protocol, protocol.score_range)
                       for f in files])[:, features.KINETIC_DIM:]
    scores = common.geometric_scores_on_varying_features(world, world.gt_random)  # same dances
    constant = [i for i in range(manual.shape[1]) if np.all(manual[:, i] == manual[0, i])]
    assert scores["constant_manual_features"] == constant
    assert scores["varying_manual_features"] == manual.shape[1] - len(constant)
    assert abs(scores["FID_g_varying"]) < 1e-4  # the held-out dances against themselves (sqrtm round-off)
    kept = np.delete(manual, constant, axis=1)
    normalised = (kept - kept.mean(0)) / (kept.std(0) + 1e-10)
    distances = [np.linalg.norm(a - b) for i, a in enumerate(normalised) for b in normalised[i + 1:]]
    assert np.isclose(scores["Dist_g_varying"], np.mean(distances), rtol=1e-5)


def test_train_arguments_name_the_cache_and_ablation_switches(world):
    settings = common.Settings(steps=7, extra_overrides=("log_every=1",))
    arguments = [str(a) for a in common.train_arguments(world, settings, common.MODELS["paired_only_mt"])]
    assert arguments[:3] == ["train", "--config", "synthdance"]
    assert arguments[arguments.index("--data") + 1] == str(world.cache("paired_cache"))
    sets = [arguments[i + 1] for i, a in enumerate(arguments) if a == "--set"]
    assert sets == ["data.paired=true", "model.use_long_history=false", "rollout.latent_candidates=1",
                    "rollout.latent_scale=1", "model.latent_dim=0", "model.fusion=mt", "log_every=1"]
    assert arguments[arguments.index("--steps") + 1] == "7"
    from rd_jax.training.config import apply_overrides, get_preset
    ablation = apply_overrides(get_preset("synthdance"), sets)  # the ablation builds, in this order
    assert (ablation.model.fusion, ablation.model.extensions.latent_dim, ablation.rollout.latent_scale) == ("mt", 0, 1.0)


def test_bundled_model_loads_for_inference_and_fits_the_size_limit():
    import jax

    import bundle_model
    from rd_jax import workdir
    from rd_jax.data import seeds
    from rd_jax.training.config import TrainConfig, get_preset

    assert bundle_model.directory_bytes(bundle_model.BUNDLE) < 20 * 1024 * 1024
    loaded = workdir.load_checkpoint_for_inference(bundle_model.BUNDLE, "best")
    statistics = ("motion_mean", "motion_std", "music_mean", "music_std")
    # the preset's model, plus the SynthDance cache's feature statistics that training stored
    assert [len(getattr(loaded.model_config, name)) for name in statistics] == [221, 221, 32, 32]
    without = loaded.model_config.replace(**{name: () for name in statistics})
    assert without == get_preset("synthdance").model
    # and the whole training recipe is the preset's: the bundle is what `run_all.py` trains now
    # (its stored rollout defaults included: no upright clamp, joint limits or beat guidance)
    assert "objective" in loaded.config and loaded.config["objective"]["tilt_noise_deg"] == 15.0
    stored = TrainConfig.from_dict(loaded.config)
    assert dataclasses.replace(stored, model=without) == get_preset("synthdance")
    assert not loaded.config["data"]["paired"]
    assert loaded.step == loaded.config["steps"]
    leaves = jax.tree.leaves(loaded.params)
    assert sum(leaf.size for leaf in leaves) > 100_000
    assert all(np.all(np.isfinite(np.asarray(leaf))) for leaf in leaves)
    style_seeds = seeds.load_style_seeds(bundle_model.BUNDLE / seeds.STYLE_SEEDS_FILE)
    assert set(style_seeds.genre) == {"BR", "PO", "HO", "JB"}
    assert style_seeds.seed_frames.shape[1:] == (40, 221)


def test_count_params_counts_the_bundled_models_parameters():
    """experiments/count_params.py takes a training preset too, and its abstract init (with the
    preset's latent) has exactly the bundled checkpoint's parameters."""
    import jax

    import bundle_model
    from rd_jax import workdir

    sys.path.insert(0, str(EXPERIMENTS.parent))
    import count_params

    counts = count_params.parameter_counts(count_params.model_config("synthdance"))
    bundled = workdir.load_checkpoint_for_inference(bundle_model.BUNDLE, "latest").params
    assert counts == {name: sum(leaf.size for leaf in jax.tree.leaves(tree)) for name, tree in bundled.items()}
    assert counts["latent_embedding"] == 4 * 64 + 64
    assert count_params.model_config("tiny").latent_dim == 0


def test_run_all_rebundles_a_new_training_of_the_same_length(tiny_checkpoint, tmp_path):
    """A bundle of an earlier training has the same step as a new one: only identical parameters
    count as already bundled."""
    import shutil

    import jax
    import orbax.checkpoint as ocp

    import bundle_model
    from rd_jax import workdir
    from rd_jax.data import seeds

    out = bundle_model.bundle(tiny_checkpoint, tmp_path / "bundle")
    assert bundle_model.holds(tiny_checkpoint, out)
    # a rebundle keeps the bundle's style data numbers when the run has none
    (out / "data_measures.json").write_text('{"version": 1}')
    bundle_model.bundle(tiny_checkpoint, out)
    assert (out / "data_measures.json").read_text() == '{"version": 1}'
    params, saved_config, step = workdir.load_params(tiny_checkpoint, "latest")
    other = tmp_path / "other_run"
    other.mkdir()
    shutil.copy(tiny_checkpoint / "config.json", other / "config.json")
    shutil.copy(tiny_checkpoint / seeds.STYLE_SEEDS_FILE, other / seeds.STYLE_SEEDS_FILE)
    manager = workdir.open_manager(other, keep=1)
    manager.save(step, args=ocp.args.Composite(params=ocp.args.StandardSave(jax.tree.map(lambda x: x + 1, params)),
                                               config=ocp.args.JsonSave(saved_config)))
    manager.wait_until_finished()
    manager.close()
    assert not bundle_model.holds(other, out)
    assert not bundle_model.holds(tiny_checkpoint, tmp_path / "no_bundle_yet")


def test_the_bundle_carries_the_runs_latest_rollout_defaults(tiny_checkpoint, tmp_path):
    """rollout is resumable: a run resumed with other rollout defaults has them in its config.json
    only, and generation reads them from there; so does its bundle."""
    import json
    import shutil

    import bundle_model
    from rd_jax import workdir

    run = tmp_path / "run"
    shutil.copytree(tiny_checkpoint, run)
    config = json.loads((run / "config.json").read_text())
    config["steps"] = workdir.load_checkpoint_for_inference(run, "latest").step
    config["rollout"] = {**config["rollout"], "dropout_sampling": True, "sampling_dropout": 0.25}
    (run / "config.json").write_text(json.dumps(config))
    assert workdir.load_checkpoint_for_inference(run, "latest").config["rollout"]["sampling_dropout"] == 0.25
    out = bundle_model.bundle(run, tmp_path / "bundle")
    bundled = workdir.load_checkpoint_for_inference(out, "latest").config
    assert bundled["rollout"]["sampling_dropout"] == 0.25 and bundled["rollout"]["dropout_sampling"]
    assert json.loads((out / "config.json").read_text())["rollout"] == config["rollout"]
    # run_all.py rebundles when only the run's rollout defaults changed (same parameters)
    assert bundle_model.holds(run, out)
    config["rollout"] = {**config["rollout"], "plant_floor_feet": not config["rollout"]["plant_floor_feet"]}
    (run / "config.json").write_text(json.dumps(config))
    assert not bundle_model.holds(run, out)
