"""Why long dances fail: seven measurements on a trained model, its training cache and songs.

    .venv/bin/python experiments/diagnose_long_dance.py --model WORKDIR --cache CACHE
        --music SONG [--music ...] [--seconds 120] [--beat-seconds 60]
        [--only beats|dynamics|range|lean] [--json OUT.json]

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
7. Where the torso's lean comes from (only with `--only lean`; issue 27). The torso tilt (pelvis -> neck
   from vertical) split into the root's part (joint 0's global orientation carrying the rest
   pose's pelvis-to-neck line: `root_only`) and the spine's part (the same line in the root's own
   frame, i.e. with the root stood upright: joints 3, 6, 9 and the rest pose), and signed, in the
   body's heading frame (forward +, toward the body's left +) and in the world (x, z).
   a. Teacher-forced on the data's own windows (3 sampled batches of 64 of the train split, no
      time warp; up to 3 batches of the val split's validation windows): the tilt of the 7
      predicted frames against their targets', with the latent at 0 (the validation's) and drawn N(0, I) (the rollout's); the first predicted frame's change
      of tilt from the window's last frame against the target's; then 40 frames the model feeds
      itself from the same windows (no corrections, as self-fed training does), the tilt of its
      frames 1, 5, 10, 20 and 40 against the data's frames in their place. A biased one-step
      prediction leans in (a); compounding error leans only when fed back.
   b. The rollout with every correction but floor contact and foot planting off (upright_deg 0,
      joint_limit_sigmas 0, latent_candidates 1), 4 stored seeds on each --music song for 5 s
      after the seed: per 0.5 s the mean tilt, its root and spine parts, the root's up axis from
      vertical, each spine joint's (3, 6, 9) angle from its training-mean rotation, and the
      signed leans; the seed's last 0.5 s and the training dances beside.
   c. Direction and cause: per dance the signed leans over 3-5 s after the seed (does it always
      lean the same way?), the mean cosine between the torso's horizontal lean and the root's
      horizontal velocity (leaning into the travel that `root_xz_relative` lets the model see
      only as a velocity), and the normalisation of the root's pitch/roll entries (their
      training std against the std floor the model's inputs and outputs use).
   d. Restoring or integrating: a train batch's windows with the root turned 0, 10 and 20 deg
      about the world x axis (and, upright, 90 and 180 deg about the vertical), then 20 self-fed
      frames: the root's up axis and the tilt at self-fed frames 1, 2, 5, 10 and 20 against the
      window's last frame. (a) also gives the first predicted frame's root-up error against the
      target's, the data's own per-frame root-up change and the self-fed frames' one.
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
from rd_jax import motion, plausibility, skeleton  # noqa: E402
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
from rd_jax.model.robust_dancer import feedback_frames  # noqa: E402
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


REST_TORSO = skeleton.rest_joint_positions()[12] - skeleton.rest_joint_positions()[0]  # pelvis -> neck
LEAN_SPINE = (3, 6, 9)
# the root rotation's entries (row-major in the 3x3 block) that carry pitch and roll: the up axis's
# horizontal components R[0,1], R[2,1], its vertical R[1,1], and the horizontal axes' vertical R[1,0], R[1,2]
ROOT_TILT_ENTRIES = {"R01": 1, "R10": 3, "R11": 4, "R12": 5, "R21": 7}


def _angle_from_vertical(vectors) -> np.ndarray:
    return np.degrees(np.arccos(np.clip(vectors[..., 1] / np.maximum(np.linalg.norm(vectors, axis=-1), 1e-12),
                                        -1.0, 1.0)))


def lean_parts(frames, mean_rotations=None) -> dict:
    """(..., 219|221) frames -> dict of (...) arrays, degrees: `tilt` (pelvis -> neck from
    vertical, long_dance.torso_tilt_deg), `root_only` (the rest pose's pelvis -> neck line turned
    by joint 0's global orientation), `spine_only` (the pelvis -> neck line in the root's frame:
    joints 3, 6, 9 on the rest pose; the rest pose alone is 4.6 deg), `root_up` (the root's up
    axis from vertical), `forward` / `left` (the lean toward the root's facing direction, +z of
    its frame, and toward its left, +x), `world_x` / `world_z`, `heading_abs` (how far the
    facing direction is turned from world +z about the vertical, 0-180); with (24, 3, 3) mean rotations
    also `joint_J` (joint J's angle from its mean) for J in 3, 6, 9."""
    root, rotations, _ = motion.unpack_frames(np.asarray(frames, np.float64))
    rotations = skeleton.orthonormalize(rotations)
    joints = skeleton.forward_kinematics(rotations, root)
    torso = joints[..., 12, :] - joints[..., 0, :]
    global_root = rotations[..., 0, :, :]
    facing = global_root[..., :, 2] * np.array([1.0, 0.0, 1.0])
    facing = facing / np.maximum(np.linalg.norm(facing, axis=-1, keepdims=True), 1e-12)
    left = np.stack([facing[..., 2], np.zeros_like(facing[..., 0]), -facing[..., 0]], axis=-1)  # up x facing
    vertical = torso[..., 1]
    parts = {"tilt": _angle_from_vertical(torso),
             "root_only": _angle_from_vertical(global_root @ REST_TORSO),
             "spine_only": _angle_from_vertical(np.einsum("...ji,...j->...i", global_root, torso)),
             "root_up": np.degrees(np.arccos(np.clip(global_root[..., 1, 1], -1.0, 1.0))),
             "forward": np.degrees(np.arctan2((torso * facing).sum(-1), vertical)),
             "left": np.degrees(np.arctan2((torso * left).sum(-1), vertical)),
             "world_x": np.degrees(np.arctan2(torso[..., 0], vertical)),
             "world_z": np.degrees(np.arctan2(torso[..., 2], vertical)),
             "heading_abs": np.abs(np.degrees(np.arctan2(facing[..., 0], facing[..., 2])))}
    if mean_rotations is not None:
        for joint in LEAN_SPINE:
            relative = np.einsum("...ji,...jk->...ik", mean_rotations[joint], rotations[..., joint, :, :])
            trace = np.trace(relative, axis1=-2, axis2=-1)
            parts[f"joint_{joint}"] = np.degrees(np.arccos(np.clip((trace - 1) / 2, -1.0, 1.0)))
    return parts


def _means(parts: dict, index=...) -> dict:
    return {name: round(float(np.mean(values[index])), 2) for name, values in parts.items()}


def _mean_rotations(config) -> np.ndarray | None:
    if not config.extensions.motion_mean:
        return None
    mean = np.asarray(config.extensions.motion_mean, np.float64)[motion.ROTATIONS].reshape(24, 3, 3)
    return skeleton.orthonormalize(mean)


def teacher_forced_lean(config, params, model, dataset, batches: int = 3, self_fed: int = 40,
                        history_frames: int = 120) -> dict:
    """Measurement 7a (see the module docstring)."""
    variables, w, n = {"params": params}, config.window, config.predict
    report = {}
    # the train split's sampled batches; the val split's dances in validation_batches' windows
    # (exemplars and history from the train split, as a training run validates)
    sampler = Sampler(dataset, batch_size=64, seed=1, history_frames=history_frames, time_warp=0.0,
                      window=w, predict=n + self_fed, beat_cap=config.beat_cap)
    validation = sampler.validation_batches("val", 64)
    for split in ("train", "val"):
        rows = {"last": [], "target": [], "z0": [], "zN": [], "fed": [], "fed_data": []}
        for b in range(batches):
            batch = sampler.next_batch() if split == "train" else next(validation, None)
            if batch is None:
                break
            first = dict(batch, motion=batch["motion"][:, :w + n], beats=batch["beats"][:, :w + n])
            inputs = objective._model_inputs(first, w)
            latent_dim = config.extensions.latent_dim
            for name, latent in (("z0", jnp.zeros((len(batch["motion"]), latent_dim)) if latent_dim else None),
                                 ("zN", jax.random.normal(jax.random.key(b), (len(batch["motion"]), latent_dim))
                                  if latent_dim else None)):
                predicted = model.apply(variables, **inputs, deterministic=True, latent=latent)["prediction"]
                rows[name].append(np.asarray(feedback_frames(config, predicted)))
            rows["last"].append(np.asarray(first["motion"][:, w - 1]))
            rows["target"].append(np.asarray(first["motion"][:, w:]))
            rows["fed"].append(np.asarray(objective.self_fed_window(model, variables, batch, self_fed, 1,
                                                                    jax.random.key(100 + b))))
            rows["fed_data"].append(np.asarray(batch["motion"][:, self_fed:self_fed + w]))
        parts = {name: lean_parts(np.concatenate(values)) for name, values in rows.items()}
        target, last = parts["target"], parts["last"]
        one = {"windows": int(len(parts["last"]["tilt"])),
               "last_input_frame": _means(last), "targets": _means(target)}
        for name in ("z0", "zN"):
            predicted = parts[name]
            one[f"predicted_{name}"] = _means(predicted)
            one[f"predicted_{name}_minus_target_per_frame"] = {
                key: [round(float(np.mean(predicted[key][:, k] - target[key][:, k])), 3) for k in range(n)]
                for key in ("tilt", "root_only", "spine_only", "forward", "left")}
            one[f"predicted_{name}_abs_tilt_error_per_frame"] = [
                round(float(np.mean(np.abs(predicted["tilt"][:, k] - target["tilt"][:, k]))), 3) for k in range(n)]
            one[f"first_frame_tilt_change_{name}"] = round(float(np.mean(predicted["tilt"][:, 0] - last["tilt"])), 4)
        one["first_frame_tilt_change_target"] = round(float(np.mean(target["tilt"][:, 0] - last["tilt"])), 4)
        last_up, target_up = _root_up(np.concatenate(rows["last"])), _root_up(np.concatenate(rows["target"])[:, 0])
        one["first_frame_root_up_error_deg_zN"] = round(float(np.mean(_angle_between(
            _root_up(np.concatenate(rows["zN"])[:, 0]), target_up))), 3)
        one["data_root_up_change_per_frame_deg"] = round(float(np.mean(_angle_between(last_up, target_up))), 3)
        fed_up = _root_up(np.concatenate(rows["fed"]))
        one["self_fed_root_up_change_per_frame_deg"] = round(float(np.mean(_angle_between(fed_up[:, 1:],
                                                                                          fed_up[:, :-1]))), 3)
        # the self-fed window's frame k (1-based) is its index w - self_fed + k - 1
        fed, data = parts["fed"], parts["fed_data"]
        one[f"self_fed_{self_fed}"] = {
            f"frame_{k}": {"model": _means(fed, (slice(None), w - self_fed + k - 1)),
                           "data": _means(data, (slice(None), w - self_fed + k - 1))}
            for k in (1, 5, 10, 20, 40) if k <= self_fed}
        report[split] = one
    report["tilted_windows"] = tilted_window_response(config, variables, model, sampler)
    return report


def _root_up(frames) -> np.ndarray:
    """(..., 219|221) -> (..., 3) the root's up axis in the world."""
    return skeleton.orthonormalize(motion.unpack_frames(np.asarray(frames, np.float64))[1][..., 0, :, :])[..., :, 1]


def _angle_between(a, b) -> np.ndarray:
    return np.degrees(np.arccos(np.clip((a * b).sum(-1), -1.0, 1.0)))


def turned_windows(frames, window: int, turn) -> np.ndarray:
    """(B, L, 221) frames with the root of the first `window` frames turned by the (3, 3) world
    rotation `turn` about the window's last pelvis (root rotation and root translation)."""
    frames = np.array(frames)
    root, rotations, contacts = motion.unpack_frames(frames[:, :window])
    rotations = rotations.copy()
    rotations[..., 0, :, :] = turn @ rotations[..., 0, :, :]
    pivot = root[:, -1:]
    root = pivot + (root - pivot) @ turn.T
    frames[:, :window] = motion.pack_frames(root, rotations, contacts)
    return frames


def tilted_window_response(config, variables, model, sampler, degrees=(0.0, 10.0, 20.0), self_fed: int = 20) -> dict:
    """Measurement 7d: one sampled train batch with the root of all its window frames turned by
    `degrees` about the world x axis (the body turned about its pelvis; the targets and the
    rest unchanged), then `self_fed` frames the model feeds itself (no corrections): does it
    bring the root and torso back up (a restoring model), or carry the tilt on (one that
    integrates its orientation)?"""
    w = config.window
    batch = sampler.next_batch()
    report = {}
    turns = {f"turned_{a:g}_deg": skeleton.axis_angle_to_matrix(np.array([np.radians(a), 0.0, 0.0])) for a in degrees}
    # the same windows turned about the vertical (a heading the data has less of): a model
    # invariant to its heading would lean the same
    turns.update({f"heading_{a}_deg": skeleton.axis_angle_to_matrix(np.array([0.0, np.radians(a), 0.0]))
                  for a in (90, 180)})
    for name, turn in turns.items():
        frames = turned_windows(batch["motion"], w, turn)
        tilted = dict(batch, motion=jnp.asarray(frames, batch["motion"].dtype))
        fed = np.asarray(objective.self_fed_window(model, variables, tilted, self_fed, 1, jax.random.key(7)))
        parts = lean_parts(np.concatenate([frames[:, w - 1:w], fed[:, w - self_fed:]], axis=1))
        report[name] = {
            ("input_last_frame" if k == 0 else f"self_fed_frame_{k}"): {
                key: round(float(np.mean(parts[key][:, k])), 2) for key in ("tilt", "root_up", "spine_only")}
            for k in (0, 1, 2, 5, 10, 20) if k <= self_fed}
    return report


def rollout_lean(model_dir, dataset, songs, seconds_after_seed: float = 5.0, samples: int = 4) -> dict:
    """Measurements 7b and 7c (see the module docstring)."""
    model = rd_jax.load_model(model_dir, "latest")
    config, w = model.config, model.config.window
    mean_rotations = _mean_rotations(config)
    settings = dataclasses.replace(model.rollout, upright_deg=0.0, joint_limit_sigmas=0.0, latent_candidates=1)
    train = [lean_parts(r.frames, mean_rotations) for r in dataset.split("train")]
    report = {"rollout": dataclasses.asdict(settings), "samples": samples,
              "training_dances": {name: {"median": round(float(np.median(np.concatenate([p[name] for p in train]))), 2),
                                         "mean": round(float(np.mean(np.concatenate([p[name] for p in train]))), 2)}
                                  for name in train[0]},
              "songs": {}}
    if config.extensions.motion_std:
        std = np.asarray(config.extensions.motion_std)[motion.ROTATIONS][:9]
        report["root_pitch_roll_normalisation"] = {
            entry: {"training_std": round(float(std[i]), 5),
                    "std_the_model_uses": round(float(max(std[i], conditioning.MOTION_STD_FLOOR)), 5)}
            for entry, i in ROOT_TILT_ENTRIES.items()}
        report["root_yaw_entries_training_std"] = {e: round(float(std[i]), 4) for e, i in (("R00", 0), ("R02", 2),
                                                                                            ("R20", 6), ("R22", 8))}
    bin_frames = motion.FPS // 2
    dances = rd_jax.generate(model, list(songs), seconds=w / motion.FPS + seconds_after_seed, samples=samples,
                             rollout_config=settings, progress=False)
    all_directions = []
    for index, path in enumerate(songs):
        rows = range(index * samples, (index + 1) * samples)
        frames = dances.frames[list(rows), :w + int(seconds_after_seed * motion.FPS)]
        parts = lean_parts(frames, mean_rotations)  # (samples, T)
        song = {"seed_last_0.5_s": _means(parts, (slice(None), slice(w - bin_frames, w)))}
        for start in range(w, frames.shape[1], bin_frames):
            song[f"{(start - w) / motion.FPS:.1f}-{(start - w + bin_frames) / motion.FPS:.1f}_s"] = _means(
                parts, (slice(None), slice(start, start + bin_frames)))
        late = slice(w + 3 * motion.FPS, w + 5 * motion.FPS)
        velocity = np.diff(frames[..., [0, 2]], axis=1) * motion.FPS  # (samples, T-1, 2)
        per_dance = []
        for s in range(samples):
            lean = np.stack([parts["world_x"][s, late], parts["world_z"][s, late]], -1)
            moving = velocity[s, late.start - 1:late.stop - 1]
            cosine = (lean * moving).sum(-1) / np.maximum(np.linalg.norm(lean, axis=-1) * np.linalg.norm(moving, axis=-1),
                                                          1e-9)
            per_dance.append({"tilt": round(float(parts["tilt"][s, late].mean()), 1),
                              "forward": round(float(parts["forward"][s, late].mean()), 1),
                              "left": round(float(parts["left"][s, late].mean()), 1),
                              "world_x": round(float(parts["world_x"][s, late].mean()), 1),
                              "world_z": round(float(parts["world_z"][s, late].mean()), 1),
                              "root_speed_m_s": round(float(np.linalg.norm(moving, axis=-1).mean()), 3),
                              "cos_lean_vs_root_velocity": round(float(cosine.mean()), 3)})
            all_directions.append(per_dance[-1])
        song["per_dance_3-5_s"] = per_dance
        report["songs"][pathlib.Path(path).name] = song
    report["dances_leaning_forward_3-5_s"] = sum(d["forward"] > 0 for d in all_directions)
    report["dances_leaning_left_3-5_s"] = sum(d["left"] > 0 for d in all_directions)
    report["dances"] = len(all_directions)
    report["mean_cos_lean_vs_root_velocity"] = round(float(np.mean([d["cos_lean_vs_root_velocity"]
                                                                     for d in all_directions])), 3)
    return report


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--model", type=pathlib.Path, required=True)
    parser.add_argument("--cache", type=pathlib.Path, required=True)
    parser.add_argument("--music", type=pathlib.Path, action="append", default=[])
    parser.add_argument("--seconds", type=float, default=120.0)
    parser.add_argument("--beat-seconds", type=float, default=60.0, help="length of measurement 4's dances")
    parser.add_argument("--only", choices=("beats", "dynamics", "range", "lean"),
                        help="measurement 4, 5, 6 or 7 only")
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
        elif args.only == "lean":
            report["lean_teacher_forced"] = teacher_forced_lean(config, loaded.params, model, dataset)
            report["lean_rollout"] = rollout_lean(args.model, dataset, args.music)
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
