"""Every dimension and switch of the Robust Dancer model (SPEC §2), with named presets.

`get_config("paper")` follows the paper and SPEC §2; `get_config("tiny")` keeps the same
structure at a few hundred thousand parameters for tests and CPU experiments;
`get_config("released")` is the authors' released `DanceModel` (SPEC §2b), so their checkpoint
loads into it (rd_jax.release_import).

A ModelConfig holds the paper's dimensions and ablation switches itself and two groups:
`release` (ReleaseVariant: the switches that select the release's variant, each default the
paper's) and `extensions` (Extensions: what this project adds to the model's inputs, none of it
in the paper: a latent, horizontal invariance, velocities, input statistics). A config dict
stored before the groups existed (every field at the top) is read by `ModelConfig.from_dict`,
and `get_config` / `ModelConfig.replace` take a grouped field by its own name too
(`replace(latent_dim=16)` is `replace(extensions=...latent_dim=16)`), as do attribute reads
(`config.latent_dim` is `config.extensions.latent_dim`).
"""
from __future__ import annotations

import dataclasses
import math

import jax.numpy as jnp

from rd_jax import motion
from rd_jax.errors import ConfigError

FUSIONS = ("cln", "mt")
STYLE_POOLINGS = ("mean", "first")
MAG_VARIANTS = ("history", "two_branch")
MAG_BIASES = ("scalar", "vector")
HISTORY_QUERIES = ("window", "history")
HISTORY_ROWS = ("padded", "all")


def check_range(owner, name: str, low=None, high=None, *, low_open: bool = False, high_open: bool = False):
    """ConfigError naming `name`, its value and its allowed range unless low <= value <= high
    (a bound None is open-ended; low_open / high_open exclude the bound itself). NaN and the
    infinities are outside every range."""
    value = getattr(owner, name)
    inside = math.isfinite(value)
    if low is not None:
        inside = inside and (value > low if low_open else value >= low)
    if high is not None:
        inside = inside and (value < high if high_open else value <= high)
    if not inside:
        left = "-inf" if low is None else f"{low:g}"
        right = "inf" if high is None else f"{high:g}"
        bounds = (f"{'(' if low_open or low is None else '['}{left}, {right}"
                  f"{')' if high_open or high is None else ']'}")
        raise ConfigError(f"{name} must be in {bounds}, got {value}")


@dataclasses.dataclass(frozen=True)
class ReleaseVariant:
    """The switches that select the authors' released variant (SPEC §2b); each default is the paper's."""
    # Attention head width, 0 = model_dim / num_heads (the release's music encoder: 8 x 64 on 200).
    head_dim: int = 0
    music_encoder_head_dim: int = 0
    # Row 0 of every sinusoid table zero (the release's tables, built with padding_idx=0).
    zero_first_position: bool = False
    # Layer-norm variance as mean((x - mean)^2), as torch computes it, instead of
    # mean(x^2) - mean^2, which loses digits when the mean is large against the spread.
    precise_layer_norm: bool = False
    # One Dense(221 -> d) embeds the generator tokens, the motion exemplar and the history
    # values (the release's src_emb) instead of three.
    shared_frame_embedding: bool = False
    # CLN over an affine LN (the release's LayerNorm + ScaleOffset) instead of a plain one.
    cln_affine_norm: bool = False
    # False: the beat embedding is looked up and discarded, so no beat information reaches the
    # model (the release's bug, kept for its checkpoint); its table then has beat_table_rows rows.
    use_beat_embedding: bool = True
    beat_table_rows: int = 0  # 0 = beat_cap + 1
    padding_table_rows: int = 2  # rows 0 (real) and 1 (padded) are used; the release has 4
    # MAG: "history" (SPEC §2) or "two_branch": a history and an acoustic branch, the acoustic
    # input A being the output of the last of `acoustic_layers` plain Transformer blocks, each
    # applied to the token embedding (the release's beat_stack, which overwrote the others'
    # outputs; their parameters are kept so its checkpoint loads whole, and jit drops the work).
    mag_variant: str = "history"
    acoustic_layers: int = 0
    # The long-history query from the window's last key_window frames ("window"), or from the
    # history's (the release's training forward; in a rollout both are the same frames).
    history_query: str = "window"
    # History rows for the n padded tokens only ("padded"), or for all L tokens ("all"): the w
    # real tokens then get the value embedding of a zero frame, as the release's values are
    # 40 zero frames followed by the 7 value frames.
    history_rows: str = "padded"
    # The rollout re-orthonormalises the rotations it feeds back (the release feeds its raw
    # prediction back, contacts included).
    orthonormalize_feedback: bool = True

    def __post_init__(self):
        for name, allowed in (("mag_variant", MAG_VARIANTS), ("history_query", HISTORY_QUERIES),
                              ("history_rows", HISTORY_ROWS)):
            if getattr(self, name) not in allowed:
                raise ConfigError(f"{name} must be one of {allowed}, got {getattr(self, name)!r}")
        for name in ("head_dim", "music_encoder_head_dim", "beat_table_rows", "acoustic_layers"):
            check_range(self, name, 0)
        if self.padding_table_rows < 2:
            raise ConfigError(f"padding_table_rows must be at least 2, got {self.padding_table_rows}")
        if (self.mag_variant == "two_branch") != (self.acoustic_layers > 0):
            raise ConfigError(f"mag_variant={self.mag_variant!r} needs acoustic_layers "
                              f"{'>= 1' if self.mag_variant == 'two_branch' else '= 0'}, got {self.acoustic_layers}")


# The authors' DanceModel (SPEC §2b): the `released` preset's variant.
RELEASED = ReleaseVariant(head_dim=64, music_encoder_head_dim=64, zero_first_position=True, precise_layer_norm=True,
                          shared_frame_embedding=True, cln_affine_norm=True, use_beat_embedding=False,
                          beat_table_rows=101, padding_table_rows=4, mag_variant="two_branch", acoustic_layers=3,
                          history_query="history", history_rows="all", orthonormalize_feedback=False)

ABSOLUTE_OUTPUTS = ("none", "root", "pose")
STATISTICS = ("motion_mean", "motion_std", "music_mean", "music_std")


@dataclasses.dataclass(frozen=True)
class Extensions:
    """What this project adds to the model's inputs (none of it in the paper; the SynthDance
    recipe uses them all); each default is off, the paper's model."""
    # Width of a random latent z ~ N(0, I) that the generator is conditioned on (embedded and added
    # to H_style), so that a prediction is one sample of the futures the data has instead of their
    # average (trained best-of-N: rd_jax.training.objective); 0 = none, as the paper.
    latent_dim: int = 0
    # Input conditioning (rd_jax.model.conditioning): horizontal translation invariance, frame
    # differences as extra window channels, and the
    # training set's per-channel statistics ((221,) motion, (32,) music; empty = raw inputs),
    # filled in by `train` when data.normalize_motion / data.normalize_music ask for them.
    root_xz_relative: bool = False
    velocity_input: bool = False
    # The heading frame (rd_jax.model.conditioning): windows turned about the vertical so that
    # their last frame faces +z, history frames each with its own heading taken out, predictions
    # turned back. `absolute_outputs` then says which channels the head states instead of adding
    # to the last frame: "root" (root height, the root rotation in the heading frame, i.e. its
    # pitch and roll with the small change of heading, and the contacts) or "pose" (also every
    # joint rotation); root x, z and the heading stay residuals either way.
    # `mean_pull` below 1 makes those channels a residual that decays: the head's output is added
    # to the last frame moved that share of the way to the base an absolute channel has;
    # `torso_pull` (0: mean_pull) is that share for the torso's channels among them (the root
    # rotation and the spine joints 3, 6, 9, which set the torso's lean), so the lean can be
    # restored harder than the limbs are drawn to the mean pose.
    heading_frame: bool = False
    absolute_outputs: str = "none"
    mean_pull: float = 1.0
    torso_pull: float = 0.0
    motion_mean: tuple = ()
    motion_std: tuple = ()
    music_mean: tuple = ()
    music_std: tuple = ()

    def __post_init__(self):
        for name in STATISTICS:
            object.__setattr__(self, name, tuple(getattr(self, name)))  # hashable
        check_range(self, "latent_dim", 0)
        if self.absolute_outputs not in ABSOLUTE_OUTPUTS:
            raise ConfigError(f"absolute_outputs must be one of {ABSOLUTE_OUTPUTS}, got {self.absolute_outputs!r}")
        check_range(self, "mean_pull", 0, 1, low_open=True)
        if self.heading_frame and not self.root_xz_relative:
            raise ConfigError("heading_frame turns the window about its last frame's root: it needs root_xz_relative")
        check_range(self, "torso_pull", 0, 1)
        for name, off in (("mean_pull", 1.0), ("torso_pull", 0.0)):
            if getattr(self, name) != off and self.absolute_outputs == "none":
                raise ConfigError(f"{name}={getattr(self, name):g} pulls the absolute_outputs channels: "
                                  "set absolute_outputs")
        if self.absolute_outputs != "none" and not self.heading_frame:
            raise ConfigError(f"absolute_outputs={self.absolute_outputs!r} states the root's pitch and roll in the "
                              "heading frame: it needs heading_frame")


# Field name -> the group holding it.
GROUPS = {"release": ReleaseVariant, "extensions": Extensions}
GROUP_OF = {field.name: group for group, cls in GROUPS.items() for field in dataclasses.fields(cls)}


def nest(fields: dict) -> dict:
    """Keyword fields of a ModelConfig with grouped fields given by their own name (as a
    config stored before the groups existed has them) moved into their group's dict; a group
    given whole (a dict or a ReleaseVariant / Extensions) is kept, names given beside it
    replace its values. Later names win."""
    nested = {}
    for name, value in fields.items():
        group = GROUP_OF.get(name)
        if group is None and name in GROUPS:
            given = dataclasses.asdict(value) if dataclasses.is_dataclass(value) else dict(value)
            nested[name] = {**nested.get(name, {}), **given}
        elif group is not None:
            nested.setdefault(group, {})[name] = value
        else:
            nested[name] = value
    return nested


def _group(cls, given: dict, what: str):
    unknown = set(given) - {field.name for field in dataclasses.fields(cls)}
    if unknown:
        raise ConfigError(f"unknown {what} fields: {sorted(unknown)}")
    return cls(**given)


@dataclasses.dataclass(frozen=True)
class ModelConfig:
    # Sequence layout (SPEC §2): w input frames, n predicted frames, m-frame history keys.
    window: int = motion.WINDOW
    predict: int = motion.PREDICT
    key_window: int = 10
    beat_cap: int = motion.BEAT_CAP
    frame_dim: int = motion.FRAME_DIM
    music_dim: int = 32
    # Generator and motion style encoder Transformers.
    model_dim: int = 640
    num_heads: int = 10
    ffn_dim: int = 1920
    generator_layers: int = 12
    motion_encoder_layers: int = 3
    # Music style encoder; its output is projected to model_dim when music_encoder_dim differs.
    music_encoder_dim: int = 640
    music_encoder_heads: int = 10
    music_encoder_ffn_dim: int = 1920
    music_encoder_layers: int = 3
    dropout: float = 0.1
    layer_norm_eps: float = 1e-5
    # Hidden width of the CLN's Δγ / Δβ MLPs.
    cln_hidden_dim: int = 1920
    # Long-history CNN_q / CNN_k kernel sizes; VALID convolutions, receptive field key_window.
    history_conv_kernels: tuple = (6, 5)
    mag_after_layer: int = 3
    mag_beta: float = 0.1
    mag_eps: float = 1e-6
    # The MAG's biases b_g, b_h: "scalar", one number each, as the paper has them ("b_g, b_h are
    # scalar biases"; the `paper` preset), or "vector", d each, as the release's Linear layers
    # have them. The default is "vector" because every config stored before this switch existed
    # (the bundled model's included) was trained with vectors.
    mag_bias: str = "vector"
    # Ablation switches (SPEC §3, Table 2).
    fusion: str = "cln"
    use_long_history: bool = True
    residual_on_last_frame: bool = True
    style_pooling: str = "mean"
    # The release's variants (SPEC §2b) and this project's input extensions, see above.
    release: ReleaseVariant = ReleaseVariant()
    extensions: Extensions = Extensions()
    # Compute dtype of the dense layers; parameters stay float32.
    dtype: str = "float32"

    def __post_init__(self):
        object.__setattr__(self, "history_conv_kernels", tuple(self.history_conv_kernels))  # hashable
        for group, cls in GROUPS.items():
            if not isinstance(getattr(self, group), cls):
                raise ConfigError(f"{group} must be a {cls.__name__}, got {type(getattr(self, group)).__name__}")
        r, x = self.release, self.extensions
        for kind, dim in (("motion", self.frame_dim), ("music", self.music_dim)):
            mean, std = getattr(x, f"{kind}_mean"), getattr(x, f"{kind}_std")
            if len(mean) != len(std) or len(mean) not in (0, dim):
                raise ConfigError(f"{kind}_mean and {kind}_std must both be empty or have {dim} values, "
                                  f"got {len(mean)} and {len(std)}")
            if not all(s > 0 for s in std):
                raise ConfigError(f"{kind}_std must be positive")
        for name in ("window", "predict", "key_window", "frame_dim", "music_dim", "model_dim", "num_heads",
                     "ffn_dim", "generator_layers", "music_encoder_dim", "music_encoder_heads",
                     "music_encoder_ffn_dim", "cln_hidden_dim"):
            check_range(self, name, 1)
        for name in ("beat_cap", "motion_encoder_layers", "music_encoder_layers", "mag_beta"):
            check_range(self, name, 0)
        check_range(self, "dropout", 0, 1, high_open=True)
        check_range(self, "layer_norm_eps", 0, low_open=True)
        check_range(self, "mag_eps", 0, low_open=True)
        if not self.history_conv_kernels or min(self.history_conv_kernels) < 1:
            raise ConfigError(f"history_conv_kernels must be one or more kernel sizes of at least 1, "
                              f"got {self.history_conv_kernels}")
        if self.fusion not in FUSIONS:
            raise ConfigError(f"fusion must be one of {FUSIONS}, got {self.fusion!r}")
        if self.style_pooling not in STYLE_POOLINGS:
            raise ConfigError(f"style_pooling must be one of {STYLE_POOLINGS}, got {self.style_pooling!r}")
        if self.mag_bias not in MAG_BIASES:
            raise ConfigError(f"mag_bias must be one of {MAG_BIASES}, got {self.mag_bias!r}")
        if self.mag_bias == "scalar" and r.mag_variant == "two_branch":
            raise ConfigError("mag_bias='scalar' is the paper's one-branch MAG; the release's two-branch MAG "
                              "has its Linear layers' vector biases (mag_bias='vector')")
        for dim, heads, head_dim, what in (
                (self.model_dim, self.num_heads, r.head_dim, "model_dim"),
                (self.music_encoder_dim, self.music_encoder_heads, r.music_encoder_head_dim, "music_encoder_dim")):
            if head_dim == 0 and dim % heads:
                raise ConfigError(f"{what}={dim} is not divisible by its {heads} heads; set its head_dim")
        if x.absolute_outputs != "none" and not self.residual_on_last_frame:
            raise ConfigError("absolute_outputs names the channels that are not residuals: it needs residual_on_last_frame")
        if x.latent_dim and self.fusion != "cln":
            raise ConfigError(f"latent_dim must be >= 0 and needs fusion='cln', got {x.latent_dim}")
        if r.mag_variant == "two_branch" and (self.fusion != "cln" or not self.use_long_history):
            raise ConfigError("mag_variant='two_branch' needs fusion='cln' and the long-history encoder")
        if r.shared_frame_embedding and x.velocity_input:
            raise ConfigError("shared_frame_embedding needs the same 221-D input everywhere: not with velocity_input")
        if r.beat_table_rows and r.beat_table_rows < self.beat_cap + 1:
            raise ConfigError(f"beat_table_rows={r.beat_table_rows} cannot hold beat_cap={self.beat_cap}")
        receptive_field = sum(self.history_conv_kernels) - len(self.history_conv_kernels) + 1
        if receptive_field != self.key_window:
            raise ConfigError(f"history_conv_kernels {self.history_conv_kernels} cover {receptive_field} "
                              f"frames, key_window is {self.key_window}")
        if self.use_long_history and not 1 <= self.mag_after_layer <= self.generator_layers:
            raise ConfigError(f"mag_after_layer={self.mag_after_layer} outside 1..{self.generator_layers}")
        if self.window < self.key_window:
            raise ConfigError(f"invalid layout: window={self.window} predict={self.predict} "
                              f"key_window={self.key_window} beat_cap={self.beat_cap}")
        try:
            jnp.dtype(self.dtype)
        except TypeError:
            raise ConfigError(f"dtype must be a numpy dtype name, got {self.dtype!r}") from None

    def __getattr__(self, name):
        """A grouped field by its own name (`config.latent_dim` is `config.extensions.latent_dim`),
        for readers that do not care which group holds it."""
        group = GROUP_OF.get(name)
        if group is None:
            raise AttributeError(f"{type(self).__name__!r} object has no attribute {name!r}")
        return getattr(object.__getattribute__(self, group), name)

    def replace(self, **fields) -> "ModelConfig":
        """dataclasses.replace that also takes a grouped field by its own name."""
        nested = nest(fields)
        for group in GROUPS:
            if group in nested:
                nested[group] = dataclasses.replace(getattr(self, group), **nested[group])
        return dataclasses.replace(self, **nested)

    @property
    def tokens(self) -> int:
        """L = w + n generator tokens."""
        return self.window + self.predict

    @property
    def beat_rows(self) -> int:
        """Rows of the beat embedding table."""
        return self.release.beat_table_rows or self.beat_cap + 1

    @property
    def compute_dtype(self):
        return jnp.dtype(self.dtype)

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["history_conv_kernels"] = list(self.history_conv_kernels)
        for name in STATISTICS:
            d["extensions"][name] = list(getattr(self.extensions, name))
        return d

    @classmethod
    def from_dict(cls, d: dict) -> "ModelConfig":
        """A to_dict() tree, or a flat one (every field at the top, as configs were stored before
        the release / extensions groups existed; their absent fields take their defaults)."""
        d = nest(d)
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = set(d) - known
        if unknown:
            raise ConfigError(f"unknown model config fields: {sorted(unknown)}")
        for group, group_cls in GROUPS.items():
            d[group] = _group(group_cls, d.get(group, {}), f"model {group} config")
        return cls(**d)  # __post_init__ turns the lists into tuples


PRESETS = {
    # The paper's model (SPEC §2): the defaults, with the MAG's scalar biases.
    "paper": dict(mag_bias="scalar"),
    # Vector MAG biases, as the bundled model and every tiny run before the switch was trained.
    "tiny": dict(model_dim=64, num_heads=4, ffn_dim=128, generator_layers=4, motion_encoder_layers=1,
                 music_encoder_dim=64, music_encoder_heads=4, music_encoder_ffn_dim=128,
                 music_encoder_layers=1, cln_hidden_dim=32, mag_after_layer=2),
    # The release's defaults (SPEC §2b); import-release takes other dimensions from --dims.
    "released": dict(music_encoder_dim=200, music_encoder_heads=8, music_encoder_ffn_dim=1024, cln_hidden_dim=640,
                     style_pooling="first", residual_on_last_frame=False, release=RELEASED),
}


def get_config(name: str, **overrides) -> ModelConfig:
    """Preset `name` ("paper", "tiny" or "released") with fields replaced by `overrides`
    (a grouped field by its own name or in its group, see ModelConfig.replace)."""
    if name not in PRESETS:
        raise ValueError(f"unknown model preset {name!r}; choose one of {sorted(PRESETS)}")
    return ModelConfig().replace(**_merged(PRESETS[name], overrides))


def _merged(preset: dict, overrides: dict) -> dict:
    merged = nest(preset)
    for name, value in nest(overrides).items():
        merged[name] = {**merged.get(name, {}), **value} if name in GROUPS else value
    return merged
