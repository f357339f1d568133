"""Every dimension and switch of the Robust Dancer model (SPEC §2), with named presets.

`get_config("paper")` follows the paper and SPEC §2; `get_config("tiny")` keeps the same
structure at a few hundred thousand parameters for tests and CPU experiments;
`get_config("released")` is the authors' released `DanceModel` (SPEC §2b), so their checkpoint
loads into it (rd_jax.release_import): the switches under "The release's variants" select it, and
their defaults are the paper's.
"""
from __future__ import annotations

import dataclasses

import jax.numpy as jnp

from rd_jax import motion

FUSIONS = ("cln", "mt")
STYLE_POOLINGS = ("mean", "first")
MAG_VARIANTS = ("history", "two_branch")
HISTORY_QUERIES = ("window", "history")
HISTORY_ROWS = ("padded", "all")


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
    # Ablation switches (SPEC §3, Table 2).
    fusion: str = "cln"
    use_long_history: bool = True
    residual_on_last_frame: bool = True
    style_pooling: str = "mean"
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
    motion_mean: tuple = ()
    motion_std: tuple = ()
    music_mean: tuple = ()
    music_std: tuple = ()
    # The release's variants (SPEC §2b); each default is the paper's.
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
    # Compute dtype of the dense layers; parameters stay float32.
    dtype: str = "float32"

    def __post_init__(self):
        for name in ("history_conv_kernels", "motion_mean", "motion_std", "music_mean", "music_std"):
            object.__setattr__(self, name, tuple(getattr(self, name)))  # hashable
        for kind, dim in (("motion", self.frame_dim), ("music", self.music_dim)):
            mean, std = getattr(self, f"{kind}_mean"), getattr(self, f"{kind}_std")
            if len(mean) != len(std) or len(mean) not in (0, dim):
                raise ValueError(f"{kind}_mean and {kind}_std must both be empty or have {dim} values, "
                                 f"got {len(mean)} and {len(std)}")
            if not all(s > 0 for s in std):
                raise ValueError(f"{kind}_std must be positive")
        if self.fusion not in FUSIONS:
            raise ValueError(f"fusion must be one of {FUSIONS}, got {self.fusion!r}")
        if self.style_pooling not in STYLE_POOLINGS:
            raise ValueError(f"style_pooling must be one of {STYLE_POOLINGS}, got {self.style_pooling!r}")
        for name, allowed in (("mag_variant", MAG_VARIANTS), ("history_query", HISTORY_QUERIES),
                              ("history_rows", HISTORY_ROWS)):
            if getattr(self, name) not in allowed:
                raise ValueError(f"{name} must be one of {allowed}, got {getattr(self, name)!r}")
        for dim, heads, head_dim, what in (
                (self.model_dim, self.num_heads, self.head_dim, "model_dim"),
                (self.music_encoder_dim, self.music_encoder_heads, self.music_encoder_head_dim, "music_encoder_dim")):
            if head_dim == 0 and dim % heads:
                raise ValueError(f"{what}={dim} is not divisible by its {heads} heads; set its head_dim")
        if (self.mag_variant == "two_branch") != (self.acoustic_layers > 0):
            raise ValueError(f"mag_variant={self.mag_variant!r} needs acoustic_layers "
                             f"{'>= 1' if self.mag_variant == 'two_branch' else '= 0'}, got {self.acoustic_layers}")
        if self.latent_dim < 0 or (self.latent_dim and self.fusion != "cln"):
            raise ValueError(f"latent_dim must be >= 0 and needs fusion='cln', got {self.latent_dim}")
        if self.mag_variant == "two_branch" and (self.fusion != "cln" or not self.use_long_history):
            raise ValueError("mag_variant='two_branch' needs fusion='cln' and the long-history encoder")
        if self.shared_frame_embedding and self.velocity_input:
            raise ValueError("shared_frame_embedding needs the same 221-D input everywhere: not with velocity_input")
        if self.beat_table_rows and self.beat_table_rows < self.beat_cap + 1:
            raise ValueError(f"beat_table_rows={self.beat_table_rows} cannot hold beat_cap={self.beat_cap}")
        if self.padding_table_rows < 2:
            raise ValueError(f"padding_table_rows must be at least 2, got {self.padding_table_rows}")
        receptive_field = sum(self.history_conv_kernels) - len(self.history_conv_kernels) + 1
        if receptive_field != self.key_window:
            raise ValueError(f"history_conv_kernels {self.history_conv_kernels} cover {receptive_field} "
                             f"frames, key_window is {self.key_window}")
        if self.use_long_history and not 1 <= self.mag_after_layer <= self.generator_layers:
            raise ValueError(f"mag_after_layer={self.mag_after_layer} outside 1..{self.generator_layers}")
        if self.beat_cap < 0 or self.window < self.key_window or self.predict < 1:
            raise ValueError(f"invalid layout: window={self.window} predict={self.predict} "
                             f"key_window={self.key_window} beat_cap={self.beat_cap}")
        jnp.dtype(self.dtype)  # raises for an unknown dtype name

    @property
    def tokens(self) -> int:
        """L = w + n generator tokens."""
        return self.window + self.predict

    @property
    def beat_rows(self) -> int:
        """Rows of the beat embedding table."""
        return self.beat_table_rows or self.beat_cap + 1

    @property
    def compute_dtype(self):
        return jnp.dtype(self.dtype)

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        for name in ("history_conv_kernels", "motion_mean", "motion_std", "music_mean", "music_std"):
            d[name] = list(getattr(self, name))
        return d

    @classmethod
    def from_dict(cls, d: dict) -> "ModelConfig":
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = set(d) - known
        if unknown:
            raise ValueError(f"unknown model config fields: {sorted(unknown)}")
        return cls(**d)  # __post_init__ turns the lists into tuples


PRESETS = {
    "paper": {},
    "tiny": dict(model_dim=64, num_heads=4, ffn_dim=128, generator_layers=4, motion_encoder_layers=1,
                 music_encoder_dim=64, music_encoder_heads=4, music_encoder_ffn_dim=128,
                 music_encoder_layers=1, cln_hidden_dim=32, mag_after_layer=2),
    # The release's defaults (SPEC §2b); import-release takes other dimensions from --dims.
    "released": dict(head_dim=64, music_encoder_dim=200, music_encoder_heads=8, music_encoder_head_dim=64,
                     music_encoder_ffn_dim=1024, cln_hidden_dim=640, style_pooling="first",
                     residual_on_last_frame=False, zero_first_position=True, precise_layer_norm=True,
                     shared_frame_embedding=True, cln_affine_norm=True, use_beat_embedding=False,
                     beat_table_rows=101, padding_table_rows=4, mag_variant="two_branch", acoustic_layers=3,
                     history_query="history", history_rows="all", orthonormalize_feedback=False),
}


def get_config(name: str, **overrides) -> ModelConfig:
    """Preset `name` ("paper", "tiny" or "released") with fields replaced by `overrides`."""
    if name not in PRESETS:
        raise ValueError(f"unknown model preset {name!r}; choose one of {sorted(PRESETS)}")
    return ModelConfig(**{**PRESETS[name], **overrides})
