"""Factors: the conditions a protocol varies, one small module each, found through a registry.

A factor is either a *scene* factor, forwarded to the task's `reset(options=...)` (camera pose,
object colour, object set, door placement), or an *observation* factor, applied between the
environment and the policy at inference (Gaussian noise, constant vision, tactile ablations).
Every factor has a default level, the clean condition, which must leave the episode identical
bit for bit. Observation factors draw their randomness from the episode seed, so a rerun draws
the same noise and the clean and perturbed runs of a seed start from the same state.

A factor also owns its meaning for reports and figures: its severity axis (`severity`, and for a
factor whose severity is a standard deviation its `variance`), the axis's `unit`, `tick` labels and
`axis_title`, what it acts on (`modalities`, `acts_on`) and whether it replaces a modality's
content (`replaces`). The report reads these and names no factor; a factor it does not know (a
store written by another version) is shown through `factor_meaning`'s generic stand-in.

Observation factors do not commute (noise then a held frame freezes the noise; a held frame then
noise draws fresh noise every step), so a cell's observation factors are applied in one fixed
order whatever the protocol's design or axis names: by `stage` (ablations that replace a
modality's content, then additive noise), then by factor name, then by axis name.
"""

from __future__ import annotations

import json

import numpy as np

FACTORS: dict[str, type["Factor"]] = {}
PLUGIN_FAILURES: dict[str, str] = {}  # factor plugin (entry point) name -> why it did not import

# Application order of observation factors within a cell (see the module docstring).
STAGE_REPLACE = 1  # constant_vision, zero_tactile, frozen_tactile, tactile_dropout
STAGE_NOISE = 2  # gaussian_noise: on top of whatever the ablations left


class FactorError(ValueError):
    """A protocol asks a factor for a parameter or level it cannot take."""


def register_factor(name: str):
    def decorate(cls):
        if name in FACTORS:
            raise ValueError(f"factor {name!r} is registered twice")
        cls.name = name
        FACTORS[name] = cls
        return cls

    return decorate


def get_factor(name: str) -> type["Factor"]:
    if name not in FACTORS:
        failed = "".join(f"; factor plugin {k!r} failed to import ({why}): fix or uninstall it"
                         for k, why in sorted(PLUGIN_FAILURES.items()))
        raise FactorError(f"unknown factor {name!r}; available: {', '.join(sorted(FACTORS))}{failed}")
    return FACTORS[name]


def factor_meaning(name: str, params: dict | None = None) -> "Factor":
    """The factor `name` with `params`, to read its meaning from; for a factor this version does not
    know or parameters it refuses (a store written by another version), a generic stand-in that
    reads numbers as severities and shows every level as text."""
    try:
        return get_factor(name)(**(params or {}))
    except FactorError:
        return _GenericFactor(name, params or {})


class Factor:
    """One axis of a protocol: a factor with fixed parameters, whose level varies across cells."""

    name: str = ""
    kind: str = "observation"  # or "scene"
    params_allowed: tuple[str, ...] = ()
    tasks: tuple[str, ...] | None = None  # tasks it applies to; None = every task
    stage: int = 0  # observation factors: STAGE_REPLACE or STAGE_NOISE (scene factors act at reset)
    # The observation keys a factor can change, so a cell on a modality the policy does not read is
    # not run (it would store clean episodes under a perturbed label). Scene factors that change only
    # the rendering (camera, colour) say {"image"}; those that change the physics leave it empty:
    # every policy feels them.
    modalities: frozenset[str] = frozenset()

    def __init__(self, **params):
        unknown = set(params) - set(self.params_allowed)
        if unknown:
            allowed = ", ".join(self.params_allowed) or "none"
            raise FactorError(f"factor {self.name!r} has no parameter(s) {sorted(unknown)}; allowed: {allowed}")
        self.params = params

    # ---- levels ------------------------------------------------------------------------------
    default_level = None

    def check_level(self, level):
        """Return the level in canonical form, or raise FactorError saying what is allowed."""
        return level

    def is_default(self, level) -> bool:
        return self.check_level(level) == self.check_level(self.default_level)

    def describe(self, level) -> dict:
        """What the level means, stored with each episode (e.g. sigma and variance)."""
        return {"level": level}

    def check_task(self, task: str) -> None:
        if self.tasks is not None and task not in self.tasks:
            raise FactorError(f"factor {self.name!r} applies to tasks {list(self.tasks)}, not {task!r}")

    def check_level_for_task(self, level, task: str) -> None:
        """Raise FactorError if `level` names something `task` does not have (e.g. a colour)."""

    def acts_on(self, level) -> frozenset[str]:
        """Observation keys this level can change (empty for a scene factor that changes the physics)."""
        return self.modalities

    def option_targets(self, level) -> frozenset[str]:
        """Scene factors: what this level sets in the reset options, e.g. {'camera azimuth'}; two
        axes of one cell must not set the same target (one would silently win)."""
        return frozenset()

    def replaces(self) -> frozenset[str]:
        """Observation keys whose content this factor replaces (an ablation: a held image, zeroed
        touch), as opposed to perturbing it; empty for noise and scene factors."""
        return self.modalities if self.kind == "observation" and self.stage == STAGE_REPLACE else frozenset()

    # ---- meaning, for reports and figures ------------------------------------------------------
    @property
    def unit(self) -> str:
        """What the severity x of this factor's axes is, for axis labels."""
        return self.name + (f" {self.params['axis']}" if "axis" in self.params else "")

    def axis_title(self, axis: str) -> str:
        """A panel or axis title for an axis named `axis` of this factor: what its ticks are."""
        return axis if axis == self.unit else f"{axis} ({self.unit})"

    def numeric_axis(self, levels) -> bool:
        """Whether an axis with these levels is a severity curve (numbers, and a numeric clean level)."""
        default = self.default_level
        return (bool(levels) and all(_is_number(v) for v in levels)
                and default is not None and not isinstance(default, (dict, str, bool)))

    def severity(self, level) -> float | None:
        """A level's numeric severity (the curve's x), or None for a level that has none."""
        return float(level) if _is_number(level) else None

    def variance(self, level) -> float | None:
        """The variance a level stands for, where the severity is a standard deviation; else None."""
        return None

    def tick(self, level) -> str:
        """A level as a short tick label: 0.05, heldout."""
        return level_text(level)

    def curve_ticks(self, level, x: float) -> tuple[str, str]:
        """A severity curve's tick labels at a level whose severity is x: (on the severity axis, on
        the variance axis; "" where the factor has none)."""
        variance = self.variance(level)
        return f"{x:g}", "" if variance is None else f"{variance:.3g}"

    # ---- effect --------------------------------------------------------------------------------
    def reset_options(self, level, task: str) -> dict:
        """Scene factors: the task reset options for this level."""
        return {}

    def perturbation(self, level, episode_seed: int) -> "ObservationPerturbation | None":
        """Observation factors: a fresh per-episode perturbation (None at the default level)."""
        return None


class _GenericFactor(Factor):
    """What a report knows of an axis whose factor it cannot build: its name and parameters."""

    def __init__(self, name: str, params: dict):
        self.name, self.params = name, dict(params)


def _is_number(value) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def level_text(level) -> str:
    """A level (JSON text or value) as short text: 0.2, heldout, vision 0.05 / tactile 0.1."""
    if isinstance(level, str):
        try:
            level = json.loads(level)
        except ValueError:
            return level
    if isinstance(level, dict):
        return " / ".join(f"{k} {level_text(v)}" for k, v in level.items())
    if isinstance(level, list):
        return ", ".join(level_text(v) for v in level)
    if isinstance(level, float):
        return f"{level:g}"
    return str(level)


class ObservationPerturbation:
    """Applied to every observation of one episode, in the units the policy sees.

    `image` is float32 in [0, 1] with shape (H, W, 3); `tactile` float32 (C, 32, 32).
    """

    def first(self, obs: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        """The episode's first observation (from reset); defaults to `apply`."""
        return self.apply(obs)

    def apply(self, obs: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        raise NotImplementedError


def episode_rng(episode_seed: int, salt: str) -> np.random.Generator:
    """A generator fixed by the episode seed and the factor, independent of batch and worker.

    The whole seed is used: SeedSequence splits an int into 32-bit words, so a seed below 2**32
    gives exactly the stream it always gave (one word), and s + 2**32 no longer shares s's stream.
    """
    salt_words = [int.from_bytes(salt.encode()[i: i + 4].ljust(4, b"\0"), "little") for i in range(0, len(salt), 4)]
    return np.random.default_rng([int(episode_seed), *salt_words])


def as_number(value, what: str, minimum: float | None = None, maximum: float | None = None) -> float:
    if isinstance(value, bool):
        raise FactorError(f"{what} must be a number, got {value!r}")
    try:
        out = float(value)
    except (TypeError, ValueError):
        raise FactorError(f"{what} must be a number, got {value!r}") from None
    if not np.isfinite(out):
        raise FactorError(f"{what} must be finite, got {value!r}")
    if minimum is not None and out < minimum:
        raise FactorError(f"{what} must be >= {minimum}, got {value!r}")
    if maximum is not None and out > maximum:
        raise FactorError(f"{what} must be <= {maximum}, got {value!r}")
    return out


def as_choice(value, choices, what: str) -> str:
    if not isinstance(value, str) or value not in choices:
        raise FactorError(f"{what} must be one of {list(choices)}, got {value!r}")
    return value
