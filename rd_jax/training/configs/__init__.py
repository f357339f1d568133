"""Training presets, one per module; each defines `get_config() -> TrainConfig`."""
