"""Why long dances fail: six measurements on a trained model, its training cache and songs.

    .venv/bin/python experiments/diagnose_long_dance.py --model WORKDIR --cache CACHE
        --music SONG [--music ...] [--seconds 120] [--beat-seconds 60] [--only beats|dynamics|range]
        [--json OUT.json]

1. Music domain gap: each song's music features standardised with the model's training
   statistics (mean |z| and the share of |z| > 3; the training music's own values beside), and
   the beat context's event rate: onsets and beat_track beats per second of each song against
   the training dances' motion beats per second (what the unpaired model was trained on).
2. Input drift in closed loop (exposure bias): a dance of --seconds to each song from the
   stored seed of the model's first style; per 10 s, the mean |z| of the generator's
   standardised window inputs (root height, rotations, velocities) against the same number
   over the training dances. Inputs that leave the training range show as a growing value.
3. Is the long history used? On every validation dance, the history attention of the model's
   query at each frame t >= 160 over the keys of the dance's own past [0, t): its entropy
   relative to uniform attention (1 = uniform, i.e. unused), and the attention mass on the 5 %
   of keys whose 10-frame window is closest (L2, standardised) to the query's window, against
   the 5 % a uniform attention puts there: repeated phrases are where it should look.
4. Does the dance follow its beat context? Per song, 4 dances of --beat-seconds (the stored
   seeds of the song's style, the model's rollout defaults) with the song's beat_track beats as
   the beat context, and 4 with those beats moved by half a beat period. Each dance's BeatAlign
   (rd_jax.evaluation.long_dance) of its generated frames against both beat sets: a model that
   follows its context scores higher against the beats it was given, whichever they are.
5. Does the model predict the data's motion? Teacher-forced on 3 training batches of 64 (the
   data's own window, the dance read as recorded and with the sampler's time_warp of 0.25):
   the rotation MSE of its 7 predicted frames against repeating the window's last frame, and
   the MSE of its frame-to-frame changes (rd_jax.model.losses.velocity_loss) against
   predicting no change at all; and how much it moves (rd_jax.model.losses.body_speed: the mean
   norm of the rotation changes per frame) against the data, teacher-forced and after the
   model has generated frames itself as its own training did (its self_fed_steps frames,
   self_fed_stride per call; a teacher-forced model: one window, one frame per call, as the
   rollout; objective.self_fed_window): a ratio under 1 is motion the MSE's averaging takes
   away, and fed back that loss compounds.
6. Does the model keep to the data's range of poses? The share of joint rotations (joints
   1-23) at or past 2 spreads from their training mean (the joint-limit threshold the rollout
   clamps at, rd_jax.plausibility.share_at_limits; the model's own --joint-limits if it has
   one), per second for the first 10 s and per 10 s after, in a dance of --seconds to each song
   with the model's rollout defaults, once without the joint limits and once with them; the
   training dances' own share beside. With the limits, the share is the part of the dance held
   at a limit.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import pathlib
import sys

import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1]))  # run from anywhere

import rd_jax  # noqa: E402
from rd_jax import motion, plausibility  # noqa: E402
from rd_jax.evaluation import long_dance  # noqa: E402
from rd_jax.data import files, music  # noqa: E402
from rd_jax.data.cache import load_cache  # noqa: E402
from rd_jax.data.sampler import Sampler  # noqa: E402
from rd_jax.model import losses  # noqa: E402
from rd_jax.training import objective  # noqa: E402
from rd_jax.training.config import TrainConfig  # noqa: E402
from rd_jax.data import seeds  # noqa: E402
from rd_jax.generation import inputs, rollout  # noqa: E402
from rd_jax.model import RobustDancer, conditioning  # noqa: E402
from rd_jax.model.attention import masked_softmax  # noqa: E402
from rd_jax.workdir import load_checkpoint_for_inference  # noqa: E402

DRIFT_WINDOW_S = 10


def standardised_music(config, features) -> np.ndarray:
    return np.asarray(conditioning.music_input(config, jnp.asarray(features[None], jnp.float32)))[0]


def music_gap(config, dataset, songs) -> dict:
    train = [m for m in dataset.music.values()]
    train_z = np.abs(np.concatenate([standardised_music(config, m.features) for m in train]))
    seconds = sum(len(r.frames) for r in dataset.split("train")) / motion.FPS
    beats = sum(int(r.motion_beats.sum()) for r in dataset.split("train"))
    report = {"training_music": {"mean_abs_z": float(train_z.mean()), "share_abs_z_over_3": float((train_z > 3).mean()),
                                 "onsets_per_s": float(sum(len(m.onset_frames) for m in train) / sum(m.duration_s for m in train)),
                                 "beat_track_per_s": float(sum(len(m.beat_frames) for m in train) / sum(m.duration_s for m in train))},
              "training_motion_beats_per_s": beats / seconds, "songs": {}}
    for path in songs:
        analysis = music.analyze_music(path)
        z = np.abs(standardised_music(config, analysis.features))
        report["songs"][path.name] = {"mean_abs_z": float(z.mean()), "share_abs_z_over_3": float((z > 3).mean()),
                                      "worst_channel_mean_abs_z": float(z.mean(axis=0).max()),
                                      "onsets_per_s": len(analysis.onset_frames) / analysis.duration_s,
                                      "beat_track_per_s": len(analysis.beat_frames) / analysis.duration_s}
    return report


def conditioned_windows(config, frames, every: int) -> np.ndarray:
    """(T, 221) frames -> (N, 40, C) the generator's conditioned input of every `every`-th
    40-frame window (window i ends at frame 39 + i * every)."""
    windows = np.lib.stride_tricks.sliding_window_view(frames, config.window, axis=0).transpose(0, 2, 1)[::every]
    return np.asarray(conditioning.window_input(config, jnp.asarray(windows, jnp.float32)))


def input_drift(config, params, model, dataset, stored, songs, seconds) -> dict:
    train = [r.frames for r in dataset.split("train")]
    reference = np.concatenate([conditioned_windows(config, f, 20) for f in train])
    # every channel (velocities included) to the training windows' own centre and spread
    scale = reference.reshape(-1, reference.shape[-1]).std(axis=0) + 1e-3
    centre = reference.reshape(-1, reference.shape[-1]).mean(axis=0)
    reference_z = float(np.abs((reference - centre) / scale).mean())
    report = {"training_windows_mean_abs_z": reference_z, "songs": {}}
    style = stored.genres[0]
    seed, exemplar = stored.for_genre(style)
    frames_total = int(seconds * motion.FPS)
    for path in songs:
        song = inputs.loop_music(music.analyze_music(path), frames_total, "onset", config.beat_cap)
        dance = rollout.rollout(model, {"params": params}, seed[:1], song.features[None],
                                song.frames_to_next_beat[None], exemplar[:1])[0]
        every = DRIFT_WINDOW_S * motion.FPS // 10
        z = np.abs((conditioned_windows(config, dance, every) - centre) / scale).mean(axis=(1, 2))
        report["songs"][path.name] = [float(z[i:i + 10].mean()) for i in range(0, len(z), 10)]  # per 10 s
    return report


def history_use(config, params, model, dataset, start: int = 160, every: int = 20) -> dict:
    entropies, masses = [], []
    for record in dataset.split("val"):
        frames = jnp.asarray(record.frames[None])
        keys = model.apply({"params": params}, frames, method=RobustDancer.history_keys)[0]
        standardised = np.asarray(conditioning.history_input(config, frames))[0]
        for t in range(start, len(record.frames) - config.predict, every):
            window = frames[:, t - config.window:t]
            query = model.apply({"params": params}, window, method=RobustDancer.history_query)[0]
            usable = t - config.key_window - config.predict + 1  # keys whose values lie in [0, t)
            weights = np.asarray(masked_softmax(keys[:usable] @ query, jnp.ones(usable, bool)))
            entropies.append(float(-(weights * np.log(weights + 1e-30)).sum() / np.log(usable)))
            query_window = standardised[t - config.key_window:t].ravel()
            distance = [np.linalg.norm(standardised[j:j + config.key_window].ravel() - query_window)
                        for j in range(usable)]
            nearest = np.argsort(distance)[:max(1, usable // 20)]
            masses.append(float(weights[nearest].sum()))
    return {"queries": len(entropies), "entropy_over_uniform_mean": float(np.mean(entropies)),
            "mass_on_nearest_5pct_mean": float(np.mean(masses)), "uniform_mass_on_nearest_5pct": 0.05}


def beat_following(model_dir, songs, seconds: float, samples: int = 4) -> dict:
    model = rd_jax.load_model(model_dir, "latest")
    report = {"seconds": seconds, "samples": samples, "songs": {}}
    for path in songs:
        song = rd_jax.music_features(path)
        beats = song.beat_frames
        half = int(round(np.median(np.diff(beats)) / 2))
        contexts = {"song_beats": beats, "half_period_later": beats + half}
        scores = {}
        for given, context in contexts.items():
            dances = rd_jax.generate(model, song._replace(beat_frames=context), seconds=seconds, samples=samples,
                                     beats="beat_track", progress=False)
            length = dances.joints.shape[1]
            scores[given] = {}
            for scored, events in contexts.items():
                generated = events[(events >= model.config.window) & (events < length)] - model.config.window
                scores[given][scored] = float(np.mean([long_dance.beat_alignment(j[model.config.window:], generated)
                                                       for j in dances.joints]))
        report["songs"][path.name] = {
            "beat_align": scores,
            # > 0 when the dances score higher against the beats they were given than against the others
            "margin_for_the_given_beats": float(np.mean([scores[g][g] - scores[g][o] for g, o in
                                                         (("song_beats", "half_period_later"),
                                                          ("half_period_later", "song_beats"))]))}
    return report


def one_step_dynamics(config, params, model, dataset, training: TrainConfig, history_frames: int = 120) -> dict:
    """Measurement 5; `training` is the model's own training config (its self-fed horizon)."""
    self_fed, stride = ((training.objective.self_fed_steps, training.objective.self_fed_stride)
                        if training.objective.self_fed_steps
                        else (config.window, 1))
    report = {}
    variables = {"params": params}
    for warp in (0.0, 0.25):
        sampler = Sampler(dataset, batch_size=64, seed=1, history_frames=history_frames, time_warp=warp,
                          window=config.window, predict=config.predict + self_fed, beat_cap=config.beat_cap)
        sums = np.zeros(8)
        for _ in range(3):
            batch = sampler.next_batch()
            # The teacher-forced measures on the batch's first W + n frames.
            first = dict(batch, motion=batch["motion"][:, :config.window + config.predict],
                         beats=batch["beats"][:, :config.window + config.predict])
            prediction, _, terms = objective.evaluate_batch(model, variables, first)
            target = first["motion"][:, config.window:]
            last = first["motion"][:, config.window - 1]
            unchanged = np.repeat(last[:, None], config.predict, axis=1)
            own = objective.self_fed_window(model, variables, batch, self_fed, stride, jax.random.key(0))
            data = batch["motion"][:, self_fed:self_fed + config.window]
            sums += [float(terms["rotation"]), float(np.mean(np.square(target - unchanged)[..., motion.ROTATIONS])),
                     float(losses.velocity_loss(prediction, target, last)),
                     float(losses.velocity_loss(unchanged, target, last)),
                     float(jnp.mean(losses.body_speed(prediction, last))),
                     float(jnp.mean(losses.body_speed(target, last))),
                     float(jnp.mean(losses.body_speed(own[:, 1:], own[:, 0]))),
                     float(jnp.mean(losses.body_speed(data[:, 1:], data[:, 0])))]
        mean = sums / 3
        report[f"time_warp_{warp:g}"] = {
            "rotation_mse": mean[0], "rotation_mse_repeating_the_last_frame": mean[1],
            "velocity_mse": mean[2], "velocity_mse_of_no_change": mean[3],
            "body_speed_predicted": mean[4], "body_speed_of_the_targets": mean[5],
            f"body_speed_of_{self_fed}_self_fed_frames": mean[6], "body_speed_of_the_data_in_their_place": mean[7]}
    return report


def pose_range(model_dir, dataset, songs, seconds: float) -> dict | None:
    model = rd_jax.load_model(model_dir, "latest")
    if not model.config.motion_std:
        return None  # no training statistics, no limits (a model without data.normalize_motion)
    defaults = model.rollout
    sigmas = defaults.joint_limit_sigmas or 2.0
    mean, limits = plausibility.joint_limits(model.config.motion_mean, model.config.motion_std, sigmas)
    share = lambda frames: plausibility.share_at_limits(motion.unpack_frames(frames.astype(np.float64))[1], mean, limits)
    report = {"sigmas": sigmas, "training_dances": float(np.mean([share(r.frames) for r in dataset.split("train")])),
              "songs": {}}
    second, ten = motion.FPS, DRIFT_WINDOW_S * motion.FPS
    for path in songs:
        for name, settings_sigmas in (("without_limits", 0.0), ("with_limits", sigmas)):
            dance = rd_jax.generate(model, path, seconds=seconds, progress=False,
                                    rollout_config=dataclasses.replace(defaults, joint_limit_sigmas=settings_sigmas))
            frames = dance.frames[0, motion.WINDOW:dance.lengths[0]]
            report["songs"].setdefault(path.name, {})[name] = {
                "per_s_first_10_s": [share(frames[i:i + second]) for i in range(0, min(10 * second, len(frames)), second)],
                "per_10_s": [share(frames[i:i + ten]) for i in range(0, len(frames), ten)]}
    return report


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--model", type=pathlib.Path, required=True)
    parser.add_argument("--cache", type=pathlib.Path, required=True)
    parser.add_argument("--music", type=pathlib.Path, action="append", default=[])
    parser.add_argument("--seconds", type=float, default=120.0)
    parser.add_argument("--beat-seconds", type=float, default=60.0, help="length of measurement 4's dances")
    parser.add_argument("--only", choices=("beats", "dynamics", "range"), help="measurement 4, 5 or 6 only")
    parser.add_argument("--json", type=pathlib.Path)
    args = parser.parse_args(argv)
    loaded = load_checkpoint_for_inference(args.model, "latest")
    config, model = loaded.model_config, RobustDancer(loaded.model_config)
    training = TrainConfig.from_dict(loaded.config)
    dataset = load_cache(args.cache, beat_cap=config.beat_cap)
    if args.only:
        report = {"model": str(args.model), "step": loaded.step}
        if args.only == "beats":
            report["beat_following"] = beat_following(args.model, args.music, args.beat_seconds)
        elif args.only == "range":
            report["pose_range"] = pose_range(args.model, dataset, args.music, args.seconds)
        else:
            report["one_step_dynamics"] = one_step_dynamics(config, loaded.params, model, dataset, training)
        print(json.dumps(report, indent=1))
        if args.json is not None:
            files.atomic_write_json(args.json, report)
        return 0
    stored = seeds.load_style_seeds(args.model / seeds.STYLE_SEEDS_FILE)
    report = {"model": str(args.model), "step": loaded.step,
              "music_gap": music_gap(config, dataset, args.music),
              "input_drift": input_drift(config, loaded.params, model, dataset, stored, args.music, args.seconds),
              "history_use": history_use(config, loaded.params, model, dataset) if config.use_long_history else None,
              "beat_following": beat_following(args.model, args.music, args.beat_seconds),
              "one_step_dynamics": one_step_dynamics(config, loaded.params, model, dataset, training),
              "pose_range": pose_range(args.model, dataset, args.music, args.seconds)}
    print(json.dumps(report, indent=1))
    if args.json is not None:
        files.atomic_write_json(args.json, report)
    return 0


if __name__ == "__main__":
    sys.exit(main())
