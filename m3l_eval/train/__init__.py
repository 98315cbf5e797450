"""Training: PPO with the joint MAE loss, presets, checkpoints."""

MAX_TRAIN_SEED = 2 ** 32  # a training seed is scaled (x 100,003) into each rollout's reset seeds
