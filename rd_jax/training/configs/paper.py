"""The paper's training run (SPEC §3): batch 128, 100k steps, Adam 1e-4 -> 1e-5 at 35k -> 1e-6 at
60k, global-norm clip 1.0, unpaired data, CLN fusion, long-history encoder on, the MAG with the
paper's scalar biases b_g, b_h (model preset `paper`); rolled out with the seed motion as the
motion style exemplar (the paper, Model Overview: "A fixed seed motion as the motion style exemplar
gives a style hint to the generator"), the rest of the rollout SPEC §4.

    python -m rd_jax train --config paper --data CACHE_DIR --workdir runs/paper

Ablations of Table 2, e.g.: --set data.paired=true, --set model.fusion=mt,
--set model.use_long_history=false.
"""
from rd_jax.model.config import get_config as get_model_config
from rd_jax.rollout_config import RolloutConfig
from rd_jax.training.config import DataConfig, TrainConfig


def get_config() -> TrainConfig:
    return TrainConfig(
        model=get_model_config("paper"),
        data=DataConfig(paired=False, history_frames=120, mirror=True,
                        validation_split="val", validation_batch_size=32),
        rollout=RolloutConfig(motion_exemplar="seed"),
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
