"""The SynthDance experiments on CPU (experiments/synthdance/) and the bundled model: the `tiny`
model with velocity channels (0.65 M parameters, a checkpoint of about 3.6 MB without optimiser
state) and a short run at batch 16, so the four models of Tables 1 and 2 train in under an hour
on 2 CPU cores.
Adam with the paper's clipping and a higher learning rate than the paper's, 5e-4, dropped
tenfold at step 1200 of 2500.

    python -m rd_jax train --config synthdance --data CACHE_DIR --workdir runs/synthdance/unpaired

A model this small, trained this briefly and purely teacher-forced, drifts away in the
autoregressive rollout (its root travelled 5-160 m in 30 s and sank metres below the floor).
So this preset departs from the paper's training where the paper leaves room (SPEC §1.2 / §1.4
options) or says nothing, each measured in the README's SynthDance section:
- motion and music inputs standardised with the cache's training statistics;
- horizontally invariant inputs (root x, z relative to the window's last frame) and frame
  velocities as extra input channels (rd_jax.model.conditioning);
- 84 self-fed frames (4.2 s) before each training prediction, generated 7 per model call
  (rd_jax.training.objective: 12 calls, the cost of 12 one-frame steps), so the model learns
  to bring its own errors back over seconds instead of compounding them, and each window's
  root height shifted by N(0, 5 cm²) against clean targets;
- root loss weight 2 instead of 0.2;
- rolled out by default (RolloutConfig) with the beat context from beat_track (about one event
  per beat, like the motion beats it was trained on; onsets are 0.1-3.9 per second on real
  songs), dropout sampling at rate 0.03 (a deterministic rollout regresses to a standstill
  within a minute), and the physical constraints: the lowest joint on the floor, planted feet
  that do not slide, the torso within 12 degrees of vertical and every joint within 3 spreads
  of its training mean rotation (the README's "Long dances" section measures each).

Ablations as for `paper`: --set data.paired=true, --set model.fusion=mt,
--set model.use_long_history=false.
"""
import dataclasses

from rd_jax.model.config import RolloutConfig, get_config as get_model_config
from rd_jax.model.losses import LossWeights
from rd_jax.training.config import DataConfig, TrainConfig


def get_config() -> TrainConfig:
    return TrainConfig(
        model=get_model_config("tiny", cln_hidden_dim=64, root_xz_relative=True, velocity_input=True),
        data=DataConfig(paired=False, history_frames=120, mirror=True, validation_split="val",
                        validation_batch_size=32, normalize_motion=True, normalize_music=True),
        loss=dataclasses.replace(LossWeights(), root=2.0),
        rollout=RolloutConfig(beat_source="beat_track", ground=True, plant_feet=True, upright_deg=12.0,
                              joint_limit_sigmas=3.0, dropout_sampling=True, sampling_dropout=0.03),
        batch_size=16,
        steps=2500,
        learning_rate=5e-4,
        lr_boundaries=(1200,),
        lr_decay=0.1,
        grad_clip_norm=1.0,
        self_fed_steps=84,
        self_fed_stride=7,
        height_noise=0.05,
        log_every=25,
        eval_every=300,
        checkpoint_every=300,
        keep_checkpoints=2,
    )
