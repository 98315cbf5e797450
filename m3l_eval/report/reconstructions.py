"""MAE reconstructions (original, masked, reconstruction) for image and touch: loads a checkpoint and
renders its task, so it lives apart from the store-only report code.

The MAE masks convolutional features, not raw input (M3L): the "masked" row shows the input with
the patches whose tokens were masked greyed out (image) or zeroed (touch), the paper's Fig. 13
convention. Masks are random; ``seed`` fixes them.
"""

from __future__ import annotations

import numpy as np

MAE_METHODS = ("m3l", "m3l-vision", "vision-mae", "touch-mae")


class NoReconstruction(ValueError):
    """The checkpoint has no trained MAE (or cannot be loaded)."""


def render_observations(task: str, keys, frame_stack: int, n: int, seed: int = 0, steps: int = 15) -> dict:
    """A batch of ``n`` stacked observations in policy units, episode seeds seed..seed+n-1, after
    ``steps`` steps of the task's expert (zero actions for tasks without one)."""
    import gymnasium as gym

    from m3l_eval.envs import get_task
    from m3l_eval.envs.experts import scripted_observations
    from m3l_eval.evaluate.frames import FrameStack, to_policy_units

    spec = get_task(task)
    keys = tuple(k for k in keys if k in ("image", "tactile"))
    env = gym.make(spec.env_id, obs_keys=keys)
    batch = []
    try:
        for i in range(n):
            obs, _ = env.reset(seed=seed + i)
            stack = FrameStack(frame_stack)
            stacked = stack.reset(to_policy_units(obs, keys))
            for obs in scripted_observations(env, spec.name, steps):
                stacked = stack.push(to_policy_units(obs, keys))
            batch.append(stacked)
    finally:
        env.close()
    return {k: np.stack([b[k] for b in batch]) for k in keys}


def mae_reconstruction_panels(checkpoint, n_examples: int = 4, seed: int = 0, steps: int = 15) -> tuple[list[dict], dict]:
    """Panels for :func:`m3l_eval.report.plots.plot_reconstructions` and the checkpoint's metadata."""
    import torch

    from m3l_eval.train.checkpoint import CheckpointError, load_agent, obs_to_torch

    try:
        agent, meta = load_agent(checkpoint)
    except CheckpointError as err:
        raise NoReconstruction(str(err)) from None
    if meta["method"] not in MAE_METHODS or getattr(agent.extractor, "mae", None) is None:
        raise NoReconstruction(f"{checkpoint}: method {meta['method']!r} trains no MAE")
    mae = agent.extractor.mae
    keys = meta["obs_spec"]["keys"]
    obs = render_observations(meta["task"], keys, int(meta["obs_spec"]["frame_stack"]), n_examples, seed, steps)
    torch.manual_seed(seed)
    with torch.no_grad():
        out = mae.reconstruct(obs_to_torch(obs, keys))
    from m3l_eval.models.tokens import TACTILE_SCALE, TACTILE_SHIFT

    panels = []
    for name, parts in out.items():
        original = parts["input"][:, -3:].cpu().numpy()  # the last stacked frame
        reconstruction = parts["reconstruction"][:, -3:].cpu().numpy()
        visible = parts["visible"].cpu().numpy()
        size = original.shape[-1]
        patch = size // visible.shape[-1]
        mask = np.kron(visible, np.ones((patch, patch)))[:, None]  # (B, 1, H, W), 1 = visible
        if name == "image":
            masked = original * mask + 0.5 * (1 - mask)
            to_hwc = lambda a: [np.transpose(x, (1, 2, 0)) for x in a]  # noqa: E731
            panels.append({"modality": name, "original": to_hwc(original), "masked": to_hwc(masked),
                           "reconstruction": to_hwc(reconstruction), "visible_fraction": float(visible.mean())})
        else:  # back from the MAE's normalised units to the policy's, so arrows read as shear
            back = lambda a: a * TACTILE_SCALE - TACTILE_SHIFT  # noqa: E731
            panels.append({"modality": name, "original": list(back(original)), "masked": list(back(original) * mask),
                           "reconstruction": list(back(reconstruction)), "visible_fraction": float(visible.mean())})
    return panels, meta
