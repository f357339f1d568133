"""rd_jax's Python API on a tiny trained run: the layout of Dances (song-major, padded rows, seeds
first, joints = FK of the frames), one batched rollout against one rollout per song, songs given
as files or as features, seed clips as files or arrays, and evaluate on Dances = evaluate on the
same dances saved."""
import logging

import chex
import jax
import numpy as np
import pytest

import rd_jax
from rd_jax import motion
from rd_jax.data import aist
from rd_jax.errors import UserError
from rd_jax.evaluation import protocols


@pytest.fixture(scope="module")
def model(tiny_checkpoint):
    return rd_jax.load_model(tiny_checkpoint, "latest")


@pytest.fixture(scope="module")
def songs(aist_tree):
    """Two songs of different lengths: mBR0 cut to 70 frames (features without audio) and mPO1 (8 s, a file)."""
    full = rd_jax.music_features(aist_tree.music_dir / "mBR0.wav")
    short = full._replace(features=full.features[:70], onset_frames=full.onset_frames[full.onset_frames < 70],
                          beat_frames=full.beat_frames[full.beat_frames < 70], path=None)
    return short, aist_tree.music_dir / "mPO1.wav"


@pytest.fixture(scope="module")
def dances(model, songs):
    return rd_jax.generate(model, list(songs), samples=2, progress=False)


def test_dances_are_song_major_padded_and_start_with_the_stored_seeds(model, songs, dances):
    assert dances.names == ("mBR0_sample0", "mBR0_sample1", "mPO1_sample0", "mPO1_sample1")
    assert dances.songs == ("mBR0", "mBR0", "mPO1", "mPO1") and dances.styles == ("BR", "BR", "PO", "PO")
    np.testing.assert_array_equal(dances.lengths, [70, 70, 160, 160])
    chex.assert_shape([dances.frames, dances.contacts, dances.joints], [(4, 160, 219), (4, 160, 2), (4, 160, 24, 3)])
    assert not dances.frames[:2, 70:].any() and not dances.joints[:2, 70:].any()
    assert dances.music == (None, None, songs[1], songs[1])
    stored_seeds, _ = model.style_seeds.for_genre("PO")
    np.testing.assert_array_equal(dances.frames[2:, :40], stored_seeds[:2, :, :motion.POSE_DIM])
    for frames, joints, length in zip(dances.frames, dances.joints, dances.lengths):
        rigid = motion.rigid_frames(frames[:length].astype(np.float64))
        np.testing.assert_allclose(joints[:length], motion.frames_to_joints(rigid), atol=1e-5)
        assert np.abs(np.diff(frames[40:length], axis=0)).max() > 0


def test_one_batch_agrees_with_one_rollout_per_song(model, songs, dances):
    apart = [rd_jax.generate(model, song, samples=2, progress=False) for song in songs]
    per_song = rd_jax.generate(model, list(songs), samples=2, per_song_batches=True, progress=False)
    for index, alone in enumerate(apart):
        rows = slice(2 * index, 2 * index + 2)
        length = alone.lengths[0]
        np.testing.assert_array_equal(per_song.frames[rows, :length], alone.frames[:, :length])
        # another batch: the same dance to float rounding (amplified a little over 120 steps)
        np.testing.assert_allclose(dances.frames[rows, :length], alone.frames[:, :length], atol=1e-3)


def test_a_song_as_a_file_or_as_its_features_and_a_seed_as_a_file_or_an_array(model, songs, aist_tree, tmp_path):
    song = songs[1]
    from_file = rd_jax.generate(model, song, seconds=2.5, progress=False)
    from_features = rd_jax.generate(model, rd_jax.music_features(song), seconds=2.5, progress=False)
    np.testing.assert_array_equal(from_file.frames, from_features.frames)
    clip = aist.motion_pkl_to_frames(aist_tree.motion_path(aist_tree.splits["train"][0]))
    np.save(tmp_path / "seed.npy", clip)
    seeded = [rd_jax.generate(model, song, seconds=2.5, seed_motion=seed, progress=False)
              for seed in (tmp_path / "seed.npy", clip)]
    np.testing.assert_array_equal(seeded[0].frames, seeded[1].frames)
    assert seeded[0].styles == (None,)  # without a style the seed clip is its own exemplar
    with pytest.raises(UserError, match="seed_motion: expected 20 fps frame vectors"):
        rd_jax.generate(model, song, seed_motion=clip[:, :100], progress=False)


def test_evaluate_scores_dances_as_it_scores_their_saved_joints(dances, aist_tree, tmp_path):
    rd_jax.save(dances, tmp_path / "saved", formats=["joints"], progress=False)
    options = dict(protocol=protocols.get_protocol("robustdancer"), gt_split="test", music_dir=aist_tree.music_dir,
                   style=True, cache=False, progress=False)
    in_memory = rd_jax.evaluate(dances, aist_tree.aist_dir, **options)
    saved = rd_jax.evaluate(tmp_path / "saved", aist_tree.aist_dir, joints_fps=20, **options)
    assert in_memory["counts"] == saved["counts"] == {"generated": 4, "ground_truth": 3, "beat_scored": 4}
    for key in ("FID_k", "FID_g", "Dist_k", "Dist_g", "BeatAlign", "Acc_S"):
        assert in_memory[key] == saved[key], key


# ---- every public function checks its arguments first (issue 31.1) and the memory a request needs (31.2)

def fake_music(features=None, onsets=(0, 20, 40), beats=(10, 30), name="mBR0"):
    features = np.zeros((100, 32), np.float32) if features is None else features
    return rd_jax.Music(features, np.asarray(onsets, np.int64), np.asarray(beats, np.int64), 5.0, name, None)


@pytest.fixture(scope="module")
def damaged_checkpoint(tiny_checkpoint, tmp_path_factory):
    """A copy of the tiny run whose largest parameter data file (not the optimiser state's, which
    inference does not read) is cut to 100 bytes."""
    import shutil

    workdir = tmp_path_factory.mktemp("damaged") / "run"
    shutil.copytree(tiny_checkpoint, workdir)
    chunks = [path for path in (workdir / "checkpoints").rglob("*")
              if path.is_file() and path.parent.name == "d" and "params" in path.relative_to(workdir).parts]
    largest = max(chunks, key=lambda path: path.stat().st_size)
    largest.write_bytes(largest.read_bytes()[:100])
    return workdir


def bad_calls(model, songs, dances, damaged, out):
    """name -> (call, what the message must say): the cases of issue 31, item 1."""
    from rd_jax import released

    song = songs[1]
    return {
        "generate_music_none": (lambda: rd_jax.generate(model, None), "music must be an audio path, a Music"),
        "generate_music_int": (lambda: rd_jax.generate(model, 12345), "music must be an audio path, a Music"),
        "generate_music_list_of_int": (lambda: rd_jax.generate(model, [song, 7]), "music[1] must be an audio path"),
        "generate_style_7": (lambda: rd_jax.generate(model, song, style=7), "style must be a genre code or name"),
        "generate_style_99": (lambda: rd_jax.generate(model, song, style=99), "got 99"),
        "generate_samples_2.5": (lambda: rd_jax.generate(model, song, samples=2.5),
                                 "--samples must be a whole number of at least 1, got 2.5"),
        "generate_seconds_str": (lambda: rd_jax.generate(model, song, seconds="4"),
                                 "--seconds must be a number of seconds (or None: each song's length), got '4'"),
        "generate_seconds_inf": (lambda: rd_jax.generate(model, song, seconds=float("inf")),
                                 "--seconds must be positive and finite, got inf"),
        "generate_seconds_nan": (lambda: rd_jax.generate(model, song, seconds=float("nan")),
                                 "--seconds must be positive and finite, got nan"),
        "generate_key_int": (lambda: rd_jax.generate(model, song, key=42), "key must be one jax PRNG key"),
        "generate_key_str": (lambda: rd_jax.generate(model, song, key="abc"), "got 'abc'"),
        "generate_key_array": (lambda: rd_jax.generate(model, song, key=np.array([1, 2, 3])),
                               "key must be one jax PRNG key"),
        "generate_music_features_100x5": (lambda: rd_jax.generate(model, fake_music(np.zeros((100, 5), np.float32))),
                                          "music: features must be a (frames, 32) array (rd_jax.music_features), "
                                          "got shape (100, 5)"),
        "generate_onset_negative": (lambda: rd_jax.generate(model, fake_music(onsets=(-5, 20))),
                                    "music: onset_frames must be frames in [0, 100) (its features' length), got -5"),
        "generate_onset_huge": (lambda: rd_jax.generate(model, fake_music(onsets=(20, 10 ** 6))),
                                "onset_frames must be frames in [0, 100) (its features' length), got 1000000"),
        "generate_beats_out_of_range": (lambda: rd_jax.generate(model, [song, fake_music(beats=(100,))]),
                                        "music[1]: beat_frames must be frames in [0, 100)"),
        "generate_model_str": (lambda: rd_jax.generate("bundled", song), "model must be a Model (rd_jax.load_model)"),
        "generate_rollout_config": (lambda: rd_jax.generate(model, song, rollout_config={"ground": True}),
                                    "rollout_config must be a RolloutConfig or None"),
        "compile_generate_model_str": (lambda: rd_jax.compile_generate("bundled", 10.0),
                                       "model must be a Model (rd_jax.load_model)"),
        "compile_generate_seconds_none": (lambda: rd_jax.compile_generate(model, None),
                                          "seconds must be given: the programs depend on the dance's length"),
        "compile_generate_seconds_inf": (lambda: rd_jax.compile_generate(model, float("inf")),
                                         "--seconds must be positive and finite, got inf"),
        "compile_generate_samples_0": (lambda: rd_jax.compile_generate(model, 10.0, samples=0),
                                       "--samples must be a whole number of at least 1, got 0"),
        "music_features_none": (lambda: rd_jax.music_features(None),
                                "path must be an audio file (a str or pathlib.Path), got None"),
        "save_formats_empty": (lambda: rd_jax.save(dances, out, formats=[]), "formats is empty: give at least one of"),
        "save_formats_str": (lambda: rd_jax.save(dances, out, formats="npy"),
                             "formats must be a list of output format names (pkl, npy, joints, bvh, mp4), got 'npy'"),
        "save_dances_none": (lambda: rd_jax.save(None, out), "dances must be Dances (rd_jax.generate), got None"),
        "save_out_none": (lambda: rd_jax.save(dances, None), "out_dir must be a folder to write into"),
        "generate_and_save_formats_str": (lambda: rd_jax.generate_and_save(model, song, out, formats="mp4"),
                                          "formats must be a list of output format names"),
        "generate_and_save_model_str": (lambda: rd_jax.generate_and_save("bundled", song, out),
                                        "model must be a Model (rd_jax.load_model)"),
        "evaluate_pred_none": (lambda: rd_jax.evaluate(None, out),
                               "pred must be Dances (rd_jax.generate) or a folder of generated motion files"),
        "evaluate_gt_none": (lambda: rd_jax.evaluate(dances, None), "gt must be a folder of ground-truth motion files"),
        "evaluate_protocol_int": (lambda: rd_jax.evaluate(dances, out, protocol=3), "protocol must be a protocol name"),
        "load_model_none": (lambda: rd_jax.load_model(None), "path must be a training workdir"),
        "load_model_step": (lambda: rd_jax.load_model(model.workdir, step="first"),
                            'step must be "best", "latest" or a step number, got \'first\''),
        "load_model_damaged": (lambda: rd_jax.load_model(damaged), f"checkpoint {damaged}/checkpoints/20 is damaged: "),
        "load_released_none": (lambda: released.load_released(None), "workdir must be a workdir written by import-release"),
        "load_released_damaged": (lambda: released.load_released(damaged), f"checkpoint {damaged}/checkpoints/20 is damaged: "),
        "released_generate_model_none": (lambda: released.released_generate(None, model.params, 0, 0, 0, 0),
                                         "model must be the RobustDancer of load_released, got None"),
        "released_generate_seed": (lambda: released.released_generate(
            model.module, model.params, np.zeros((1, 30, 221)), np.zeros((1, 50), int), np.zeros((1, 50, 32)),
            np.zeros((1, 40, 221))), "seed: the seed_frames must have shape (1, 40, 221), got (1, 30, 221)"),
        "released_generate_style_nan": (lambda: released.released_generate(
            model.module, model.params, np.zeros((1, 40, 221)), np.zeros((1, 50), int), np.zeros((1, 50, 32)),
            np.full((1, 40, 221), np.nan)), "style contains NaN or infinite values"),
    }


BAD_CALLS = ["generate_music_none", "generate_music_int", "generate_music_list_of_int", "generate_style_7",
             "generate_style_99", "generate_samples_2.5", "generate_seconds_str", "generate_seconds_inf",
             "generate_seconds_nan", "generate_key_int", "generate_key_str", "generate_key_array",
             "generate_music_features_100x5", "generate_onset_negative", "generate_onset_huge",
             "generate_beats_out_of_range", "generate_model_str", "generate_rollout_config", "compile_generate_model_str",
             "compile_generate_seconds_none", "compile_generate_seconds_inf", "compile_generate_samples_0",
             "music_features_none",
             "save_formats_empty", "save_formats_str", "save_dances_none", "save_out_none",
             "generate_and_save_formats_str", "generate_and_save_model_str", "evaluate_pred_none",
             "evaluate_gt_none", "evaluate_protocol_int", "load_model_none", "load_model_step", "load_model_damaged",
             "load_released_none", "load_released_damaged", "released_generate_model_none", "released_generate_seed",
             "released_generate_style_nan"]


@pytest.mark.parametrize("case", BAD_CALLS)
def test_a_bad_argument_is_one_user_error_naming_it(model, songs, dances, damaged_checkpoint, tmp_path, case):
    """Each public function refuses a bad argument with a UserError that names the argument,
    what it got and what it takes, before it computes or writes anything."""
    out = tmp_path / "out"
    call, message = bad_calls(model, songs, dances, damaged_checkpoint, out)[case]
    with pytest.raises(UserError) as error:
        call()
    assert message in str(error.value)
    assert len(str(error.value).splitlines()) == 1 and len(str(error.value)) < 600
    assert not out.exists()


def test_the_table_covers_every_case():
    assert sorted(BAD_CALLS) == sorted(bad_calls(None, (None, None), None, None, None))


def test_valid_keys_and_whole_numbers_are_still_taken(model, songs):
    """The checks refuse only what cannot be meant: numpy integers, a legacy uint32 key."""
    import jax

    song = songs[0]
    typed = rd_jax.generate(model, song, seconds=2.5, samples=np.int64(1), key=jax.random.key(3), progress=False)
    legacy = rd_jax.generate(model, song, seconds=np.float32(2.5), key=jax.random.PRNGKey(3), progress=False)
    np.testing.assert_array_equal(typed.frames, legacy.frames)


def test_the_memory_estimate_counts_the_rollouts_buffers(model, songs):
    """The per-row device bytes of planning.MemoryModel are the rollout's own state and inputs
    (prepare_rollout's arrays, measured), to within the model's few per-dance constants, and its
    scratch bound covers the compiled chunk's temporaries (XLA's memory analysis)."""
    from rd_jax.generation import planning, rollout

    config = model.config
    plan = planning.plan_songs(config, model.style_seeds, [songs[0]], ["BR"], None, samples=3, seconds=7.0,
                               beats="onset", per_song_batches=False, progress=False)
    run = rollout.prepare_rollout(model.module, {"params": model.params}, **plan.batch_inputs(plan.batches[0], config))
    measured = sum(np.asarray(leaf).nbytes for leaf in jax_leaves([run.state, run.inputs]))
    capacity = planning.buffer_frames(140, config.window)
    assert capacity == run.state["frames"].shape[1] == 140
    cost = planning.MemoryModel.of(config)
    estimated = 3 * cost.device_per_frame * capacity
    assert estimated * 0.95 <= measured <= estimated * 1.05, (measured, estimated)
    import jax.numpy as jnp
    compiled = run.run_chunk.lower({"params": model.params}, run.state, run.inputs, jnp.int32(config.window)).compile()
    scratch = compiled.memory_analysis().temp_size_in_bytes
    assert scratch <= 3 * cost.scratch_per_row <= 3 * scratch, (scratch, cost.scratch_per_row)


def jax_leaves(tree):
    import jax
    return [leaf for leaf in jax.tree.leaves(tree) if hasattr(leaf, "shape") and leaf.shape]


def test_a_request_larger_than_memory_is_refused_before_anything_is_computed(model, songs, capsys, tmp_path):
    """seconds=1e9 needs terabytes: one UserError with the estimate and the largest request that
    fits, at once (before the music is read or looped), from the API and the command line."""
    from rd_jax import cli
    from rd_jax.generation import planning

    with pytest.raises(UserError) as error:
        rd_jax.generate(model, [songs[1]], seconds=1e9, progress=False)
    message = str(error.value)
    assert message.startswith("1 dance of up to 20000000000 frames (1e+09 s) needs about ") and " TB of memory" in message
    largest = float(message.split("the largest request that fits: seconds=")[1].split()[0])
    host, device = planning.available_memory()
    assert 10 < largest < 1e9
    status = cli.main(["generate", "--checkpoint", str(model.workdir), "--music", str(songs[1]), "--seconds", "1e9",
                       "--out", str(tmp_path / "out")])
    err = capsys.readouterr().err
    assert status == 2 and err.count("error:") == 1 and "the largest request that fits" in err, err
    assert not (tmp_path / "out").exists()


def budget_for(config, lengths, samples, rows, per_song_batches=False):
    """(host bytes, None) in which `rows` rows of a batch of these dances fit, but not rows + 1."""
    from rd_jax.generation import planning

    cost = planning.MemoryModel.of(config)
    fixed = cost.output_per_frame * samples * sum(lengths) + cost.song_per_frame * sum(lengths)
    row = (cost.host_per_frame + cost.device_per_frame) * planning.buffer_frames(max(lengths), config.window) \
        + cost.scratch_per_row
    return int((fixed + (rows + 0.5) * row) / planning.MEMORY_SHARE), None


def test_the_largest_request_named_fits_and_a_little_more_does_not(model):
    from rd_jax.generation import planning

    config = model.config
    available = budget_for(config, [2000], 2, 0.2)  # not even one row of 2000 frames
    with pytest.raises(UserError, match="the largest request that fits") as error:
        planning.memory_batches(config, [2000, 2000], 2, False, available=available)
    seconds = float(str(error.value).split("seconds=")[1].split()[0])
    frames = int(round(seconds * 20))
    assert 41 <= frames < 2000
    assert planning.memory_batches(config, [frames, frames], 2, False, available=available)  # fits, in some batches
    with pytest.raises(UserError):
        planning.memory_batches(config, [frames + 101, frames + 101], 2, False, available=available)  # one bucket more


def test_ten_thousand_short_dances_are_planned_in_batches_that_cover_every_dance_once(model):
    from rd_jax.generation import planning

    config = model.config
    available = budget_for(config, [80], 10000, 900)
    batches = planning.memory_batches(config, [80], 10000, True, available=available)
    sizes = [sum(end - start for _, start, end in batch) for batch in batches]
    assert sizes == [900] * 11 + [100]
    rows = np.concatenate([np.arange(start, end) for batch in batches for _, start, end in batch])
    np.testing.assert_array_equal(rows, np.arange(10000))
    assert planning.memory_batches(config, [80], 10000, True, available=budget_for(config, [80], 10000, 10000)) == [
        [(0, 0, 10000)]]


@pytest.mark.parametrize("per_song_batches", [False, True])
def test_dances_rolled_out_in_batches_are_the_dances_of_one_batch(model, songs, monkeypatch, per_song_batches):
    """Where memory asks for batches (here: room for 3 of the 4 dances of two songs), every
    dance is the one of the single batch: the same rows, the same frames."""
    from rd_jax.generation import planning, rollout

    whole = rd_jax.generate(model, list(songs), samples=2, seconds=5.0, per_song_batches=per_song_batches,
                            progress=False)
    batch_sizes = []
    original = rollout.prepare_rollout

    def counted(*args, **kwargs):
        batch_sizes.append(len(kwargs["seed_frames"]))
        return original(*args, **kwargs)

    monkeypatch.setattr(planning, "available_memory", lambda: budget_for(model.config, [100, 100], 2, 1 if per_song_batches else 3))
    monkeypatch.setattr(rollout, "prepare_rollout", counted)
    pieces = rd_jax.generate(model, list(songs), samples=2, seconds=5.0, per_song_batches=per_song_batches,
                             progress=False)
    assert batch_sizes == ([1, 1, 1, 1] if per_song_batches else [3, 1])
    assert pieces.names == whole.names and pieces.styles == whole.styles
    np.testing.assert_allclose(pieces.frames, whole.frames, atol=1e-5)
    np.testing.assert_allclose(pieces.joints, whole.joints, atol=1e-5)


def test_compile_generate_leaves_generate_nothing_to_trace_or_compile(model, songs, caplog):
    """compile_generate, given only a length, compiles what generate then runs for a song of
    that length: generate traces and compiles nothing (jax.log_compiles logs every trace and
    compilation), and its dances are those generate makes without it."""
    seconds = 5.35
    jax.clear_caches()  # whatever earlier tests compiled: the programs are traced here first
    with jax.log_compiles(), caplog.at_level(logging.WARNING):
        rd_jax.compile_generate(model, seconds)
        compiled = [record.getMessage() for record in caplog.records]
        caplog.clear()
        dances = rd_jax.generate(model, songs[1], seconds=seconds, progress=False)
        after = [record.getMessage() for record in caplog.records]
    assert any(message.startswith("Finished tracing run_chunk") for message in compiled)
    assert not [message for message in after if message.startswith(("Finished tracing", "Compiling"))]
    np.testing.assert_array_equal(dances.lengths, [107])
    again = rd_jax.generate(model, songs[1], seconds=seconds, progress=False)
    np.testing.assert_array_equal(dances.frames, again.frames)



def test_generate_and_save_writes_what_generate_then_save_write(model, songs, dances, tmp_path):
    """The mp4s drawn during the rollout (two songs of different lengths in one batch, one with
    its music, one without) are the pictures `save` draws afterwards, and every other file is
    byte for byte the one `save` writes."""
    import imageio_ffmpeg

    streamed, paths = rd_jax.generate_and_save(model, list(songs), tmp_path / "streamed", samples=2, progress=False)
    np.testing.assert_array_equal(streamed.frames, dances.frames)
    np.testing.assert_array_equal(streamed.joints, dances.joints)
    saved = rd_jax.save(dances, tmp_path / "saved", progress=False)
    assert [{name: path.name for name, path in dance.items()} for dance in paths] == \
        [{name: path.name for name, path in dance.items()} for dance in saved]
    for dance, expected in zip(paths, saved):
        for name in ("pkl", "npy", "joints", "joints_sidecar", "bvh"):
            assert dance[name].read_bytes() == expected[name].read_bytes(), dance[name]
        frames, again = ([np.frombuffer(frame, np.uint8) for frame in list(imageio_ffmpeg.read_frames(str(path)))[1:]]
                         for path in (dance["mp4"], expected["mp4"]))
        assert len(frames) == len(again) == dances.lengths[paths.index(dance)]
        assert all(np.array_equal(a, b) for a, b in zip(frames, again))
    listings = [imageio_ffmpeg.count_frames_and_secs(str(dance["mp4"])) for dance in paths]
    assert listings == [(70, 3.5), (70, 3.5), (160, 8.0), (160, 8.0)]


def test_generate_and_save_interrupted_in_the_rollout_leaves_nothing(model, songs, tmp_path, monkeypatch):
    """Ctrl-C while the second chunk of the rollout runs, the videos half drawn: no file is left."""
    from rd_jax.generation import rollout

    original, calls = rollout.RolloutRun._host_frames, []

    def interrupted(self, state, start, stop):
        calls.append(start)
        if len(calls) == 3:  # the seed, chunk one, then chunk two
            raise KeyboardInterrupt
        return original(self, state, start, stop)

    monkeypatch.setattr(rollout.RolloutRun, "_host_frames", interrupted)
    with pytest.raises(KeyboardInterrupt):
        rd_jax.generate_and_save(model, songs[1], tmp_path / "out", seconds=12.0, progress=False)
    assert calls == [0, 40, 140]
    assert list((tmp_path / "out").iterdir()) == []
