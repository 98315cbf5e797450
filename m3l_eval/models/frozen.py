"""A frozen pretrained image encoder (the paper's MVP / CLIP comparison), from a local file.

Nothing is downloaded. The file is safetensors holding a plain ViT with timm's parameter names
(`patch_embed.proj.*`, `cls_token`, `pos_embed`, `blocks.N.{norm1,attn.qkv,attn.proj,norm2,mlp.fc1,mlp.fc2}.*`,
`norm.*`) and, in its metadata, `format = "m3l-eval-frozen-encoder"` and `config` (JSON:
img_size, patch_size, embed_dim, depth, num_heads, mlp_ratio, mean, std). MVP's ViT-S/16 and CLIP's
visual ViT-B/16 are of this shape; `tools/convert_frozen_encoder.py` writes such a file from a
timm-style state dict. Each stacked frame is resized to the encoder's input size, normalised, and
encoded without gradients; the frames' class tokens are concatenated and projected for the policy.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass

import torch
from torch import nn
from torch.nn import functional as F

FORMAT = "m3l-eval-frozen-encoder"


class FrozenEncoderError(ValueError):
    """The encoder file is missing, not in the expected format, or does not match its config."""


@dataclass(frozen=True)
class ViTConfig:
    img_size: int = 224
    patch_size: int = 16
    embed_dim: int = 384
    depth: int = 12
    num_heads: int = 6
    mlp_ratio: float = 4.0
    mean: tuple[float, float, float] = (0.485, 0.456, 0.406)
    std: tuple[float, float, float] = (0.229, 0.224, 0.225)

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> "ViTConfig":
        d = dict(d)
        d["mean"], d["std"] = tuple(d["mean"]), tuple(d["std"])
        return cls(**d)


class _Attention(nn.Module):
    def __init__(self, dim: int, heads: int):
        super().__init__()
        self.heads = heads
        self.qkv = nn.Linear(dim, dim * 3)
        self.proj = nn.Linear(dim, dim)

    def forward(self, x):
        b, n, d = x.shape
        q, k, v = self.qkv(x).reshape(b, n, 3, self.heads, d // self.heads).permute(2, 0, 3, 1, 4)
        return self.proj(F.scaled_dot_product_attention(q, k, v).transpose(1, 2).reshape(b, n, d))


class _Mlp(nn.Module):
    def __init__(self, dim: int, hidden: int):
        super().__init__()
        self.fc1, self.fc2 = nn.Linear(dim, hidden), nn.Linear(hidden, dim)

    def forward(self, x):
        return self.fc2(F.gelu(self.fc1(x)))


class _Block(nn.Module):
    def __init__(self, dim: int, heads: int, mlp_ratio: float):
        super().__init__()
        self.norm1, self.norm2 = nn.LayerNorm(dim, eps=1e-6), nn.LayerNorm(dim, eps=1e-6)
        self.attn = _Attention(dim, heads)
        self.mlp = _Mlp(dim, int(dim * mlp_ratio))

    def forward(self, x):
        x = x + self.attn(self.norm1(x))
        return x + self.mlp(self.norm2(x))


class _PatchEmbed(nn.Module):
    def __init__(self, patch: int, dim: int):
        super().__init__()
        self.proj = nn.Conv2d(3, dim, patch, patch)

    def forward(self, x):
        return self.proj(x).flatten(2).transpose(1, 2)


class ViT(nn.Module):
    """A plain ViT, timm parameter names, class-token output."""

    def __init__(self, cfg: ViTConfig):
        super().__init__()
        self.cfg = cfg
        tokens = (cfg.img_size // cfg.patch_size) ** 2
        self.patch_embed = _PatchEmbed(cfg.patch_size, cfg.embed_dim)
        self.cls_token = nn.Parameter(torch.zeros(1, 1, cfg.embed_dim))
        self.pos_embed = nn.Parameter(torch.zeros(1, tokens + 1, cfg.embed_dim))
        self.blocks = nn.ModuleList(_Block(cfg.embed_dim, cfg.num_heads, cfg.mlp_ratio) for _ in range(cfg.depth))
        self.norm = nn.LayerNorm(cfg.embed_dim, eps=1e-6)
        self.register_buffer("mean", torch.tensor(cfg.mean).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor(cfg.std).view(1, 3, 1, 1), persistent=False)

    def forward(self, image):  # (N, 3, H, W) in [0, 1]
        x = F.interpolate(image, size=(self.cfg.img_size, self.cfg.img_size), mode="bilinear", align_corners=False)
        x = self.patch_embed((x - self.mean) / self.std)
        x = torch.cat([self.cls_token.expand(len(x), -1, -1), x], dim=1) + self.pos_embed
        for block in self.blocks:
            x = block(x)
        return self.norm(x)[:, 0]


def read_encoder_file(path) -> tuple[ViTConfig, dict[str, torch.Tensor]]:
    from safetensors import SafetensorError, safe_open
    from safetensors.torch import load_file

    try:
        with safe_open(str(path), framework="pt") as handle:
            meta = handle.metadata() or {}
        tensors = load_file(str(path))
    except (SafetensorError, OSError, ValueError) as err:
        raise FrozenEncoderError(f"{path}: cannot read a frozen encoder ({err})") from None
    if meta.get("format") != FORMAT:
        raise FrozenEncoderError(f"{path}: not a frozen encoder file (format {meta.get('format')!r}, "
                                 f"expected {FORMAT!r}; see tools/convert_frozen_encoder.py)")
    try:
        raw = json.loads(meta["config"])
        cfg = ViTConfig.from_dict(raw)
    except (KeyError, ValueError, TypeError) as err:
        raise FrozenEncoderError(f"{path}: its config metadata is missing or malformed ({type(err).__name__}: "
                                 f"{str(err)[:200]}); write the file with tools/convert_frozen_encoder.py") from None
    problem = _config_problem(cfg)
    if problem:
        raise FrozenEncoderError(f"{path}: config {problem}; write the file with tools/convert_frozen_encoder.py")
    return cfg, tensors


def _config_problem(cfg: ViTConfig) -> str | None:
    """The first impossible value of a ViT config read from a file, as a phrase, or None."""
    for key in ("img_size", "patch_size", "embed_dim", "depth", "num_heads"):
        value = getattr(cfg, key)
        if not isinstance(value, int) or isinstance(value, bool) or value < 1:
            return f"{key} must be an integer of at least 1, got {value!r}"
    if cfg.img_size % cfg.patch_size or cfg.embed_dim % cfg.num_heads:
        return (f"img_size {cfg.img_size} must be a multiple of patch_size {cfg.patch_size} and embed_dim "
                f"{cfg.embed_dim} of num_heads {cfg.num_heads}")
    numbers = (cfg.mlp_ratio, *cfg.mean, *cfg.std)
    if not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in numbers) \
            or not cfg.mlp_ratio > 0 or len(cfg.mean) != 3 or len(cfg.std) != 3 or not all(v > 0 for v in cfg.std):
        return "mlp_ratio must be positive and mean, std three numbers each (std positive)"
    return None


def write_encoder_file(path, cfg: ViTConfig, state_dict: dict[str, torch.Tensor]) -> None:
    from safetensors.torch import save_file

    ViT(cfg).load_state_dict(state_dict, strict=True)  # refuse a file that would not load back
    save_file({k: v.contiguous() for k, v in state_dict.items()}, str(path),
              metadata={"format": FORMAT, "config": json.dumps(cfg.to_dict())})


class FrozenImageExtractor(nn.Module):
    """The frozen encoder per frame, class tokens concatenated over frames, then a trained projection."""

    def __init__(self, cfg: ViTConfig, frame_stack: int, out_dim: int = 256):
        super().__init__()
        self.encoder = ViT(cfg)
        self.encoder.requires_grad_(False)
        self.proj = nn.Sequential(nn.Linear(cfg.embed_dim * frame_stack, out_dim), nn.Tanh())
        self.out_dim = out_dim

    def load_encoder(self, tensors: dict[str, torch.Tensor]) -> None:
        try:
            self.encoder.load_state_dict(tensors, strict=True)
        except RuntimeError as err:
            raise FrozenEncoderError(f"encoder weights do not match their config: {str(err).splitlines()[0]}") from None

    def train(self, mode: bool = True):
        super().train(mode)
        self.encoder.eval()  # frozen: no dropout or norm statistics change, ever
        return self

    def forward(self, obs):
        image = obs["image"]  # (B, F, H, W, 3)
        b, f = image.shape[:2]
        with torch.no_grad():
            tokens = self.encoder(image.flatten(0, 1).permute(0, 3, 1, 2))
        return self.proj(tokens.reshape(b, f * tokens.shape[-1]))
