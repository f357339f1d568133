"""The SynthDance experiments on CPU (experiments/synthdance/): the `tiny` model (0.62 M
parameters, a checkpoint of about 2.5 MB without optimiser state) and a short run at batch 16,
so the four models of Tables 1 and 2 train in about half an hour on 2 shared CPU cores. Adam
with the paper's clipping and a higher learning rate than the paper's, 5e-4, dropped tenfold
at step 1200 of 2500.

    python -m rd_jax train --config synthdance --data CACHE_DIR --workdir runs/synthdance/unpaired

Ablations as for `paper`: --set data.paired=true, --set model.fusion=mt,
--set model.use_long_history=false.
"""
from rd_jax.model.config import get_config as get_model_config
from rd_jax.training.config import DataConfig, TrainConfig


def get_config() -> TrainConfig:
    return TrainConfig(
        model=get_model_config("tiny", cln_hidden_dim=64),
        data=DataConfig(paired=False, history_frames=120, mirror=True,
                        validation_split="val", validation_batch_size=32),
        batch_size=16,
        steps=2500,
        learning_rate=5e-4,
        lr_boundaries=(1200,),
        lr_decay=0.1,
        grad_clip_norm=1.0,
        log_every=25,
        eval_every=300,
        checkpoint_every=300,
        keep_checkpoints=2,
    )
