"""How a trained model is rolled out (SPEC §4): the settings that training stores with a run and
that generation reads, below both of them so that each reaches them without the other.

`RolloutConfig` is stored as the `rollout` group of a run's config.json; the rollout
(rd_jax.generation.rollout) reads it alone: it turns `dropout_sampling` into a sampling key and
keys its compiled programs by `program_settings`. `beat_source` tells whoever builds the beat
context from a song's music (rd_jax.data.music, rd_jax.generation.inputs.loop_music) which
events to count down to; `motion_exemplar` tells whoever picks the motion style exemplars
(rd_jax.generation.inputs.seeds_and_exemplars) which clip to take.
"""
from __future__ import annotations

import dataclasses
import math

from rd_jax.errors import ConfigError

BEAT_SOURCES = ("onset", "beat_track")
# The motion style exemplar at inference (SPEC §4): "seed", the seed clip itself (the paper's
# Model Overview: "A fixed seed motion as the motion style exemplar gives a style hint to the
# generator"; the release too), or "style_dance", a window from the middle of another training
# dance of the seed's style (the stored exemplar of rd_jax.data.seeds; what every run stored
# before this setting existed did).
MOTION_EXEMPLARS = ("style_dance", "seed")


@dataclasses.dataclass(frozen=True)
class RolloutConfig:
    """How a trained model is rolled out by default (`generate` and `demo` read it from the
    checkpoint; their flags override it). All off / "onset" = SPEC §4 as the paper, but for
    motion_exemplar, whose default is what a stored config without the field meant (the
    `paper` preset sets "seed").

    beat_source: the music events of the beat context ("onset" as the paper, or "beat_track",
      which matches the unpaired training's motion beats better: about one event per beat).
    ground: after each step shift the new frame's root height so its lowest joint is on the
      seed's floor (no sinking, no floating); the model sees the corrected frame next.
    plant_feet: shift the new frame's root horizontally so a foot whose predicted contact holds
      over the step does not slide (rd_jax.plausibility.planted_shift): no gliding on a
      planted foot.
    plant_floor_feet: the same for a foot whose toes are on the floor (within 3 cm of the
      lowest joint) in the previous and the new frame, whatever its predicted contact, holding
      the toes in place: a model that predicts contacts poorly glides on feet that stand.
    upright_deg: where the pelvis-to-neck line of a new frame leans more than this from
      vertical, turn its global orientation about the pelvis back to this lean (a dancer keeps
      balance; 0 = off).
    joint_limit_sigmas: turn every joint of a new frame (but the global orientation) back to
      within this many spreads of its training-set mean rotation (rd_jax.plausibility
      .joint_limits, from the model's motion statistics; 0 = off): no joint angle the data
      never had.
    dropout_sampling: sample with dropout on at every step (a stochastic rollout) instead of
      the deterministic mean prediction, which regresses to a standstill over minutes; without
      a key of the caller's the rollout samples with key 0.
    sampling_dropout: the dropout rate of that sampling (0 = the model's training rate).
    latent_hold_frames: for a model with a latent (ModelConfig.latent_dim), frames generated
      with one latent draw before the next (rd_jax.generation.guidance.step_latent).
    latent_scale: for a model with a latent, the spread of its draws: N(0, latent_scale² I)
      instead of the training's N(0, I) (1 = as trained). A sampling temperature: best-of-N
      training leaves each draw's prediction the average of the moves it was nearest to, and a
      wider draw reaches further along the directions in which the moves differ.
    latent_candidates: for a model with a latent, draws tried at each latent draw, of which
      the one whose predicted frames slow down most on the beats is held (1 = one random draw,
      no guidance; rd_jax.generation.guidance.beat_dip).
    The corrections (ground .. joint_limit_sigmas) run in the fixed order of
    rd_jax.generation.corrections.
    """
    beat_source: str = "onset"
    ground: bool = False
    plant_feet: bool = False
    plant_floor_feet: bool = False
    upright_deg: float = 0.0
    joint_limit_sigmas: float = 0.0
    dropout_sampling: bool = False
    sampling_dropout: float = 0.0
    latent_hold_frames: int = 7
    latent_scale: float = 1.0
    latent_candidates: int = 1
    motion_exemplar: str = "style_dance"

    def __post_init__(self):
        if self.beat_source not in BEAT_SOURCES:
            raise ConfigError(f"beat_source must be one of {BEAT_SOURCES}, got {self.beat_source!r}")
        if self.motion_exemplar not in MOTION_EXEMPLARS:
            raise ConfigError(f"motion_exemplar must be one of {MOTION_EXEMPLARS}, got {self.motion_exemplar!r}")
        # written so that NaN fails every test
        if not 0.0 <= self.sampling_dropout < 1.0:
            raise ConfigError(f"sampling_dropout must be in [0, 1), got {self.sampling_dropout}")
        if not self.latent_hold_frames >= 1:
            raise ConfigError(f"latent_hold_frames must be at least 1, got {self.latent_hold_frames}")
        if not 0.0 < self.latent_scale < math.inf:
            raise ConfigError(f"latent_scale must be in (0, inf), got {self.latent_scale}")
        if not self.latent_candidates >= 1:
            raise ConfigError(f"latent_candidates must be at least 1, got {self.latent_candidates}")
        if not 0 <= self.joint_limit_sigmas < math.inf:
            raise ConfigError(f"joint_limit_sigmas must be in [0, inf), got {self.joint_limit_sigmas}")
        if not 0.0 <= self.upright_deg < 180.0:
            raise ConfigError(f"upright_deg must be in [0, 180), got {self.upright_deg}")

    def check_model(self, model) -> None:
        """ConfigError when these settings cannot roll out `model` (a ModelConfig; the rollout,
        the CLI and a training config all ask here)."""
        if self.latent_candidates > 1 and not model.latent_dim:
            raise ConfigError(f"latent_candidates={self.latent_candidates} needs a model with a latent: it chooses "
                             "among latent draws, so it needs model.latent_dim > 0; set "
                             "rollout.latent_candidates=1 for a model without one")
        if self.latent_scale != 1.0 and not model.latent_dim:
            raise ConfigError(f"latent_scale={self.latent_scale} needs a model with a latent (model.latent_dim "
                             "> 0): it widens the latent's draws; set rollout.latent_scale=1 for a model "
                             "without one")

    def program_settings(self, stochastic: bool) -> "RolloutConfig":
        """These settings with the fields a compiled rollout step does not read at their defaults,
        so that rollouts differing only there share one compilation: beat_source (the beat
        context arrives as frames_to_next_beat), motion_exemplar (the exemplars arrive as
        frames), dropout_sampling (the rollout's sampling key stands for it) and, for a
        deterministic rollout (`stochastic` False), sampling_dropout."""
        return dataclasses.replace(self, beat_source="onset", motion_exemplar="style_dance", dropout_sampling=False,
                                   sampling_dropout=self.sampling_dropout if stochastic else 0.0)
