"""Does a trained insertion policy's representation know where the hole is?

Draws N in-domain resets (the hole offset varies over 5 x 5 cm), takes the first observation
(repeated over the frame stack, as at a reset), and fits ridge regressions to the hole's (x, y)
from the image's pixels themselves (what a linear read of the input gets) and from stages of the
checkpoint's network: the image stem's tokens, the encoder's image tokens,
the pooled features the policy head reads, and the policy's mean action itself (its x, y targets,
an affine fit: how much of the hole the policy acts on). Reports held-out R^2 and RMSE (mm) per
axis, how much each stage's values vary over resets against their size (the probe standardises,
a policy head does not), and the policy's action standard deviation. The hole has to be found to within ~4 mm
(1.5 mm clearance + 3 mm chamfer) for the peg to go in.

    python tools/insertion_probe.py training/insertion_v1-m3l-s8.safetensors [--resets 800] [--figure probe.png]

Works on either version of the task (the checkpoint's own). With `--figure`, it also draws the mean
action's x, y gripper targets at the first step against the hole's x, y over the held-out resets:
a policy that acts on the hole puts its points on the diagonal.
"""

from __future__ import annotations

import argparse

import gymnasium as gym
import numpy as np
import torch

import m3l_eval.envs  # noqa: F401  (registers the tasks)
from m3l_eval.envs import get_task
from m3l_eval.train.checkpoint import load_agent, obs_to_torch

INSERTION_TASKS = ("insertion", "insertion_v1")


def ridge_r2(X: np.ndarray, y: np.ndarray, n_train: int, lam: float = 1e-2):
    """Held-out R^2 and RMSE per column of y, of a ridge fit on the first n_train rows (standardised
    features, an unpenalised intercept)."""
    mean, std = X[:n_train].mean(0), X[:n_train].std(0)
    # Features (nearly) constant on the fitted resets carry nothing; standardised, they would blow up
    # on the held-out ones (dead ReLU channels of an e2e stem did: R^2 -2e4).
    live = std > 1e-3 * std.max()
    X = (X[:, live] - mean[live]) / std[live]
    a, b, b_mean = X[:n_train], y[:n_train] - y[:n_train].mean(0), y[:n_train].mean(0)
    w = np.linalg.solve(a.T @ a + lam * n_train * np.eye(X.shape[1]), a.T @ b)
    err = X[n_train:] @ w + b_mean - y[n_train:]
    return 1 - (err ** 2).mean(0) / y[n_train:].var(0), np.sqrt((err ** 2).mean(0))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("checkpoint")
    parser.add_argument("--resets", type=int, default=800)
    parser.add_argument("--figure", help="PNG: the mean action's x, y targets against the hole's (held-out resets)")
    args = parser.parse_args()
    torch.set_num_threads(1)
    agent, meta = load_agent(args.checkpoint)
    if meta["task"] not in INSERTION_TASKS:
        raise SystemExit(f"{args.checkpoint}: a {meta['task']} policy; this probe is for {', '.join(INSERTION_TASKS)}")
    extractor = agent.extractor
    if not hasattr(extractor, "mae"):
        raise SystemExit(f"{args.checkpoint}: a {meta['method']} policy has no MAE encoder to probe")
    keys, stack = meta["obs_spec"]["keys"], meta["obs_spec"]["frame_stack"]
    env = gym.make(get_task(meta["task"]).env_id)
    obs, holes = {k: [] for k in keys}, []
    for i in range(args.resets):
        o, info = env.reset(seed=50_000 + i)
        for k in keys:
            obs[k].append(np.repeat(o[k][None], stack, 0))
        holes.append(info["factors"]["hole_offset"])
    workspace = env.unwrapped.target_for_action
    env.close()
    holes = np.array(holes)
    mae = extractor.mae
    with torch.no_grad():
        batch = obs_to_torch({k: np.stack(v) for k, v in obs.items()}, keys)
        per = mae.cfg.grid ** 2
        image = batch["image"][:, -1].float()  # (B, 64, 64, 3), the latest frame
        stages = {
            "image pixels (32x32 rgb)": image.reshape(-1, 32, 2, 32, 2, 3).mean((2, 4)).flatten(1),
            "image stem tokens": mae.image_stem(mae.inputs(batch)[0]).flatten(1),
            "encoder image tokens": mae.embed(batch, extractor.policy_modalities)[:, :per].flatten(1),
            "pooled policy features": extractor(batch),
            "mean action x, y": agent.act_mean(batch)[:, :2],
        }
    n_train = int(0.75 * args.resets)
    print(f"{meta['task']} {meta['method']} seed {meta['training_seed']} at {meta['env_steps']:,} steps; "
          f"{n_train} resets to fit, {args.resets - n_train} held out")
    for name, features in stages.items():
        r2, rmse = ridge_r2(features.numpy(), holes, n_train)
        # The ridge standardises its inputs, so it reads what a network head may not: how much the
        # values really vary over resets, against their size (1-5 % for trained runs' pooled features).
        spread, size = features.std(0).mean().item(), features.abs().mean().item()
        print(f"  {name:24s} dim {features.shape[1]:5d}  R^2 x {r2[0]:.2f} y {r2[1]:.2f}  "
              f"RMSE x {rmse[0] * 1e3:.1f} mm y {rmse[1] * 1e3:.1f} mm  (std over resets {spread:.2g}, |value| {size:.2g})")
    std = agent.actor_logstd.detach().exp().flatten().numpy()
    print(f"  action std (policy units, [-1, 1] per axis): {', '.join(f'{v:.3f}' for v in std)}")
    if args.figure:
        actions = stages["mean action x, y"].numpy()
        targets = np.array([workspace(np.array([ax, ay, -1.0]))[:2] for ax, ay in actions])
        _draw(args.figure, holes[n_train:], targets[n_train:], ridge_r2(actions, holes, n_train)[0], meta)


def _draw(path: str, holes: np.ndarray, targets: np.ndarray, r2: np.ndarray, meta: dict) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(7.0, 3.4), constrained_layout=True)
    for i, (ax, name) in enumerate(zip(axes, "xy")):
        ax.scatter(holes[:, i] * 1e3, targets[:, i] * 1e3, s=6, alpha=0.6)
        ax.plot([0, 50], [0, 50], color="0.5", lw=0.8, ls="--", label="target = hole")
        ax.set_xlabel(f"hole {name} (mm)")
        ax.set_ylabel(f"mean action's {name} target at step 0 (mm)")
        ax.set_title(f"{name}: held-out R$^2$ {r2[i]:.2f}", fontsize=9)
    axes[0].legend(fontsize=7, loc="upper left")
    fig.suptitle(f"{meta['task']} {meta['method']} seed {meta['training_seed']}, {meta['env_steps']:,} steps",
                 fontsize=10)
    fig.savefig(path, dpi=120)
    print(f"  figure: {path}")


if __name__ == "__main__":
    main()
