"""Simulated results stores for report tests: episodes drawn from known true success rates.

Each (policy, episode seed) draws one latent u ~ U(0, 1) shared by all cells, and the episode
succeeds in a cell when u < that cell's true rate: common random numbers, so clean and perturbed
episodes are paired the way a real sweep pairs them (a perturbation only breaks episodes).
"""

from __future__ import annotations

import json

import numpy as np

from m3l_eval.store import ResultsStore

NOISE_TOML = """name = "simnoise"
description = "simulated"
task = "insertion"
episodes = {episodes}
first_seed = 1000

[axes.vision]
factor = "gaussian_noise"
modality = "vision"
levels = [0.0, 0.1, 0.2, 0.4]

[axes.pegs]
factor = "object_set"
levels = ["train", "heldout"]
"""

# cell key -> (factor, level JSON, realized observation description)
NOISE_CELLS = {
    "{}": ("clean", "0"),
    '{"vision":0.1}': ("vision", "0.1"),
    '{"vision":0.2}': ("vision", "0.2"),
    '{"vision":0.4}': ("vision", "0.4"),
    '{"pegs":"heldout"}': ("pegs", '"heldout"'),
}


def fill_store(path, rates: dict, *, seeds_per_method: dict | None = None, episodes: int = 40, rng=0,
               protocol_text: str | None = None, protocol: str = "simnoise", task: str = "insertion",
               cells: dict = NOISE_CELLS, seed_sd: float = 0.0, first_seed: int = 1000, sources: dict | None = None,
               success_return: float = 0.0):
    """Write simulated episodes: ``rates[method][cell] = true rate``; returns the true per-seed rates.

    ``seed_sd`` adds between-seed variation (a per-seed shift of every cell's rate, clipped). An episode's
    return is its latent u, plus ``success_return`` if it succeeds."""
    gen = np.random.default_rng(rng)
    seeds_per_method = seeds_per_method or {m: 1 for m in rates}
    text = protocol_text if protocol_text is not None else NOISE_TOML.format(episodes=episodes)
    truth = {}
    with ResultsStore(path) as store:
        run_id = store.start_run(protocol, "simdigest", text, {"simulated": True})
        for method, by_cell in rates.items():
            for s in range(seeds_per_method[method]):
                digest = f"sim:{task}:{method}:{s}"
                source = (sources or {}).get((method, s), f"sim-{method}-s{s}")
                store.add_policy(digest, source, task, method, s, 1000, {})
                shift = gen.normal(0.0, seed_sd) if seed_sd else 0.0
                u = gen.uniform(size=episodes)
                rows = []
                for cell, (factor, level) in cells.items():
                    p = float(np.clip(by_cell[cell] + shift, 0.0, 1.0))
                    truth[(method, s, cell)] = p
                    levels = json.loads(cell)
                    observation = {a: ({"modality": "vision", "sigma_vision": v, "sigma_tactile": 0.0,
                                        "variance_vision": v * v, "variance_tactile": 0.0} if a == "vision" else
                                       {"level": v}) for a, v in levels.items()}
                    for i in range(episodes):
                        rows.append({"run_id": run_id, "policy_digest": digest, "task": task, "method": method,
                                     "training_seed": s, "protocol": protocol, "cell": cell, "factor": factor,
                                     "level": level, "episode_seed": first_seed + i, "deterministic": True,
                                     "success": bool(u[i] < p), "episode_return": float(u[i]) + success_return * float(u[i] < p),
                                     "length": 100,
                                     "realized": {"task": {}, "observation": observation}})
                store.add_episodes(rows)
    return truth
