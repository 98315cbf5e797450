"""PPO with the joint MAE update of M3L (Algorithm 1), readable top to bottom like CleanRL's
`ppo_continuous_action.py`: collect a rollout with the current policy (the encoder sees unmasked
inputs), then for M epochs over minibatches take one optimiser step on
    PPO loss (clipped surrogate + vf_coef * value loss - ent_coef * entropy) + MAE loss
computed on the same minibatch, gradients clipped jointly. GAE, reward normalisation by the
running std of the discounted return, truncated episodes bootstrapped from their final state.
"""

from __future__ import annotations

import csv
import json
import os
import time
from pathlib import Path

import numpy as np
import torch
from safetensors import SafetensorError
from safetensors.torch import load_file, save_file

from m3l_eval.envs import get_task
from m3l_eval.evaluate.episodes import run_episodes
from m3l_eval.evaluate.policies import PolicyInfo
from m3l_eval.evaluate.protocol import parse_protocol
from m3l_eval.models import ModelSpec, get_method
from m3l_eval.signals import check_signals
from m3l_eval.stats import wilson_interval
from m3l_eval.torch_threads import torch_threads
from m3l_eval.train.allocator import keep_freed_memory
from m3l_eval.train.checkpoint import CheckpointError, load_agent, obs_to_torch, read_metadata, save_checkpoint
from m3l_eval.train.deadline import Deadline
from m3l_eval.train.interrupts import HeldInterrupt, StopOnTerm
from m3l_eval.train.policy import AgentPolicy
from m3l_eval.train.presets import TrainConfig
from m3l_eval.train.rollout_storage import RolloutStorage
from m3l_eval.train.run_files import paths_for, run_files_in_the_way
from m3l_eval.train.run_lock import RunLockError, training_lock
from m3l_eval.train.vec import final_info, final_observation, make_vec_env

EVAL_FIRST_SEED = 1_000_000  # evaluation episodes use seeds no training reset draws from
CURVE_FIELDS = ["env_steps", "wall_time_s", "eval_success_rate", "eval_ci_low", "eval_ci_high", "eval_episodes",
                "eval_mean_return", "train_success_rate", "train_episodes", "policy_loss", "value_loss",
                "entropy", "mae_loss", "image_mse", "tactile_mse", "approx_kl", "steps_per_s"]


class RunningMeanStd:
    def __init__(self):
        self.mean, self.var, self.count = 0.0, 1.0, 1e-4

    def update(self, x: np.ndarray) -> None:
        batch_mean, batch_var, n = float(np.mean(x)), float(np.var(x)), len(x)
        delta, total = batch_mean - self.mean, self.count + n
        self.mean += delta * n / total
        self.var = (self.var * self.count + batch_var * n + delta ** 2 * self.count * n / total) / total
        self.count = total


def _selection_key(evaluation: dict) -> tuple[float, float]:
    """How evaluations rank for the best checkpoint: success rate, then mean return (SB3's
    EvalCallback ranks by mean reward alone; success is what this toolkit reports)."""
    return (evaluation["eval_success_rate"], evaluation["eval_mean_return"])


def model_spec(method: str, cfg: TrainConfig, action_dim: int, n_tactile: int, state_size: int,
               encoder: dict | None = None) -> ModelSpec:
    return ModelSpec(method=method, action_dim=action_dim, n_tactile=n_tactile, state_size=state_size,
                     log_std_init=cfg.log_std_init, readout=cfg.readout,
                     ppo_trains_encoder=cfg.ppo_trains_encoder, feature_norm=cfg.feature_norm, encoder=encoder,
                     **cfg.architecture())


def resolve_device(device: str) -> str:
    if device == "auto":
        return "cuda" if torch.cuda.is_available() else "cpu"
    return device


def evaluate_agent(agent, info: PolicyInfo, task: str, episodes: int, device: str) -> dict:
    protocol = parse_protocol({"name": "train-eval", "task": task, "episodes": episodes,
                               "first_seed": EVAL_FIRST_SEED})
    results = run_episodes(AgentPolicy(agent, info, device), task, protocol, protocol.cells[0], protocol.seeds)
    agent.train()
    wins = sum(r.success for r in results)
    ci = wilson_interval(wins, len(results))
    return {"eval_success_rate": wins / len(results), "eval_ci_low": ci.low, "eval_ci_high": ci.high,
            "eval_episodes": len(results), "eval_mean_return": float(np.mean([r.episode_return for r in results]))}



def _resume_curve(path: Path, step: int) -> tuple[list[float], int | None]:
    """A run killed without saving (SIGKILL, power) wrote curve rows for updates its checkpoint does
    not hold; the resume redoes those updates, so their rows go: one row per update, wall time rising.
    Returns the kept rows' wall times (the last can exceed the checkpoint's, which was saved before
    that step's evaluation ran, and the resumed rows must not go back in time; their gaps are the run's
    cycle lengths, for --stop-by). And the step of
    the last kept evaluation (None for none): the resumed run evaluates eval_every steps after it, as
    the run would have without the stop."""
    with open(path, newline="") as handle:
        reader = csv.DictReader(handle)
        fields, rows = reader.fieldnames, list(reader)
    kept = [r for r in rows if r.get("env_steps") and float(r["env_steps"]) <= step]
    walls = [float(r["wall_time_s"]) for r in kept if r.get("wall_time_s")]
    evaluated = [int(float(r["env_steps"])) for r in kept if r.get("eval_success_rate")]
    last_eval = evaluated[-1] if evaluated else None
    if fields is None or len(kept) == len(rows):
        return walls, last_eval
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "w", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=fields)
        writer.writeheader()
        writer.writerows(kept)
    os.replace(tmp, path)
    return walls, last_eval

def train(task: str, method: str, seed: int, cfg: TrainConfig, out, **options) -> Path:
    """Train the run at `out` (with resume=True, go on where its checkpoint stands), holding it
    against a second process for as long as it trains (train/run_lock.py). Options: `_train`'s."""
    try:
        # Built on one thread, as evaluation runs (torch_threads.py: init bits depend on the count);
        # the loop sets its own counts, and the caller's comes back at the end.
        with training_lock(out), torch_threads(1):
            return _train(task, method, seed, cfg, out, **options)
    except RunLockError as err:
        raise CheckpointError(str(err)) from None


def _train(task: str, method: str, seed: int, cfg: TrainConfig, out, *, resume: bool = False, device: str = "auto",
           preset_name: str = "custom", progress: bool = True, log=print, encoder_path=None,
           deadline: Deadline | None = None) -> Path:
    """`deadline` (--stop-by): stop, saved, before a cycle that would not end by it (train/deadline.py)."""
    spec_task = get_task(task)
    method_spec = get_method(method)
    encoder_cfg, encoder_tensors = None, None
    if method == "frozen":
        from m3l_eval.models.frozen import FrozenEncoderError, read_encoder_file

        if encoder_path is None:
            raise FrozenEncoderError("the frozen method needs a pretrained encoder file: pass --encoder PATH")
        vit_cfg, encoder_tensors = read_encoder_file(encoder_path)
        encoder_cfg = vit_cfg.to_dict()
    device = resolve_device(device)
    out = Path(out)
    paths = paths_for(out)
    in_the_way = run_files_in_the_way(out, resume)
    if in_the_way:  # nothing stored is overwritten, and a resume never mixes two runs' curves
        raise CheckpointError(in_the_way)
    keep_freed_memory()  # the update reuses its memory instead of faulting in fresh pages (train/allocator.py)
    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)

    obs_keys = method_spec.obs_keys
    envs = make_vec_env(spec_task.env_id, obs_keys, cfg.n_envs, cfg.frame_stack)
    space = envs.single_observation_space
    action_dim = int(np.prod(envs.single_action_space.shape))
    n_tactile = space["tactile"].shape[-3] // 3 if "tactile" in space.spaces else 0
    state_size = space["state"].shape[-1] if "state" in space.spaces else 0
    spec = model_spec(method, cfg, action_dim, n_tactile, state_size, encoder_cfg)
    agent = method_spec.build(spec)
    if encoder_tensors is not None:
        agent.extractor.load_encoder(encoder_tensors)
    agent.to(device)
    optimizer = torch.optim.Adam([p for p in agent.parameters() if p.requires_grad], lr=cfg.lr, eps=1e-5)
    obs_spec = {"keys": list(obs_keys), "frame_stack": cfg.frame_stack,
                "shapes": {k: list(space[k].shape) for k in obs_keys}, "action_dim": action_dim}
    info = PolicyInfo(task=spec_task.name, method=method, training_seed=seed, digest="training",
                      obs_keys=obs_keys, frame_stack=cfg.frame_stack)
    return_rms, global_step, wall_before = RunningMeanStd(), 0, 0.0
    recent_success: list[bool] = []  # the last 100 training episodes' success, kept across a resume
    train_config = {**cfg.to_dict(), "preset": preset_name}

    best_key = None  # the best evaluation so far
    try:
        if resume and paths["checkpoint"].is_file():
            global_step, wall_before, best_key, recent_success, rng = _resume(
                paths, out, agent, optimizer, return_rms, spec_task.name, method, seed, device, log, rng)
        elif resume:
            log(f"nothing to resume at {out}; starting from scratch")
    except BaseException:
        envs.close(terminate=True)
        raise

    num_steps = cfg.rollout // cfg.n_envs
    batch = num_steps * cfg.n_envs
    storage = RolloutStorage(num_steps, cfg.n_envs, space, obs_keys)
    actions = torch.zeros((num_steps, cfg.n_envs, action_dim))
    logprobs, rewards, dones, values = (torch.zeros((num_steps, cfg.n_envs)) for _ in range(4))
    discounted = np.zeros(cfg.n_envs)

    next_obs, _ = envs.reset(seed=int(seed * 100_003 + global_step))
    first_step = global_step
    next_done = torch.zeros(cfg.n_envs)
    start = time.time()
    last_eval = (global_step // cfg.eval_every) * cfg.eval_every if global_step else -1
    last_ckpt = global_step
    # Update threads: 1 by default. Extra intra-op threads only pay when every core is idle during the
    # update; on a shared machine they make each op wait on a busy core (measured 30x slower).
    threads = int(os.environ.get("M3L_TRAIN_THREADS", "1"))
    bar = _progress(progress, cfg.total_steps, global_step, out.name)
    curve_exists = paths["curve"].is_file() and resume
    if curve_exists:
        walls, last_logged_eval = _resume_curve(paths["curve"], global_step)
        wall_before = max([wall_before, *walls[-1:]])
        if deadline is not None:
            deadline.learn_cycles(walls[-3:])
        if last_logged_eval is not None:
            last_eval = last_logged_eval

    def save(step: int, losses: dict) -> None:
        wall = wall_before + time.time() - start
        save_checkpoint(paths["checkpoint"], agent, task=spec_task.name, method=method, training_seed=seed,
                        env_steps=step, train_config=train_config, model_spec=spec, obs_spec=obs_spec,
                        wall_time_s=wall)
        flat, groups = _flatten_optimizer(optimizer.state_dict())
        extra = {"global_step": step, "wall_time_s": wall, "optimizer_groups": groups,
                 "return_rms": [return_rms.mean, return_rms.var, return_rms.count],
                 "rng_state": rng.bit_generator.state, "recent_success": [int(s) for s in recent_success]}
        flat["extra"] = torch.tensor(list(json.dumps(extra).encode()), dtype=torch.uint8)
        flat["torch_rng"] = torch.get_rng_state()
        tmp = paths["state"].with_name(paths["state"].name + ".tmp")
        save_file(flat, str(tmp))
        os.replace(tmp, paths["state"])

    def keep_if_best(step: int, evaluation: dict) -> None:
        """SB3's EvalCallback(best_model_save_path): the weights of the best evaluation so far, beside
        the last ones. Picked on the evaluation seeds; the model card tests on seeds disjoint from them."""
        nonlocal best_key
        if not evaluation or (best_key is not None and _selection_key(evaluation) <= best_key):
            return
        selection = {"env_steps": step, "first_seed": EVAL_FIRST_SEED, "deterministic": True,
                     **{k: evaluation[k] for k in ("eval_success_rate", "eval_mean_return", "eval_episodes")}}
        save_checkpoint(paths["best"], agent, task=spec_task.name, method=method, training_seed=seed,
                        env_steps=step, train_config=train_config, model_spec=spec, obs_spec=obs_spec,
                        wall_time_s=wall_before + time.time() - start, selection=selection)
        best_key = _selection_key(evaluation)

    def log_curve(row: dict) -> None:
        nonlocal curve_exists
        paths["curve"].parent.mkdir(parents=True, exist_ok=True)
        with open(paths["curve"], "a" if curve_exists else "w", newline="") as handle:
            writer = csv.DictWriter(handle, fieldnames=CURVE_FIELDS)
            if not curve_exists:
                writer.writeheader()
                curve_exists = True
            writer.writerow({k: row.get(k, "") for k in CURVE_FIELDS})

    losses: dict = {}
    # The weights are those of `updated_at` env steps, except while an update is under way: an
    # interrupt (Ctrl-C, SIGINT) saves them, so a resume loses no finished update; one that arrives
    # during an update is held until the update ends (`HeldInterrupt`).
    updated_at, in_update = global_step, False
    held, ran_to_the_end, stopped_for_deadline = HeldInterrupt(log), False, False
    stop_on_term = StopOnTerm()  # SIGTERM saves and stops like Ctrl-C, until `finally` restores it
    stop_on_term.install()
    try:
        if global_step == 0 and cfg.eval_episodes > 0:
            evaluation = evaluate_agent(agent, info, spec_task.name, cfg.eval_episodes, device)
            keep_if_best(0, evaluation)
            log_curve({"env_steps": 0, "wall_time_s": 0.0, **evaluation})
            last_eval = 0
        while global_step < cfg.total_steps:
            if deadline is not None:
                if not deadline.allows_another():
                    stopped_for_deadline = True
                    break
                deadline.start_cycle()
            if device == "cpu":
                torch.set_num_threads(1)  # env workers own the cores while collecting
            # Feature statistics (feature_norm) are gathered on this rollout and take effect after its update.
            with agent.observing_features():
                for step in range(num_steps):
                    check_signals()  # a Ctrl-C caught on another thread is acted on here (m3l_eval/signals.py)
                    storage.put(step, next_obs)
                    dones[step] = next_done
                    with torch.no_grad():
                        obs_t = obs_to_torch(next_obs, obs_keys, device)
                        action, logprob, _, value = agent.get_action_and_value(obs_t)
                    values[step] = value.flatten().cpu()
                    actions[step], logprobs[step] = action.cpu(), logprob.cpu()
                    next_obs, reward, terminated, truncated, infos = envs.step(action.cpu().numpy())
                    reward = np.asarray(reward, dtype=np.float64)
                    finished = np.logical_or(terminated, truncated)
                    for i in np.nonzero(finished)[0]:
                        recent_success.append(bool(final_info(infos, i, "is_success", False)))
                        if truncated[i] and not terminated[i]:
                            final = final_observation(infos, i, obs_keys)
                            if final is not None:  # bootstrap the cut-off return from the final state
                                with torch.no_grad():
                                    v = agent.get_value(obs_to_torch({k: final[k][None] for k in obs_keys}, obs_keys, device))
                                reward[i] += cfg.gamma * float(v) * (np.sqrt(return_rms.var + 1e-8) if cfg.norm_reward else 1.0)
                    recent_success = recent_success[-100:]
                    if cfg.norm_reward:
                        discounted = discounted * cfg.gamma + reward
                        return_rms.update(discounted)
                        discounted[finished] = 0.0
                        reward = np.clip(reward / np.sqrt(return_rms.var + 1e-8), -10.0, 10.0)
                    rewards[step] = torch.as_tensor(reward, dtype=torch.float32)
                    next_done = torch.as_tensor(finished, dtype=torch.float32)
                    global_step += cfg.n_envs
                    if bar is not None:
                        bar.update(cfg.n_envs)

            # Held from here, not from the first minibatch: a stop that lands once the rollout is
            # complete (while its returns are computed) keeps the rollout and saves after its update.
            in_update = True
            held.hold()
            with torch.no_grad():
                next_value = agent.get_value(obs_to_torch(next_obs, obs_keys, device)).flatten().cpu()
            advantages = torch.zeros_like(rewards)
            last = torch.zeros(cfg.n_envs)
            for t in reversed(range(num_steps)):
                not_done = 1.0 - (next_done if t == num_steps - 1 else dones[t + 1])
                next_v = next_value if t == num_steps - 1 else values[t + 1]
                delta = rewards[t] + cfg.gamma * next_v * not_done - values[t]
                last = delta + cfg.gamma * cfg.gae_lambda * not_done * last
                advantages[t] = last
            returns = advantages + values

            if device == "cpu":
                torch.set_num_threads(threads)  # the envs wait during the update: use every core
            b_actions, b_logprobs = actions.reshape(batch, action_dim), logprobs.reshape(batch)
            b_adv, b_returns = advantages.reshape(batch), returns.reshape(batch)
            stats = {"policy_loss": [], "value_loss": [], "entropy": [], "mae_loss": [], "image_mse": [],
                     "tactile_mse": [], "approx_kl": []}
            for _ in range(cfg.epochs):
                order = rng.permutation(batch)
                for lo in range(0, batch, cfg.batch_size):
                    check_signals()  # runs the held handler: a first Ctrl-C marks itself pending
                    idx = order[lo: lo + cfg.batch_size]
                    mb = obs_to_torch(storage.minibatch(idx), obs_keys, device)
                    new_logprob, entropy, new_value, aux, aux_info = agent.evaluate_actions(
                        mb, b_actions[idx].to(device), cfg.mae_batch_size)
                    log_ratio = new_logprob - b_logprobs[idx].to(device)
                    ratio = log_ratio.exp()
                    adv = b_adv[idx].to(device)
                    adv = (adv - adv.mean()) / (adv.std() + 1e-8)
                    pg_loss = torch.max(-adv * ratio, -adv * ratio.clamp(1 - cfg.clip, 1 + cfg.clip)).mean()
                    v_loss = 0.5 * ((new_value.flatten() - b_returns[idx].to(device)) ** 2).mean()
                    ent = entropy.mean()
                    loss = pg_loss + cfg.vf_coef * v_loss - cfg.ent_coef * ent + aux
                    optimizer.zero_grad()
                    loss.backward()
                    torch.nn.utils.clip_grad_norm_([p for p in agent.parameters() if p.requires_grad],
                                                   cfg.max_grad_norm)
                    optimizer.step()
                    with torch.no_grad():
                        stats["approx_kl"].append(float(((ratio - 1) - log_ratio).mean()))
                    stats["policy_loss"].append(pg_loss.item())
                    stats["value_loss"].append(v_loss.item())
                    stats["entropy"].append(ent.item())
                    stats["mae_loss"].append(float(aux.detach()))
                    for key in ("image_mse", "tactile_mse"):
                        if key in aux_info:
                            stats[key].append(float(aux_info[key].detach()))
            losses = {k: float(np.mean(v)) for k, v in stats.items() if v}
            agent.commit_feature_statistics()  # feature_norm: the next rollout reads this one's statistics
            updated_at, in_update = global_step, False
            interrupted = held.release()  # a Ctrl-C during the update: record it, save, then stop
            elapsed = time.time() - start
            losses["steps_per_s"] = (global_step - first_step) / max(elapsed, 1e-9)
            if bar is not None:
                bar.set_postfix(success=f"{np.mean(recent_success):.0%}" if recent_success else "-",
                                mae=f"{losses.get('mae_loss', 0):.3f}")
            if global_step - last_ckpt >= cfg.checkpoint_every or global_step >= cfg.total_steps:
                save(global_step, losses)
                last_ckpt = global_step
            # One curve row per update (training episodes' success, losses); the evaluation columns
            # only where an evaluation ran (every eval_every steps, and at the end).
            evaluation = {}
            if not interrupted and (global_step - max(last_eval, 0) >= cfg.eval_every or global_step >= cfg.total_steps):
                evaluation = (evaluate_agent(agent, info, spec_task.name, cfg.eval_episodes, device)
                              if cfg.eval_episodes > 0 else {})
                last_eval = global_step
                if global_step - last_ckpt > 0:
                    save(global_step, losses)
                    last_ckpt = global_step
                keep_if_best(global_step, evaluation)
            log_curve({"env_steps": global_step, "wall_time_s": wall_before + time.time() - start,
                       "train_success_rate": np.mean(recent_success) if recent_success else "",
                       "train_episodes": len(recent_success), **losses, **evaluation})
            if interrupted:
                raise KeyboardInterrupt  # saved below, at this update
            if deadline is not None:
                deadline.end_cycle()
        if stopped_for_deadline:
            if global_step > last_ckpt:
                save(global_step, losses)
            trained = f"saved {out} at step {global_step}" if global_step > first_step else "nothing trained"
            log(f"stopped before --stop-by {deadline.describe()} (another update would end after it): {trained}; "
                "continue with --resume")
        ran_to_the_end = True
    except KeyboardInterrupt:
        if not in_update and updated_at > first_step:
            if updated_at > last_ckpt:
                save(updated_at, losses)
            log(f"interrupted: saved {out} at step {updated_at}; continue with --resume")
        elif in_update:
            kept = f"{out} stays at step {last_ckpt}; continue with --resume" if out.exists() else "nothing saved"
            log(f"interrupted during an update: {kept}")
        raise
    finally:
        held.restore()
        stop_on_term.restore()
        # Interrupted mid-step, the workers' replies may be half read: waiting for them hung for
        # good (seen after a SIGINT in a rollout), so stop the workers instead.
        envs.close(terminate=not ran_to_the_end)
        if bar is not None:
            bar.close()
    return paths["checkpoint"]


_STATE_ERRORS = (OSError, ValueError, KeyError, TypeError, IndexError, AttributeError, RuntimeError, SafetensorError)


def _damaged_state(path, err) -> CheckpointError:
    detail = str(err).strip().splitlines()[0][:120] if str(err).strip() else ""
    return CheckpointError(f"{path}: training state is damaged ({type(err).__name__}{': ' + detail if detail else ''}); "
                           "move it away to resume from the weights alone, with a fresh optimizer")


def read_train_state(path) -> tuple[dict, dict]:
    """A run's training state (what --resume needs besides the weights): its tensors and its JSON
    `extra`. CheckpointError, naming the file, for one that does not read."""
    try:
        state = load_file(str(path))
        extra = json.loads(bytes(state.pop("extra").tolist()).decode())
        if not isinstance(extra, dict) or not isinstance(extra.get("global_step"), int):
            raise ValueError("no global_step")
        missing = [k for k in ("optimizer_groups", "return_rms", "rng_state") if k not in extra]
        missing += [k for k in ("torch_rng",) if k not in state]
        if missing:
            raise KeyError(", ".join(missing))
    except _STATE_ERRORS as err:
        raise _damaged_state(path, err) from None
    return state, extra


def _resume(paths, out, agent, optimizer, return_rms, task, method, seed, device, log, rng):
    """Load a saved run into `agent`, `optimizer` and `return_rms`: its step, wall time, best
    evaluation, recent training episodes and RNG. CheckpointError (one sentence) for a run that
    is not this one or does not fit this config's model, and for a damaged training state."""
    saved, meta = load_agent(paths["checkpoint"], expect_task=task, device=device)
    if meta["method"] != method or meta["training_seed"] != seed:
        raise CheckpointError(f"{out}: holds {meta['method']} seed {meta['training_seed']}, "
                              f"not {method} seed {seed}; resume it with those, or pick another --out")
    try:
        agent.load_state_dict(saved.state_dict())
    except RuntimeError as err:
        first = str(err).strip().splitlines()[-1].strip()[:200]
        raise CheckpointError(f"{out}: the saved model does not fit this config's ({first}); resume with the run's "
                              "own model sizes, or start a new run with another --out") from None
    global_step, wall_before, best_key, recent_success = meta["env_steps"], meta["wall_time_s"], None, []
    if paths["best"].is_file():
        best_meta = read_metadata(paths["best"])
        if (best_meta["method"], best_meta["training_seed"]) == (method, seed) and "selection" in best_meta:
            best_key = _selection_key(best_meta["selection"])
    if not paths["state"].is_file():
        log(f"resuming {out} at step {global_step} from its weights (no training state beside it): "
            f"fresh optimizer and reward statistics")
        return global_step, wall_before, best_key, recent_success, rng
    state, extra = read_train_state(paths["state"])
    if extra["global_step"] != global_step:
        log(f"resuming {out} at step {global_step} from its weights (training state is from step "
            f"{extra['global_step']}): fresh optimizer and reward statistics")
        return global_step, wall_before, best_key, recent_success, rng
    try:
        optimizer.load_state_dict(_unflatten_optimizer(state, extra["optimizer_groups"]))
        return_rms.mean, return_rms.var, return_rms.count = (float(x) for x in extra["return_rms"])
        # States saved before the window was kept start it empty, as every resume used to.
        recent_success = [bool(s) for s in extra.get("recent_success", [])]
        resumed_rng = np.random.default_rng()
        resumed_rng.bit_generator.state = extra["rng_state"]
        torch.set_rng_state(state["torch_rng"])
    except _STATE_ERRORS as err:
        raise _damaged_state(paths["state"], err) from None
    log(f"resuming {out} at step {global_step}")
    return global_step, wall_before, best_key, recent_success, resumed_rng


def _flatten_optimizer(state: dict) -> tuple[dict, list]:
    flat = {}
    for idx, per_param in state["state"].items():
        for name, value in per_param.items():
            tensor = value if torch.is_tensor(value) else torch.tensor(value)
            flat[f"optim.{idx}.{name}"] = tensor.detach().cpu().contiguous()  # conv moments are channels-last
    return flat, state["param_groups"]


def _unflatten_optimizer(flat: dict, groups: list) -> dict:
    state: dict = {}
    for key, value in flat.items():
        if not key.startswith("optim."):
            continue
        _, idx, name = key.split(".", 2)
        state.setdefault(int(idx), {})[name] = value
    return {"state": state, "param_groups": groups}


def _progress(enabled: bool, total: int, initial: int, desc: str):
    if not enabled:
        return None
    from tqdm import tqdm

    return tqdm(total=total, initial=initial, unit="step", desc=desc, smoothing=0.05)
