"""The multimodal masked autoencoder of M3L (vision and/or touch).

Tokens: an 8 x 8 grid per modality from early convolutions over the full input (image; each
tactile sensor through one shared stem), plus fixed 2-D sin-cos positions and a learned embedding
per modality. Training masks `mask_ratio` of the tokens (the image gets its proportional share, the
sensors split the rest, an independent permutation per modality), encodes the visible ones and
reconstructs every patch of image and touch; loss = image MSE + tactile_weight x tactile MSE over
all patches, as in the reference's early-conv path. The policy reads `embed`: the encoder over all
tokens, unmasked.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields

import torch
from torch import nn

from m3l_eval.models.tokens import (GRID, ImageStem, TactileStem, image_channels_first, init_linear,
                                    patchify, sincos_2d, tactile_per_sensor, unpatchify)
from m3l_eval.models.transformer import Transformer

IMAGE_SIZE, TACTILE_SIZE = 64, 32


@dataclass(frozen=True, kw_only=True)
class MAEArchitecture:
    """The MAE's sizes and objective, declared once: the module's config (MAEConfig), a checkpoint's
    rebuild recipe (ModelSpec) and a training preset (TrainConfig) all extend it. Defaults: the paper's."""

    frame_stack: int = 4
    dim: int = 256
    depth: int = 4
    heads: int = 4
    mlp_dim: int = 512
    decoder_dim: int = 256
    decoder_depth: int = 3
    decoder_heads: int = 4
    decoder_mlp_dim: int = 1024
    stem_widths: tuple[int, int, int] = (32, 64, 128)
    mask_ratio: float = 0.95
    tactile_weight: float = 10.0
    grid: int = GRID  # tokens per side per modality
    # Layer-normalise each stem token before the positions and modality embeddings are added. Why: a
    # default-initialised stem's tokens are ~1 % of those embeddings, so an untrained encoder's output
    # hardly depends on the input (docs/design-notes.md, session 6). Off by default (the paper has none).
    stem_norm: bool = False

    def architecture(self) -> dict:
        """This object's MAEArchitecture values, to build another of the family from."""
        values = {f.name: getattr(self, f.name) for f in fields(MAEArchitecture)}
        values["stem_widths"] = tuple(values["stem_widths"])  # a list after a JSON round trip
        return values


@dataclass(frozen=True, kw_only=True)
class MAEConfig(MAEArchitecture):
    use_image: bool = True
    n_tactile: int = 2  # tactile sensors (0: vision only)

    @property
    def image_patch(self) -> int:
        return IMAGE_SIZE // self.grid

    @property
    def tactile_patch(self) -> int:
        return TACTILE_SIZE // self.grid

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> "MAEConfig":
        d = dict(d)
        d["stem_widths"] = tuple(d["stem_widths"])
        return cls(**d)


class MultimodalMAE(nn.Module):
    def __init__(self, cfg: MAEConfig):
        super().__init__()
        if not cfg.use_image and cfg.n_tactile == 0:
            raise ValueError("the MAE needs at least one modality")
        self.cfg = cfg
        channels = 3 * cfg.frame_stack
        self.image_stem = ImageStem(channels, cfg.dim, cfg.stem_widths, cfg.grid) if cfg.use_image else None
        self.tactile_stem = TactileStem(channels, cfg.dim, cfg.stem_widths, cfg.grid) if cfg.n_tactile else None
        self.modalities = (["image"] if cfg.use_image else []) + [f"tactile{i}" for i in range(cfg.n_tactile)]
        self.register_buffer("pos", sincos_2d(cfg.grid, cfg.dim), persistent=False)
        self.register_buffer("decoder_pos", sincos_2d(cfg.grid, cfg.decoder_dim), persistent=False)
        self.modality_embed = nn.Embedding(len(self.modalities), cfg.dim)
        # One norm per stem (the tactile sensors share theirs, as they share the stem).
        self.image_norm = nn.LayerNorm(cfg.dim) if cfg.stem_norm and cfg.use_image else None
        self.tactile_norm = nn.LayerNorm(cfg.dim) if cfg.stem_norm and cfg.n_tactile else None
        self.decoder_modality_embed = nn.Embedding(len(self.modalities), cfg.decoder_dim)
        self.encoder = Transformer(cfg.dim, cfg.depth, cfg.heads, cfg.mlp_dim)
        self.to_decoder = nn.Linear(cfg.dim, cfg.decoder_dim)
        self.mask_token = nn.Parameter(torch.zeros(cfg.decoder_dim))
        self.decoder = Transformer(cfg.decoder_dim, cfg.decoder_depth, cfg.decoder_heads, cfg.decoder_mlp_dim)
        self.to_pixels = nn.Linear(cfg.decoder_dim, cfg.image_patch ** 2 * channels) if cfg.use_image else None
        self.to_tactile = nn.Linear(cfg.decoder_dim, cfg.tactile_patch ** 2 * channels) if cfg.n_tactile else None
        nn.init.normal_(self.mask_token, std=0.02)
        self.apply(init_linear)

    # ---- inputs -------------------------------------------------------------------------------------
    def inputs(self, obs: dict[str, torch.Tensor]) -> list[torch.Tensor]:
        """Per modality, the (B, C, H, W) input the stems and reconstruction targets use."""
        out = []
        if self.cfg.use_image:
            out.append(image_channels_first(obs["image"]))
        if self.cfg.n_tactile:
            sensors = tactile_per_sensor(obs["tactile"], normalise=True)
            if len(sensors) != self.cfg.n_tactile:
                raise ValueError(f"expected {self.cfg.n_tactile} tactile sensors, got {len(sensors)}")
            out.extend(sensors)
        return out

    def tokens(self, inputs: list[torch.Tensor], modalities: list[int] | None = None) -> torch.Tensor:
        """(B, 64 * M, dim) tokens with positions and modality embeddings, modalities in order."""
        chosen = range(len(self.modalities)) if modalities is None else modalities
        parts = []
        for m in chosen:
            image = self.modalities[m] == "image"
            stem, norm = (self.image_stem, self.image_norm) if image else (self.tactile_stem, self.tactile_norm)
            content = stem(inputs[m])
            if norm is not None:
                content = norm(content)
            parts.append(content + self.pos + self.modality_embed.weight[m])
        return torch.cat(parts, dim=1)

    # ---- masking ------------------------------------------------------------------------------------
    def masked_counts(self) -> list[int]:
        """Tokens masked per modality: int(ratio * N) in all, the image its share, sensors the rest."""
        per = self.cfg.grid ** 2
        total = per * len(self.modalities)
        num_masked = int(self.cfg.mask_ratio * total)
        counts = []
        image_masked = int(num_masked * per / total) if self.cfg.use_image else 0
        if self.cfg.use_image:
            counts.append(image_masked)
        if self.cfg.n_tactile:
            counts += [(num_masked - image_masked) // self.cfg.n_tactile] * self.cfg.n_tactile
        return counts

    def _visible_indices(self, batch: int, device) -> torch.Tensor:
        per = self.cfg.grid ** 2
        visible = []
        for m, masked in enumerate(self.masked_counts()):
            order = torch.rand(batch, per, device=device).argsort(dim=1)
            visible.append(order[:, masked:] + m * per)
        return torch.cat(visible, dim=1)  # (B, n_visible) indices into the full token sequence

    # ---- training -----------------------------------------------------------------------------------
    def forward(self, obs: dict[str, torch.Tensor]) -> tuple[torch.Tensor, dict]:
        """Masked reconstruction loss on a batch: (loss, {image_mse, tactile_mse, visible})."""
        inputs = self.inputs(obs)
        return self.loss(inputs, self.tokens(inputs))

    def loss(self, inputs: list[torch.Tensor], tokens: torch.Tensor) -> tuple[torch.Tensor, dict]:
        """The loss from already computed stem tokens (the policy pass shares them: same input)."""
        prediction, visible = self._reconstruct(tokens)
        losses, total = {}, 0.0
        image_terms, tactile_terms = [], []
        for m, name in enumerate(self.modalities):
            patch = self.cfg.image_patch if name == "image" else self.cfg.tactile_patch
            mse = nn.functional.mse_loss(prediction[m], patchify(inputs[m], patch))  # fused: 3x faster backward
            (image_terms if name == "image" else tactile_terms).append(mse)
        if image_terms:
            losses["image_mse"] = image_terms[0]
            total = total + image_terms[0]
        if tactile_terms:
            losses["tactile_mse"] = torch.stack(tactile_terms).mean()
            total = total + self.cfg.tactile_weight * losses["tactile_mse"]
        losses["visible"] = visible.shape[1]
        return total, losses

    def _reconstruct(self, tokens: torch.Tensor):
        b, n, _ = tokens.shape
        visible = self._visible_indices(b, tokens.device)
        encoded = self.encoder(torch.gather(tokens, 1, visible[..., None].expand(-1, -1, tokens.shape[-1])))
        dec_in = self.mask_token.expand(b, n, -1).clone()
        dec_in = dec_in.scatter(1, visible[..., None].expand(-1, -1, dec_in.shape[-1]), self.to_decoder(encoded))
        per = self.cfg.grid ** 2
        modality_ids = torch.arange(len(self.modalities), device=tokens.device).repeat_interleave(per)
        dec_in = dec_in + self.decoder_pos.repeat(len(self.modalities), 1) + self.decoder_modality_embed(modality_ids)
        decoded = self.decoder(dec_in)
        prediction = []
        for m, name in enumerate(self.modalities):
            head = self.to_pixels if name == "image" else self.to_tactile
            prediction.append(head(decoded[:, m * per:(m + 1) * per]))
        return prediction, visible

    @torch.no_grad()
    def reconstruct(self, obs: dict[str, torch.Tensor]) -> dict[str, dict[str, torch.Tensor]]:
        """For figures: per modality the input, the token mask (1 = visible) and the reconstruction."""
        inputs = self.inputs(obs)
        prediction, visible = self._reconstruct(self.tokens(inputs))
        per = self.cfg.grid ** 2
        out = {}
        for m, name in enumerate(self.modalities):
            mask = torch.zeros(inputs[m].shape[0], per, device=inputs[m].device)
            in_modality = visible[(visible >= m * per) & (visible < (m + 1) * per)].reshape(inputs[m].shape[0], -1)
            mask.scatter_(1, in_modality - m * per, 1.0)
            patch = self.cfg.image_patch if name == "image" else self.cfg.tactile_patch
            size = IMAGE_SIZE if name == "image" else TACTILE_SIZE
            out[name] = {"input": inputs[m], "visible": mask.reshape(-1, self.cfg.grid, self.cfg.grid),
                         "reconstruction": unpatchify(prediction[m], patch, inputs[m].shape[1], size)}
        return out

    # ---- policy features ----------------------------------------------------------------------------
    def embed(self, obs: dict[str, torch.Tensor], modalities: list[int] | None = None) -> torch.Tensor:
        """Encoder output over all tokens of the chosen modalities, unmasked: (B, grid^2 * M, dim)."""
        return self.encoder(self.tokens(self.inputs(obs), modalities))

    def embed_tokens(self, tokens: torch.Tensor, modalities: list[int] | None = None) -> torch.Tensor:
        """`embed` from already computed tokens of every modality."""
        if modalities is not None:
            per = self.cfg.grid ** 2
            tokens = torch.cat([tokens[:, m * per:(m + 1) * per] for m in modalities], dim=1)
        return self.encoder(tokens)
