"""PPO training, evaluation and rollouts (Stable-Baselines3) against the SRBTrack envs."""
