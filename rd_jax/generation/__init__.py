"""Dance generation: the jitted autoregressive rollout and what it conditions on (seed clips, looped music)."""
