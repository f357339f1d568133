"""The authors' released model (SPEC §2b) with the paper's optimiser (SPEC §3), for training it
from scratch or fine-tuning their checkpoint after `python -m rd_jax import-release`:

    python -m rd_jax train --config released --data CACHE_DIR --workdir runs/finetune \\
        --init-from IMPORTED_WORKDIR --set learning_rate=1e-5

The data follow the release where it differs from `paper`: a 40-frame long-history segment
(24 keys) and torch's triplet distance (eps 1e-6 added to each difference). The model's
dimensions are the release's defaults; an imported workdir records its own, and --init-from
needs the same ones (`--set model.model_dim=...` and so on, as its config.json says).
"""
from rd_jax.model.config import get_config as get_model_config
from rd_jax.model.losses import LossWeights
from rd_jax.training.config import DataConfig, TrainConfig


def get_config() -> TrainConfig:
    return TrainConfig(
        model=get_model_config("released"),
        data=DataConfig(paired=False, history_frames=40, mirror=True,
                        validation_split="val", validation_batch_size=32),
        loss=LossWeights(triplet_eps=1e-6),
        batch_size=128,
        steps=100_000,
        learning_rate=1e-4,
        lr_boundaries=(35_000, 60_000),
        lr_decay=0.1,
        grad_clip_norm=1.0,
        log_every=50,
        eval_every=1000,
        checkpoint_every=1000,
        keep_checkpoints=3,
    )
