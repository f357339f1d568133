"""Training presets, the config groups, `--set` overrides, the ranges of every numeric setting,
and the config comparison used on resume."""
import dataclasses
import importlib
import inspect
import json
import pathlib
import re

import jax
import numpy as np
import pytest

from rd_jax import workdir
from rd_jax.errors import ConfigError, UserError
from rd_jax.model import config as model_config_lib
from rd_jax.model.config import Extensions, ModelConfig, ReleaseVariant, get_config as get_model_config
from rd_jax.model.losses import LossWeights
from rd_jax.rollout_config import RolloutConfig
from rd_jax.training import config as config_lib, state as state_lib, train

# The config.json of the bundled model before issue 27: the flat layout of before the config groups.
FLAT_BUNDLE_CONFIG = pathlib.Path(__file__).resolve().parent / "data" / "flat_bundle_config.json"


def test_paper_preset_follows_the_paper_and_spec():
    """Every number of the `paper` preset that the paper or SPEC states, each with its source.
    ("Paper" is /work/shared/paper/robust_dancer_paper.tex; SPEC is the project's SPEC.md.)"""
    config = config_lib.get_preset("paper")
    m, loss, objective = config.model, config.objective.loss, config.objective
    # SPEC §3 "Loss: MSE(rotations) + 0.2 · MSE(root) + 0.02 · MSE(contacts) + 0.1 · triplet(margin 3.0, L2)"
    assert (loss.rotation, loss.root, loss.contact, loss.triplet, loss.margin) == (1.0, 0.2, 0.02, 0.1, 3.0)
    assert loss.triplet_eps == 0.0  # SPEC §3 "L2" (torch's eps 1e-6 is the release's: `released` preset)
    assert loss.velocity == loss.speed == loss.excursion == loss.floor == 0.0  # not in the paper's loss (SPEC §3)
    # SPEC §3 "Optimiser: Adam, batch 128, 100k steps, lr 1e-4 → 1e-5 at 35k → 1e-6 at 60k (paper),
    # global-norm clip 1.0" (Adam itself: test_paper_optimiser_is_clipped_adam_on_the_papers_schedule)
    assert (config.batch_size, config.steps) == (128, 100_000)
    assert (config.learning_rate, config.lr_boundaries, config.lr_decay) == (1e-4, (35_000, 60_000), 0.1)
    assert config.grad_clip_norm == 1.0
    # SPEC §3: unpaired training (paired is the Table 2 ablation); motion beats, random windows
    assert config.data.paired is False and config.data.time_warp == 0.0
    # SPEC §3 "a random 47-frame window of d: input frames 0..39, targets 40..46"; SPEC §2 "Window:
    # w = 40 frames of history, n = 7 predicted frames"; paper Sec. 3.3 "future-n supervision"
    assert (m.window, m.predict, m.tokens) == (40, 7, 47)
    # SPEC §2 "Long-history encoder, m = 10, n = 7: ... Conv1d(221 → d, kernel 6) → ... Conv1d(d → d, kernel 5)"
    assert (m.key_window, m.history_conv_kernels) == (10, (6, 5))
    # SPEC §2 "All Transformers: d = 640, 10 heads (head dim 64), FFN 1920, dropout 0.1"
    assert (m.model_dim, m.num_heads, m.ffn_dim, m.dropout) == (640, 10, 1920, 0.1)
    assert (m.music_encoder_dim, m.music_encoder_heads, m.music_encoder_ffn_dim) == (640, 10, 1920)
    # SPEC §2 "norm = layer normalisation without affine, eps 1e-5"
    assert m.layer_norm_eps == 1e-5
    # SPEC §2 "MAG after generator layer 3 (of 12)"; paper Sec. 3.2 "after the third layer of Transformer"
    assert (m.generator_layers, m.mag_after_layer) == (12, 3)
    # SPEC §2 "with β = 0.1", "α = min(‖z‖₂ / (‖h‖₂ + 1e-6) · β, 1)"
    assert (m.mag_beta, m.mag_eps) == (0.1, 1e-6)
    # paper Sec. 3.2 "b_g, b_h are scalar biases" (tests/test_model_mag.py pins the sentence)
    assert m.mag_bias == "scalar"
    # SPEC §2 "Style encoders: motion E_X (3 layers) ..., music E_M (3 layers)"; "a time pooling"
    assert (m.motion_encoder_layers, m.music_encoder_layers, m.style_pooling) == (3, 3, "mean")
    # SPEC §2 "CLN: Δγ and Δβ each from a 2-layer MLP (ReLU) of H with hidden 1920"
    assert (m.fusion, m.cln_hidden_dim) == ("cln", 1920)
    # SPEC §3: CLN fusion and the long-history encoder (the other two rows of Table 2 are ablations)
    assert m.use_long_history is True
    # SPEC §2 "The prediction is a residual on top of the padded last frame"
    assert m.residual_on_last_frame is True
    # SPEC §2 / §2b: none of the release's variants (its beat embedding bug included), none of ours
    assert m.release == ReleaseVariant() and m.release.use_beat_embedding is True
    assert m.extensions == Extensions() and m.extensions.latent_dim == 0
    # SPEC §3: teacher-forced reconstruction on clean inputs (the self-fed and noise options are ours)
    assert (objective.self_fed_steps, objective.input_noise, objective.height_noise) == (0, 0.0, 0.0)
    assert objective.teacher_forced_weight == 0.0 and objective.anchor_self_fed_root is False
    # SPEC §1.2 / §1.4: standardised inputs are an option; the paper (and the release) used raw values
    assert (config.data.normalize_motion, config.data.normalize_music) == (False, False)
    # SPEC §4 / paper Sec. 3.3 "we identify the onsets of input music as the beat context"; no corrections;
    # the seed as the motion exemplar (test_paper_preset_takes_the_seed_as_its_motion_style_exemplar)
    assert config.rollout == RolloutConfig(motion_exemplar="seed") and config.rollout.beat_source == "onset"
    # SPEC §4 "Keep the first of the 7 predicted frames (stride 1)"
    from rd_jax.generation import rollout
    assert inspect.signature(rollout.rollout).parameters["stride"].default == 1


PAPER_EXEMPLAR_SENTENCES = (
    "A fixed seed motion as the motion style exemplar gives a style hint to the generator.",  # Model Overview
    "directly use the input music and fixed seed motion as the style exemplars.",  # Unpaired Learning Scheme
)


def test_paper_preset_takes_the_seed_as_its_motion_style_exemplar():
    """The paper (Methodology), Model Overview, on inference: "A fixed seed motion as the motion
    style exemplar gives a style hint to the generator." and Unpaired Learning Scheme: "when
    inference, we identify the onsets of input music as the beat context [...] and directly use
    the input music and fixed seed motion as the style exemplars." So the `paper` preset rolls
    out with motion_exemplar="seed" (SPEC §4), and `released` too (the release does the same);
    the `synthdance` preset, the bundled model it trained and every config stored before the
    setting existed (no motion_exemplar field) keep a window of another training dance of the
    style ("style_dance"), what generation did for them before."""
    paper = pathlib.Path(__file__).resolve().parents[2] / "shared" / "paper" / "robust_dancer_paper.tex"
    if paper.exists():  # the sentences quoted above are the paper's own
        text = " ".join(paper.read_text().split())
        assert all(sentence in text for sentence in PAPER_EXEMPLAR_SENTENCES)
    from rd_jax.rollout_config import MOTION_EXEMPLARS
    assert MOTION_EXEMPLARS == ("style_dance", "seed")
    assert config_lib.get_preset("paper").rollout.motion_exemplar == "seed"
    assert config_lib.get_preset("released").rollout.motion_exemplar == "seed"
    assert config_lib.get_preset("synthdance").rollout.motion_exemplar == "style_dance"
    assert config_lib.get_preset("tiny").rollout.motion_exemplar == RolloutConfig().motion_exemplar == "style_dance"
    stored = json.loads(FLAT_BUNDLE_CONFIG.read_text())
    assert "motion_exemplar" not in stored["rollout"]
    assert config_lib.TrainConfig.from_dict(stored).rollout.motion_exemplar == "style_dance"
    # the setting round-trips through a stored config and --set, and only its choices are taken
    paper_dict = config_lib.get_preset("paper").to_dict()
    assert paper_dict["rollout"]["motion_exemplar"] == "seed"
    assert config_lib.TrainConfig.from_dict(json.loads(json.dumps(paper_dict))).rollout.motion_exemplar == "seed"
    assert config_lib.apply_overrides(config_lib.get_preset("paper"), ["rollout.motion_exemplar=style_dance"]
                                      ).rollout.motion_exemplar == "style_dance"
    with pytest.raises(ValueError, match=r"motion_exemplar must be one of \('style_dance', 'seed'\), got 'middle'"):
        RolloutConfig(motion_exemplar="middle")


def numpy_clipped_adam(grads, lr_at, clip=1.0, b1=0.9, b2=0.999, eps=1e-8):
    """Parameter updates of global-norm clipping then Adam (Kingma & Ba, with bias correction)."""
    m = v = np.zeros_like(grads[0])
    updates = []
    for t, g in enumerate(grads, start=1):
        g = g * min(1.0, clip / np.linalg.norm(g))
        m, v = b1 * m + (1 - b1) * g, b2 * v + (1 - b2) * g * g
        updates.append(-lr_at(t - 1) * (m / (1 - b1 ** t)) / (np.sqrt(v / (1 - b2 ** t)) + eps))
    return updates


def test_paper_optimiser_is_clipped_adam_on_the_papers_schedule():
    """SPEC §3: "Adam, ... lr 1e-4 → 1e-5 at 35k → 1e-6 at 60k (paper), global-norm clip 1.0"."""
    config = config_lib.get_preset("paper")
    schedule = state_lib.learning_rate_schedule(config)
    for step, rate in [(0, 1e-4), (34_999, 1e-4), (35_000, 1e-5), (59_999, 1e-5), (60_000, 1e-6), (99_999, 1e-6)]:
        assert float(schedule(step)) == pytest.approx(rate, rel=1e-6), step
    grads = [np.array([3.0, 4.0, 0.0]), np.array([0.1, -0.2, 0.3]), np.array([-6.0, 0.0, 8.0])]
    optimizer = state_lib.make_optimizer(config)
    state = optimizer.init({"w": np.zeros(3, np.float32)})
    for grad, expected in zip(grads, numpy_clipped_adam(grads, lambda t: 1e-4)):
        update, state = optimizer.update({"w": grad.astype(np.float32)}, state)
        np.testing.assert_allclose(update["w"], expected, rtol=1e-4, atol=1e-12)


def test_tiny_preset_uses_the_tiny_model_and_keeps_absolute_boundaries():
    config = config_lib.get_preset("tiny")
    assert config.model == get_model_config("tiny")
    assert config.batch_size <= 8 and config.steps <= 500
    assert config.lr_boundaries == (35_000, 60_000)


@pytest.mark.parametrize("name", ["paper", "tiny"])
def test_each_preset_docstring_holds_its_command(name):
    assert name in config_lib.preset_names()
    doc = importlib.import_module(f"rd_jax.training.configs.{name}").__doc__
    assert f"python -m rd_jax train --config {name} --data " in doc


def test_unknown_preset_names_the_choices():
    with pytest.raises(ValueError, match="paper.*tiny"):
        config_lib.get_preset("huge")


# --- the groups ---------------------------------------------------------------------------------

RELEASE_SWITCHES = ["head_dim", "music_encoder_head_dim", "zero_first_position", "precise_layer_norm",
                    "shared_frame_embedding", "cln_affine_norm", "use_beat_embedding", "beat_table_rows",
                    "padding_table_rows", "mag_variant", "acoustic_layers", "history_query", "history_rows",
                    "orthonormalize_feedback"]
EXTENSIONS = ["latent_dim", "root_xz_relative", "velocity_input", "heading_frame", "absolute_outputs", "mean_pull",
              "torso_pull", "motion_mean", "motion_std", "music_mean", "music_std"]
OBJECTIVE = ["loss", "input_noise", "height_noise", "self_fed_steps", "self_fed_stride", "teacher_forced_weight",
             "anchor_self_fed_root", "latent_samples", "latent_root_weight", "free_self_fed_step", "tilt_noise_deg", "joint_turn_noise_deg"]


def test_configs_hold_the_release_variant_the_extensions_and_the_objective_as_groups():
    assert [f.name for f in dataclasses.fields(ReleaseVariant)] == RELEASE_SWITCHES
    assert [f.name for f in dataclasses.fields(Extensions)] == EXTENSIONS
    assert [f.name for f in dataclasses.fields(config_lib.ObjectiveConfig)] == OBJECTIVE
    top = {f.name for f in dataclasses.fields(ModelConfig)}
    assert {"release", "extensions"} <= top and not top & set(RELEASE_SWITCHES + EXTENSIONS)
    assert not {f.name for f in dataclasses.fields(config_lib.TrainConfig)} & set(OBJECTIVE)
    released = get_model_config("released")
    assert released.release == model_config_lib.RELEASED and released.release.mag_variant == "two_branch"
    assert get_model_config("paper").release == ReleaseVariant()
    # a grouped field reads by its own name too, and replace / get_config take it so
    assert released.head_dim == released.release.head_dim == 64
    tiny = get_model_config("tiny", latent_dim=8, head_dim=16)
    assert (tiny.extensions.latent_dim, tiny.release.head_dim) == (8, 16)
    assert tiny == get_model_config("tiny", extensions=Extensions(latent_dim=8), release=dict(head_dim=16))
    assert tiny.replace(latent_dim=0) == get_model_config("tiny", head_dim=16)


def flat_layout(d: dict) -> dict:
    """A to_dict() tree in the layout of before the groups: the model's release / extensions
    fields and the objective's fields (`loss` included) at their parent's top level."""
    d = json.loads(json.dumps(d))
    model = d["model"]
    model.update(model.pop("release"))
    model.update(model.pop("extensions"))
    d.update(d.pop("objective"))
    return d


@pytest.mark.parametrize("preset", ["paper", "tiny", "released", "synthdance"])
def test_a_config_stored_in_the_flat_layout_loads_into_the_groups(preset):
    config = config_lib.get_preset(preset)
    flat = flat_layout(config.to_dict())
    assert "self_fed_steps" in flat and "loss" in flat and "latent_dim" in flat["model"]
    assert config_lib.TrainConfig.from_dict(flat) == config
    assert ModelConfig.from_dict(flat["model"]) == config.model
    # and compares equal to today's layout, so an old run resumes and loads
    assert workdir.config_differences(config_lib.grouped_dict(flat), config.to_dict()) == []
    assert config_lib.grouped_dict(config.to_dict()) == config.to_dict()


def test_the_earlier_bundled_models_flat_config_loads_with_vector_mag_biases():
    stored = json.loads(FLAT_BUNDLE_CONFIG.read_text())
    assert "objective" not in stored and "release" not in stored["model"] and "mag_bias" not in stored["model"]
    config = config_lib.TrainConfig.from_dict(stored)
    assert config.model.mag_bias == "vector"  # what it was trained with: a (d,) history_bias
    assert (config.objective.self_fed_steps, config.objective.loss.root) == (stored["self_fed_steps"], 2.0)
    assert config.model.extensions.latent_dim == stored["model"]["latent_dim"] == 16
    assert len(config.model.extensions.motion_mean) == 221


def test_a_field_given_both_flat_and_in_its_group_is_refused():
    flat = flat_layout(config_lib.get_preset("tiny").to_dict())
    with pytest.raises(ConfigError, match="self_fed_steps.*both"):
        config_lib.TrainConfig.from_dict({**flat, "objective": {"self_fed_steps": 2}})
    with pytest.raises(ValueError, match="unknown model extensions config fields"):
        ModelConfig.from_dict({**flat["model"], "extensions": {"latent": 3}})


@pytest.mark.parametrize("grouped, flat", [
    ("objective.self_fed_steps=4", "self_fed_steps=4"),
    ("objective.loss.root=2", "loss.root=2"),
    ("model.extensions.latent_dim=8", "model.latent_dim=8"),
    ("model.extensions.velocity_input=true", "model.velocity_input=true"),
    ("model.release.head_dim=16", "model.head_dim=16"),
    ("model.release.use_beat_embedding=false", "model.use_beat_embedding=false"),
])
def test_set_takes_the_dotted_group_name_and_the_old_flat_name(grouped, flat):
    tiny = config_lib.get_preset("tiny")
    by_group, by_flat = (config_lib.apply_overrides(tiny, [item]) for item in (grouped, flat))
    assert by_group == by_flat != tiny
    path, value = grouped.split("=")
    node = by_group
    for name in path.split("."):
        node = getattr(node, name)
    assert str(node).lower() == value.lower() or node == float(value)


def test_overrides_cover_the_ablation_switches_with_typed_values():
    config = config_lib.apply_overrides(config_lib.get_preset("paper"), [
        "model.fusion=mt", "data.paired=true", "model.use_long_history=false", "batch_size=8",
        "learning_rate=3e-4", "lr_boundaries=100,200,300", "model.dropout=0"])
    assert config.model.fusion == "mt" and config.data.paired is True
    assert config.model.use_long_history is False and config.batch_size == 8
    assert config.learning_rate == 3e-4 and config.lr_boundaries == (100, 200, 300)
    assert config.model.dropout == 0.0 and isinstance(config.model.dropout, float)
    # Everything not named keeps the preset's value.
    assert config.model.model_dim == 640 and config.steps == 100_000


@pytest.mark.parametrize("override, message", [
    ("model.fussion=mt", "no config field 'fussion'"),
    ("data.paired=maybe", "expected true or false"),
    ("batch_size=2.5", "expected an integer"),
    ("steps=many", "expected a number"),
    ("model=tiny", "group of fields"),
    ("objective=x", "group of fields"),
    ("model.release=x", "group of fields"),
    ("batch_size", "key=value"),
    ("model.fusion=concat", "fusion must be one of"),
    ("model.release.mag_variant=both", "mag_variant must be one of"),
    ("model.mag_bias=matrix", "mag_bias must be one of"),
    ("rollout.motion_exemplar=middle", "motion_exemplar must be one of"),
    ("lr_boundaries=600,100", "increasing"),
    ("rollout.latent_candidates=4", "needs model.latent_dim > 0"),
    ("rollout.latent_scale=2", "needs a model with a latent"),
    ("anchor_self_fed_root=true", "needs self_fed_steps"),
])
def test_bad_overrides_raise_a_clear_error(override, message):
    with pytest.raises(ValueError, match=message):
        config_lib.apply_overrides(config_lib.get_preset("tiny"), [override])


# --- ranges ------------------------------------------------------------------------------------

# (override, the literal message with the range it states) for every numeric setting of TrainConfig, DataConfig,
# ObjectiveConfig, LossWeights and ModelConfig with its groups: a value just outside the range.
OUT_OF_RANGE = [
    ("learning_rate=-1", "learning_rate must be in (0, inf), got -1.0"),
    ("learning_rate=0", "learning_rate must be in (0, inf)"),
    ("learning_rate=Infinity", "learning_rate must be in (0, inf), got inf"),
    ("learning_rate=NaN", "learning_rate must be in (0, inf), got nan"),
    ("lr_decay=0", "lr_decay must be in (0, 1]"),
    ("lr_decay=2", "lr_decay must be in (0, 1], got 2.0"),
    ("grad_clip_norm=0", "grad_clip_norm must be in (0, inf)"),
    ("lr_boundaries=-5,100", "lr_boundaries must be steps >= 0"),
    ("batch_size=0", "batch_size must be in [1, inf), got 0"),
    ("steps=0", "steps must be in [1, inf)"),
    ("seed=-1", "seed must be in [0, inf)"),
    ("log_every=0", "log_every must be in [1, inf)"),
    ("eval_every=0", "eval_every must be in [1, inf)"),
    ("checkpoint_every=-2", "checkpoint_every must be in [1, inf)"),
    ("keep_checkpoints=0", "keep_checkpoints must be in [1, inf)"),
    ("data.history_frames=0", "history_frames must be in [1, inf)"),
    ("data.history_frames=16", "history_frames must be at least 17"),
    ("data.validation_batch_size=0", "validation_batch_size must be in [1, inf)"),
    ("data.time_warp=-0.1", "time_warp must be in [0, 1)"),
    ("data.time_warp=1", "time_warp must be in [0, 1)"),
    ("input_noise=-0.1", "input_noise must be in [0, inf)"),
    ("height_noise=-1", "height_noise must be in [0, inf)"),
    ("self_fed_steps=-1", "self_fed_steps must be in [0, inf)"),
    ("self_fed_stride=0", "self_fed_stride must be in [1, inf)"),
    ("objective.self_fed_stride=8", "self_fed_stride must be in 1..7"),
    ("teacher_forced_weight=-1", "teacher_forced_weight must be >= 0"),
    ("latent_samples=0", "latent_samples must be in [1, inf)"),
    ("latent_root_weight=-1", "latent_root_weight must be in [0, inf)"),
    ("objective.tilt_noise_deg=-1", "tilt_noise_deg must be in [0, 90]"),
    ("objective.joint_turn_noise_deg=91", "joint_turn_noise_deg must be in [0, 90]"),
    ("loss.rotation=-1", "rotation must be in [0, inf)"),
    ("loss.root=-0.2", "root must be in [0, inf)"),
    ("loss.contact=-1", "contact must be in [0, inf)"),
    ("loss.triplet=-1", "triplet must be in [0, inf)"),
    ("loss.margin=-3", "margin must be in [0, inf)"),
    ("loss.triplet_eps=-1e-6", "triplet_eps must be in [0, inf)"),
    ("loss.velocity=-1", "velocity must be in [0, inf)"),
    ("loss.speed=NaN", "speed must be in [0, inf), got nan"),
    ("loss.excursion=-2", "excursion must be in [0, inf), got -2"),
    ("loss.floor=-1", "floor must be in [0, inf), got -1"),
    ("model.window=0", "window must be in [1, inf)"),
    ("model.window=9", "invalid layout: window=9 predict=7 key_window=10"),
    ("model.predict=0", "predict must be in [1, inf)"),
    ("model.key_window=0", "key_window must be in [1, inf), got 0"),
    ("model.beat_cap=-1", "beat_cap must be in [0, inf)"),
    ("model.frame_dim=0", "frame_dim must be in [1, inf)"),
    ("model.music_dim=0", "music_dim must be in [1, inf)"),
    ("model.model_dim=0", "model_dim must be in [1, inf)"),
    ("model.num_heads=0", "num_heads must be in [1, inf)"),
    ("model.ffn_dim=0", "ffn_dim must be in [1, inf)"),
    ("model.generator_layers=0", "generator_layers must be in [1, inf)"),
    ("model.motion_encoder_layers=-1", "motion_encoder_layers must be in [0, inf)"),
    ("model.music_encoder_dim=0", "music_encoder_dim must be in [1, inf)"),
    ("model.music_encoder_heads=0", "music_encoder_heads must be in [1, inf)"),
    ("model.music_encoder_ffn_dim=0", "music_encoder_ffn_dim must be in [1, inf)"),
    ("model.music_encoder_layers=-1", "music_encoder_layers must be in [0, inf)"),
    ("model.dropout=-0.1", "dropout must be in [0, 1)"),
    ("model.dropout=1", "dropout must be in [0, 1), got 1.0"),
    ("model.layer_norm_eps=0", "layer_norm_eps must be in (0, inf)"),
    ("model.cln_hidden_dim=0", "cln_hidden_dim must be in [1, inf)"),
    ("model.history_conv_kernels=6,0", "history_conv_kernels must be one or more kernel sizes of at least 1"),
    ("model.mag_after_layer=0", "mag_after_layer=0 outside 1..4"),
    ("model.mag_after_layer=5", "mag_after_layer=5 outside 1..4"),
    ("model.mag_beta=-0.1", "mag_beta must be in [0, inf)"),
    ("model.mag_eps=0", "mag_eps must be in (0, inf)"),
    ("model.head_dim=-1", "head_dim must be in [0, inf)"),
    ("model.release.music_encoder_head_dim=-8", "music_encoder_head_dim must be in [0, inf)"),
    ("model.release.beat_table_rows=-1", "beat_table_rows must be in [0, inf)"),
    ("model.release.beat_table_rows=5", "beat_table_rows=5 cannot hold beat_cap=40"),
    ("model.release.padding_table_rows=1", "padding_table_rows must be at least 2"),
    ("model.release.acoustic_layers=-1", "acoustic_layers must be in [0, inf)"),
    ("model.extensions.latent_dim=-1", "latent_dim must be in [0, inf)"),
    ("model.extensions.mean_pull=1.5", "mean_pull must be in (0, 1]"),
    ("model.extensions.torso_pull=-0.1", "torso_pull must be in [0, 1]"),
]


@pytest.mark.parametrize("override, message", OUT_OF_RANGE, ids=[case[0] for case in OUT_OF_RANGE])
def test_a_setting_out_of_its_range_is_refused_with_the_range(override, message):
    with pytest.raises(ConfigError, match=re.escape(message)) as raised:
        config_lib.apply_overrides(config_lib.get_preset("tiny"), [override])
    assert isinstance(raised.value, UserError) and isinstance(raised.value, ValueError)
    # and the same value at the bound that the range admits (where there is one) is taken
    edges = {"learning_rate=-1": "learning_rate=1e-9", "lr_decay=2": "lr_decay=1", "batch_size=0": "batch_size=1",
             "seed=-1": "seed=0", "self_fed_steps=-1": "self_fed_steps=0", "model.dropout=1": "model.dropout=0",
             "data.history_frames=16": "data.history_frames=17", "model.mag_after_layer=5": "model.mag_after_layer=4",
             "model.release.beat_table_rows=5": "model.release.beat_table_rows=41", "loss.margin=-3": "loss.margin=0",
             "data.time_warp=1": "data.time_warp=0.99", "objective.self_fed_stride=8": "objective.self_fed_stride=1"}
    if override in edges:
        config_lib.apply_overrides(config_lib.get_preset("tiny"), [edges[override]])


def test_train_refuses_a_negative_learning_rate_in_one_line():
    """`train --set learning_rate=-1` trained before (validation loss 0.019 -> 5405 in a step)."""
    with pytest.raises(UserError, match=r"learning_rate must be in \(0, inf\), got -1.0"):
        train.build_config("tiny", ["learning_rate=-1"])


def test_every_numeric_setting_has_a_range_case():
    """The table above covers every int / float field of the training and model configs."""
    covered = {case[0].split("=")[0].split(".")[-1] for case in OUT_OF_RANGE}
    numeric = set()
    for cls in (config_lib.TrainConfig, config_lib.DataConfig, config_lib.ObjectiveConfig, LossWeights,
                ModelConfig, ReleaseVariant, Extensions):
        defaults = cls(model=ModelConfig()) if cls is config_lib.TrainConfig else cls()
        for field in dataclasses.fields(cls):
            value = getattr(defaults, field.name)
            if isinstance(value, (int, float)) and not isinstance(value, bool) or field.name in (
                    "lr_boundaries", "history_conv_kernels"):
                numeric.add(field.name)
    assert numeric - covered == set()


# --- a batch larger than the data ----------------------------------------------------------------

def non_overlapping_windows(dataset, length=47):
    """Windows of `length` frames that fit side by side in the usable train dances."""
    frames = [len(record.frames) for record in dataset.split("train")]
    return sum(n // length for n in frames if n >= length)


@pytest.mark.parametrize("excess", [None, 0, 1, 1000])
def test_a_batch_larger_than_the_training_data_is_said(aist_cache, excess, recwarn):
    from rd_jax.data.cache import load_cache

    dataset = load_cache(aist_cache)
    windows = non_overlapping_windows(dataset)
    batch_size = 4 if excess is None else windows + excess
    config = train.build_config("tiny", [f"batch_size={batch_size}"])
    train.make_sampler(dataset, config)
    said = [str(w.message) for w in recwarn if "larger than the data" in str(w.message)]
    if excess is None or excess == 0:
        assert said == []
    else:
        assert len(said) == 1
        assert f"batch_size={batch_size}" in said[0] and f"{windows} non-overlapping windows of 47 frames" in said[0]
        assert "usable dance" in said[0]


# --- round trips and comparisons -----------------------------------------------------------------

def test_config_round_trips_through_json():
    config = config_lib.apply_overrides(config_lib.get_preset("tiny"), ["model.fusion=mt", "data.paired=true"])
    restored = config_lib.TrainConfig.from_dict(json.loads(json.dumps(config.to_dict())))
    assert restored == config
    with pytest.raises(ValueError, match="unknown training config fields"):
        config_lib.TrainConfig.from_dict({**config.to_dict(), "epochs": 3})


def test_config_differences_ignore_length_and_cadence_and_name_nested_fields():
    base = config_lib.get_preset("tiny")
    longer = dataclasses.replace(base, steps=base.steps * 10, log_every=7, eval_every=9, checkpoint_every=3,
                                 keep_checkpoints=5)
    assert workdir.config_differences(base.to_dict(), longer.to_dict()) == []
    changed = config_lib.apply_overrides(base, ["model.fusion=mt", "seed=3", "model.head_dim=16"])
    assert workdir.config_differences(base.to_dict(), changed.to_dict()) == [
        "model.fusion: 'cln' -> 'mt'", "model.release.head_dim: 0 -> 16", "seed: 0 -> 3"]


def test_rollout_defaults_may_change_on_resume():
    from rd_jax.workdir import config_differences

    base = config_lib.get_preset("tiny")
    changed = config_lib.apply_overrides(base, ["rollout.ground=true", "rollout.upright_deg=12"])
    assert config_differences(base.to_dict(), changed.to_dict()) == []
    strided = config_lib.apply_overrides(base, ["self_fed_steps=4", "self_fed_stride=2"]).to_dict()
    assert config_differences(base.to_dict(), strided) == ["objective.self_fed_steps: 0 -> 4",
                                                          "objective.self_fed_stride: 1 -> 2"]


def test_fields_an_older_config_lacks_count_as_their_defaults():
    """A run saved before init_from, loss.triplet_eps, the release's model switches and the MAG
    bias switch existed, in the flat layout, still matches the same run today; a field set away
    from its default still differs."""
    current = config_lib.get_preset("tiny").to_dict()
    older = flat_layout(current)
    del older["init_from"], older["loss"]["triplet_eps"], older["model"]["shared_frame_embedding"]
    del older["model"]["mag_bias"]
    older = config_lib.grouped_dict(older)
    defaults = config_lib.field_defaults()
    assert workdir.config_differences(older, current, defaults=defaults) == []
    assert workdir.config_differences(current, older, defaults=defaults) == []
    assert workdir.config_differences(older, current) == [
        "init_from: None -> ''", "model.mag_bias: None -> 'vector'", "model.release.shared_frame_embedding: None -> False",
        "objective.loss.triplet_eps: None -> 0.0"]
    changed = config_lib.apply_overrides(config_lib.get_preset("tiny"), ["loss.triplet_eps=1e-6", "init_from=x",
                                                                         "model.mag_bias=scalar"])
    assert workdir.config_differences(older, changed.to_dict(), defaults=defaults) == [
        "init_from: '' -> 'x'", "model.mag_bias: 'vector' -> 'scalar'", "objective.loss.triplet_eps: 0.0 -> 1e-06"]


def test_the_synthdance_ablation_without_a_latent_builds_in_the_docstrings_order():
    preset = config_lib.get_preset("synthdance")
    assert preset.rollout.latent_candidates == 1 and preset.model.extensions.latent_dim > 0  # no guidance by default
    guided = config_lib.apply_overrides(preset, ["rollout.latent_candidates=16"])
    with pytest.raises(ValueError, match="set rollout.latent_candidates=1"):
        config_lib.apply_overrides(guided, ["model.latent_dim=0"])
    assert preset.rollout.latent_scale > 1  # the bundle's draws are widened: a latent-free model must say 1
    with pytest.raises(ValueError, match="set rollout.latent_scale=1"):
        config_lib.apply_overrides(preset, ["model.latent_dim=0"])
    assert config_lib.apply_overrides(preset, ["rollout.latent_scale=1", "model.latent_dim=0"]
                                      ).model.extensions.latent_dim == 0
    only_mt = config_lib.apply_overrides(preset, ["rollout.latent_candidates=1", "rollout.latent_scale=1",
                                                  "model.latent_dim=0", "model.fusion=mt"])
    assert (only_mt.model.fusion, only_mt.model.extensions.latent_dim, only_mt.rollout.latent_candidates,
            only_mt.rollout.latent_scale) == ("mt", 0, 1, 1.0)


def test_the_objective_reaches_the_loss_whole():
    """train.config_loss_fn passes config.objective, not field by field: a loss function built
    from a config equals one built from its objective (same values on the same inputs)."""
    config = config_lib.apply_overrides(config_lib.get_preset("tiny"), [
        "model.mag_after_layer=1", "model.generator_layers=1", "loss.root=3", "loss.velocity=2"])
    from rd_jax.model.robust_dancer import RobustDancer
    from rd_jax.training import objective

    model = RobustDancer(config.model)
    batch = objective.example_batch(config.model, 24, batch_size=2)
    rng = np.random.default_rng(0)
    for name, value in batch.items():
        if value.dtype == np.float32:
            batch[name] = rng.normal(size=value.shape).astype(np.float32)
    from rd_jax.model.robust_dancer import init_params
    params = init_params(model, jax.random.key(0), 24)
    from_config = train.config_loss_fn(model, config)(params, batch, jax.random.key(1), True)
    from_objective = objective.make_loss_fn(model, config.objective)(params, batch, jax.random.key(1), True)
    plain = objective.make_loss_fn(model)(params, batch, jax.random.key(1), True)
    assert float(from_config[0]) == float(from_objective[0]) != float(plain[0])


def test_a_workdir_of_the_flat_layout_loads_resumes_and_mixes_with_todays(tmp_path):
    """A run written before the config groups (config.json and checkpoint configs flat) loads
    for inference and passes the resume check; resumed by this version its config.json is in
    today's layout while the old checkpoint stays flat, and it still loads."""
    from rd_jax.errors import CheckpointError
    from rd_jax.model.robust_dancer import RobustDancer, init_params

    config = config_lib.apply_overrides(config_lib.get_preset("tiny"), [
        "model.mag_after_layer=1", "model.generator_layers=1", "self_fed_steps=2", "loss.root=2"])
    params = init_params(RobustDancer(config.model), jax.random.key(0), 17)
    flat = flat_layout(config.to_dict())
    run = tmp_path / "old_run"
    workdir.save_model(run, params, flat, step=3)
    (run / workdir.CONFIG_FILE).write_text(json.dumps(flat))
    load = lambda: workdir.load_checkpoint_for_inference(run, "latest", config_defaults=config_lib.field_defaults(),
                                                          normalize=config_lib.grouped_dict)
    loaded = load()
    assert loaded.model_config == config.model and loaded.config == config.to_dict() and loaded.step == 3
    train.check_workdir_config(run, config.to_dict())  # the same run: resumes
    with pytest.raises(CheckpointError, match="objective.self_fed_steps: 2 -> 4"):
        train.check_workdir_config(run, config_lib.apply_overrides(config, ["self_fed_steps=4"]).to_dict())
    (run / workdir.CONFIG_FILE).write_text(json.dumps(config.to_dict()))  # resumed by this version
    assert load().config == config.to_dict()
    with pytest.raises(CheckpointError, match="does not match"):  # what the normalisation is for
        workdir.load_checkpoint_for_inference(run, "latest", config_defaults=config_lib.field_defaults())
