"""SynthDance through the real data pipeline: preprocess -> cache -> sampler, unchanged."""
import json

import chex
import numpy as np

from rd_jax.data.cache import load_cache
from rd_jax.data.preprocess import preprocess
from rd_jax.data.sampler import Sampler
from rd_jax.synthdance import world


def test_preprocess_cache_and_sampler_read_a_synthdance_world(tmp_path):
    out = tmp_path / "world"
    world.write_world(out, num_styles=2, minutes_per_style=0.3, seed=2, progress=False)
    manifest = json.loads((out / "synthdance.json").read_text())
    counts = preprocess(out / "aist", out / "music", tmp_path / "cache", workers=1, progress=False)
    assert counts["sequences"] == len(manifest["sequences"]) and counts["too_short"] == 0
    dataset = load_cache(tmp_path / "cache")

    for record in dataset.sequences:
        dance = manifest["sequences"][record.name]
        assert record.split == dance["split"] and record.genre == dance["style"]
        chex.assert_shape(record.frames, (-(-dance["num_frames"] // 3), 221))
        # the cache's 20 fps motion beats are the written beats (OR-pooled: within one frame)
        detected = np.flatnonzero(record.motion_beats)
        written = np.array(dance["beat_times_s"]) * 20.0
        inner_written = written[(written > 1) & (written < len(record.frames) - 2)]
        inner_detected = detected[(detected > 2) & (detected < len(record.frames) - 3)]
        assert np.abs(inner_written[:, None] - detected[None, :]).min(axis=1).max() <= 1.0, record.name
        assert np.abs(inner_detected[:, None] - written[None, :]).min(axis=1).max() <= 1.0, record.name
        # feet are planted part of the time: the contact labels are not degenerate
        contact_share = record.frames[:, 219:].mean()
        assert 0.2 < contact_share < 0.95, (record.name, contact_share)
        if dance["paired"]:
            # paired: the dance's beats are the music's beat_track beats (the paired ablation).
            # librosa's onset envelope peaks one frame after a hit and pooling floors the motion
            # beat into its 20 fps frame, so the music beats trail by 1-2 frames
            beats = dataset.music[record.music_id].beat_frames
            beats = beats[beats < len(record.frames)]
            lag = (beats[:, None] - detected[None, :])[np.arange(len(beats)),
                                                       np.abs(beats[:, None] - detected[None, :]).argmin(axis=1)]
            assert np.mean((lag >= 0) & (lag <= 2)) >= 0.85, (record.name, lag)

    sampler = Sampler(dataset, split="train", batch_size=4, seed=0, history_frames=60)
    batch = sampler.next_batch()
    chex.assert_shape([batch["motion"], batch["music_exemplar"], batch["history"], batch["style"]],
                      [(4, 47, 221), (4, 40, 32), (4, 60, 221), (4,)])
    assert set(batch["style"].tolist()) <= {0, 1}  # BR = 0, PO = 1: the first two styles
