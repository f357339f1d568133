"""Training presets, `--set` overrides and the config comparison used on resume."""
import dataclasses
import importlib
import json

import pytest

from rd_jax.model.config import get_config as get_model_config
from rd_jax import workdir
from rd_jax.training import config as config_lib


def test_paper_preset_follows_spec_section_3():
    config = config_lib.get_preset("paper")
    assert config.model == get_model_config("paper")
    assert (config.batch_size, config.steps) == (128, 100_000)
    assert (config.learning_rate, config.lr_boundaries, config.lr_decay) == (1e-4, (35_000, 60_000), 0.1)
    assert config.grad_clip_norm == 1.0
    assert (config.data.paired, config.model.fusion, config.model.use_long_history) == (False, "cln", True)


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
    ("batch_size", "key=value"),
    ("model.fusion=concat", "fusion must be one of"),
    ("lr_boundaries=600,100", "increasing"),
    ("batch_size=0", "at least 1"),
    ("latent_root_weight=-1", "latent_root_weight must be at least 0"),
    ("rollout.latent_candidates=4", "needs model.latent_dim > 0"),
])
def test_bad_overrides_raise_a_clear_error(override, message):
    with pytest.raises(ValueError, match=message):
        config_lib.apply_overrides(config_lib.get_preset("tiny"), [override])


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
    changed = config_lib.apply_overrides(base, ["model.fusion=mt", "seed=3"])
    assert workdir.config_differences(base.to_dict(), changed.to_dict()) == [
        "model.fusion: 'cln' -> 'mt'", "seed: 0 -> 3"]


def test_rollout_defaults_may_change_on_resume():
    from rd_jax.workdir import config_differences

    base = config_lib.get_preset("tiny")
    changed = config_lib.apply_overrides(base, ["rollout.ground=true", "rollout.upright_deg=12"])
    assert config_differences(base.to_dict(), changed.to_dict()) == []
    strided = config_lib.apply_overrides(base, ["self_fed_steps=4", "self_fed_stride=2"]).to_dict()
    assert config_differences(base.to_dict(), strided) == ["self_fed_steps: 0 -> 4", "self_fed_stride: 1 -> 2"]


def test_fields_an_older_config_lacks_count_as_their_defaults():
    """A run saved before init_from, loss.triplet_eps and the release's model switches existed
    still matches the same run today; a field set away from its default still differs."""
    current = config_lib.get_preset("tiny").to_dict()
    older = json.loads(json.dumps(current))
    del older["init_from"], older["loss"]["triplet_eps"], older["model"]["shared_frame_embedding"]
    defaults = config_lib.field_defaults()
    assert workdir.config_differences(older, current, defaults=defaults) == []
    assert workdir.config_differences(current, older, defaults=defaults) == []
    assert workdir.config_differences(older, current) == [
        "init_from: None -> ''", "loss.triplet_eps: None -> 0.0", "model.shared_frame_embedding: None -> False"]
    changed = config_lib.apply_overrides(config_lib.get_preset("tiny"), ["loss.triplet_eps=1e-6", "init_from=x"])
    assert workdir.config_differences(older, changed.to_dict(), defaults=defaults) == [
        "init_from: '' -> 'x'", "loss.triplet_eps: 0.0 -> 1e-06"]


def test_the_synthdance_ablation_without_a_latent_builds_in_the_docstrings_order():
    preset = config_lib.get_preset("synthdance")
    assert preset.rollout.latent_candidates > 1 and preset.model.latent_dim > 0
    with pytest.raises(ValueError, match="set rollout.latent_candidates=1"):
        config_lib.apply_overrides(preset, ["model.latent_dim=0"])
    only_mt = config_lib.apply_overrides(preset, ["rollout.latent_candidates=1", "model.latent_dim=0", "model.fusion=mt"])
    assert (only_mt.model.fusion, only_mt.model.latent_dim, only_mt.rollout.latent_candidates) == ("mt", 0, 1)
