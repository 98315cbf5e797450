"""Training presets. `paper`: Table 1 of the paper and the authors' code (for a GPU). `cpu`: small
enough to learn on 2 CPU cores (a 4 x 4 token grid per modality instead of 8 x 8, dim 64, one
encoder layer, fewer epochs); everything else (95 % masking, tactile weight 10, PPO) is the same."""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields, replace

from m3l_eval.models.agent import READOUTS
from m3l_eval.models.mae import MAEArchitecture


@dataclass(frozen=True, kw_only=True)
class TrainConfig(MAEArchitecture):
    """A run's values: PPO's and the training loop's here, the model's sizes from MAEArchitecture."""

    # PPO
    n_envs: int = 8
    rollout: int = 32768  # env steps per update, over all envs
    batch_size: int = 512
    epochs: int = 10
    lr: float = 1e-4
    gamma: float = 0.99
    gae_lambda: float = 0.95
    clip: float = 0.2
    ent_coef: float = 0.0
    vf_coef: float = 0.5
    max_grad_norm: float = 0.5
    norm_reward: bool = True
    total_steps: int = 3_000_000
    # model, beyond the MAE's sizes
    mae_batch_size: int | None = None  # None: the MAE loss on the whole PPO minibatch (the paper's)
    log_std_init: float = 0.0
    readout: str = "mean"  # "mean" over the encoder's tokens (the paper's) or "flatten" (MAE-family methods)
    ppo_trains_encoder: bool = True  # the paper's joint update; False: PPO stops at the MAE encoder's output
    feature_norm: bool = False  # True: the heads read each feature standardised by the last rollout's statistics
    # bookkeeping
    eval_every: int = 200_000
    eval_episodes: int = 20
    checkpoint_every: int = 100_000

    def to_dict(self) -> dict:
        return asdict(self)

    def problem(self) -> str | None:
        """The first inconsistency among the values, as a sentence, or None."""
        if min(self.n_envs, self.rollout, self.batch_size, self.epochs, self.frame_stack, self.dim) < 1:
            return "n_envs, rollout, batch_size, epochs, frame_stack and dim must be positive"
        if self.rollout % self.n_envs:
            return f"rollout {self.rollout} is not a multiple of n_envs {self.n_envs}"
        if self.batch_size > self.rollout:
            return f"batch_size {self.batch_size} exceeds the rollout {self.rollout}"
        if self.mae_batch_size is not None and not 1 <= self.mae_batch_size <= self.batch_size:
            return f"mae_batch_size {self.mae_batch_size} must lie in [1, batch_size {self.batch_size}]"
        if self.dim % self.heads or self.decoder_dim % self.decoder_heads:
            return "dim and decoder_dim must be multiples of their head counts"
        if self.grid not in (4, 8):
            return f"grid must be 4 or 8, got {self.grid}"
        if not 0.0 <= self.mask_ratio < 1.0:
            return f"mask_ratio must lie in [0, 1), got {self.mask_ratio}"
        if self.readout not in READOUTS:
            return f"readout must be {' or '.join(READOUTS)}, got {self.readout!r}"
        if self.lr <= 0:
            return f"lr must be positive, got {self.lr}"
        return None

    @classmethod
    def from_dict(cls, d: dict) -> "TrainConfig":
        known = {f.name for f in fields(cls)}
        d = {k: v for k, v in d.items() if k in known}
        if "stem_widths" in d:
            d["stem_widths"] = tuple(d["stem_widths"])
        return cls(**d)


PRESETS: dict[str, TrainConfig] = {
    "paper": TrainConfig(),
    "cpu": TrainConfig(
        n_envs=8, rollout=4096, batch_size=128, epochs=4, lr=3e-4, total_steps=1_500_000,
        dim=64, depth=1, heads=2, mlp_dim=128, decoder_dim=64, decoder_depth=1, decoder_heads=2,
        decoder_mlp_dim=128, stem_widths=(16, 32, 32), grid=4, mae_batch_size=32,
        eval_every=50_000, eval_episodes=20, checkpoint_every=25_000,
    ),
}
# cpu batch 128 (was 256) with the MAE on a quarter of it: the same CPU time per sample (1.63 vs
# 1.64 ms, measured) for twice the gradient steps per rollout (128 vs 64); the paper's 640 steps per
# 32,768 samples is 10x fewer per sample than CleanRL's and SB3's defaults.
# The door's rollout in the paper is 4,800 steps (Table 1).
TASK_OVERRIDES = {("paper", "door"): {"rollout": 4800}}
# The privileged state (positions and velocities) needs no frame stack, and its small MLP takes a
# larger step; 4 envs give 512-step rollouts per env, longer than an episode. On insertion this
# reached 95 % evaluation success in 500k steps (9 min); with 8 envs (256 per env), 15 %.
METHOD_OVERRIDES = {("cpu", "privileged"): {"lr": 1e-3, "frame_stack": 1, "n_envs": 4}}


def preset(name: str, task: str | None = None, method: str | None = None, total_steps: int | None = None,
           **overrides) -> TrainConfig:
    """The preset for this task and method, then `overrides` as given (None included: it is a value
    for `mae_batch_size`); `total_steps` only when not None."""
    if name not in PRESETS:
        raise KeyError(f"unknown preset {name!r}; available: {', '.join(PRESETS)}")
    cfg = replace(PRESETS[name], **TASK_OVERRIDES.get((name, task), {}), **METHOD_OVERRIDES.get((name, method), {}))
    if total_steps is not None:
        overrides["total_steps"] = total_steps
    return replace(cfg, **overrides)
