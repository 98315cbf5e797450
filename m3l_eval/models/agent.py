"""Actor-critic agents: a feature extractor per method, then CleanRL-style policy and value heads.

`get_value` / `get_action_and_value` follow CleanRL's `ppo_continuous_action.py`. The policy head
is orthogonally initialised with gain 0.01, so the first actions are small and do not saturate
at the action bounds (what made the feasibility probe's PPO stall at 0 %).
"""

from __future__ import annotations

import contextlib

import torch
from torch import nn
from torch.distributions import Normal

from m3l_eval.models.feature_norm import FeatureNorm
from m3l_eval.models.mae import MultimodalMAE
from m3l_eval.models.tokens import GRID, ImageStem, image_channels_first, layer_init, sincos_2d
from m3l_eval.models.transformer import Transformer


READOUTS = ("mean", "flatten")


def read_out(tokens: torch.Tensor, readout: str) -> torch.Tensor:
    """(B, N, dim) tokens -> (B, features). "mean": the mean over tokens (M3L's). "flatten": every
    token side by side, so the policy sees where in the grid a feature is, not only that it is."""
    return tokens.mean(dim=1) if readout == "mean" else tokens.flatten(1)


class MAEExtractor(nn.Module):
    """The MAE encoder over all (unmasked) tokens of `policy_modalities`, one more transformer
    layer, and the readout: the mean over tokens in M3L's MAEExtractor."""

    def __init__(self, mae: MultimodalMAE, policy_modalities: list[int] | None = None, readout: str = "mean",
                 ppo_trains_encoder: bool = True):
        super().__init__()
        if readout not in READOUTS:
            raise ValueError(f"readout must be one of {', '.join(READOUTS)}, got {readout!r}")
        self.mae = mae
        self.policy_modalities = policy_modalities
        self.readout = readout
        # False: the policy and value losses stop at the encoder's output, so the stem and encoder
        # learn from the reconstruction alone (the head layer and the MLPs still learn from PPO).
        self.ppo_trains_encoder = ppo_trains_encoder
        cfg = mae.cfg
        self.head = Transformer(cfg.dim, 1, cfg.heads, cfg.mlp_dim)
        n_modalities = len(policy_modalities) if policy_modalities is not None else int(cfg.use_image) + cfg.n_tactile
        self.out_dim = cfg.dim if readout == "mean" else cfg.dim * cfg.grid ** 2 * n_modalities

    def _policy_features(self, encoded: torch.Tensor) -> torch.Tensor:
        return read_out(self.head(encoded if self.ppo_trains_encoder else encoded.detach()), self.readout)

    def forward(self, obs):
        return self._policy_features(self.mae.embed(obs, self.policy_modalities))

    def features_and_aux(self, obs, aux_rows: int | None = None):
        """Policy features and the MAE loss from one pass of the stems (both see the full input).
        `aux_rows` limits the reconstruction loss to the minibatch's first rows (a cheaper MAE
        batch, like the reference's separate `mae_batch_size`)."""
        inputs = self.mae.inputs(obs)
        tokens = self.mae.tokens(inputs)
        features = self._policy_features(self.mae.embed_tokens(tokens, self.policy_modalities))
        rows = slice(None) if aux_rows is None else slice(0, aux_rows)
        loss, info = self.mae.loss([x[rows] for x in inputs], tokens[rows])
        return features, loss, info


class Qi2023Extractor(nn.Module):
    """Qi et al. (2023)-style baseline: binarized, discretized contact locations through an MLP
    (one token per sensor, all stacked frames), images through a CNN, both into a transformer."""

    def __init__(self, frame_stack: int, n_tactile: int, dim: int, depth: int, heads: int, mlp_dim: int,
                 stem_widths=(32, 64, 128), contact_threshold: float = 0.0, grid: int = GRID):
        super().__init__()
        self.grid = grid
        self.image_stem = ImageStem(3 * frame_stack, dim, stem_widths, grid)
        # Contact locations discretized on an 8 x 8 grid per sensor and frame.
        self.contact_mlp = nn.Sequential(nn.Linear(frame_stack * GRID * GRID, mlp_dim), nn.ReLU(), nn.Linear(mlp_dim, dim))
        self.register_buffer("pos", sincos_2d(grid, dim), persistent=False)
        self.modality_embed = nn.Embedding(1 + n_tactile, dim)
        self.encoder = Transformer(dim, depth, heads, mlp_dim)
        self.threshold = contact_threshold
        self.out_dim = dim

    def forward(self, obs):
        image = self.image_stem(image_channels_first(obs["image"])) + self.pos + self.modality_embed.weight[0]
        b, f, c, h, w = obs["tactile"].shape
        normal = obs["tactile"].reshape(b, f, c // 3, 3, h, w)[:, :, :, 2]  # (B, F, S, 32, 32)
        contact = (normal > self.threshold).float()
        cells = nn.functional.adaptive_max_pool2d(contact.reshape(b, f * (c // 3), h, w), GRID)
        per_sensor = cells.reshape(b, f, c // 3, GRID * GRID).permute(0, 2, 1, 3).reshape(b, c // 3, -1)
        touch = self.contact_mlp(per_sensor) + self.modality_embed.weight[1:]
        return self.encoder(torch.cat([image, touch], dim=1)).mean(dim=1)


class StateExtractor(nn.Module):
    """Privileged baseline: an MLP on the (stacked) simulator state."""

    def __init__(self, state_size: int, frame_stack: int, hidden: int = 256):
        super().__init__()
        self.net = nn.Sequential(nn.Linear(state_size * frame_stack, hidden), nn.Tanh(), nn.Linear(hidden, hidden), nn.Tanh())
        self.out_dim = hidden

    def forward(self, obs):
        return self.net(obs["state"].flatten(1))


class Agent(nn.Module):
    def __init__(self, extractor: nn.Module, action_dim: int, hidden=(256, 256), log_std_init: float = 0.0,
                 mae: MultimodalMAE | None = None, feature_norm: bool = False):
        super().__init__()
        self.extractor = extractor
        # Optional: the heads read each feature standardised by the last rollout's statistics.
        self.feature_norm = FeatureNorm(extractor.out_dim) if feature_norm else None
        # The MAE lives in the extractor (one set of weights); this flag says whether its
        # reconstruction loss trains alongside PPO.
        if mae is not None and getattr(extractor, "mae", None) is not mae:
            raise ValueError("the MAE trained by the agent must be its extractor's")
        self.trains_mae = mae is not None

        def mlp(out_dim: int, gain: float) -> nn.Sequential:
            layers, width = [], extractor.out_dim
            for h in hidden:
                layers += [layer_init(nn.Linear(width, h)), nn.Tanh()]
                width = h
            return nn.Sequential(*layers, layer_init(nn.Linear(width, out_dim), gain))

        self.actor_mean = mlp(action_dim, 0.01)
        self.critic = mlp(1, 1.0)
        self.actor_logstd = nn.Parameter(torch.full((action_dim,), float(log_std_init)))

    @property
    def mae(self) -> MultimodalMAE | None:
        return self.extractor.mae if self.trains_mae else None

    def _heads_input(self, features: torch.Tensor) -> torch.Tensor:
        return features if self.feature_norm is None else self.feature_norm(features)

    def observing_features(self):
        """Within: the observations that pass count toward the next feature statistics (feature_norm)."""
        return self.feature_norm.observe() if self.feature_norm is not None else contextlib.nullcontext()

    def commit_feature_statistics(self) -> None:
        """After an update: the next rollout reads features standardised by the observed ones."""
        if self.feature_norm is not None:
            self.feature_norm.commit()

    def features(self, obs) -> torch.Tensor:
        """What the policy and value heads read."""
        return self._heads_input(self.extractor(obs))

    def get_value(self, obs):
        return self.critic(self.features(obs))

    def get_action_and_value(self, obs, action=None):
        features = self.features(obs)
        mean = self.actor_mean(features)
        dist = Normal(mean, self.actor_logstd.expand_as(mean).exp())
        if action is None:
            action = dist.sample()
        return action, dist.log_prob(action).sum(1), dist.entropy().sum(1), self.critic(features)

    def act_mean(self, obs):
        return self.actor_mean(self.features(obs))

    def evaluate_actions(self, obs, action, aux_rows: int | None = None):
        """For the update: log-prob, entropy and value of `action`, and the auxiliary (MAE) loss when
        this agent trains one, computed on the same minibatch from the same stem pass."""
        if self.trains_mae:
            features, aux, info = self.extractor.features_and_aux(obs, aux_rows)
            features = self._heads_input(features)
        else:
            features, aux, info = self.features(obs), torch.zeros(()), {}
        mean = self.actor_mean(features)
        dist = Normal(mean, self.actor_logstd.expand_as(mean).exp())
        return dist.log_prob(action).sum(1), dist.entropy().sum(1), self.critic(features), aux, info
