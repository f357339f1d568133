"""The Robust Dancer model: config presets, the Flax module and its losses."""
from rd_jax.model.config import ModelConfig, get_config
from rd_jax.model.robust_dancer import RobustDancer

__all__ = ["ModelConfig", "RobustDancer", "get_config"]
