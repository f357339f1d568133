"""The authors' released model (SPEC §2b) with the paper's optimiser (SPEC §3), for training it
from scratch or fine-tuning their checkpoint after `python -m rd_jax import-release`:

    python -m rd_jax train --config released --data CACHE_DIR --workdir runs/finetune \\
        --init-from IMPORTED_WORKDIR --set learning_rate=1e-5

The data follow the release where it differs from `paper`: a 40-frame long-history segment
(24 keys) and torch's triplet distance (eps 1e-6 added to each difference). The model's
dimensions are the release's defaults; an imported workdir records its own, and --init-from
needs the same ones (`--set model.model_dim=...` and so on, as its config.json says).
The rollout is the paper's, the seed motion its own motion style exemplar, as the release's
inference does too.
"""
import dataclasses

from rd_jax.model.config import get_config as get_model_config
from rd_jax.model.losses import LossWeights
from rd_jax.training.config import ObjectiveConfig, TrainConfig
from rd_jax.training.configs import paper


def get_config() -> TrainConfig:
    base = paper.get_config()  # batch, steps, optimiser, cadence: the paper's
    return dataclasses.replace(
        base,
        model=get_model_config("released"),
        data=dataclasses.replace(base.data, history_frames=40),
        objective=ObjectiveConfig(loss=LossWeights(triplet_eps=1e-6)),
    )
