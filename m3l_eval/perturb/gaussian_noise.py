"""Zero-mean Gaussian noise at inference, on vision, touch or both (the paper's noise test).

The level is the standard deviation in the units the policy sees: image in [0, 1] (clipped back
into [0, 1] after the noise), tactile in its sign-log scaled units. For `both`, one number applies
to both modalities, or give a table `{ vision = s1, tactile = s2 }`. Episodes record sigma and
variance (the paper plots variance).

The image sigma is nominal: clipping to [0, 1] shrinks the realised per-pixel spread (sigma 0.1 on
an insertion frame: 0.094-0.097) and makes the noise not zero-mean near black or white, while the
stored variance is the nominal sigma**2. Tactile noise is not clipped. Noise is applied after any
ablation of the same cell (see `m3l_eval.perturb.base`): on a held frame it is fresh every step.
"""

from __future__ import annotations

import numpy as np

from m3l_eval.perturb.base import (STAGE_NOISE, Factor, FactorError, ObservationPerturbation, as_choice,
                                   as_number, episode_rng, register_factor)

MODALITIES = ("vision", "tactile", "both")
OBS_KEY = {"vision": "image", "tactile": "tactile"}  # modality -> the observation key it perturbs
# Far past any useful severity (an image sigma of 10 is already white noise), and small enough that the
# stored variance (sigma**2) and the float32 noise stay finite: 1e300 would overflow mid-sweep.
MAX_SIGMA = 1e6


@register_factor("gaussian_noise")
class GaussianNoise(Factor):
    kind = "observation"
    stage = STAGE_NOISE
    params_allowed = ("modality",)
    default_level = 0.0

    def __init__(self, **params):
        super().__init__(**params)
        if "modality" not in params:
            raise FactorError(f"factor 'gaussian_noise' needs a modality: one of {list(MODALITIES)}")
        self.modality = as_choice(params["modality"], MODALITIES, "gaussian_noise modality")
        self.modalities = frozenset(OBS_KEY[m] for m in OBS_KEY if self.modality in (m, "both"))

    def sigmas(self, level) -> dict[str, float]:
        if isinstance(level, dict):
            if self.modality != "both":
                raise FactorError(f"a per-modality sigma table needs modality 'both', not {self.modality!r}")
            unknown = set(level) - {"vision", "tactile"}
            if unknown:
                raise FactorError(f"gaussian_noise sigma table takes keys vision and tactile, got {sorted(unknown)}")
            return {m: as_number(level.get(m, 0.0), f"gaussian_noise sigma ({m})", minimum=0.0, maximum=MAX_SIGMA)
                    for m in ("vision", "tactile")}
        sigma = as_number(level, "gaussian_noise sigma", minimum=0.0, maximum=MAX_SIGMA)
        return {m: (sigma if self.modality in (m, "both") else 0.0) for m in ("vision", "tactile")}

    def check_level(self, level):
        sigmas = self.sigmas(level)
        return dict(sigmas) if isinstance(level, dict) else float(level)

    def is_default(self, level) -> bool:
        return all(s == 0.0 for s in self.sigmas(level).values())

    def acts_on(self, level) -> frozenset[str]:
        # A `both` table with one sigma at 0 perturbs only the other modality.
        return frozenset(OBS_KEY[m] for m, s in self.sigmas(level).items() if s > 0.0)

    def describe(self, level) -> dict:
        s = self.sigmas(level)
        return {"modality": self.modality, "sigma_vision": s["vision"], "sigma_tactile": s["tactile"],
                "variance_vision": s["vision"] ** 2, "variance_tactile": s["tactile"] ** 2}

    # ---- meaning: the severity is sigma (vision sigma for `both`), the paper plots its variance ----
    @property
    def unit(self) -> str:
        return f"noise σ, {'vision/tactile' if self.modality == 'both' else self.modality}"

    def axis_title(self, axis: str) -> str:
        return "noise σ, vision / tactile" if self.modality == "both" else f"noise σ, {self.modality}"

    def numeric_axis(self, levels) -> bool:
        return True

    def _report_sigmas(self, level) -> dict | None:
        """sigmas() for a stored level, None for one it cannot read (a report never raises on a level)."""
        try:
            return self.sigmas(level)
        except FactorError:
            return None

    def severity(self, level) -> float | None:
        sig = self._report_sigmas(level)
        if sig is None:
            return None
        return sig["tactile"] if self.modality == "tactile" else sig["vision"]

    def variance(self, level) -> float | None:
        x = self.severity(level)
        return None if x is None else x * x

    def tick(self, level) -> str:
        sig = self._report_sigmas(level) if self.modality == "both" else None
        return f"{sig['vision']:g}/{sig['tactile']:g}" if sig is not None else super().tick(level)

    def curve_ticks(self, level, x: float) -> tuple[str, str]:
        if self.modality == "both":  # both sigmas, and both variances, on the ticks
            sig = self.sigmas(level)
            return self.tick(level), f"{sig['vision'] ** 2:.3g}/{sig['tactile'] ** 2:.3g}"
        return super().curve_ticks(level, x)

    def perturbation(self, level, episode_seed: int):
        if self.is_default(level):
            return None
        return _Noise(self.sigmas(level), episode_rng(episode_seed, f"gaussian_noise/{self.modality}"))


class _Noise(ObservationPerturbation):
    def __init__(self, sigmas: dict[str, float], rng: np.random.Generator):
        self.sigmas, self.rng = sigmas, rng

    def apply(self, obs):
        out = dict(obs)
        if self.sigmas["vision"] > 0 and "image" in obs:
            noisy = obs["image"] + self.rng.normal(0.0, self.sigmas["vision"], obs["image"].shape)
            out["image"] = np.clip(noisy, 0.0, 1.0).astype(np.float32)
        if self.sigmas["tactile"] > 0 and "tactile" in obs:
            out["tactile"] = (obs["tactile"] + self.rng.normal(0.0, self.sigmas["tactile"], obs["tactile"].shape)
                              ).astype(np.float32)
        return out
