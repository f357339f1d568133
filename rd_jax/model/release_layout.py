"""The authors' released `DanceModel` state_dict (SPEC §2b): its keys, the shapes its dimensions
imply, and the map onto the parameters of the `released` preset.

Layouts (PyTorch -> Flax): Linear weight (out, in) -> kernel (in, out); Conv1d weight (out, in,
k) -> kernel (k, in, out); the FFN's kernel-1 Conv1d -> Dense; w_qs / w_ks / w_vs -> one qkv
kernel, columns [q | k | v] each head-major as both sides order them; LayerNorm weight ->
scale; ScaleOffset gammas / betas and its two MLPs -> the CLN's gamma / beta and
delta_*_hidden / delta_*_out; MAG W_hv, W_v, W_ha, W_a -> history_gate, history,
acoustic_gate, acoustic. The two frozen sinusoid tables are not parameters here (the model
computes them; a checkpoint's copies are checked against them).
"""
from __future__ import annotations

import dataclasses
import re

import numpy as np

from rd_jax.errors import plural
from rd_jax.model.attention import sinusoidal_positions
from rd_jax.model.config import ModelConfig, get_config

FRAME_DIM = 221
MUSIC_DIM = 32
KERNELS = (6, 5)  # convQ / convK
# Fixed by the release's code (not by its command-line dimensions).
POSITION_ROWS, MUSIC_POSITION_ROWS, BEAT_ROWS, PADDING_ROWS = 100, 101, 101, 4
# The frozen sinusoid tables, and the rows the model reads of each (47 tokens, 40 music frames).
FROZEN_KEYS = ("position_enc.weight", "music_encoder.position_enc.weight")
POSITION_ROWS_USED, MUSIC_POSITION_ROWS_USED = 47, 40
DIMS_KEYS = ("d_model", "n_head", "d_k", "d_v", "ffn_inner", "num_generator_layers", "n_style_layers",
             "n_beat_layers")
MUSIC_DIMS_KEYS = ("d_model", "n_head", "d_k", "d_v", "d_inner", "n_layers")


class ReleaseLayoutError(ValueError):
    """A state_dict or dims that do not fit the release's DanceModel."""


@dataclasses.dataclass(frozen=True)
class ReleaseDims:
    """The release's dimensions that shapes cannot all tell; defaults are its command-line defaults."""
    d_model: int = 640
    n_head: int = 10
    d_k: int = 64
    d_v: int = 64
    ffn_inner: int = 1920
    num_generator_layers: int = 12
    n_style_layers: int = 3
    n_beat_layers: int = 3
    music_d_model: int = 200
    music_n_head: int = 8
    music_d_k: int = 64
    music_d_v: int = 64
    music_d_inner: int = 1024
    music_n_layers: int = 3
    mag_after_index: int = 2

    @classmethod
    def from_json(cls, obj) -> "ReleaseDims":
        """From the `dims` object of the parity vectors' JSON (or a file holding one under
        "dims"): DIMS_KEYS and music_encoder: MUSIC_DIMS_KEYS; other keys are ignored."""
        if isinstance(obj, dict) and isinstance(obj.get("dims"), dict):
            obj = obj["dims"]
        if not isinstance(obj, dict) or not isinstance(obj.get("music_encoder"), dict):
            raise ReleaseLayoutError("dims must be a JSON object with " + ", ".join(DIMS_KEYS)
                                     + " and music_encoder: {" + ", ".join(MUSIC_DIMS_KEYS) + "}")
        music = obj["music_encoder"]
        missing = [k for k in DIMS_KEYS if k not in obj] + [f"music_encoder.{k}" for k in MUSIC_DIMS_KEYS
                                                              if k not in music]
        if missing:
            raise ReleaseLayoutError(f"dims lack {', '.join(missing)}")
        values = {k: obj[k] for k in DIMS_KEYS}
        values.update({f"music_{k}": music[k] for k in MUSIC_DIMS_KEYS})
        if "mag_after_generator_layer_index" in obj:
            values["mag_after_index"] = obj["mag_after_generator_layer_index"]
        bad = [k for k, v in values.items() if isinstance(v, bool) or not isinstance(v, int) or v < 1]
        if "mag_after_index" in bad and values["mag_after_index"] == 0:
            bad.remove("mag_after_index")
        if bad:
            raise ReleaseLayoutError(f"dims: {', '.join(bad)} must be positive integers")
        if music.get("d_word_vec", music["d_model"]) != music["d_model"]:
            raise ReleaseLayoutError("dims: music_encoder.d_word_vec must equal its d_model")
        dims = cls(**values)
        if dims.d_k != dims.d_v or dims.music_d_k != dims.music_d_v:
            raise ReleaseLayoutError("dims: d_k must equal d_v (both in the generator and the music encoder)")
        if not dims.mag_after_index < dims.num_generator_layers:
            raise ReleaseLayoutError(f"dims: the MAG after layer index {dims.mag_after_index} of "
                                     f"{dims.num_generator_layers}")
        return dims

    def to_json(self) -> dict:
        return {**{k: getattr(self, k) for k in DIMS_KEYS},
                "music_encoder": {k: getattr(self, f"music_{k}") for k in MUSIC_DIMS_KEYS},
                "mag_after_generator_layer_index": self.mag_after_index}

    def model_config(self, **overrides) -> ModelConfig:
        """The `released` preset with these dimensions."""
        return get_config("released", model_dim=self.d_model, num_heads=self.n_head, head_dim=self.d_k,
                          ffn_dim=self.ffn_inner, cln_hidden_dim=self.d_model,
                          generator_layers=self.num_generator_layers, motion_encoder_layers=self.n_style_layers,
                          acoustic_layers=self.n_beat_layers, music_encoder_dim=self.music_d_model,
                          music_encoder_heads=self.music_n_head, music_encoder_head_dim=self.music_d_k,
                          music_encoder_ffn_dim=self.music_d_inner, music_encoder_layers=self.music_n_layers,
                          mag_after_layer=self.mag_after_index + 1, **overrides)


def _layer_shapes(prefix, d, heads, head_dim, inner, scale_offset):
    width = heads * head_dim
    shapes = {}
    for name in ("w_qs", "w_ks", "w_vs"):
        shapes[f"{prefix}.slf_attn.{name}.weight"] = (width, d)
        shapes[f"{prefix}.slf_attn.{name}.bias"] = (width,)
    shapes[f"{prefix}.slf_attn.fc.weight"] = (d, width)
    shapes[f"{prefix}.slf_attn.fc.bias"] = (d,)
    shapes[f"{prefix}.pos_ffn.w_1.weight"] = (inner, d, 1)
    shapes[f"{prefix}.pos_ffn.w_1.bias"] = (inner,)
    shapes[f"{prefix}.pos_ffn.w_2.weight"] = (d, inner, 1)
    shapes[f"{prefix}.pos_ffn.w_2.bias"] = (d,)
    for sublayer in ("slf_attn", "pos_ffn"):
        shapes[f"{prefix}.{sublayer}.layer_norm.weight"] = (d,)
        shapes[f"{prefix}.{sublayer}.layer_norm.bias"] = (d,)
        if scale_offset:
            shapes[f"{prefix}.{sublayer}.scale.gammas"] = (d,)
            shapes[f"{prefix}.{sublayer}.scale.betas"] = (d,)
            for mlp in ("fc_gamma", "fc_beta"):
                for linear in (0, 2):
                    shapes[f"{prefix}.{sublayer}.scale.{mlp}.{linear}.weight"] = (d, d)
                    shapes[f"{prefix}.{sublayer}.scale.{mlp}.{linear}.bias"] = (d,)
    return shapes


def expected_shapes(dims: ReleaseDims) -> dict[str, tuple]:
    """Every key of the release's state_dict with these dims -> its shape."""
    d, dm = dims.d_model, dims.music_d_model
    shapes = {"music_encoder.src_emb.weight": (dm, MUSIC_DIM), "music_encoder.src_emb.bias": (dm,),
              "music_encoder.position_enc.weight": (MUSIC_POSITION_ROWS, dm)}
    for i in range(dims.music_n_layers):
        shapes.update(_layer_shapes(f"music_encoder.layer_stack.{i}", dm, dims.music_n_head, dims.music_d_k,
                                    dims.music_d_inner, False))
    shapes.update({"music_linear.weight": (d, dm), "music_linear.bias": (d,),
                   "src_emb.weight": (d, FRAME_DIM), "src_emb.bias": (d,), "position_enc.weight": (POSITION_ROWS, d),
                   "beat_position_enc.weight": (BEAT_ROWS, d), "padding_embedding.weight": (PADDING_ROWS, d)})
    for stack, count, scale_offset in (("beat_stack", dims.n_beat_layers, False),
                                       ("layer_stack", dims.num_generator_layers, True),
                                       ("style_stack", dims.n_style_layers, False)):
        for i in range(count):
            shapes.update(_layer_shapes(f"{stack}.{i}", d, dims.n_head, dims.d_k, dims.ffn_inner, scale_offset))
    for conv in ("convQ", "convK"):
        shapes[f"{conv}.0.weight"] = (d, FRAME_DIM, KERNELS[0])
        shapes[f"{conv}.2.weight"] = (d, d, KERNELS[1])
    for name, fan_in in (("W_hv", 2 * d), ("W_ha", 2 * d), ("W_v", d), ("W_a", d)):
        shapes[f"mag.{name}.weight"] = (d, fan_in)
        shapes[f"mag.{name}.bias"] = (d,)
    shapes.update({"mag.LayerNorm.weight": (d,), "mag.LayerNorm.bias": (d,),
                   "pose_decode.weight": (FRAME_DIM, d), "pose_decode.bias": (FRAME_DIM,)})
    return shapes


def unused_keys(dims: ReleaseDims) -> list[str]:
    """Keys with no path to any output of the release (its beat table and all but the last
    beat_stack layer, whose outputs it overwrites)."""
    return [key for key in expected_shapes(dims) if key == "beat_position_enc.weight"
            or re.match(rf"beat_stack\.({'|'.join(str(i) for i in range(dims.n_beat_layers - 1))})\.", key)]


def layer_counts(keys) -> dict[str, int]:
    """{stack: number of layers} as the keys show them (highest index + 1)."""
    counts = {}
    for key in keys:
        match = re.match(r"(music_encoder\.layer_stack|layer_stack|style_stack|beat_stack)\.(\d+)\.", key)
        if match:
            counts[match.group(1)] = max(counts.get(match.group(1), 0), int(match.group(2)) + 1)
    return counts


def check_layer_counts(dims: ReleaseDims, keys):
    """ReleaseLayoutError when the keys hold another number of layers than the dims say."""
    wanted = {"layer_stack": dims.num_generator_layers, "style_stack": dims.n_style_layers,
              "beat_stack": dims.n_beat_layers, "music_encoder.layer_stack": dims.music_n_layers}
    found = layer_counts(keys)
    differ = [f"{stack}: {found.get(stack, 0)} in the checkpoint, {count} in the dims"
              for stack, count in wanted.items() if found.get(stack, 0) != count]
    if differ:
        raise ReleaseLayoutError("layer counts differ (" + "; ".join(differ) + ")")


def check_frozen_table(key: str, table: np.ndarray, rows_needed: int):
    """ReleaseLayoutError unless a checkpoint's frozen sinusoid table is the one the model computes."""
    expected = sinusoidal_positions(len(table), table.shape[1], zero_first_row=True)
    if len(table) < rows_needed:
        raise ReleaseLayoutError(f"{key} has {plural(len(table), 'row')}, the model needs {rows_needed}")
    deviation = float(np.abs(table.astype(np.float64) - expected).max())
    if deviation > 1e-6:
        raise ReleaseLayoutError(f"{key} differs from the release's sinusoid table by up to {deviation:.3g}")


def _dense(state, key):
    return {"kernel": state[f"{key}.weight"].T, "bias": state[f"{key}.bias"]}


def _conv1(state, key):
    return {"kernel": state[f"{key}.weight"][:, :, 0].T, "bias": state[f"{key}.bias"]}


def _layer_norm(state, key):
    return {"scale": state[f"{key}.weight"], "bias": state[f"{key}.bias"]}


def _block(state, prefix, scale_offset):
    attention = f"{prefix}.slf_attn"
    block = {
        "attention": {
            "qkv": {"kernel": np.concatenate([state[f"{attention}.{n}.weight"].T for n in ("w_qs", "w_ks", "w_vs")], 1),
                    "bias": np.concatenate([state[f"{attention}.{n}.bias"] for n in ("w_qs", "w_ks", "w_vs")])},
            "out": _dense(state, f"{attention}.fc")},
        "ffn_in": _conv1(state, f"{prefix}.pos_ffn.w_1"),
        "ffn_out": _conv1(state, f"{prefix}.pos_ffn.w_2")}
    for sublayer, norm in (("slf_attn", "attention_norm"), ("pos_ffn", "ffn_norm")):
        layer_norm = _layer_norm(state, f"{prefix}.{sublayer}.layer_norm")
        if not scale_offset:
            block[norm] = layer_norm
            continue
        scale = f"{prefix}.{sublayer}.scale"
        block[norm] = {"norm": layer_norm, "gamma": state[f"{scale}.gammas"], "beta": state[f"{scale}.betas"],
                       "delta_gamma_hidden": _dense(state, f"{scale}.fc_gamma.0"),
                       "delta_gamma_out": _dense(state, f"{scale}.fc_gamma.2"),
                       "delta_beta_hidden": _dense(state, f"{scale}.fc_beta.0"),
                       "delta_beta_out": _dense(state, f"{scale}.fc_beta.2")}
    return block


def _conv_summary(state, name):
    return {"conv_0": {"kernel": state[f"{name}.0.weight"].transpose(2, 1, 0)},
            "conv_1": {"kernel": state[f"{name}.2.weight"].transpose(2, 1, 0)}}


def to_params(state: dict, dims: ReleaseDims) -> dict:
    """A complete state_dict of float32 arrays with `dims`' shapes -> the `released` preset's
    "params" collection (numpy arrays, C-contiguous)."""
    music = {"embed": _dense(state, "music_encoder.src_emb"), "project": _dense(state, "music_linear")}
    for i in range(dims.music_n_layers):
        music[f"block_{i}"] = _block(state, f"music_encoder.layer_stack.{i}", False)
    generator = {"beat_embedding": {"embedding": state["beat_position_enc.weight"]},
                 "padding_embedding": {"embedding": state["padding_embedding.weight"]},
                 "mag": {"history_gate": _dense(state, "mag.W_hv"), "history": _dense(state, "mag.W_v"),
                         "acoustic_gate": _dense(state, "mag.W_ha"), "acoustic": _dense(state, "mag.W_a"),
                         "norm": _layer_norm(state, "mag.LayerNorm")},
                 "head": _dense(state, "pose_decode")}
    for i in range(dims.n_beat_layers):
        generator[f"acoustic_{i}"] = _block(state, f"beat_stack.{i}", False)
    for i in range(dims.num_generator_layers):
        generator[f"block_{i}"] = _block(state, f"layer_stack.{i}", True)
    params = {"frame_embedding": _dense(state, "src_emb"), "music_encoder": music, "generator": generator,
              "motion_encoder": {f"block_{i}": _block(state, f"style_stack.{i}", False)
                                 for i in range(dims.n_style_layers)},
              "history_encoder": {"query_cnn": _conv_summary(state, "convQ"), "key_cnn": _conv_summary(state, "convK")}}
    return _contiguous(params)


def _contiguous(tree):
    if isinstance(tree, dict):
        return {k: _contiguous(v) for k, v in tree.items()}
    return np.ascontiguousarray(tree, dtype=np.float32)
