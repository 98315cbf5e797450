"""What the runner needs of a policy, and the built-in reference policies.

The interface (README, "Evaluate your own policy"): a policy is an object with an `info`
(`PolicyInfo`) and `act(obs, active, deterministic, rngs)`; `bind(envs)` is optional.

Observations, per `info.observations`:
  "stacked" (default): as the training saw them, `image` float32 in [0, 1] with shape
      (B, F, H, W, 3) and `tactile` float32 (B, F, C, 32, 32) (`state` float32 (B, F, D)), F =
      `info.frame_stack`, oldest frame first, the first observation of an episode repeated on reset;
      perturbations act in these units (noise on the image is not rounded to 1/255).
  "raw": the env's own observations with a batch axis, `image` uint8 (B, H, W, 3), `tactile`
      float32 (B, C, 32, 32); a perturbed image is rounded back to uint8. No frame stack (F = 1).
Only the keys of `info.obs_keys` are given (empty: the policy reads the simulator through `bind`).

`act` returns actions (B, action_dim) for the rows of `obs`; `active` gives each row's episode
index in the bound batch, `rngs[i]` that episode's own generator (seeded from the episode seed).
`act` must be deterministic given its inputs and, when sampling, draw only from the per-episode
generators it is given, so episodes replay whatever the worker: bit for bit in the
same batches; in other batches a network's float sums can differ in the last bits (measured: 1e-10
of an insertion episode's return). An episode's batch is fixed by the protocol's seed list, the
batch size (`--batch-size`) and the seed's position in the list, so `--episodes` changes it too:
with seeds 100-104 and batch size 2, 3 episodes run seed 102 alone, 5 in the batch (102, 103), and
a resume from 3 to 5 keeps the stored seed-102 row. `deterministic` is False under `--stochastic`.
`bind(envs)` is called with the batch's environments before its episodes start (state-reading
experts use them; a stateful policy resets its memory there).

Built-in policies are named instead of loaded from a checkpoint:
  `expert`  the task's scripted expert (reads the simulator state; the upper reference)
  `random`  uniform random actions (the lower reference)
Other policies come from files (this toolkit's checkpoints, stable-baselines3 zips) or from Python
callables (`package.module:factory`, or a name registered in the `m3l_eval.policies` entry-point
group); see `m3l_eval.evaluate.loading`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

OBSERVATION_MODES = ("stacked", "raw")


class PolicyRunError(RuntimeError):
    """A policy failed while it ran (its own code raised, or it returned actions of the wrong shape)."""


@dataclass(frozen=True)
class PolicyInfo:
    """Metadata used to run a policy and to group it in reports."""

    task: str | None  # None: runs on the protocol's task
    method: str
    training_seed: int
    digest: str  # identifies the policy's weights (a checkpoint digest) or the built-in's name
    obs_keys: tuple[str, ...] = ("image", "tactile")
    frame_stack: int = 1
    env_steps: int = 0
    source: str = ""
    extra: dict = field(default_factory=dict)
    observations: str = "stacked"  # or "raw": the env's own arrays, no frame stack (see the module docstring)


class Policy:
    info: PolicyInfo

    def bind(self, envs: list) -> None:
        """Called with the batch's environments before an episode; only state-reading experts use it."""

    def act(self, obs: dict[str, np.ndarray], active: np.ndarray, deterministic: bool,
            rngs: list[np.random.Generator]) -> np.ndarray:
        """Actions for the rows of `obs`; `active` gives each row's index in the bound batch."""
        raise NotImplementedError


class ExpertPolicy(Policy):
    def __init__(self, task: str | None = None):
        self.info = PolicyInfo(task=task, method="expert", training_seed=0, digest="builtin:expert",
                               obs_keys=(), frame_stack=1, source="expert")
        self._experts: list = []

    def bind(self, envs):
        from m3l_eval.envs.experts import EXPERTS
        from m3l_eval.envs.registry import TASKS

        experts = []
        for env in envs:
            name = next(spec.name for spec in TASKS.values() if spec.env_id == env.spec.id)
            experts.append(EXPERTS[name](env))
        self._experts = experts

    def act(self, obs, active, deterministic, rngs):
        return np.stack([self._experts[i]() for i in active])


class RandomPolicy(Policy):
    def __init__(self, task: str | None = None):
        self.info = PolicyInfo(task=task, method="random", training_seed=0, digest="builtin:random",
                               obs_keys=(), frame_stack=1, source="random")
        self._dims: list[int] = []

    def bind(self, envs):
        self._dims = [int(np.prod(env.action_space.shape)) for env in envs]
        self._low = [env.action_space.low for env in envs]
        self._high = [env.action_space.high for env in envs]

    def act(self, obs, active, deterministic, rngs):
        # Always sampled from the episode's generator: a random policy has no deterministic mode.
        return np.stack([rngs[i].uniform(self._low[i], self._high[i]).astype(np.float32) for i in active])


BUILTINS = {"expert": ExpertPolicy, "random": RandomPolicy}
