"""Whether a factor can change what a policy is shown.

A factor on a modality the policy does not read (vision noise for a touch-only policy, a camera
pose or colour for a policy without images) leaves its episodes identical to the clean ones, so a sweep that ran it would store a perfectly "robust" policy. The planner
skips such cells and a report can drop such episodes from older stores, both with these pure
functions (inputs: the factor's registered name and parameters, the level, and the observation
keys the policy reads: `PolicyInfo.obs_keys`, stored as `realized["policy_observes"]`).

A policy that reads neither images nor touch (the built-in `expert` and `random`, which read
the simulator or nothing, and state-reading privileged policies) is a reference: every cell
applies to it in a sweep (``references=True``, the default). The CI gate asks the strict
question (``references=False``): can the factor change anything this policy does? For such a
policy only factors on the physics can, so vision noise on the scripted expert is refused there.
"""

from __future__ import annotations

from typing import Iterable

from m3l_eval.perturb.base import get_factor

PERCEPTION_KEYS = frozenset({"image", "tactile"})  # what observation factors can perturb


def applies_to(factor_name: str, params: dict | None, obs_keys: Iterable[str], level=None, *,
               references: bool = True) -> bool:
    """True if an axis of factor `factor_name` with `params` can change what a policy reading
    `obs_keys` is shown: a scene factor that changes the physics always can; one that changes only
    the rendering (camera pose, colour), or an observation factor, only if it acts on one
    of the keys (at `level` when given: a `both` noise table with one sigma at 0 acts on the
    other modality only). With `references` (the default) a policy that reads neither images nor
    touch counts as reading everything (see the module docstring). Raises FactorError for an
    unknown factor or bad parameters/level."""
    factor = get_factor(factor_name)(**(params or {}))
    if factor.kind == "scene" and not factor.modalities:
        return True  # it changes the physics
    observed = frozenset(obs_keys or ())
    if references and not observed & PERCEPTION_KEYS:
        return True  # a reference policy: see the module docstring
    keys = factor.modalities if level is None else factor.acts_on(level)
    return bool(keys & observed)


def cell_applies(axes: Iterable[tuple[str, dict | None, object]], obs_keys: Iterable[str], *,
                 references: bool = True) -> bool:
    """True if a cell, given as (factor name, params, level) for each of its perturbed axes, can
    change the policy's episodes: the clean cell, any cell with a factor on the physics, or any cell
    with a factor on a key the policy reads (`references`: as in `applies_to`)."""
    axes = list(axes)
    obs_keys = tuple(obs_keys or ())
    return not axes or any(applies_to(name, params, obs_keys, level, references=references)
                           for name, params, level in axes)
