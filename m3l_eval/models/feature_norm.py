"""Per-feature standardisation of what the policy and value heads read (`--set feature_norm=true`).

Why: the pooled features of a trained insertion m3l or e2e run vary across observations by 1-5 %
of their magnitude (std over resets 0.003-0.07, measured), so the heads' first layer, initialised
for unit-scale inputs, sees nearly the same input everywhere: their pre-activations varied by
0.008-0.035 over resets, and the mean action did not follow the hole. With the flatten readout the
constant part of 3,072 features drove 96-100 % of the first tanh layer into saturation, leaving a
constant action. A ridge probe (which standardises its inputs) read the hole from the same features.

How: the mean and variance of each feature over the latest rollout, frozen while that rollout is
collected and used for its update (so a PPO ratio compares the same function at collection and
update time). `observe()` accumulates during a rollout; `commit()` after its update makes those the
statistics of the next one. Until the first commit the transform is the identity. The statistics
are buffers: they live in the checkpoint and a loaded policy acts as it did in training.

Measured (session 6, insertion, docs/design-notes.md): worse than without it. Standardising a feature
that varies by 1e-3 also magnifies ~1,000x every drift that the extractor's own updates cause, and
the updates' clipped surrogate got worse on average. Off by default; kept for the runs that used it.
"""

from __future__ import annotations

from contextlib import contextmanager

import torch
from torch import nn

CLIP = 10.0  # as VecNormalize's clip_obs: a feature far outside the last rollout's range stays finite
EPS = 1e-8


class FeatureNorm(nn.Module):
    def __init__(self, dim: int):
        super().__init__()
        self.register_buffer("mean", torch.zeros(dim))
        self.register_buffer("var", torch.ones(dim))
        self.register_buffer("count", torch.zeros((), dtype=torch.float64))  # samples behind the statistics
        self._observing = False
        self._reset_pending()

    def _reset_pending(self) -> None:
        self._n, self._sum, self._sumsq = 0, None, None

    def forward(self, features: torch.Tensor) -> torch.Tensor:
        if self._observing:
            f = features.detach().double().reshape(-1, features.shape[-1])
            if self._sum is None:
                self._sum, self._sumsq = torch.zeros_like(f[0]), torch.zeros_like(f[0])
            self._n += f.shape[0]
            self._sum += f.sum(0)
            self._sumsq += (f * f).sum(0)
        return ((features - self.mean) * torch.rsqrt(self.var + EPS)).clamp(-CLIP, CLIP)

    @contextmanager
    def observe(self):
        """Within: every batch that passes through is counted toward the next statistics."""
        self._observing = True
        try:
            yield self
        finally:
            self._observing = False

    def commit(self) -> bool:
        """The observed batches' mean and variance become the statistics; False if none were seen."""
        if not self._n:
            return False
        mean = self._sum / self._n
        var = (self._sumsq / self._n - mean * mean).clamp_min(0.0)
        self.mean.copy_(mean.to(self.mean.dtype))
        self.var.copy_(var.to(self.var.dtype))
        self.count.fill_(self._n)
        self._reset_pending()
        return True
