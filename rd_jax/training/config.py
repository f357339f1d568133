"""Training configuration: one frozen dataclass tree, named presets, `--set key=value` overrides.

Presets live one per file in `rd_jax.training.configs` (big_vision style): each module defines
`get_config() -> TrainConfig` and its docstring holds the exact command that trains it.
"""
from __future__ import annotations

import dataclasses
import importlib
import json
import pkgutil
from typing import Sequence

from rd_jax.errors import ConfigError
from rd_jax.model import config as model_config
from rd_jax.model.config import ModelConfig, check_range
from rd_jax.model.losses import LossWeights
from rd_jax.rollout_config import RolloutConfig


@dataclasses.dataclass(frozen=True)
class DataConfig:
    """What the sampler draws (SPEC §3); `paired` is the paired-training ablation."""
    paired: bool = False
    history_frames: int = 120
    mirror: bool = True
    validation_split: str = "val"
    validation_batch_size: int = 32
    # Standardise the model's motion / music inputs with the cache's training-split statistics
    # (SPEC §1.2, §1.4 option; the release used raw values). `train` copies the statistics into
    # the model config, so the checkpoint carries them to generation.
    normalize_motion: bool = False
    normalize_music: bool = False
    # Largest |log tempo ratio| of the per-beat tempo changes of training windows (unpaired only;
    # rd_jax.data.sampler): 0 reads the dances as recorded, as the paper.
    time_warp: float = 0.0

    def __post_init__(self):
        check_range(self, "history_frames", 1)
        check_range(self, "validation_batch_size", 1)
        check_range(self, "time_warp", 0, 1, high_open=True)
        if not self.validation_split:
            raise ConfigError("validation_split must name a split of the cache, got ''")
        if self.time_warp and self.paired:
            raise ConfigError("time_warp applies to unpaired training only (data.paired=false)")


@dataclasses.dataclass(frozen=True)
class ObjectiveConfig:
    """The training objective (SPEC §3 by default), passed whole to
    rd_jax.training.objective.make_loss_fn: the loss terms' weights and what the scored
    prediction is made from."""
    # The loss terms' weights and triplet margin (SPEC §3 values by default).
    loss: LossWeights = LossWeights()
    # Std of Gaussian noise added to the input frames' pose values during training (see
    # rd_jax.training.objective.noisy_window); 0 trains on clean inputs as the paper does.
    input_noise: float = 0.0
    # Std (m) of a random shift of each training window's root height (see
    # rd_jax.training.objective.height_shifted_window); 0 = none, as the paper.
    height_noise: float = 0.0
    # Frames the model generates itself before each training prediction (see
    # rd_jax.training.objective.make_loss_fn); 0 = teacher forcing, as the paper trains.
    self_fed_steps: int = 0
    # Frames kept from each self-fed model call (1..predict, dividing self_fed_steps): a longer
    # self-fed horizon at the same cost (see rd_jax.training.objective.self_fed_window).
    self_fed_stride: int = 1
    # With self_fed_steps: weight of the same prediction made from the data's own window (the
    # frames the self-fed ones replace), added to the loss, so the model also learns the data's
    # frame-to-frame dynamics; 0 = only the self-fed prediction.
    teacher_forced_weight: float = 0.0
    # With self_fed_steps: score the self-fed prediction's root x, z from where the self-fed window
    # ended (the data's targets moved there, rd_jax.training.objective.anchored_targets) instead of
    # against the data's own place on the floor, which a model with model.root_xz_relative cannot see.
    anchor_self_fed_root: bool = False
    # With model.latent_dim > 0: latents drawn for each scored prediction, of which the one
    # nearest the target is scored (best-of-N; see rd_jax.training.objective.nearest_latent).
    latent_samples: int = 4
    # With model.latent_dim > 0: weight of the root MSE against the rotation MSE in choosing that
    # nearest latent (rd_jax.training.objective.nearest_index).
    latent_root_weight: float = 0.2
    # With self_fed_steps: the velocity and speed terms of the self-fed prediction leave out its
    # first frame change (from the model's own last frame), so stepping from a drifted window
    # back towards the data's continuation is not charged as motion the data does not have
    # (rd_jax.model.losses.total_loss); False scores that change against the data's own.
    free_self_fed_step: bool = False
    # With self_fed_steps: largest angle (degrees) by which each training sample's self-fed
    # window is tilted, the whole body about a random horizontal axis through the root
    # (rd_jax.training.objective.tilted_window), against the untilted targets: a leaning
    # window and the data's upright continuation, so that coming back up is in the data.
    tilt_noise_deg: float = 0.0
    # With self_fed_steps: largest angle (degrees) by which each joint's local rotation (joints
    # 1-23) in the self-fed window is turned, one random rotation per joint and sample, against
    # the data's targets (tilted_window): the spine's and limbs' drift, brought back.
    joint_turn_noise_deg: float = 0.0

    def __post_init__(self):
        if not isinstance(self.loss, LossWeights):
            raise ConfigError(f"loss must be a LossWeights, got {type(self.loss).__name__}")
        for name in ("input_noise", "height_noise", "self_fed_steps", "latent_root_weight"):
            check_range(self, name, 0)
        check_range(self, "tilt_noise_deg", 0, 90)
        check_range(self, "joint_turn_noise_deg", 0, 90)
        for name in ("free_self_fed_step", "tilt_noise_deg", "joint_turn_noise_deg"):
            if getattr(self, name) and not self.self_fed_steps:
                raise ConfigError(f"{name} needs self_fed_steps > 0 (it changes the self-fed prediction), "
                                  f"got {getattr(self, name)}")
        check_range(self, "latent_samples", 1)
        check_range(self, "self_fed_stride", 1)
        if self.teacher_forced_weight < 0 or (self.teacher_forced_weight and not self.self_fed_steps):
            raise ConfigError("teacher_forced_weight must be >= 0 and needs self_fed_steps > 0 (without them "
                              f"the loss is teacher-forced already), got {self.teacher_forced_weight}")
        if self.self_fed_steps % self.self_fed_stride:
            raise ConfigError(f"self_fed_stride must divide self_fed_steps ({self.self_fed_steps}), "
                              f"got {self.self_fed_stride}")
        if self.anchor_self_fed_root and not self.self_fed_steps:
            raise ConfigError("anchor_self_fed_root needs self_fed_steps > 0 (it moves the targets of the self-fed "
                              "prediction)")


# TrainConfig fields that moved into the objective group (a config stored before it existed
# has them at the top level; `--set` takes them by their old names too).
OBJECTIVE_FIELDS = tuple(field.name for field in dataclasses.fields(ObjectiveConfig))


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    model: ModelConfig
    data: DataConfig = DataConfig()
    # The training objective: loss weights, noise, self-fed frames, latent scoring.
    objective: ObjectiveConfig = ObjectiveConfig()
    # How generation rolls the trained model out by default (stored with the checkpoint).
    rollout: RolloutConfig = RolloutConfig()
    batch_size: int = 128
    steps: int = 100_000
    seed: int = 0
    # Adam with a piecewise-constant schedule (SPEC §3): learning_rate, times lr_decay at each
    # boundary step. The boundaries are absolute, never rescaled to `steps`.
    learning_rate: float = 1e-4
    lr_boundaries: tuple = (35_000, 60_000)
    lr_decay: float = 0.1
    grad_clip_norm: float = 1.0
    # A workdir whose best checkpoint's parameters start the run instead of a fresh
    # initialisation (fine-tuning, e.g. an imported release); "" = none. Its model config is the
    # run's (see rd_jax.training.train.build_config).
    init_from: str = ""
    log_every: int = 50
    eval_every: int = 1000
    checkpoint_every: int = 1000
    keep_checkpoints: int = 3

    def __post_init__(self):
        object.__setattr__(self, "lr_boundaries", tuple(self.lr_boundaries))
        for name, cls in (("model", ModelConfig), ("data", DataConfig), ("objective", ObjectiveConfig),
                          ("rollout", RolloutConfig)):
            if not isinstance(getattr(self, name), cls):
                raise ConfigError(f"{name} must be a {cls.__name__}, got {type(getattr(self, name)).__name__}")
        for name in ("batch_size", "steps", "log_every", "eval_every", "checkpoint_every", "keep_checkpoints"):
            check_range(self, name, 1)
        check_range(self, "seed", 0)
        check_range(self, "learning_rate", 0, low_open=True)
        check_range(self, "lr_decay", 0, 1, low_open=True)
        check_range(self, "grad_clip_norm", 0, low_open=True)
        if any(boundary < 0 for boundary in self.lr_boundaries):
            raise ConfigError(f"lr_boundaries must be steps >= 0, got {self.lr_boundaries}")
        if list(self.lr_boundaries) != sorted(self.lr_boundaries):
            raise ConfigError(f"lr_boundaries must be increasing, got {self.lr_boundaries}")
        objective = self.objective
        if not 1 <= objective.self_fed_stride <= self.model.predict:
            raise ConfigError(f"self_fed_stride must be in 1..{self.model.predict} and divide self_fed_steps "
                              f"({objective.self_fed_steps}), got {objective.self_fed_stride}")
        shortest = self.model.key_window + self.model.predict
        if self.model.use_long_history and self.data.history_frames < shortest:
            raise ConfigError(f"data.history_frames must be at least {shortest} (key_window + predict: one "
                              f"history key), got {self.data.history_frames}")
        self.rollout.check_model(self.model)

    def __getattr__(self, name):
        """An objective field by its old top-level name (`config.self_fed_steps` is
        `config.objective.self_fed_steps`)."""
        if name in OBJECTIVE_FIELDS:
            return getattr(object.__getattribute__(self, "objective"), name)
        raise AttributeError(f"{type(self).__name__!r} object has no attribute {name!r}")

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["model"] = self.model.to_dict()
        d["lr_boundaries"] = list(self.lr_boundaries)
        return d

    @classmethod
    def from_dict(cls, d: dict) -> "TrainConfig":
        """A to_dict() tree, or one stored before the groups existed (the objective's fields at
        the top level, the model's flat: see grouped_dict); absent fields take their defaults."""
        d = grouped_dict(d)
        _reject_unknown(cls, d, "training")
        _reject_unknown(DataConfig, d.get("data", {}), "data")
        _reject_unknown(ObjectiveConfig, d.get("objective", {}), "objective")
        _reject_unknown(LossWeights, d.get("objective", {}).get("loss", {}), "loss")
        _reject_unknown(RolloutConfig, d.get("rollout", {}), "rollout")
        d["model"] = ModelConfig.from_dict(d["model"])
        d["data"] = DataConfig(**d.get("data", {}))
        objective = dict(d.get("objective", {}))
        objective["loss"] = LossWeights(**objective.get("loss", {}))
        d["objective"] = ObjectiveConfig(**objective)
        d["rollout"] = RolloutConfig(**d.get("rollout", {}))
        return cls(**d)


def grouped_dict(d: dict) -> dict:
    """A TrainConfig dict in today's layout: a config stored before the objective group existed
    has `loss` and the other objective fields at the top level, and its model's release /
    extensions fields at the model's top level; those move into their groups (the flat ->
    grouped translation, here and in ModelConfig.from_dict only). Values are not checked.
    A dict already grouped comes back equal."""
    d = dict(d)
    objective = dict(d.get("objective", {}))
    for name in OBJECTIVE_FIELDS:
        if name in d:
            if name in objective:
                raise ConfigError(f"training config field {name!r} given both at the top level and in objective")
            objective[name] = d.pop(name)
    if objective or "objective" in d:
        d["objective"] = objective
    if isinstance(d.get("model"), dict):
        d["model"] = model_config.nest(d["model"])
    return d


def field_defaults() -> dict:
    """Every TrainConfig field's default as a to_dict() tree (the model's: ModelConfig's): what
    a field missing from a config saved before the field existed means, when saved configs are
    compared (rd_jax.workdir.config_differences)."""
    return TrainConfig(model=ModelConfig()).to_dict()


def with_feature_statistics(config: TrainConfig, stats: dict) -> TrainConfig:
    """`config` with the model's motion / music statistics taken from `stats` (a cache
    Dataset's motion_mean/std, music_mean/std) as data.normalize_* ask, and cleared otherwise."""
    fields = {}
    for kind in ("motion", "music"):
        wanted = getattr(config.data, f"normalize_{kind}")
        for moment in ("mean", "std"):
            name = f"{kind}_{moment}"
            fields[name] = tuple(float(value) for value in stats[name]) if wanted else ()
    return dataclasses.replace(config, model=config.model.replace(**fields))


def _reject_unknown(cls, d: dict, what: str):
    unknown = set(d) - {f.name for f in dataclasses.fields(cls)}
    if unknown:
        raise ConfigError(f"unknown {what} config fields: {sorted(unknown)}")


def preset_names() -> list[str]:
    from rd_jax.training import configs
    return sorted(module.name for module in pkgutil.iter_modules(configs.__path__))


def get_preset(name: str) -> TrainConfig:
    """The preset `rd_jax/training/configs/<name>.py`."""
    if name not in preset_names():
        raise ValueError(f"unknown training config {name!r}; choose one of {preset_names()}")
    return importlib.import_module(f"rd_jax.training.configs.{name}").get_config()


def _parse_value(text: str, current, key: str):
    """`text` as the type of the field's current value (bool, int, float, str or tuple)."""
    if isinstance(current, bool):
        lowered = text.strip().lower()
        if lowered in ("true", "1", "yes"):
            return True
        if lowered in ("false", "0", "no"):
            return False
        raise ValueError(f"--set {key}: expected true or false, got {text!r}")
    if isinstance(current, tuple):
        element = current[0] if current else 0
        return tuple(_parse_value(part, element, key) for part in text.split(",") if part.strip())
    if isinstance(current, (int, float)):
        try:
            value = json.loads(text)
        except json.JSONDecodeError:
            value = None
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ValueError(f"--set {key}: expected a number, got {text!r}")
        if isinstance(current, int) and value != int(value):
            raise ValueError(f"--set {key}: expected an integer, got {text!r}")
        return type(current)(value)
    return text


def _aliased(node, path: Sequence[str]) -> list:
    """`path` with a field's old name (before the config groups existed) led to its group:
    `self_fed_steps` -> `objective.self_fed_steps`, `loss.root` -> `objective.loss.root`,
    `model.head_dim` -> `model.release.head_dim`, `model.latent_dim` -> `model.extensions.latent_dim`."""
    name = path[0]
    if isinstance(node, TrainConfig) and name in OBJECTIVE_FIELDS:
        return ["objective", *path]
    if isinstance(node, ModelConfig) and name in model_config.GROUP_OF:
        return [model_config.GROUP_OF[name], *path]
    return list(path)


def _replace(node, path: Sequence[str], text: str, key: str):
    path = _aliased(node, path)
    name = path[0]
    if not dataclasses.is_dataclass(node) or name not in {f.name for f in dataclasses.fields(node)}:
        raise ValueError(f"--set {key}: no config field {name!r}")
    current = getattr(node, name)
    if len(path) == 1:
        if dataclasses.is_dataclass(current):
            raise ValueError(f"--set {key}: {name!r} is a group of fields, set one of them")
        return dataclasses.replace(node, **{name: _parse_value(text, current, key)})
    return dataclasses.replace(node, **{name: _replace(current, path[1:], text, key)})


def apply_overrides(config: TrainConfig, overrides: Sequence[str]) -> TrainConfig:
    """Apply `key=value` strings, e.g. "model.fusion=mt", "data.paired=true", "batch_size=8",
    "objective.self_fed_steps=4", "model.release.head_dim=64": a dotted path through the
    config's groups, in the order given. A field that moved into a group keeps its old name
    too ("self_fed_steps=4", "loss.root=2", "model.head_dim=64", "model.latent_dim=16").
    A value outside its field's range raises ConfigError naming the range."""
    for item in overrides:
        key, sep, text = item.partition("=")
        if not sep or not key.strip():
            raise ValueError(f"--set expects key=value, got {item!r}")
        config = _replace(config, key.strip().split("."), text.strip(), key.strip())
    return config

