"""Example observations under each perturbation of a protocol: this module renders the task.

The rest of :mod:`m3l_eval.report` reads only the store; this one rebuilds the protocol from the
text the store kept with its runs, resets the task on the protocol's first episode seed with each
cell's scene options, steps it a few times (the task's scripted expert when it has one, else zero
actions), and applies the cell's observation perturbations exactly as the episode runner does, so
the figure shows what the policy saw.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np

from m3l_eval.report.analysis import condition_label

DEFAULT_STEPS = 15


def _protocol(protocol_text: str, name: str):
    from m3l_eval.evaluate import parse_protocol
    from m3l_eval.report.analysis import parse_protocol_text

    return parse_protocol(parse_protocol_text(protocol_text), source=f"<protocol {name!r} from the store>")


def observation_examples(protocol_text: str, protocol_name: str, task: str, cell_keys=None,
                         steps: int = DEFAULT_STEPS, episode_seed: int | None = None) -> list[dict]:
    """One example per cell: ``{'label', 'cell', 'group', 'group_title', 'tick', 'acts_on', 'image' (H, W, 3)
    in [0, 1], 'tactile' (C, 32, 32)}``: ``group`` names the cell's axes, ``tick`` its levels as the
    figures' tick labels say them, ``acts_on`` the observations its factors change (empty for a factor
    on the physics), for :func:`m3l_eval.report.plots.example_rows`.

    ``cell_keys`` limits the cells (store ``cell`` JSON keys; shown in the protocol's order); ``steps`` is how
    many steps to take before the observation is shown (perturbations are applied from the reset on).
    """
    from m3l_eval.envs import get_task
    from m3l_eval.envs.experts import scripted_observations
    from m3l_eval.evaluate.frames import to_policy_units

    from m3l_eval.report.analysis import axes_from_protocol_text

    protocol = _protocol(protocol_text, protocol_name)
    info = axes_from_protocol_text(protocol_text)
    spec = get_task(task)
    seed = protocol.seeds[0] if episode_seed is None else int(episode_seed)
    cells = list(protocol.cells)
    if cell_keys is not None:  # the protocol's order, limited to the cells asked for
        wanted = set(cell_keys)
        cells = [c for c in cells if c.key in wanted]
    keys = ("image", "tactile")
    env = gym.make(spec.env_id, obs_keys=keys)
    examples = []
    try:
        for cell in cells:
            obs, _ = env.reset(seed=seed, options=protocol.reset_options(cell, spec.name))
            perturbations = [p for p in (protocol.axes[a].factor.perturbation(level, seed) for a, level in cell.levels
                                         if protocol.axes[a].factor.kind == "observation") if p is not None]
            seen = to_policy_units(obs, keys)
            for p in perturbations:
                seen = p.first(seen)
            for obs in scripted_observations(env, spec.name, steps):
                seen = to_policy_units(obs, keys)
                for p in perturbations:
                    seen = p.apply(seen)
            examples.append({"label": condition_label(cell.key), "cell": cell.key, **_grouping(cell, protocol, info),
                             "image": np.asarray(seen["image"]), "tactile": np.asarray(seen["tactile"])})
    finally:
        env.close()
    return examples


def _grouping(cell, protocol, info) -> dict:
    """How a cell's example is placed in an examples grid (see :func:`observation_examples`)."""
    if not cell.levels:
        return {"group": "clean", "group_title": "clean", "tick": "clean", "acts_on": []}
    names = [a for a, _ in cell.levels]
    ticks = [info[a].tick(level) if a in info else str(level) for a, level in cell.levels]
    acts = set()
    for a, level in cell.levels:
        acts |= set(protocol.axes[a].factor.acts_on(level))
    group = "+".join(names)
    return {"group": group, "group_title": info[names[0]].title if len(names) == 1 and names[0] in info else group,
            "tick": "; ".join(ticks), "acts_on": sorted(acts)}
