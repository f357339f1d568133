"""Dance generation: the jitted autoregressive rollout (rollout), its per-frame physical corrections
(corrections) and latent beat guidance (guidance), and what it conditions on (inputs: seed clips,
looped music)."""
