"""The goal-conditioned Transformer-XL PPO learner and its evaluations."""
