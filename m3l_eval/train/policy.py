"""A trained agent as an evaluation policy: `act(obs_batch, deterministic=True)` on batches.

Training imports evaluation, one way: `m3l_eval.evaluate.loading` registers the `.safetensors`
loader at its own import and calls `load_checkpoint_file` here only when a checkpoint is loaded, so
this module registers nothing and evaluation never imports training at module level.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from m3l_eval.evaluate.loading import PolicyLoadError
from m3l_eval.evaluate.policies import Policy, PolicyInfo
from m3l_eval.models import Agent
from m3l_eval.train.checkpoint import CheckpointError, check_fits_task, file_digest, load_agent, obs_to_torch


class AgentPolicy(Policy):
    def __init__(self, agent: Agent, info: PolicyInfo, device: str = "cpu"):
        self.agent, self.info, self.device = agent.eval(), info, device

    @torch.no_grad()
    def act(self, obs, active=None, deterministic: bool = True, rngs=None) -> np.ndarray:
        mean = self.agent.act_mean(obs_to_torch(obs, self.info.obs_keys, self.device)).cpu().numpy()
        if deterministic:
            return mean.astype(np.float32)
        # Sampling noise comes from each episode's own generator, so episodes replay exactly.
        std = self.agent.actor_logstd.exp().cpu().numpy()
        rows = range(len(mean)) if active is None else active
        noise = np.stack([rngs[i].standard_normal(mean.shape[1]) for i in rows])
        return (mean + std * noise).astype(np.float32)


def load_checkpoint_policy(path: Path) -> AgentPolicy:
    agent, meta = load_agent(path)
    check_fits_task(path, meta)
    obs = meta["obs_spec"]
    info = PolicyInfo(task=meta["task"], method=meta["method"], training_seed=meta["training_seed"],
                      digest=file_digest(path), obs_keys=tuple(obs["keys"]), frame_stack=int(obs["frame_stack"]),
                      env_steps=meta["env_steps"], source=str(path),
                      extra={"wall_time_s": meta["wall_time_s"], "preset": meta["train_config"].get("preset")})
    return AgentPolicy(agent, info)


def load_checkpoint_file(path: Path) -> AgentPolicy:
    """`load_checkpoint_policy` for `--policy`: a bad checkpoint is a PolicyLoadError with its reason."""
    try:
        return load_checkpoint_policy(path)
    except CheckpointError as err:
        raise PolicyLoadError(str(err)) from None
