"""stable-baselines3 models (`--policy PATH.zip`) as evaluation policies, rebuilt without unpickling.

An SB3 zip holds `policy.pth` (the policy's state dict: tensors only, read here with
`torch.load(weights_only=True)`) and `data`, a JSON file of the algorithm's attributes. Measured
with SB3 2.9.2 for PPO, A2C, SAC and TD3 on this toolkit's tasks (MultiInputPolicy, CnnPolicy,
with and without VecFrameStack):
  plain JSON: the hyper-parameters (learning_rate, gamma, n_steps, batch_size, seed, num_timesteps,
    use_sde, ...) and `policy_kwargs` when all its values are JSON (net_arch,
    features_extractor_kwargs, log_std_init, ...: PPO, SAC and TD3 by default);
  cloudpickled (a base64 ":serialized:" field, beside the object's first-level attributes as JSON
    or as their str()): `policy_class` (its `__module__` and the `__init__` repr naming the class
    are plain strings), `observation_space` (a Dict's sub-spaces as their repr; a Box's `_shape`
    and `dtype`), `action_space` (`_shape`, `dtype`, `low`/`high` as text), `lr_schedule`,
    `clip_range` (PPO), `_last_obs`, `_last_episode_starts`, `ep_info_buffer`,
    `ep_success_buffer`, the buffer class, `train_freq` (SAC, TD3), and `policy_kwargs` as soon as
    one value is not JSON: A2C's default (`optimizer_class` RMSprop) and any `activation_fn`,
    which then appear as "<class 'torch.nn.modules.activation.ReLU'>".
Nothing cloudpickled is ever decoded here. The policy is rebuilt from SB3's own classes: the class
named by the plain strings when it is one of SB3's (ActorCriticPolicy, ActorCriticCnnPolicy,
MultiInputActorCriticPolicy; SAC's and TD3's MlpPolicy, CnnPolicy, MultiInputPolicy), the plain
policy_kwargs (class reprs only for `activation_fn` from `torch.nn` and `features_extractor_class`
from SB3's own extractors; the optimizer, unused at inference, is left out), and the task's own
observation and action spaces, transposed and stacked as SB3's VecTransposeImage and VecFrameStack
do to match the shapes the file records; its weights must then load with `strict=True`. Anything
else (a custom policy class or extractor, other spaces) is refused in one line that names
`--trust-pickle`, which loads the file with SB3's own loader (that unpickles, so runs code from the
file).

Observations: the toolkit's (image float in [0, 1], perturbed in those units) fed to SB3's network
with its image normalisation switched off, which for a clean frame is exactly SB3's uint8 / 255.
A model trained with VecFrameStack sees its stack as SB3 builds it (zeros before the first frame,
newest last, along the channel axis), whatever `frame_stack` the toolkit's own policies use.
Deterministic actions are SB3's `predict(deterministic=True)` (in a batch of one, bit for bit those
of SB3's own loop; larger batches differ in the last bits); `--stochastic` samples SB3's
distribution with each episode's own generator (gSDE: one exploration matrix per episode); TD3
and DDPG have no stochastic policy and act deterministically. VecNormalize statistics are not in
the zip: a model trained on normalised observations is not supported.
"""

from __future__ import annotations

import hashlib
import importlib
import io
import json
import re
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from m3l_eval.evaluate.policies import Policy, PolicyInfo

TRUST_FLAG = "--trust-pickle"
SB3_POLICY_CLASSES = {
    "stable_baselines3.common.policies": ("ActorCriticPolicy", "ActorCriticCnnPolicy", "MultiInputActorCriticPolicy"),
    "stable_baselines3.sac.policies": ("SACPolicy", "CnnPolicy", "MultiInputPolicy"),
    "stable_baselines3.td3.policies": ("TD3Policy", "CnnPolicy", "MultiInputPolicy"),
}
SB3_EXTRACTORS = ("FlattenExtractor", "NatureCNN", "CombinedExtractor")  # stable_baselines3.common.torch_layers
TRAINING_ONLY_KWARGS = ("optimizer_class", "optimizer_kwargs")
_CLASS_REPR = re.compile(r"<class '([A-Za-z_][\w.]*)\.([A-Za-z_]\w*)'>\Z")
_INIT_REPR = re.compile(r"<function ([A-Za-z_]\w*)\.__init__ at ")
_BOX_REPR = re.compile(r"'([^'\\]+)': Box\(([^()]*), \(((?:\d+, )*\d+,?)\), (\w+)\)")


class _Refused(Exception):
    """Safe loading cannot rebuild this file; the message says why (the caller names the trust flag)."""


def _error(message: str):
    from m3l_eval.evaluate.loading import PolicyLoadError

    return PolicyLoadError(message)


def file_digest(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as handle:
        for block in iter(lambda: handle.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


# ---- reading the zip --------------------------------------------------------------------------------

def read_zip(path: Path) -> tuple[dict, dict, str | None]:
    """(the `data` JSON, the policy's state dict, the SB3 version) with nothing unpickled."""
    import torch

    try:
        with zipfile.ZipFile(path) as archive:
            names = set(archive.namelist())
            if not {"data", "policy.pth"} <= names:
                raise _error(f"{path}: not a stable-baselines3 model (the zip holds no 'data' and 'policy.pth'); "
                             f"give a file saved by model.save(), or a checkpoint .safetensors")
            text = archive.read("data").decode("utf-8")
            weights = archive.read("policy.pth")
            version = (archive.read("_stable_baselines3_version").decode("utf-8", "replace").strip()
                       if "_stable_baselines3_version" in names else None)
    except (zipfile.BadZipFile, zipfile.LargeZipFile, UnicodeDecodeError, OSError) as err:
        raise _error(f"{path}: cannot read it as a stable-baselines3 zip ({' '.join(str(err).split())}); "
                     f"give a file saved by model.save()") from None
    try:
        data = json.loads(text)
    except ValueError:
        raise _error(f"{path}: its 'data' is not JSON, so it is not a stable-baselines3 model file") from None
    if not isinstance(data, dict):
        raise _error(f"{path}: its 'data' is not a JSON object, so it is not a stable-baselines3 model file")
    try:
        state = torch.load(io.BytesIO(weights), map_location="cpu", weights_only=True)
    except Exception as err:  # weights_only refuses any object that is not a tensor or a plain container
        first = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
        raise _error(f"{path}: its policy.pth holds more than tensors (torch.load(weights_only=True): {first}); "
                     f"SB3 writes only tensors there, so this file was altered: it is not loaded") from None
    if not isinstance(state, dict) or not all(isinstance(v, torch.Tensor) for v in state.values()):
        raise _error(f"{path}: its policy.pth is not a state dict of tensors; it is not loaded")
    return data, state, version


def algorithm_of(data: dict) -> str:
    """The algorithm that saved the file, from plain fields ('sb3' when unknown)."""
    entry = data.get("policy_class")
    module = entry.get("__module__") if isinstance(entry, dict) else None
    if module == "stable_baselines3.sac.policies":
        return "sac"
    if module == "stable_baselines3.td3.policies":
        return "ddpg" if data.get("policy_delay") == 1 and data.get("target_noise_clip") == 0.0 else "td3"
    if module == "stable_baselines3.common.policies":
        return "ppo" if "n_epochs" in data else "a2c"
    return "sb3"


def _safe_policy_class(data: dict):
    entry = data.get("policy_class")
    if not isinstance(entry, dict):
        raise _Refused("its data names no policy class")
    module = entry.get("__module__")
    found = _INIT_REPR.match(str(entry.get("__init__", "")))
    name = found.group(1) if found else None
    if module not in SB3_POLICY_CLASSES or name not in SB3_POLICY_CLASSES[module]:
        raise _Refused(f"its policy class ({module}.{name or '?'}) is not one of stable-baselines3's own, "
                       f"so only unpickling could rebuild it")
    return getattr(importlib.import_module(module), name)


def _known_class(key: str, text: str):
    import torch.nn as nn

    found = _CLASS_REPR.match(text)
    if found:
        module, name = found.groups()
        if key == "activation_fn" and module.startswith("torch.nn.modules."):
            cls = getattr(nn, name, None)
            if isinstance(cls, type) and issubclass(cls, nn.Module) and cls.__module__ == module:
                return cls
        if key == "features_extractor_class" and module == "stable_baselines3.common.torch_layers" \
                and name in SB3_EXTRACTORS:
            return getattr(importlib.import_module(module), name)
    raise _Refused(f"its policy_kwargs[{key!r}] is {text}, which only unpickling could rebuild")


def _safe_policy_kwargs(data: dict) -> dict:
    raw = data.get("policy_kwargs") or {}
    if not isinstance(raw, dict):
        raise _Refused("its policy_kwargs is not a dict")
    pickled = ":serialized:" in raw
    kwargs = {}
    for key, value in raw.items():
        if key.startswith(":") or key in TRAINING_ONLY_KWARGS:
            continue
        if pickled and isinstance(value, str):  # a non-JSON value, shown as its str()
            kwargs[key] = _known_class(key, value)
        else:
            kwargs[key] = value
    return kwargs


def _saved_observation_shapes(space) -> dict:
    """{key: (shape, dtype)} of the observation space the file records ({None: ...} for a Box)."""
    if not isinstance(space, dict) or ":type:" not in space:
        raise _Refused("its data records no observation space")
    kind = str(space[":type:"])
    if kind.endswith("spaces.dict.Dict'>"):
        text = str(space.get("spaces", ""))
        boxes = list(_BOX_REPR.finditer(text))
        if not boxes or "{" + ", ".join(m.group(0) for m in boxes) + "}" != text:
            raise _Refused(f"its Dict observation space ({text[:120]}) holds more than Box spaces")
        return {m.group(1): (tuple(int(d) for d in m.group(3).split(",") if d.strip()), m.group(4)) for m in boxes}
    if kind.endswith("spaces.box.Box'>"):
        shape, dtype = space.get("_shape"), space.get("dtype")
        if not isinstance(shape, list) or not isinstance(dtype, str):
            raise _Refused("its Box observation space records no shape")
        return {None: (tuple(int(d) for d in shape), dtype)}
    raise _Refused(f"its observation space is a {kind}, not a Box or Dict")


def _saved_action_space(space) -> tuple[tuple[int, ...], str, str | None, str | None]:
    if not isinstance(space, dict) or not str(space.get(":type:", "")).endswith("spaces.box.Box'>"):
        kind = space.get(":type:") if isinstance(space, dict) else space
        raise _error(f"its action space is {kind}: only Box (continuous) actions are supported")
    shape = space.get("_shape")
    if not isinstance(shape, list):
        raise _Refused("its action space records no shape")
    return tuple(int(d) for d in shape), str(space.get("dtype")), space.get("low"), space.get("high")


def _parse_bound(text) -> np.ndarray | None:
    if not isinstance(text, str) or "..." in text:
        return None
    try:
        return np.array(text.replace("[", " ").replace("]", " ").split(), dtype=float)
    except ValueError:
        return None


# ---- the task's spaces, as SB3's wrappers change them ------------------------------------------------

@dataclass(frozen=True)
class KeyLayout:
    """How one key of the task's observation becomes what the SB3 network reads."""

    key: str
    transposed: bool  # an HWC image SB3's VecTransposeImage made CHW (stacked along its channels first)
    axis: int  # axis of one (untransposed) frame the stack concatenates along
    n_stack: int


def _fits(env_shape: tuple, saved: tuple) -> list[tuple[bool, int, int]]:
    """(transposed, axis, n_stack) under which frames of `env_shape` stack into `saved`."""
    found = []
    if len(env_shape) != len(saved) or not env_shape:
        return found
    if saved[:-1] == env_shape[:-1] and saved[-1] % env_shape[-1] == 0:
        found.append((False, -1, saved[-1] // env_shape[-1]))  # VecFrameStack on the last axis
    if saved[1:] == env_shape[1:] and saved[0] % env_shape[0] == 0:
        found.append((False, 0, saved[0] // env_shape[0]))  # stacked on the first axis
    if len(env_shape) == 3 and saved[1:] == env_shape[:2] and saved[0] % env_shape[2] == 0:
        found.append((True, -1, saved[0] // env_shape[2]))  # channels stacked, then transposed to CHW
    return found


def layout_for(saved: dict, env_spaces: dict) -> dict:
    """{key: KeyLayout} matching the file's observation shapes to the task's spaces."""
    if None in saved:  # a Box: which key of the task's observation it is
        shape, dtype = saved[None]
        options = {key: fits for key, space in env_spaces.items()
                   if str(space.dtype) == dtype and (fits := _fits(space.shape, shape))}
        if len(options) != 1:
            raise _error(f"its Box observation {shape} {dtype} is {'none' if not options else 'more than one'} "
                         f"of the task's observations ({', '.join(f'{k} {s.shape} {s.dtype}' for k, s in env_spaces.items())}); "
                         f"evaluate it on the task it was trained on (--task)")
        key = next(iter(options))
        saved = {key: (shape, dtype)}
    candidates = {}
    for key, (shape, dtype) in saved.items():
        space = env_spaces.get(key)
        if space is None:
            raise _error(f"it reads observation {key!r}, which the task does not have (it has "
                         f"{', '.join(env_spaces)}); evaluate it on the task it was trained on (--task)")
        fits = _fits(space.shape, shape) if str(space.dtype) == dtype else []
        if not fits:
            raise _error(f"its observation {key!r} is {shape} {dtype}, which frames of the task's {space.shape} "
                         f"{space.dtype} do not stack into; evaluate it on the task it was trained on (--task)")
        candidates[key] = fits
    common = set.intersection(*({n for _, _, n in fits} for fits in candidates.values()))
    if len(common) != 1:
        raise _error("its observation keys are stacked over different numbers of frames "
                     f"({', '.join(f'{k} {saved[k][0]}' for k in saved)}); VecFrameStack stacks all keys alike")
    n = common.pop()
    layouts = {}
    for key, fits in candidates.items():
        transposed, axis, _ = next(f for f in fits if f[2] == n)
        layouts[key] = KeyLayout(key, transposed, axis, n)
    return layouts


def policy_observation_space(layouts: dict, env_spaces: dict, box: bool):
    from gymnasium import spaces

    out = {}
    for key, layout in layouts.items():
        space = env_spaces[key]
        low = np.concatenate([space.low] * layout.n_stack, axis=layout.axis)
        high = np.concatenate([space.high] * layout.n_stack, axis=layout.axis)
        if layout.transposed:
            low, high = np.transpose(low, (2, 0, 1)), np.transpose(high, (2, 0, 1))
        out[key] = spaces.Box(low=low, high=high, dtype=space.dtype)
    return next(iter(out.values())) if box else spaces.Dict(out)


_SPACES: dict = {}


def task_spaces(task: str):
    """(observation spaces by key, action space) of a task, all its observation keys."""
    if task not in _SPACES:
        import gymnasium as gym

        from m3l_eval.envs import get_task
        from m3l_eval.envs.base import OBS_KEYS

        env = gym.make(get_task(task).env_id, obs_keys=OBS_KEYS)
        try:
            _SPACES[task] = (dict(env.observation_space.spaces), env.action_space)
        finally:
            env.close()
    return _SPACES[task]


# ---- loading ----------------------------------------------------------------------------------------

def load_sb3_policy(path: Path, task: str | None, options) -> "SB3Policy":
    if task is None:
        raise _error(f"{path}: a stable-baselines3 model does not record its task; pass --task "
                     f"(e.g. --task door), or use a protocol that names one")
    try:
        import stable_baselines3  # noqa: F401
    except ImportError:
        raise _error(f"{path}: reading stable-baselines3 models needs stable-baselines3: install the sb3 extra "
                     f"(pip install -e '.[sb3]', or pip install 'stable-baselines3>=2.3')") from None
    from m3l_eval.envs import get_task
    from m3l_eval.evaluate.loading import PolicyLoadError

    task = get_task(task).name
    data, state, version = read_zip(path)
    algo = algorithm_of(data)
    env_spaces, action_space = task_spaces(task)
    try:
        if options.trust_pickle:
            built = _build_trusted(path, data, state, env_spaces, action_space)
        else:
            built = _build_safe(data, state, env_spaces, action_space)
    except _Refused as why:
        raise _error(f"{path}: {why}; if you trust this file, pass {TRUST_FLAG} (it runs code from the file)") from None
    except PolicyLoadError as err:
        raise _error(f"{path}: {err}") from None
    policy, layouts, box = built
    seed = data.get("seed")
    recorded = isinstance(seed, int) and not isinstance(seed, bool) and seed >= 0
    labels = {"method": "option" if options.method else "default",
              "training_seed": "file" if recorded else ("option" if options.training_seed is not None else "default")}
    info = PolicyInfo(
        task=None, method=options.method or f"sb3-{algo}",
        training_seed=seed if recorded else (options.training_seed if options.training_seed is not None else 0),
        digest=file_digest(path), obs_keys=tuple(sorted(layouts)), frame_stack=1,
        env_steps=int(data.get("num_timesteps") or 0), source=str(path),
        extra={"format": "stable-baselines3", "algorithm": algo, "sb3_version": version,
               "policy_class": type(policy).__name__, "n_stack": next(iter(layouts.values())).n_stack,
               "trusted_pickle": bool(options.trust_pickle), "labels": labels})
    return SB3Policy(policy, info, layouts, box)


def _check_actions(saved, action_space) -> None:
    shape, dtype, low, high = saved
    if shape != tuple(action_space.shape):
        raise _error(f"its actions have shape {shape}, the task's {tuple(action_space.shape)}; evaluate it on the "
                     f"task it was trained on (--task)")
    for name, text, ours in (("low", low, action_space.low), ("high", high, action_space.high)):
        value = _parse_bound(text)
        if value is not None and (value.shape != ours.shape or not np.allclose(value, ours)):
            raise _error(f"its action bounds ({name} {text}) differ from the task's ({ours}); evaluate it on the "
                         f"task it was trained on (--task)")


def _build_safe(data, state, env_spaces, action_space):
    cls = _safe_policy_class(data)
    kwargs = _safe_policy_kwargs(data)
    saved = _saved_observation_shapes(data.get("observation_space"))
    _check_actions(_saved_action_space(data.get("action_space")), action_space)
    layouts = layout_for(saved, env_spaces)
    return _construct(cls, kwargs, data, state, layouts, env_spaces, action_space, None in saved, safe=True)


def _build_trusted(path, data_plain, state, env_spaces, action_space):
    """SB3's own loader: unpickles `data` (the user passed the trust flag); weights as read above."""
    from gymnasium import spaces
    from stable_baselines3.common.save_util import load_from_zip_file

    try:
        data, _, _ = load_from_zip_file(path, device="cpu")
    except Exception as err:
        raise _error(f"stable-baselines3's own loader failed on it ({' '.join(str(err).split())[:200]})") from None
    obs_space, act_space = data.get("observation_space"), data.get("action_space")
    if not isinstance(act_space, spaces.Box):
        raise _error(f"its action space is {act_space}: only Box (continuous) actions are supported")
    _check_actions((tuple(act_space.shape), str(act_space.dtype), str(act_space.low), str(act_space.high)), action_space)
    if isinstance(obs_space, spaces.Dict):
        saved = {k: (tuple(s.shape), str(s.dtype)) for k, s in obs_space.spaces.items()}
    elif isinstance(obs_space, spaces.Box):
        saved = {None: (tuple(obs_space.shape), str(obs_space.dtype))}
    else:
        raise _error(f"its observation space is {obs_space}, not a Box or Dict")
    layouts = layout_for(saved, env_spaces)
    kwargs = dict(data.get("policy_kwargs") or {})
    if not isinstance(data.get("policy_class"), type):
        raise _error("its data names no policy class")
    return _construct(data["policy_class"], kwargs, data_plain, state, layouts, env_spaces, action_space,
                      None in saved, safe=False)


def _construct(cls, kwargs, data, state, layouts, env_spaces, action_space, box: bool, safe: bool):
    from stable_baselines3.common.policies import ActorCriticPolicy, BaseModel

    refuse = _Refused if safe else _error
    if isinstance(cls, type) and issubclass(cls, ActorCriticPolicy):
        kwargs.setdefault("use_sde", bool(data.get("use_sde", False)))  # as OnPolicyAlgorithm passes it
    obs_space = policy_observation_space(layouts, env_spaces, box)
    try:
        policy = cls(obs_space, action_space, lambda _: 0.0, **kwargs)
    except Exception as err:
        raise refuse(f"{getattr(cls, '__name__', cls)} does not build from its policy_kwargs "
                     f"({type(err).__name__}: {' '.join(str(err).split())[:200]})") from None
    try:
        policy.load_state_dict(state, strict=True)
    except RuntimeError as err:
        raise refuse(f"its weights do not fit the {type(policy).__name__} rebuilt from its plain fields and the "
                     f"task's spaces ({' '.join(str(err).split())[:200]})") from None
    policy.set_training_mode(False)
    if getattr(policy, "normalize_images", True):  # the toolkit hands images already in [0, 1]
        for module in policy.modules():
            if isinstance(module, BaseModel):
                module.normalize_images = False
        scale = 1.0
    else:
        scale = 255.0  # trained on raw 0-255 floats
    policy.m3l_image_scale = scale
    return policy, layouts, box


# ---- running ----------------------------------------------------------------------------------------

class SB3Policy(Policy):
    """A rebuilt SB3 policy: SB3's frame stack per episode, SB3's predict, sampling from episode rngs."""

    def __init__(self, policy, info: PolicyInfo, layouts: dict, box: bool):
        self.policy, self.info, self.layouts, self.box = policy, info, layouts, box
        self._stacks: list[dict | None] = []
        self._sde: dict = {}

    def bind(self, envs) -> None:
        self._stacks = [None] * len(envs)
        self._sde = {}

    def _observation(self, obs: dict, active) -> dict:
        """The batch as the SB3 network reads it, each episode's stack pushed by this step's frame."""
        scale = self.policy.m3l_image_scale
        out = {}
        for key, layout in self.layouts.items():
            frames = obs[key][:, -1]
            if key == "image" and scale != 1.0:
                frames = frames * np.float32(scale)
            rows = []
            for row, i in enumerate(active):
                stack = self._stacks[i]
                if stack is None:
                    stack = self._stacks[i] = {}
                if key not in stack:  # SB3's VecFrameStack starts from zeros, newest frame last
                    stack[key] = [np.zeros_like(frames[row])] * layout.n_stack
                stack[key] = stack[key][1:] + [frames[row]]
                rows.append(stack[key][0] if layout.n_stack == 1 else np.concatenate(stack[key], axis=layout.axis))
            out[key] = np.stack(rows)
        return out

    def act(self, obs, active, deterministic, rngs):
        import torch

        batch = self._observation(obs, active)
        sb3_obs = next(iter(batch.values())) if self.box else batch
        if deterministic:
            actions, _ = self.policy.predict(sb3_obs, deterministic=True)
            return actions.astype(np.float32, copy=False)
        tensor, _ = self.policy.obs_to_tensor(sb3_obs)
        with torch.no_grad():
            actions = self._sample(tensor, active, rngs)
        return self._postprocess(actions.cpu().numpy())

    def _sample(self, obs, active, rngs):
        import torch
        from stable_baselines3.common.distributions import (DiagGaussianDistribution, SquashedDiagGaussianDistribution,
                                                            StateDependentNoiseDistribution)
        from stable_baselines3.common.policies import ActorCriticPolicy

        policy = self.policy
        if isinstance(policy, ActorCriticPolicy):
            dist, log_std = policy.get_distribution(obs), getattr(policy, "log_std", None)
        elif hasattr(policy, "actor") and hasattr(policy.actor, "get_action_dist_params"):  # SAC
            mean, log_std, extra = policy.actor.get_action_dist_params(obs)
            dist = policy.actor.action_dist.proba_distribution(mean, log_std, **extra)
        else:  # TD3 / DDPG: a deterministic actor
            return policy._predict(obs, deterministic=True)
        mean = dist.distribution.mean
        dims = mean.shape[1]
        if isinstance(dist, StateDependentNoiseDistribution):
            std = dist.get_std(log_std)  # (latent, actions); one exploration matrix per episode
            for i in active:
                if i not in self._sde:
                    self._sde[i] = std * torch.as_tensor(rngs[i].standard_normal(tuple(std.shape)), dtype=std.dtype)
            matrices = torch.stack([self._sde[i] for i in active])
            latent = dist._latent_sde
            actions = mean + torch.bmm(latent.unsqueeze(1), matrices).squeeze(1)
            return torch.tanh(actions) if dist.bijector is not None else actions
        if isinstance(dist, DiagGaussianDistribution):
            noise = torch.as_tensor(np.stack([rngs[i].standard_normal(dims) for i in active]), dtype=mean.dtype)
            actions = mean + dist.distribution.stddev * noise
            return torch.tanh(actions) if isinstance(dist, SquashedDiagGaussianDistribution) else actions
        raise NotImplementedError(f"sampling {type(dist).__name__}")  # Box actions give only the kinds above

    def _postprocess(self, actions: np.ndarray) -> np.ndarray:
        """As SB3's predict: unscale a squashed policy's actions, clip the others to the bounds."""
        space = self.policy.action_space
        actions = actions.reshape((-1, *space.shape))
        if self.policy.squash_output:
            actions = self.policy.unscale_action(actions)
        else:
            actions = np.clip(actions, space.low, space.high)
        return actions.astype(np.float32, copy=False)
