"""The training methods (`--method`), one registry entry each: what the policy observes, how its
network is built, and whether an MAE reconstruction loss trains alongside PPO."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

from m3l_eval.models.agent import READOUTS, Agent, MAEExtractor, Qi2023Extractor, StateExtractor
from m3l_eval.models.mae import MAEArchitecture, MAEConfig, MultimodalMAE


@dataclass(frozen=True, kw_only=True)
class ModelSpec(MAEArchitecture):
    """Everything needed to rebuild an agent: stored in each checkpoint's metadata (the MAE's sizes
    come from MAEArchitecture)."""

    method: str
    action_dim: int
    n_tactile: int
    state_size: int = 0
    log_std_init: float = 0.0
    readout: str = "mean"  # how the MAE-family policies pool the encoder's tokens (agent.READOUTS)
    ppo_trains_encoder: bool = True  # False: the MAE's stem and encoder learn from reconstruction only
    feature_norm: bool = False  # True: the heads read features standardised per rollout (feature_norm.py)
    hidden: tuple[int, int] = (256, 256)
    encoder: dict | None = None  # the frozen method's ViT config (its weights live in the checkpoint)


@dataclass(frozen=True)
class Method:
    name: str
    obs_keys: tuple[str, ...]
    mae_loss: bool
    build: Callable[[ModelSpec], Agent]
    description: str
    readouts: tuple[str, ...] = ("mean",)  # the token readouts its extractor offers

    @property
    def token_stems(self) -> bool:
        """Whether its encoder is the MultimodalMAE's (conv stems into a token grid): what the
        token options (`readout=flatten`, `stem_norm`) act on."""
        return "flatten" in self.readouts


def _mae(spec: ModelSpec, use_image: bool, use_touch: bool) -> MultimodalMAE:
    return MultimodalMAE(MAEConfig(use_image=use_image, n_tactile=spec.n_tactile if use_touch else 0,
                                   **spec.architecture()))


def _mae_agent(use_image: bool, use_touch: bool, policy_image_only: bool = False, train_mae: bool = True):
    def build(spec: ModelSpec) -> Agent:
        mae = _mae(spec, use_image, use_touch)
        extractor = MAEExtractor(mae, [0] if policy_image_only else None, spec.readout, spec.ppo_trains_encoder)
        return Agent(extractor, spec.action_dim, spec.hidden, spec.log_std_init, mae if train_mae else None,
                     spec.feature_norm)
    return build


def _qi2023(spec: ModelSpec) -> Agent:
    extractor = Qi2023Extractor(spec.frame_stack, spec.n_tactile, spec.dim, spec.depth, spec.heads, spec.mlp_dim,
                                tuple(spec.stem_widths), grid=spec.grid)
    return Agent(extractor, spec.action_dim, spec.hidden, spec.log_std_init, feature_norm=spec.feature_norm)


def _frozen(spec: ModelSpec) -> Agent:
    from m3l_eval.models.frozen import FrozenImageExtractor, FrozenEncoderError, ViTConfig

    if spec.encoder is None:
        raise FrozenEncoderError("the frozen method needs a pretrained encoder file: pass --encoder PATH")
    extractor = FrozenImageExtractor(ViTConfig.from_dict(spec.encoder), spec.frame_stack)
    return Agent(extractor, spec.action_dim, spec.hidden, spec.log_std_init, feature_norm=spec.feature_norm)


def _privileged(spec: ModelSpec) -> Agent:
    return Agent(StateExtractor(spec.state_size, spec.frame_stack), spec.action_dim, spec.hidden, spec.log_std_init,
                 feature_norm=spec.feature_norm)


METHODS: dict[str, Method] = {m.name: m for m in [
    Method("m3l", ("image", "tactile"), True, _mae_agent(True, True),
           "MAE over vision and touch trained with PPO; the policy reads both", READOUTS),
    Method("m3l-vision", ("image", "tactile"), True, _mae_agent(True, True, policy_image_only=True),
           "MAE over vision and touch; the policy reads only the image tokens (the M3L vision policy)", READOUTS),
    Method("vision-mae", ("image",), True, _mae_agent(True, False), "MAE and policy on vision only", READOUTS),
    Method("touch-mae", ("tactile",), True, _mae_agent(False, True), "MAE and policy on touch only", READOUTS),
    Method("e2e", ("image", "tactile"), False, _mae_agent(True, True, train_mae=False),
           "the same encoder trained by the PPO loss alone", READOUTS),
    Method("qi2023", ("image", "tactile"), False, _qi2023,
           "binarized contact locations (MLP) + image CNN into a transformer, end to end (Qi et al. 2023)"),
    Method("frozen", ("image",), False, _frozen,
           "a frozen pretrained image encoder from a local file (the MVP/CLIP comparison)"),
    Method("privileged", ("state",), False, _privileged, "PPO on the simulator state"),
]}


class UnknownMethodError(KeyError):
    def __str__(self) -> str:
        return self.args[0]


def get_method(name: str) -> Method:
    if name not in METHODS:
        raise UnknownMethodError(f"unknown method {name!r}; available: {', '.join(METHODS)}")
    return METHODS[name]
