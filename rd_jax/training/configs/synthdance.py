"""The SynthDance experiments on CPU (experiments/synthdance/) and the bundled model: the `tiny`
model with velocity channels and a 4-dimensional latent (a checkpoint of about 3.6 MB without
optimiser state) and a short run at batch 16: one training took 26 minutes on 2 CPU cores
(AMD EPYC; best-of-16 scoring, see below).
Adam with the paper's clipping and a higher learning rate than the paper's, 5e-4, dropped
tenfold at step 1200 of 2500.

    python -m rd_jax train --config synthdance --data CACHE_DIR --workdir runs/synthdance/unpaired

A model this small, trained this briefly and purely teacher-forced, drifts away in the
autoregressive rollout (its root travelled 5-160 m in 30 s and sank metres below the floor).
So this preset departs from the paper's training where the paper leaves room (SPEC §1.2 / §1.4
options) or says nothing, each measured in the README's SynthDance and "Long dances" sections:
- motion and music inputs standardised with the cache's training statistics;
- horizontally invariant inputs (root x, z relative to the window's last frame) and frame
  velocities as extra input channels (rd_jax.model.conditioning);
- the heading frame and a restoring pose (rd_jax.model.conditioning): each window turned so its
  last frame faces +z, and the root's height, pitch and roll, every joint rotation and the
  contacts predicted as a change from the last frame moved a tenth of the way to the training
  mean (mean_pull=0.1; the root's and the spine joints' rotations a fifth, torso_pull=0.2), so
  that an error decays instead of being carried on: with the plain residual the torso leaned
  12-22 degrees on its own over a song (docs/long_dances.md), with the pose stated outright
  (mean_pull=1) it trembled frame to frame, with the torso pulled as the limbs its lean's
  95th percentile reached 24-29 degrees on three of eight long dances;
- 56 self-fed frames (2.8 s) before each training prediction, generated one per model call
  as the rollout generates them (rd_jax.training.objective: 56 calls), so the model learns to
  bring its own errors back over seconds instead of compounding them (generated 7 per call,
  84 frames for the cost of 12 calls, the errors the rollout makes one frame at a time were
  never seen, and the pose left the data's range within a second: README, Long dances), and each window's
  root height shifted by N(0, 5 cm²) against clean targets; the self-fed prediction's root is
  scored from where the self-fed window ended (anchor_self_fed_root: without it the root term
  diverged), and the same prediction from the data's own window is added with weight 3;
- the self-fed window tilted as a whole by up to 15 degrees about a random horizontal axis
  against the untilted targets (tilt_noise_deg), and the self-fed prediction's first frame
  change left out of the velocity and speed terms (free_self_fed_step), so that stepping back
  from a lean is in the data and not charged as motion (without them the model carried a 20
  degree lean on unchanged, and with the restoring pose but without them it tumbled on a
  House song: docs/long_dances.md, "Where the lean comes from");
- a 4-dimensional latent in the conditional layer norm, scored best-of-16 (the sample nearest
  the target), so an uncertain future is one of the data's moves rather than their average,
  which is a standstill; each draw still predicts the average of the moves it was nearest to,
  so the rollout draws the latent at 1.75 times the training's spread (latent_scale, a sampling
  temperature): at 1 the dance held a narrow stance (pose spread 0.040-0.042 m on two Break
  songs, the data's 0.078), at 1.75 0.068-0.071 m, as upright (with 16 dimensions, as before,
  the wider draw brought back the lean and the root's wander);
- root loss weight 2 instead of 0.2, and frame-velocity (10), body-speed (10) and contact (0.5)
  terms (rd_jax.model.losses);
- rolled out by default (RolloutConfig) with the beat context from beat_track (about one event
  per beat, like the motion beats it was trained on; onsets are 0.1-3.9 per second on real
  songs), dropout sampling at rate 0.1, the latent at 1.75 times its training spread, the
  lowest joint on the floor and planted feet that do not slide (those predicted in contact and
  those on the floor) as cleanup, and nothing else:
  the post-processing that would hide what the model does (an upright clamp, joint limits, a
  beat guidance choosing among latent draws) is off by default and stays available as the
  rollout flags --upright, --joint-limits and --latent-candidates.

Ablations as for `paper`: --set data.paired=true, --set model.use_long_history=false,
--set rollout.latent_candidates=1 --set rollout.latent_scale=1 --set model.latent_dim=0
--set model.fusion=mt (MT fusion has no layer norm to carry the latent, and without a latent
there is nothing to choose among or widen; the overrides apply in order).
"""
import dataclasses

from rd_jax.model.config import Extensions, get_config as get_model_config
from rd_jax.model.losses import LossWeights
from rd_jax.rollout_config import RolloutConfig
from rd_jax.training.config import DataConfig, ObjectiveConfig, TrainConfig


def get_config() -> TrainConfig:
    return TrainConfig(
        model=get_model_config("tiny", cln_hidden_dim=64,
                               extensions=Extensions(latent_dim=4, root_xz_relative=True, velocity_input=True,
                                                     heading_frame=True, absolute_outputs="pose", mean_pull=0.1,
                                                     torso_pull=0.2)),
        data=DataConfig(paired=False, history_frames=120, mirror=True, validation_split="val",
                        validation_batch_size=32, normalize_motion=True, normalize_music=True),
        objective=ObjectiveConfig(
            loss=dataclasses.replace(LossWeights(), root=2.0, velocity=10.0, speed=10.0, contact=0.5),
            self_fed_steps=56, self_fed_stride=1, height_noise=0.05, teacher_forced_weight=3.0,
            anchor_self_fed_root=True, latent_samples=16, free_self_fed_step=True, tilt_noise_deg=15.0),
        rollout=RolloutConfig(beat_source="beat_track", ground=True, plant_feet=True, plant_floor_feet=True,
                              dropout_sampling=True, sampling_dropout=0.1, latent_scale=1.75,
                              motion_exemplar="style_dance"),
        batch_size=16,
        steps=2500,
        learning_rate=5e-4,
        lr_boundaries=(1200,),
        lr_decay=0.1,
        grad_clip_norm=1.0,
        log_every=25,
        eval_every=300,
        checkpoint_every=300,
        keep_checkpoints=2,
    )
