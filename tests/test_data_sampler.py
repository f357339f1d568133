"""The training sampler: batch layout, where every field comes from, determinism, errors."""
import dataclasses
import json
import warnings

import chex
import numpy as np
import pytest

from rd_jax.data import cache, labels, music
from rd_jax.data.aist import DataError
from rd_jax.data.sampler import Sampler

SHORT_NAME = "gPO_sBM_cAll_d20_mPO1_ch05"


@pytest.fixture(scope="module")
def dataset(aist_cache):
    return cache.load_cache(aist_cache)


def make(dataset, **kwargs):
    kwargs.setdefault("batch_size", 16)
    kwargs.setdefault("seed", 0)
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message="skipping 1 sequence")
        return Sampler(dataset, **kwargs)


def find_window(array, sources):
    """(key, start) of the first source holding `array` as a contiguous window, else None."""
    for key, source in sources.items():
        for start in range(len(source) - len(array) + 1):
            if np.array_equal(source[start:start + len(array)], array):
                return key, start
    return None


def usable_train(dataset):
    return {r.name: r for r in dataset.split("train") if not r.too_short}


def test_batch_layout(dataset):
    for paired in (False, True):
        batch = make(dataset, paired=paired, batch_size=5, history_frames=30).next_batch()
        chex.assert_shape([batch["motion"], batch["beats"], batch["motion_exemplar"],
                           batch["music_exemplar"], batch["music_positive"], batch["music_negative"],
                           batch["history"], batch["history_mask"], batch["style"]],
                          [(5, 47, 221), (5, 47), (5, 40, 221), (5, 40, 32), (5, 40, 32),
                           (5, 40, 32), (5, 30, 221), (5, 30), (5,)])
        chex.assert_type([batch["motion"], batch["beats"], batch["history_mask"], batch["style"],
                          batch["music_exemplar"]], [np.float32, np.int32, bool, np.int32, np.float32])


def test_unpaired_fields_come_from_the_right_sources(dataset):
    sampler = make(dataset, mirror=False, history_frames=150)
    train = usable_train(dataset)
    frames = {name: r.frames for name, r in train.items()}
    features = {m: dataset.music[m].features for m in ("mBR0", "mBR1", "mPO0", "mPO1", "mHO4", "mHO5")}
    genre_of = {m: dataset.music[m].genre_index for m in features}
    seen = set()
    for _ in range(6):
        batch = sampler.next_batch()
        for b in range(16):
            name, start = find_window(batch["motion"][b], frames)
            record = train[name]
            seen.add(name)
            style = batch["style"][b]
            assert style == record.genre_index
            ftnb = music.frames_to_next_beat(np.flatnonzero(record.motion_beats), len(record.frames), 40)
            np.testing.assert_array_equal(batch["beats"][b], ftnb[start:start + 47])
            exemplar_music, _ = find_window(batch["music_exemplar"][b], features)
            positive_music, _ = find_window(batch["music_positive"][b], features)
            negative_music, _ = find_window(batch["music_negative"][b], features)
            assert exemplar_music != record.music_id and positive_music != record.music_id
            assert genre_of[exemplar_music] == style and genre_of[positive_music] == style
            assert genre_of[negative_music] != style
            exemplar_dance, _ = find_window(batch["motion_exemplar"][b], frames)
            assert train[exemplar_dance].genre_index == style
            valid = batch["history_mask"][b]
            assert valid[:valid.sum()].all()  # real frames first, then padding
            history_dance, _ = find_window(batch["history"][b][valid], frames)
            assert train[history_dance].genre_index == style
            assert valid.sum() == min(150, len(frames[history_dance]))
            assert not batch["history"][b][~valid].any()
    assert len(seen) >= 10  # the draws spread over the dances


def test_unpaired_never_pairs_a_dance_with_its_own_music(dataset):
    window_owner = {}  # bytes of every 40-frame music window -> music id
    for music_id, piece in dataset.music.items():
        for start in range(len(piece.features) - 39):
            window_owner[piece.features[start:start + 40].tobytes()] = music_id
    motion_owner = {}
    for record in usable_train(dataset).values():
        for start in range(len(record.frames) - 46):
            motion_owner[record.frames[start:start + 47].tobytes()] = record
    sampler = make(dataset, batch_size=32, mirror=False, history_frames=10)
    for _ in range(60):
        batch = sampler.next_batch()
        for b in range(32):
            record = motion_owner[batch["motion"][b].tobytes()]
            exemplar = window_owner[batch["music_exemplar"][b].tobytes()]
            positive = window_owner[batch["music_positive"][b].tobytes()]
            assert exemplar != record.music_id and positive != record.music_id
            assert dataset.music[exemplar].genre == dataset.music[positive].genre == record.genre


def test_exemplar_and_history_never_hold_the_target_dances_frames(dataset):
    """The motion exemplar and the history come from another dance of the style, in training
    and validation batches, so the history attention cannot copy the frames to predict."""
    records = {r.name: r for r in dataset.sequences}
    owner = {}  # bytes of every frame of the cache -> its dance
    for record in records.values():
        for frame in record.frames:
            owner[frame.tobytes()] = record.name

    def check(batch, sources):
        for b in range(len(batch["motion"])):
            target, _ = find_window(batch["motion"][b], sources)
            history = batch["history"][b][batch["history_mask"][b]]
            for field, frames in (("motion_exemplar", batch["motion_exemplar"][b]), ("history", history)):
                dances = {owner[frame.tobytes()] for frame in frames}
                assert len(dances) == 1 and target not in dances, (field, target, dances)
                assert records[dances.pop()].genre_index == records[target].genre_index

    train = {name: r.frames for name, r in usable_train(dataset).items()}
    for paired in (False, True):
        sampler = make(dataset, paired=paired, mirror=False, history_frames=60)
        for _ in range(4):
            check(sampler.next_batch(), train)
        # The fixture's validation split has one dance per style: its exemplars and history
        # come from the training dances.
        val = {r.name: r.frames for r in dataset.split("val")}
        for batch in sampler.validation_batches("val", 8):
            check(batch, val)


def test_a_style_with_a_single_dance_is_refused(dataset):
    first_br = next(r for r in usable_train(dataset).values() if r.genre == "BR")
    one_br_dance = dataclasses.replace(dataset, sequences=[
        r for r in dataset.sequences if not (r.split == "train" and r.genre == "BR" and r is not first_br)])
    with pytest.raises(DataError, match=f"style BR has only one usable dance in split 'train' \\({first_br.name}\\)"):
        make(one_br_dance, paired=True)  # paired: one BR music piece is enough
    # A validation dance whose style has no usable training dance has nowhere to take them from.
    short_br = dataclasses.replace(dataset, sequences=[
        dataclasses.replace(r, too_short=True) if r.split == "train" and r.genre == "BR" else r
        for r in dataset.sequences])
    sampler = make(short_br, paired=True)
    with pytest.raises(DataError, match="style BR of .* \\(split 'val'\\) has no usable dance in split 'train'"):
        list(sampler.validation_batches("val"))


def test_paired_mode_uses_the_aligned_own_music(dataset):
    sampler = make(dataset, paired=True, mirror=False)
    train = usable_train(dataset)
    frames = {name: r.frames for name, r in train.items()}
    for _ in range(3):
        batch = sampler.next_batch()
        for b in range(16):
            name, start = find_window(batch["motion"][b], frames)
            piece = dataset.music[train[name].music_id]
            np.testing.assert_array_equal(batch["music_exemplar"][b], piece.features[start:start + 40])
            np.testing.assert_array_equal(batch["beats"][b], piece.frames_to_next_beat[start:start + 47])


def test_mirroring_is_consistent_within_a_sample(dataset):
    sampler = make(dataset, mirror=True, history_frames=60)
    train = usable_train(dataset)
    plain = {name: r.frames for name, r in train.items()}
    mirrored = {name: labels.mirror_frames(r.frames) for name, r in train.items()}
    flips = []
    for _ in range(3):
        batch = sampler.next_batch()
        for b in range(16):
            flipped = find_window(batch["motion"][b], plain) is None
            sources = mirrored if flipped else plain
            assert find_window(batch["motion"][b], sources) is not None
            assert find_window(batch["motion_exemplar"][b], sources) is not None
            assert find_window(batch["history"][b][batch["history_mask"][b]], sources) is not None
            flips.append(flipped)
    assert 0.25 < np.mean(flips) < 0.75


def test_state_restore_resumes_the_same_batches(dataset):
    sampler = make(dataset, batch_size=4, seed=7)
    for _ in range(5):
        sampler.next_batch()
    state = json.loads(json.dumps(sampler.state()))
    expected = [sampler.next_batch() for _ in range(5)]
    fresh = make(dataset, batch_size=4, seed=123)
    fresh.restore(state)
    for want, got in zip(expected, [fresh.next_batch() for _ in range(5)]):
        chex.assert_trees_all_equal(want, got)
    # the same seed gives the same stream, another seed another one
    a, b, c = (make(dataset, batch_size=4, seed=s).next_batch() for s in (1, 1, 2))
    chex.assert_trees_all_equal(a, b)
    assert not np.array_equal(a["motion"], c["motion"])
    with pytest.raises(DataError, match="different configuration"):
        make(dataset, batch_size=8).restore(state)


def test_single_music_style_is_refused_in_unpaired_mode(dataset):
    without_mbr1 = dataclasses.replace(
        dataset, sequences=[r for r in dataset.sequences if r.music_id != "mBR1"])
    with pytest.raises(DataError, match="style BR has only mBR0 in split 'train'"):
        make(without_mbr1)
    make(without_mbr1, paired=True).next_batch()  # paired mode does not need a second piece
    one_style = dataclasses.replace(dataset, sequences=[r for r in dataset.sequences if r.genre == "HO"])
    with pytest.raises(DataError, match="one style only"):
        make(one_style)


def test_short_sequences_are_skipped_with_a_warning_or_refused(dataset):
    with pytest.warns(UserWarning, match=SHORT_NAME):
        sampler = Sampler(dataset, batch_size=8, seed=0)
    assert SHORT_NAME not in sampler.config["sequences"]
    only_short = dataclasses.replace(dataset, sequences=[r for r in dataset.sequences
                                                         if r.name == SHORT_NAME])
    with pytest.raises(DataError, match="no sequence of at least 47 frames"):
        make(only_short)
    with pytest.raises(DataError, match="no sequences"):
        make(dataset, split="nonexistent")


def test_validation_batches_are_deterministic_and_cover_the_split(dataset):
    sampler = make(dataset, batch_size=4, history_frames=40)
    first = list(sampler.validation_batches("val", 4))
    second = list(sampler.validation_batches("val", 4))
    chex.assert_trees_all_equal(first, second)
    val = {r.name: r.frames for r in dataset.split("val")}
    expected = sum(len(f) // 47 for f in val.values())
    assert sum(len(b["motion"]) for b in first) == expected
    assert all(len(b["motion"]) == 4 for b in first[:-1])
    for batch in first:
        for b in range(len(batch["motion"])):
            name, start = find_window(batch["motion"][b], val)  # never mirrored
            assert start % 47 == 0
    # paired validation takes the dance's own music at the same time
    paired = list(make(dataset, paired=True, batch_size=4).validation_batches("val"))
    for batch in paired:
        for b in range(len(batch["motion"])):
            name, start = find_window(batch["motion"][b], val)
            piece = dataset.music[next(r for r in dataset.split("val") if r.name == name).music_id]
            np.testing.assert_array_equal(batch["music_exemplar"][b], piece.features[start:start + 40])
    # ... also when that music is not among the training pieces
    no_mbr0_in_train = dataclasses.replace(dataset, sequences=[
        r for r in dataset.sequences if not (r.split == "train" and r.music_id == "mBR0")])
    with pytest.raises(DataError, match="style BR has only mBR1"):
        make(no_mbr0_in_train)  # mBR0 really is gone from the training pool
    sampler = make(no_mbr0_in_train, paired=True, batch_size=4)
    batches = list(sampler.validation_batches("val"))
    assert sum(len(b["motion"]) for b in batches) == sum(len(b["motion"]) for b in paired)
    # the training stream is not disturbed by validation
    a = make(dataset, batch_size=4)
    b = make(dataset, batch_size=4)
    list(b.validation_batches("val"))
    chex.assert_trees_all_equal(a.next_batch(), b.next_batch())


def test_time_warp_reads_the_dance_at_a_tempo_that_changes_at_every_beat(dataset):
    """A dance whose root x is its frame index (beats every 10 frames, contacts switching every 10
    frames): a warped window's root x is the source time it was read at."""
    sampler = make(dataset, time_warp=0.25)
    length = 400
    t = np.arange(length, dtype=np.float32)
    root = np.stack([t, np.ones_like(t), np.zeros_like(t)], axis=1)
    rotations = np.broadcast_to(np.eye(3, dtype=np.float32), (length, 24, 3, 3))
    contacts = np.stack([(t // 10) % 2, 1 - (t // 10) % 2], axis=1)
    from rd_jax import motion
    record = dataclasses.make_dataclass("Record", ["frames", "motion_beats"])(
        motion.pack_frames(root, rotations, contacts).astype(np.float32), t % 10 == 5)
    rng = np.random.default_rng(3)
    gaps = []
    for _ in range(20):
        frames, beats = sampler._warped_window(rng, record)
        chex.assert_shape([frames, beats], [(47, 221), (47,)])
        source = frames[:, 0].astype(np.float64)
        rates = np.diff(source)
        assert (rates > np.exp(-0.25) - 1e-4).all() and (rates < np.exp(0.25) + 1e-4).all(), rates
        np.testing.assert_allclose(frames[:, 3:219], np.tile(np.eye(3).ravel(), 24)[None].repeat(47, 0), atol=1e-6)
        np.testing.assert_array_equal(frames[:, 219:], contacts[np.round(source).astype(int)])
        # a beat (countdown 0) wherever the window passes a source beat, within half a frame of it
        zeros = np.flatnonzero(beats == 0)
        np.testing.assert_allclose(source[zeros] % 10, 5, atol=0.5 * np.exp(0.25) + 1e-4)
        half = 0.5 * np.exp(0.25)
        inner = np.count_nonzero((np.arange(400) % 10 == 5) & (np.arange(400) > source[0] + half) & (np.arange(400) < source[-1] - half))
        outer = np.count_nonzero((np.arange(400) % 10 == 5) & (np.arange(400) >= source[0] - half) & (np.arange(400) <= source[-1] + half))
        assert inner <= len(zeros) <= outer
        # frames-to-next-beat counts down to those beats (after the last, to one beyond the window)
        np.testing.assert_array_equal(beats[:zeros[-1] + 1], music.frames_to_next_beat(zeros, zeros[-1] + 1))
        assert (beats[zeros[-1] + 1:] >= 47 - np.arange(zeros[-1] + 1, 47)).all()
        gaps.extend(np.diff(zeros))
    # the tempo moves both ways: beat gaps of 10 source frames last from 8 to 12 frames
    assert min(gaps) <= 8 and max(gaps) >= 12 and 10 in gaps, sorted(gaps)


def test_time_warp_is_for_unpaired_training_batches_only(dataset):
    with pytest.raises(DataError, match="unpaired training only"):
        make(dataset, paired=True, time_warp=0.2)
    with pytest.raises(DataError, match="time_warp must be in"):
        make(dataset, time_warp=-0.1)
    plain, warped = make(dataset), make(dataset, time_warp=0.2)
    assert "time_warp" not in plain.config and warped.config["time_warp"] == 0.2
    # validation windows are read as recorded
    for a, b in zip(plain.validation_batches("val"), warped.validation_batches("val")):
        for key in a:
            np.testing.assert_array_equal(a[key], b[key])
    train_motion = {r.name: r.frames for r in dataset.split("train") if not r.too_short}
    batch = warped.next_batch()
    assert sum(find_window(m, train_motion) is not None for m in batch["motion"]) < 16
    from rd_jax.training import train
    config = train.build_config("tiny", ["data.time_warp=0.2"])
    assert train.make_sampler(dataset, config).config["time_warp"] == 0.2
