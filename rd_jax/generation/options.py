"""The rollout settings a command line may override: the flags (declared once, for `generate`,
`demo` and the experiments' scripts) and their application to a model's RolloutConfig."""
from __future__ import annotations

import argparse
import dataclasses

from rd_jax.data import music
from rd_jax.errors import UserError
from rd_jax.rollout_config import MOTION_EXEMPLARS

# argparse destination -> RolloutConfig field
ROLLOUT_FLAGS = {"beats": "beat_source", "ground": "ground", "plant_feet": "plant_feet",
                 "plant_floor_feet": "plant_floor_feet", "dropout_sampling": "dropout_sampling",
                 "upright": "upright_deg", "joint_limits": "joint_limit_sigmas",
                 "sampling_dropout": "sampling_dropout", "latent_scale": "latent_scale",
                 "latent_candidates": "latent_candidates",
                 "motion_exemplar": "motion_exemplar"}


def add_rollout_arguments(parser):
    """--beats, --ground / --plant-feet / --plant-floor-feet / --dropout-sampling (each with a --no- form),
    --sampling-dropout RATE, --upright DEG, --joint-limits SIGMAS, --latent-scale S, --latent-candidates N
    and --motion-exemplar: RolloutConfig fields, default the checkpoint's."""
    parser.add_argument("--beats", choices=music.BEAT_SOURCES,
                        help="music events driving the beat context (default: the checkpoint's rollout "
                             "config; onset, as the paper, unless its preset says otherwise)")
    for name, text in (("ground", "keep the lowest joint on the seed's floor at every step"),
                       ("plant-feet", "stop a foot with predicted contact from sliding at every step"),
                       ("plant-floor-feet", "stop a foot on the floor (within 3 cm) from sliding at every step"),
                       ("dropout-sampling", "sample with dropout on (a stochastic rollout)")):
        parser.add_argument(f"--{name}", action=argparse.BooleanOptionalAction, default=None,
                            help=f"{text} (default: the checkpoint's rollout config)")
    parser.add_argument("--sampling-dropout", type=float, metavar="RATE",
                        help="dropout rate of --dropout-sampling, 0 = the model's training rate "
                             "(default: the checkpoint's rollout config)")
    parser.add_argument("--joint-limits", type=float, metavar="SIGMAS",
                        help="keep every joint within SIGMAS spreads of its training mean rotation at every "
                             "step, 0 = off (default: the checkpoint's rollout config)")
    parser.add_argument("--upright", type=float, metavar="DEG",
                        help="turn a torso leaning more than DEG from vertical back to DEG at every step, "
                             "0 = off (default: the checkpoint's rollout config)")
    parser.add_argument("--motion-exemplar", choices=MOTION_EXEMPLARS,
                        help="motion style exemplar of each dance: seed (its seed clip, as the paper) or "
                             "style_dance (a window of another training dance of its style); a seed motion "
                             "given without a style is its own exemplar either way (default: the "
                             "checkpoint's rollout config)")
    parser.add_argument("--latent-scale", type=float, metavar="S",
                        help="for a model with a latent: draw it from N(0, S² I), 1 = as trained (a sampling "
                             "temperature; default: the checkpoint's rollout config)")
    parser.add_argument("--latent-candidates", type=int, metavar="N",
                        help="for a model with a latent: try N latent draws at each draw and hold the one "
                             "whose predicted frames slow down most on the beats, 1 = off (default: the "
                             "checkpoint's rollout config)")


def rollout_overrides(args) -> dict:
    """{RolloutConfig field: value} of the rollout flags given in parsed `args`."""
    return {field: getattr(args, flag) for flag, field in ROLLOUT_FLAGS.items() if getattr(args, flag, None) is not None}


def apply_rollout_overrides(settings, model_config, overrides: dict):
    """`settings` (a RolloutConfig) with `overrides` applied, checked against the model: UserError
    for a value out of range or a setting the model cannot take."""
    try:
        settings = dataclasses.replace(settings, **overrides)
        settings.check_model(model_config)
    except ValueError as error:
        raise UserError(str(error)) from None
    return settings
