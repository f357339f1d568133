"""A minutes-on-a-CPU run of the tiny model, for tests and smoke checks: batch 4, 300 steps,
every step logged, validation and checkpoints every 50 steps. Same optimiser as `paper`.

    python -m rd_jax train --config tiny --data CACHE_DIR --workdir runs/tiny
"""
from rd_jax.model.config import get_config as get_model_config
from rd_jax.training.config import DataConfig, TrainConfig


def get_config() -> TrainConfig:
    return TrainConfig(
        model=get_model_config("tiny"),
        data=DataConfig(paired=False, history_frames=40, mirror=True,
                        validation_split="val", validation_batch_size=8),
        batch_size=4,
        steps=300,
        learning_rate=1e-4,
        lr_boundaries=(35_000, 60_000),
        lr_decay=0.1,
        grad_clip_norm=1.0,
        log_every=1,
        eval_every=50,
        checkpoint_every=50,
        keep_checkpoints=2,
    )
