"""The `m3l-eval` command line: thin, it parses, calls the library and prints.

Bad input ends with one line on stderr saying what is wrong and how to mend it, and exit status 2.
"""

from __future__ import annotations

import argparse
import math
import os
import sys

from m3l_eval import __version__

EXIT_USAGE = 2
MAX_SEED = 2 ** 63 - 1  # episode seeds go into the store's INTEGER columns
MAX_TRAIN_SEED = 2 ** 32  # a training seed is scaled (x 100,003) into each rollout's reset seeds


class UsageError(Exception):
    """Bad input from the user: reported as one line, exit status 2."""


MAX_ERROR_CHARS = 1000  # an error line quoting a 2 MB name from a file is cut to this


def one_line(text: str, limit: int = MAX_ERROR_CHARS) -> str:
    """An error message as one safe terminal line: control characters (newlines, escape sequences, a
    screen clear from a protocol or checkpoint) shown escaped, and a huge quoted name cut in the middle,
    keeping the start (what is wrong) and the end (how to mend it)."""
    text = "".join(c if c.isprintable() else c.encode("unicode_escape").decode("ascii") for c in text)
    if len(text) > limit:
        cut = len(text) - limit
        text = f"{text[: limit * 2 // 3]}...[{cut} characters cut]...{text[-(limit // 3):]}"
    return text


def _method_names() -> str:
    from m3l_eval.models import METHODS  # pulls in torch: only when a help text shows the list

    return ", ".join(METHODS)


# Lists in help texts that come from a registry: a help text names the token, the formatter fills it in.
_REGISTRY_LISTS = {"{methods}": _method_names}


class _HelpFormatter(argparse.HelpFormatter):
    """Fills the registry lists (`_REGISTRY_LISTS`) into help texts when help is shown, so they are
    the registries' own and a command that shows no help imports none of them."""

    def _get_help_string(self, action):
        text = super()._get_help_string(action)
        for token, names in _REGISTRY_LISTS.items():
            if token in text:
                text = text.replace(token, names().replace("%", "%%"))
        return text


class _Parser(argparse.ArgumentParser):
    def __init__(self, *args, **kwargs):
        kwargs.setdefault("formatter_class", _HelpFormatter)
        super().__init__(*args, **kwargs)

    def error(self, message: str):  # one line instead of argparse's usage block
        raise UsageError(f"{message} (see '{self.prog} --help')")


def _cmd_envs(args) -> int:
    import gymnasium as gym

    from m3l_eval.envs import TASKS

    for spec in TASKS.values():
        env = gym.make(spec.env_id)
        try:
            print(f"{spec.name}  ({spec.env_id}, {spec.max_episode_steps} steps)")
            print(f"  {spec.description}")
            print(f"  action:      {env.action_space}")
            for key, space in env.observation_space.spaces.items():
                print(f"  obs[{key}]: {' ' * max(0, 8 - len(key))}{space}")
            print("  reset options (factors):")
            for name, accepts in spec.factors.items():
                print(f"    {name}: {accepts}")
        finally:
            env.close()
    return 0


def _cmd_expert(args) -> int:
    import numpy as np

    from m3l_eval.envs import UnknownTaskError, get_task
    from m3l_eval.envs.experts import EXPERTS, run_expert_episodes
    from m3l_eval.envs.options import OptionError
    from m3l_eval.stats import wilson_interval

    try:
        spec = get_task(args.task)
    except UnknownTaskError as err:
        raise UsageError(str(err)) from None
    if spec.name not in EXPERTS:
        raise UsageError(f"task {spec.name!r} has no scripted expert; use one of {sorted(EXPERTS)}")
    _check_episodes_arg(args.episodes)
    if not 0 <= args.seed <= MAX_SEED + 1 - args.episodes:
        raise UsageError(f"--seed must lie in [0, 2**63 - episodes] (episode seeds are non-negative and fit the "
                         f"store's integers), got {args.seed}")
    options = {"peg": args.pegs} if args.pegs else {}
    try:
        episodes = run_expert_episodes(spec.name, range(args.seed, args.seed + args.episodes), options)
    except OptionError as err:
        raise UsageError(str(err)) from None
    wins = sum(e.success for e in episodes)
    ci = wilson_interval(wins, len(episodes), level=0.95)
    print(f"{spec.name} scripted expert: {wins}/{len(episodes)} successes = {wins / len(episodes):.1%} "
          f"(95% Wilson interval {ci.low:.1%} - {ci.high:.1%}), "
          f"mean length {np.mean([e.length for e in episodes]):.1f} steps")
    return 0


def _cmd_train(args) -> int:
    from pathlib import Path

    from m3l_eval.envs import UnknownTaskError, get_task
    from m3l_eval.models import UnknownMethodError, get_method
    from m3l_eval.train.checkpoint import CheckpointError
    from m3l_eval.train.presets import PRESETS, preset

    try:
        task = get_task(args.task).name
        get_method(args.method)
    except (UnknownTaskError, UnknownMethodError) as err:
        raise UsageError(str(err)) from None
    if args.preset not in PRESETS:
        raise UsageError(f"unknown preset {args.preset!r}; available: {', '.join(PRESETS)}")
    if args.steps is not None and args.steps < 1:
        raise UsageError(f"--steps must be positive, got {args.steps}")
    if args.device not in ("auto", "cpu") and not args.device.startswith("cuda"):
        raise UsageError(f"--device must be auto, cpu or cuda[:N], got {args.device!r}")
    if not 0 <= args.seed < MAX_TRAIN_SEED:
        raise UsageError(f"--seed must lie in [0, 2**32), got {args.seed}")
    out = Path(args.out or f"policies/{task}-{args.method}-s{args.seed}.safetensors")
    if out.suffix != ".safetensors":
        raise UsageError(f"--out must end in .safetensors (checkpoints are safetensors files), got {out}")
    if out.is_dir():
        raise UsageError(f"--out {out} is a directory; give a checkpoint file path, e.g. {out / 'run.safetensors'}")
    from m3l_eval.train.run_files import run_files_in_the_way

    in_the_way = run_files_in_the_way(out, args.resume)
    if in_the_way:
        raise UsageError(in_the_way)
    overrides = _config_overrides(args.set)
    try:
        cfg = preset(args.preset, task, args.method, total_steps=args.steps, **overrides)
    except (TypeError, ValueError) as err:
        raise UsageError(f"training config: {err}; mend the --set values") from None
    preset_name, note = args.preset, None
    if args.resume and out.is_file():
        cfg, preset_name, note = _saved_train_config(out, cfg, args.steps, overrides, task, args.method, args.seed)
    if cfg.problem():
        raise UsageError(f"training config: {cfg.problem()}; mend the --set values")
    method = get_method(args.method)
    if cfg.readout not in method.readouts:
        raise UsageError(f"--method {args.method} offers readout {', '.join(method.readouts)} only, "
                         f"got readout={cfg.readout}; drop the --set readout value")
    if cfg.stem_norm and not method.token_stems:
        raise UsageError(f"stem_norm normalises the MAE encoder's stem tokens, which --method {args.method} does not "
                         "have; drop --set stem_norm (the MAE methods and e2e take it)")
    if not cfg.ppo_trains_encoder and not method.mae_loss:
        raise UsageError(f"ppo_trains_encoder=false leaves --method {args.method}'s encoder untrained "
                         "(no reconstruction loss); use it with an MAE method (m3l, m3l-vision, vision-mae, touch-mae)")
    from m3l_eval.train.ppo import train
    from m3l_eval.train.run_files import paths_for

    from m3l_eval.models.frozen import FrozenEncoderError

    if args.method == "frozen" and not args.encoder:
        raise UsageError("--method frozen needs --encoder PATH (a local frozen-encoder file; nothing is downloaded)")
    if note:
        print(note, file=sys.stderr)
    try:
        path = train(task, args.method, args.seed, cfg, out, resume=args.resume, device=args.device,
                     preset_name=preset_name, encoder_path=args.encoder)
    except (CheckpointError, FrozenEncoderError) as err:
        raise UsageError(str(err)) from None
    print(f"wrote {path}")
    best = paths_for(path)["best"]
    if best.is_file():
        from m3l_eval.train.checkpoint import read_metadata

        picked = read_metadata(best)["selection"]
        print(f"best evaluation: {best} ({picked['eval_success_rate']:.0%} of {picked['eval_episodes']} "
              f"at step {picked['env_steps']:,})")
    return 0


def _config_overrides(pairs: list[str]) -> dict:
    """`--set KEY=VALUE` pairs -> TrainConfig values of the field's type."""
    from dataclasses import fields

    from m3l_eval.train.presets import TrainConfig

    known = [f.name for f in fields(TrainConfig) if f.name != "total_steps"]
    defaults = TrainConfig()
    out = {}
    for pair in pairs:
        key, sep, text = pair.partition("=")
        if not sep or key not in known:
            raise UsageError(f"--set {pair!r}: expected KEY=VALUE with KEY one of "
                             f"{', '.join(known)} (total steps: --steps)")
        default = getattr(defaults, key)
        problem = None
        try:
            if text.lower() == "none" and key == "mae_batch_size":
                value = None
            elif isinstance(default, bool):
                if text.lower() not in ("true", "false"):
                    raise ValueError
                value = text.lower() == "true"
            elif isinstance(default, tuple):
                value = tuple(int(x) for x in text.strip("()[]").split(","))
            elif isinstance(default, float):
                value = float(text)
                if not math.isfinite(value):
                    problem = f"{key} must be a finite number, got {text}"
            elif isinstance(default, str):
                value = text
            else:
                value = int(text)
        except ValueError:
            raise UsageError(f"--set {pair!r}: {key} takes a value like {default!r}") from None
        if problem:
            raise UsageError(f"--set {pair!r}: {problem}")
        out[key] = value
    return out


def _saved_train_config(out, current, steps, overrides: dict, task: str, method: str, seed: int):
    """A resumed run keeps the hyper-parameters it started with, whatever the preset says today;
    `--steps` may extend it and `--set` change a value on purpose, except one of the saved model's
    (its sizes, readout, feature norm, initial log-std). Checks the run is this task's, method's and
    seed's before anything starts. Returns the config, its preset and a note of the values that
    differ from today's preset (to print once every check has passed)."""
    from dataclasses import replace

    from m3l_eval.train.checkpoint import CheckpointError, check_fits_task, load_agent
    from m3l_eval.train.presets import MODEL_KEYS, TrainConfig
    from m3l_eval.train.run_files import paths_for

    try:  # the whole checkpoint (weights too) and the training state, before any worker starts
        meta = load_agent(out)[1]
        check_fits_task(out, meta)
        if paths_for(out)["state"].is_file():
            from m3l_eval.train.ppo import read_train_state

            read_train_state(paths_for(out)["state"])
    except CheckpointError as err:
        raise UsageError(str(err)) from None
    if meta["task"] != task:
        raise UsageError(f"{out}: holds a run on task {meta['task']!r}, not {task!r}; resume it with --task "
                         f"{meta['task']}, or pick another --out")
    if (meta["method"], meta["training_seed"]) != (method, seed):
        raise UsageError(f"{out}: holds {meta['method']} seed {meta['training_seed']}, not {method} seed {seed}; "
                         "resume it with those, or pick another --out")
    saved = meta["train_config"]
    try:
        cfg = TrainConfig.from_dict(saved)
    except (TypeError, ValueError) as err:
        raise UsageError(f"{out}: its saved train_config does not load ({err}); the file is damaged") from None
    for key, value in overrides.items():
        if key in MODEL_KEYS and value != getattr(cfg, key):
            may = ", ".join(k for k in cfg.to_dict() if k not in MODEL_KEYS and k != "total_steps")
            raise UsageError(f"--set {key}: a resumed run keeps its saved model ({key} {getattr(cfg, key)!r}), so "
                             f"{key} cannot change on --resume; start a new run with another --out "
                             f"(--resume may change: {may}; and --steps)")
    cfg = replace(cfg, total_steps=steps if steps is not None else cfg.total_steps, **overrides)
    changed = [f"{k} {v} (preset now {getattr(current, k)})" for k, v in cfg.to_dict().items()
               if k != "total_steps" and v != getattr(current, k)]
    note = f"resuming with the run's own config, not today's preset: {', '.join(changed)}" if changed else None
    return cfg, saved.get("preset", "custom"), note


def _cmd_card(args) -> int:
    from pathlib import Path

    from m3l_eval.train.checkpoint import CheckpointError
    from m3l_eval.train.model_card import update_policy_index, write_model_card

    _check_episodes_arg(args.episodes)
    for path in args.policy:
        try:
            card = write_model_card(path, episodes=args.episodes)
        except CheckpointError as err:
            raise UsageError(str(err)) from None
        except OSError as err:
            raise UsageError(f"cannot write the model card of {path} ({err.strerror or err}); make its folder "
                             "writable, or copy the checkpoint somewhere writable") from None
        print(f"wrote {card}")
        # The folder's README.md only if the card command wrote it; a damaged sibling file is left out
        # of the table with a line, after this card has been written.
        index = update_policy_index(Path(path).parent, log=lambda line: print(line, file=sys.stderr))
        if index is not None:
            print(index)
    return 0


def _cmd_runs(args) -> int:
    from pathlib import Path

    from m3l_eval.report.render import markdown_table
    from m3l_eval.report.runs import run_table
    from m3l_eval.train.checkpoint import CheckpointError

    # Training states lie beside their checkpoints, and so do best-evaluated checkpoints: skipped where
    # their run is listed, so a shell glob `training/*.safetensors` lists each run once (its "best
    # evaluation" column is the one its best file holds).
    from m3l_eval.train.run_files import BEST, STATE, SUFFIX, run_stem

    named = list(map(Path, args.checkpoint or sorted(Path("training").glob("*.safetensors"))))
    paths = [p for p in named if not p.name.endswith(STATE)
             and not (p.name.endswith(BEST) and p.with_name(run_stem(p) + SUFFIX) in named)]
    if not paths and args.checkpoint:
        raise UsageError(f"{named[0]}: a training state, not a checkpoint; name the run's checkpoint, "
                         f"e.g. m3l-eval runs {named[0].with_name(named[0].name[: -len(STATE)] + SUFFIX)}")
    if not paths:
        raise UsageError("no checkpoints named and none in ./training; name them: m3l-eval runs PATH.safetensors ...")
    if args.window < 1:
        raise UsageError(f"--window must be at least 1, got {args.window}")
    try:
        table = run_table(paths, window=args.window)
    except CheckpointError as err:
        raise UsageError(str(err)) from None
    print(table.to_csv(index=False).rstrip("\n") if args.csv else markdown_table(table))
    return 0


SWEEPS = {  # command -> shipped protocol
    "noise": "noise.toml",
    "constant-vision": "constant_vision.toml",
    "camera-pose": "camera_pose.toml",
    "pen-colour": "pen_colour.toml",
    "unseen-pegs": "unseen_pegs.toml",
    "door-generalization": "door_generalization.toml",
}
ALIASES = {"pen-colour": ["pen-color"]}


def protocols_dir():
    from pathlib import Path

    import m3l_eval

    shipped = Path(m3l_eval.__file__).resolve().parent.parent / "protocols"
    return shipped if shipped.is_dir() else Path.cwd() / "protocols"


def _check_episodes_arg(episodes: int) -> None:
    """--episodes, bounded before anything is allocated for it (10**12 is one line, not a MemoryError)."""
    from m3l_eval.evaluate.protocol import MAX_EPISODES

    if episodes < 1:
        raise UsageError(f"--episodes must be at least 1, got {episodes}")
    if episodes > MAX_EPISODES:
        raise UsageError(f"--episodes must be at most {MAX_EPISODES:,} (episodes per cell m3l-eval plans and "
                         f"stores), got {episodes}; split a larger study over several runs")


def _check_workers_arg(workers, backend: str) -> None:
    """--workers, checked before the store or any worker is touched."""
    from m3l_eval.evaluate.executors import ExecutorError, check_workers

    try:
        check_workers(workers, backend)
    except ExecutorError as err:
        raise UsageError(str(err)) from None


def _stop_on_sigterm(command):
    """SIGTERM (`kill PID`) stops the command as Ctrl-C does: its `finally` clauses stop the worker
    processes and it prints the one "interrupted" line, instead of dying with its workers orphaned."""
    import functools

    @functools.wraps(command)
    def run(args):
        from m3l_eval.signals import sigterm_as_interrupt

        with sigterm_as_interrupt():
            return command(args)

    return run


def _read_protocol(path):
    """load_protocol, with a file that exists but cannot be read as its one-line ProtocolError."""
    from m3l_eval.evaluate import ProtocolError, load_protocol

    try:
        return load_protocol(path)
    except OSError as err:
        raise ProtocolError(f"{path}: cannot read the protocol file ({err.strerror or err}); make it readable "
                            f"or give another .toml") from None


def _check_out(path, kind: str = "report", flag: str = "--out", store=None):
    """An output folder checked before any work, and against the store it is to be drawn from (a
    StoreRef; see m3l_eval.report.folders)."""
    from m3l_eval.report.folders import OutputError, check_output_folder

    try:
        return check_output_folder(path, kind, flag, store=store)
    except OutputError as err:
        raise UsageError(str(err)) from None


def _sweep_store_ref(path):
    """The StoreRef a sweep's --out is checked against before the sweep: the store's as it is now (one
    not created yet has no identity, so a folder drawn from any store is refused)."""
    from m3l_eval.report.folders import path_ref, store_ref
    from m3l_eval.store import ResultsStore, StoreError

    try:
        with ResultsStore(path, readonly=True) as store:
            return store_ref(store)
    except (StoreError, OSError):
        return path_ref(path)  # absent, empty or unusable: the sweep says so in its own words


def _policy_options(args):
    """--trust-pickle, --method and --seed: how every policy of the command is loaded and labelled."""
    import re

    from m3l_eval.evaluate.loading import PolicyOptions

    if args.method is not None and not re.fullmatch(r"[A-Za-z0-9][A-Za-z0-9._+-]*", args.method):
        raise UsageError(f"--method must be a name of letters, digits and . _ + - (e.g. sb3-ppo), got {args.method!r}")
    if args.training_seed is not None and not 0 <= args.training_seed < MAX_TRAIN_SEED:
        raise UsageError(f"--seed (the training seed) must lie in [0, 2**32), got {args.training_seed}")
    return PolicyOptions(trust_pickle=args.trust_pickle, method=args.method, training_seed=args.training_seed)


@_stop_on_sigterm
def _cmd_sweep(args) -> int:
    import shlex

    import pandas as pd
    from tqdm import tqdm

    from m3l_eval.envs import UnknownTaskError
    from m3l_eval.evaluate import PolicyLoadError, ProtocolError, execute_sweep, expand_policy_args, plan_sweep
    from m3l_eval.evaluate.sweep import resolve_policies
    from m3l_eval.evaluate.executors import ExecutorError, make_executor
    from m3l_eval.evaluate.resume_checks import ProvenanceMismatchError
    from m3l_eval.evaluate.policies import PolicyRunError
    from m3l_eval.report import format_cell_table, sweep_cells
    from m3l_eval.store import ResultsStore, StoreError

    path = args.protocol if args.command == "run" else str(protocols_dir() / SWEEPS[args.sweep])
    if args.episodes is not None:
        _check_episodes_arg(args.episodes)
    _check_workers_arg(args.workers, args.backend)
    if args.batch_size < 1:
        raise UsageError(f"--batch-size must be at least 1, got {args.batch_size}")
    if args.out:
        _check_out(args.out)  # the folder's shape first, before any store is opened
        _check_out(args.out, store=_sweep_store_ref(args.store))
    try:
        protocol = _read_protocol(path)
        if args.episodes is not None:
            protocol = protocol.with_episodes(args.episodes)
        refs = expand_policy_args(args.policy)
        options = _policy_options(args)
        # The policies first: a sweep refused for one of them creates no store and writes nothing.
        resolved = resolve_policies(protocol, refs, task=args.task, options=options)
        store = ResultsStore(args.store)
        plan = plan_sweep(protocol, refs, store, task=args.task, deterministic=not args.stochastic,
                          batch_size=args.batch_size, options=options,
                          allow_provenance_change=args.allow_provenance_change, resolved=resolved)
        executor = make_executor(args.backend, args.workers, args.address)
    except ProvenanceMismatchError as err:
        raise UsageError(f"{err}, or pass --allow-provenance-change to mix them on purpose") from None
    except (ProtocolError, PolicyLoadError, StoreError, ExecutorError, UnknownTaskError) as err:
        raise UsageError(str(err)) from None
    todo = plan.total_episodes - plan.skipped_episodes
    if plan.skipped_episodes:
        print(f"resuming: {plan.skipped_episodes} of {plan.total_episodes} episodes already in {args.store}")
    try:
        with tqdm(total=todo, unit="ep", desc=protocol.name, disable=args.quiet or todo == 0) as bar:
            written = execute_sweep(plan, store, executor, progress=bar,
                                    command=shlex.join(["m3l-eval", *sys.argv[1:]]))
    except ProtocolError as err:  # the store changed under the plan (another sweep wrote the protocol)
        raise UsageError(str(err)) from None
    except PolicyRunError as err:  # a user's policy failed; the chunks finished before it are stored
        raise UsageError(f"{err}; the episodes finished before it are stored in {args.store}") from None
    except StoreError as err:  # a full disk or a damaged file mid-sweep: the chunks before it are stored
        raise UsageError(str(err)) from None
    finally:
        executor.close()
    episodes = store.episodes(protocol.name)
    # Only the cells this run planned for each policy: none of an axis or level since removed from the
    # file, nor of a modality the policy does not read.
    planned = {(digest, cell) for digest, cells in plan.cells.items() for cell in cells}
    in_plan = [(d, c) in planned for d, c in zip(episodes["policy_digest"], episodes["cell"])]
    episodes = episodes[pd.Series(in_plan, index=episodes.index, dtype=bool)
                        & episodes["episode_seed"].isin(protocol.seeds)
                        & (episodes["deterministic"] == (not args.stochastic))]
    table = sweep_cells(episodes, store.runs())
    print(format_cell_table(table))
    print(f"episodes stored in {args.store}: {written} new, {plan.skipped_episodes} already there "
          f"({len(episodes)} in this table; report them with m3l-eval report --store {args.store} --out DIR)")
    if args.out:
        from pathlib import Path

        out = Path(args.out)
        stored = (f"; the episodes are stored in {args.store}: write the report with "
                  f"m3l-eval report --store {args.store} --out DIR")
        if not episodes.empty:
            # success.csv: the sweep's own cells (this run's policies, seeds and mode) beside the report's.
            _write_report(store, episodes, out, title=f"{protocol.name}: m3l-eval report", source=str(args.store),
                          mend=stored, extra_csv={"success.csv": table})
            print(f"wrote {out / 'success.csv'}")
    store.close()
    return 0


# ---- reports, paper figures, the CI gate, planning -----------------------------------------------------

def _open_existing_store(path):
    from pathlib import Path

    from m3l_eval.store import ResultsStore, StoreError

    if not Path(path).is_file():
        raise UsageError(f"no results store at {path}; give the --store a sweep wrote (e.g. results/store.sqlite)")
    try:
        return ResultsStore(path, readonly=True)  # report and figures only read: a read-only store will do
    except StoreError as err:
        raise UsageError(str(err)) from None


def _curve_dirs(store_path) -> tuple:
    from pathlib import Path

    store_dir = Path(store_path).resolve().parent
    return tuple(dict.fromkeys([Path.cwd(), store_dir, store_dir.parent]))


def _write_report(store, episodes, out, *, title, source, mend="", **options):
    from m3l_eval.report.build import read_store_frames, write_report
    from m3l_eval.report.folders import store_ref

    _, runs, policies = read_store_frames(store)
    ref = store_ref(store)
    _check_out(out, store=ref)  # again: a sweep's store has its identity only now
    try:
        result = write_report(out, episodes, runs, policies, title=title, source=source, store=ref,
                              curve_dirs=_curve_dirs(store.path), log=lambda line: print(line), **options)
    except OSError as err:
        where = f" {err.filename}" if err.filename else ""
        raise UsageError(f"cannot write the report in {out}:{where} {err.strerror or err}{mend}") from None
    print(f"wrote report {out / 'README.md'}, {out / 'index.html'} ({len(result.figures)} figures, "
          f"{sum(1 for f in result.files if f.suffix == '.tex')} LaTeX tables)")
    return result


def _check_unit_interval(name: str, value: float, closed: bool = False) -> None:
    ok = 0.0 <= value <= 1.0 if closed else 0.0 < value < 1.0
    if not ok:
        raise UsageError(f"{name} must be {'in [0, 1]' if closed else 'strictly between 0 and 1'}, got {value}")


def _protocol_name(value: str) -> str:
    """A protocol name, or the name inside a protocol file given by path."""
    from pathlib import Path

    path = Path(value)
    if value.endswith(".toml"):
        from m3l_eval.evaluate import ProtocolError

        try:
            return _read_protocol(path if path.is_file() else protocols_dir() / path.name).name
        except ProtocolError as err:
            raise UsageError(str(err)) from None
    return value


def _cmd_report(args) -> int:
    from pathlib import Path

    _check_unit_interval("--level", args.level)
    _check_unit_interval("--alpha", args.alpha)
    _check_unit_interval("--break-threshold", args.break_threshold, closed=True)
    if args.band_min_seeds is None:
        from m3l_eval.report.analysis import BAND_MIN_SEEDS

        args.band_min_seeds = BAND_MIN_SEEDS
    if args.band_min_seeds < 2:
        raise UsageError(f"--band-min-seeds must be at least 2 (an interval over seeds needs two), got {args.band_min_seeds}")
    _check_out(args.out)
    store = _open_existing_store(args.store)
    try:
        from m3l_eval.report.folders import store_ref

        _check_out(args.out, store=store_ref(store))
        episodes = store.episodes()
        if episodes.empty:
            raise UsageError(f"{args.store} holds no episodes; run a sweep into it first")
        if args.protocol:
            names = [_protocol_name(p) for p in args.protocol]
            unknown = sorted(set(names) - set(episodes["protocol"]))
            if unknown:
                raise UsageError(f"{args.store} has no episodes of protocol(s) {', '.join(unknown)}; it holds: "
                                 f"{', '.join(sorted(episodes['protocol'].unique()))}")
            episodes = episodes[episodes["protocol"].isin(names)]
        if args.task:
            from m3l_eval.envs import UnknownTaskError, get_task

            try:
                tasks = [get_task(t).name for t in args.task]
            except UnknownTaskError as err:
                raise UsageError(str(err)) from None
            missing = sorted(set(tasks) - set(episodes["task"]))
            if missing:
                raise UsageError(f"{args.store} has no episodes of task(s) {', '.join(missing)}"
                                 f"{' in the chosen protocol(s)' if args.protocol else ''}; it holds: "
                                 f"{', '.join(sorted(episodes['task'].unique()))}")
            episodes = episodes[episodes["task"].isin(tasks)]
        _warn_mixed_definitions(store, episodes, args.store)
        _write_report(store, episodes, Path(args.out), title=args.title or f"m3l-eval report: {Path(args.out).name}",
                      source=str(args.store), level=args.level, alpha=args.alpha, break_threshold=args.break_threshold,
                      noise_x=args.noise_x, examples=not args.no_examples, reconstructions=not args.no_reconstructions,
                      band_min_seeds=args.band_min_seeds)
    finally:
        store.close()
    return 0


def _warn_mixed_definitions(store, episodes, where) -> None:
    """One line per protocol whose stored runs define an axis differently: its cells mix conditions
    (a store written before sweeps refused a changed protocol)."""
    from m3l_eval.evaluate.definitions import conflicts_among

    for name in sorted(episodes["protocol"].unique()):
        why = conflicts_among(store.protocol_runs(name))
        if why:
            print(f"m3l-eval: warning: protocol {name!r} in {where} was run under different definitions ({why}), "
                  f"so its cells mix conditions; rerun it under a new name or into a new store", file=sys.stderr)


def _curve_checkpoints(paths):
    """Policies-table rows for checkpoints named on the command line (their metadata only, no
    tensors), so learning-curve figures can draw runs that no sweep has evaluated, e.g. those still
    training."""
    import pandas as pd

    from m3l_eval.train.checkpoint import CheckpointError, file_digest, read_metadata
    from m3l_eval.report.learning import curve_path_for

    rows = []
    for path in paths:
        try:
            meta = read_metadata(path)
        except CheckpointError as err:
            raise UsageError(f"--curves: {err}") from None
        curve = curve_path_for(path)
        if not curve.is_file():
            raise UsageError(f"--curves: {path} has no learning curve {curve.name} beside it")
        rows.append({"policy_digest": file_digest(path), "source": str(path), "task": meta["task"],
                     "method": meta["method"], "training_seed": meta["training_seed"],
                     "env_steps": meta["env_steps"], "metadata": "{}"})
    return pd.DataFrame(rows)  # the store's policies columns; concatenated onto them by name


def _cmd_figures(args) -> int:
    import shlex
    from pathlib import Path

    import pandas as pd

    from m3l_eval.report.build import read_store_frames
    from m3l_eval.report.paper import write_paper_figures

    from m3l_eval.report.folders import store_ref

    _check_out(args.out, kind="figures")
    extra = _curve_checkpoints(args.curves or [])
    store = _open_existing_store(args.store)
    try:
        ref = store_ref(store)
        _check_out(args.out, kind="figures", store=ref)
        episodes, runs, policies = read_store_frames(store)
        policies = pd.concat([policies, extra], ignore_index=True).drop_duplicates("policy_digest")
        command = ["m3l-eval", "figures", "--store", str(args.store), "--out", str(args.out),
                   *(["--no-render"] if args.no_render else []), *(["--curves", *args.curves] if args.curves else [])]
        try:
            result = write_paper_figures(Path(args.out), episodes, runs, policies, curve_dirs=_curve_dirs(args.store),
                                         render=not args.no_render, command=shlex.join(command), store=ref)
        except OSError as err:
            where = f" {err.filename}" if err.filename else ""
            raise UsageError(f"cannot write the figures in {args.out}:{where} {err.strerror or err}") from None
    finally:
        store.close()
    print(f"{len(result.made)} figure(s) made, {len(result.skipped)} skipped; see {Path(args.out) / 'README.md'}")
    return 0


def _resolve_protocol_path(value: str):
    from pathlib import Path

    path = Path(value)
    if path.is_file():
        return path
    shipped = protocols_dir() / path.name
    return shipped if shipped.is_file() else path


@_stop_on_sigterm
def _cmd_regress(args) -> int:
    import shlex

    from m3l_eval.evaluate import PolicyLoadError, ProtocolError, expand_policy_args
    from m3l_eval.report import gate

    _check_workers_arg(args.workers, "local")
    if args.batch_size < 1:
        raise UsageError(f"--batch-size must be at least 1, got {args.batch_size}")
    baseline = None
    try:
        baseline = gate.load_baseline(args.baseline)
    except gate.GateInputError as err:
        if not args.update:
            raise UsageError(str(err)) from None
    if not args.update:
        for flag in ("policy", "margin", "alpha"):
            if getattr(args, flag) is not None:
                raise UsageError(f"--{flag} only applies with --update (the baseline fixes it for a check)")
    else:  # the file --update writes, checked before the protocol runs
        from m3l_eval.report.folders import OutputError, check_output_file

        try:
            check_output_file(args.baseline, "--baseline")
        except OutputError as err:
            raise UsageError(str(err)) from None
    protocol_arg = args.protocol or (baseline or {}).get("protocol")
    if protocol_arg is None:
        raise UsageError("no protocol: pass --protocol PATH (the baseline names none)")
    refs_arg = args.policy or [p["ref"] for p in (baseline or {}).get("policies", [])]
    if not refs_arg:
        raise UsageError("no policies: pass --policy REF with --update (e.g. --policy expert)")
    margin = args.margin if args.margin is not None else (baseline or {}).get("margin", gate.DEFAULT_MARGIN)
    alpha = args.alpha if args.alpha is not None else (baseline or {}).get("alpha", gate.DEFAULT_ALPHA)
    try:
        gate.check_margin_alpha(margin, alpha)
        protocol = _read_protocol(_resolve_protocol_path(protocol_arg))
        refs = expand_policy_args(refs_arg)
    except (gate.GateInputError, ProtocolError, PolicyLoadError) as err:
        raise UsageError(str(err)) from None
    if baseline is not None and not args.update and protocol.digest != baseline["protocol_digest"]:
        raise UsageError(f"protocol {protocol_arg} changed since the baseline was written (digest "
                         f"{protocol.digest[:12]} vs {baseline['protocol_digest'][:12]}); rerun with --update to accept")
    command = shlex.join(["m3l-eval", "regress", "--baseline", str(args.baseline), "--protocol", str(protocol_arg),
                          *(["--update"] if args.update else []),
                          *[x for ref in refs_arg for x in ("--policy", ref)]])
    try:
        run = gate.run_gate(protocol, refs, protocol_arg=str(protocol_arg), store_path=args.store,
                            workers=args.workers, batch_size=args.batch_size, command=command,
                            refuse_inapplicable=args.update, allow_provenance_change=args.allow_provenance_change)
    except gate.GateInputError as err:
        raise UsageError(str(err)) from None
    if args.update:
        try:
            new = gate.make_baseline(run.outcomes, run.policies, protocol_path=str(protocol_arg),
                                     protocol_name=protocol.name, protocol_digest=protocol.digest, margin=float(margin),
                                     alpha=float(alpha), command=command, environment=gate.environment(),
                                     counts=run.counts)
            gate.write_baseline(args.baseline, new)
        except OSError as err:
            raise UsageError(f"cannot write the baseline {args.baseline} ({err.strerror or err}); give a --baseline "
                             f"you can write") from None
        for cell in new["cells"]:
            print(f"{cell['policy']}  {cell['task']}  {cell['condition']}: {cell['successes']}/{cell['trials']} "
                  f"({cell['rate']:.0%})")
        print("\n".join(gate.power_lines(new)))
        print(f"wrote baseline {args.baseline} ({len(new['cells'])} cells, {sum(c['trials'] for c in new['cells'])} "
              f"episodes, margin {margin:g}, alpha {alpha:g}; the run took {run.seconds:.0f} s)")
        return 0
    for entry in baseline["policies"]:
        now = run.digest_of_ref.get(entry["ref"])
        if now is not None and entry.get("digest") not in (None, now):
            print(f"note: {entry['ref']} changed since the baseline (digest {str(entry['digest'])[:12]} -> {now[:12]})")
    for line in gate.environment_notes(baseline):
        print(line)
    try:
        table = gate.gate_table(baseline, run.outcomes)
    except gate.GateInputError as err:
        raise UsageError(str(err)) from None
    print(gate.gate_header(baseline, protocol.name, str(protocol_arg), str(args.baseline), len(table)))
    print(gate.format_gate_table(table))
    if gate.is_paired(baseline):
        print(gate.identical_line(table))
    print("\n".join(gate.power_lines(baseline)))
    failed = table[table["verdict"] == "fail"]
    tally = table["verdict"].value_counts()
    summary = ", ".join(f"{tally.get(v, 0)} {v}" for v in ("pass", "inconclusive", "fail"))
    print(f"ran {int(table['trials'].sum())} episodes in {run.seconds:.0f} s")
    if len(failed):
        print(f"result: FAIL ({summary}): regressed: " + "; ".join(f"{r.policy} {r.condition}" for r in failed.itertuples()))
        return 1
    print(f"result: ok ({summary})")
    return 0


def _cmd_plan(args) -> int:
    from m3l_eval.report.plan import format_plan, make_plan

    if args.discordance is not None and not args.paired:
        raise UsageError("--discordance applies to --paired designs; add --paired")
    if args.between_seed_sd is not None and args.between_seed_sd < 0:
        raise UsageError(f"--between-seed-sd must be >= 0, got {args.between_seed_sd}")
    try:
        plan = make_plan(args.effect, args.power, args.baseline_rate, args.alpha, paired=args.paired,
                         discordance=args.discordance, between_seed_sd=args.between_seed_sd, simulate=args.simulate)
    except ValueError as err:
        raise UsageError(str(err).replace("\n", " ")) from None
    print(format_plan(plan))
    return 0


def _add_report_commands(sub) -> None:
    report = sub.add_parser("report", help="write a report folder (Markdown, HTML, CSV/LaTeX tables, figures) from a store")
    report.add_argument("--store", required=True, help="results store (SQLite) to read")
    report.add_argument("--out", required=True, help="report folder, e.g. results/NAME: new, empty, or holding an "
                                                     "earlier report of the same store (anything else is refused, "
                                                     "not overwritten)")
    report.add_argument("--protocol", action="append", default=None, metavar="P",
                        help="only this protocol (name or .toml path; repeatable)")
    report.add_argument("--task", action="append", default=None, metavar="T",
                        help="only this task (repeatable), e.g. to report one task of a store that holds several")
    report.add_argument("--title", default=None, help="report title")
    report.add_argument("--level", type=float, default=0.95, help="confidence level of intervals (default: 0.95)")
    report.add_argument("--alpha", type=float, default=0.05, help="significance level after correction (default: 0.05)")
    report.add_argument("--break-threshold", type=float, default=0.5,
                        help="success rate a curve 'breaks' below (upper bound; default: 0.5)")
    report.add_argument("--noise-x", choices=["sigma", "variance"], default="sigma",
                        help="x axis of noise curves (default: sigma)")
    report.add_argument("--band-min-seeds", type=int, default=None,
                        help="a figure shows the seed mean's Student-t interval when every method in it has this "
                             "many seeds, else the pooled episodes' Wilson interval for all (default: 2)")
    report.add_argument("--no-examples", action="store_true", help="do not render example observations")
    report.add_argument("--no-reconstructions", action="store_true", help="do not draw MAE reconstructions")
    report.set_defaults(func=_cmd_report)

    figures = sub.add_parser("figures", help="the paper's appendix figures from a store (skips those without data)")
    figures.add_argument("--store", required=True, help="results store (SQLite) to read")
    figures.add_argument("--out", default="results/paper", help="folder: new, empty, or holding paper figures drawn "
                                                                "from the same store (default: %(default)s)")
    figures.add_argument("--no-render", action="store_true", help="skip figures that render the tasks (12b/c, 13)")
    figures.add_argument("--curves", nargs="+", metavar="CHECKPOINT", default=None,
                         help="also draw the learning curves (CURVE.csv beside each) of these checkpoints, "
                              "e.g. runs still training that no sweep has evaluated")
    figures.set_defaults(func=_cmd_figures)

    regress = sub.add_parser("regress", help="CI gate: rerun a protocol and test each cell against a baseline")
    regress.add_argument("--baseline", required=True, help="baseline JSON, e.g. reports/baselines/ci.json")
    regress.add_argument("--protocol", default=None, help="protocol .toml (default: the baseline's)")
    regress.add_argument("--store", default=None, help="keep the gate's episodes in this store (default: a temporary "
                                                       "one; a store already holding them is not re-run)")
    regress.add_argument("--update", action="store_true", help="write a new baseline from this run instead of testing")
    regress.add_argument("--policy", action="append", default=None, help="with --update: policies (default: the baseline's)")
    regress.add_argument("--margin", type=float, default=None,
                         help="with --update: the drop a cell's pass must rule out (unpaired baselines: the "
                              "tolerated drop; default: 0.10)")
    regress.add_argument("--alpha", type=float, default=None, help="with --update: family-wise alpha (default: 0.05)")
    regress.add_argument("--workers", type=int, default=None, help="worker processes (default: all cores)")
    regress.add_argument("--batch-size", type=int, default=8, help="episodes per policy call batch (default: 8)")
    regress.add_argument("--allow-provenance-change", action="store_true",
                         help="with --store: resume onto its episodes even if they were made with another MuJoCo, "
                              "task code or built-in policy version (refused by default)")
    regress.set_defaults(func=_cmd_regress)

    plan = sub.add_parser("plan", help="episodes (and seeds x episodes) needed to detect a drop in success rate")
    plan.add_argument("--effect", type=float, required=True, help="the drop to detect, e.g. 0.10")
    plan.add_argument("--power", type=float, default=0.8, help="power (default: 0.8)")
    plan.add_argument("--baseline-rate", type=float, default=0.7, help="clean/baseline success rate (default: 0.7)")
    plan.add_argument("--alpha", type=float, default=0.05, help="two-sided alpha per comparison, as the report tests (default: 0.05)")
    plan.add_argument("--paired", action="store_true", help="also plan a paired design (same episode seeds)")
    plan.add_argument("--discordance", type=float, default=None, help="with --paired: expected fraction of discordant pairs")
    plan.add_argument("--between-seed-sd", type=float, default=None,
                      help="sd of per-seed success rates: also plan seeds x episodes")
    plan.add_argument("--simulate", action="store_true", help="check the plan by simulating the exact tests")
    plan.set_defaults(func=_cmd_plan)


def _add_sweep_options(parser, needs_policy: bool = True) -> None:
    parser.add_argument("--policy", action="append", required=needs_policy, metavar="REF",
                        help="repeatable: a checkpoint path or glob (.safetensors; a stable-baselines3 .zip); a "
                             "built-in: expert, random; or package.module:factory[:NAME=VALUE,...] or a name "
                             "installed in the m3l_eval.policies entry-point group, which IMPORTS AND RUNS that "
                             "Python code (yours, by your choice; see the README, 'Evaluate your own policy')")
    parser.add_argument("--trust-pickle", action="store_true",
                        help="load stable-baselines3 zips with SB3's own loader, which unpickles the file and so "
                             "RUNS CODE FROM IT: only for files you trust (default: rebuilt from plain fields, "
                             "nothing unpickled)")
    parser.add_argument("--method", default=None,
                        help="method label for policies whose files record none (default: sb3-ALGO for SB3 zips, "
                             "the reference for Python policies)")
    parser.add_argument("--seed", "--training-seed", dest="training_seed", type=int, default=None, metavar="N",
                        help="training seed for policies whose files record none (default 0; not the episode "
                             "seeds, which the protocol fixes)")
    parser.add_argument("--task", default=None, help="task for policies that name none (built-ins, stable-baselines3 "
                                                     "zips) when the protocol names none")
    parser.add_argument("--episodes", type=int, default=None, help="episodes per cell (default: the protocol's)")
    parser.add_argument("--workers", type=int, default=None, help="worker processes (default: all cores)")
    parser.add_argument("--backend", choices=["local", "ray"], default="local", help="executor (default: local)")
    parser.add_argument("--address", default=None, help="Ray cluster address (with --backend ray)")
    parser.add_argument("--store", default="results/store.sqlite", help="results store (default: %(default)s)")
    parser.add_argument("--out", default=None, help="folder for the report of this run (new, empty, or holding an "
                                                    "earlier report)")
    parser.add_argument("--stochastic", action="store_true", help="sample actions instead of the mean")
    parser.add_argument("--batch-size", type=int, default=8, help="episodes per policy call batch (default: 8)")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")
    parser.add_argument("--allow-provenance-change", action="store_true",
                        help="resume onto stored episodes even if they were made with another MuJoCo, task code or "
                             "built-in policy version (refused by default: the store would mix two simulations)")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="m3l-eval", description=(
        "Train visuo-tactile manipulation policies (M3L and baselines) in MuJoCo and measure how robust "
        "they are and how far they generalize."))
    parser.add_argument("--version", action="version", version=f"m3l-eval {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)

    envs = sub.add_parser("envs", help="list the tasks with their spaces and the factors their resets accept")
    envs.set_defaults(func=_cmd_envs)

    expert = sub.add_parser("expert", help="run a task's scripted expert and report its success rate")
    expert.add_argument("--task", default="insertion_v1", help="task name or gymnasium id (default: insertion_v1)")
    expert.add_argument("--episodes", type=int, default=50, help="episodes to run (default: 50)")
    expert.add_argument("--seed", type=int, default=0, help="seed of the first episode; episode i uses seed+i")
    expert.add_argument("--pegs", default=None, help="insertion only: 'train', 'heldout' or a peg name")
    expert.set_defaults(func=_cmd_expert)

    train = sub.add_parser("train", help="train a policy (PPO, with the joint MAE loss for MAE methods)")
    train.add_argument("--task", required=True, help="task name, e.g. insertion_v1 (see 'm3l-eval envs')")
    train.add_argument("--method", required=True,
                       help="{methods}")
    train.add_argument("--seed", type=int, default=0, help="training seed (default: 0)")
    train.add_argument("--preset", default="cpu", help="cpu (default; 2 CPU cores) or paper (Table 1; for a GPU)")
    train.add_argument("--steps", type=int, default=None, help="total env steps (default: the preset's)")
    train.add_argument("--out", default=None, help="checkpoint path (default: policies/TASK-METHOD-sSEED.safetensors)")
    train.add_argument("--resume", action="store_true", help="continue the run saved at --out")
    train.add_argument("--device", default="auto", help="auto (a GPU when there is one), cpu or cuda")
    train.add_argument("--encoder", default=None, help="frozen method: a local frozen-encoder .safetensors file")
    train.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                       help="override one preset value, e.g. --set batch_size=256 (repeatable; a model card "
                            "lists those that reproduce its run)")
    train.set_defaults(func=_cmd_train)

    card = sub.add_parser("card", help="evaluate a checkpoint in-domain and write its model card")
    card.add_argument("policy", nargs="+", help="checkpoint file(s)")
    card.add_argument("--episodes", type=int, default=100, help="in-domain episodes (default: 100)")
    card.set_defaults(func=_cmd_card)

    runs = sub.add_parser("runs", help="where training runs stand: steps, evaluations, training-episode success, "
                                       "what differs between runs (metadata and curve CSVs only)")
    runs.add_argument("checkpoint", nargs="*", help="checkpoint file(s) (default: training/*.safetensors)")
    runs.add_argument("--window", type=int, default=10,
                      help="curve rows (one per update) averaged for the training-episode success (default: 10)")
    runs.add_argument("--csv", action="store_true", help="CSV instead of a Markdown table")
    runs.set_defaults(func=_cmd_runs)

    for command, protocol_file in SWEEPS.items():
        sweep = sub.add_parser(command, aliases=ALIASES.get(command, []),
                               help=f"run the shipped protocols/{protocol_file}")
        _add_sweep_options(sweep)
        sweep.set_defaults(func=_cmd_sweep, sweep=command)
    run = sub.add_parser("run", help="run a protocol file")
    run.add_argument("protocol", help="path to a protocol .toml")
    _add_sweep_options(run)
    run.set_defaults(func=_cmd_sweep, sweep=None)
    _add_report_commands(sub)
    return parser


def _store_fault_line(err: BaseException) -> str | None:
    """The one line for a StoreError or an SQLite error no command caught, else None (a real bug)."""
    from m3l_eval.store.sqlite import StoreError, _sqlite_cause, fault_line

    if isinstance(err, StoreError):
        return str(err)
    cause = _sqlite_cause(err)
    return None if cause is None else fault_line(None, cause, "use")


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
        if getattr(args, "func", None) is None:
            parser.print_help()
            return 0
        return int(args.func(args) or 0)
    except UsageError as err:
        print(f"m3l-eval: error: {one_line(str(err))}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print("m3l-eval: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        # The reader went away (`m3l-eval envs | head`): stop quietly, like other Unix tools.
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        return 141
    except Exception as err:  # a store fault (damaged file, full disk) wherever it surfaces: still one line
        line = _store_fault_line(err)
        if line is None:
            raise
        print(f"m3l-eval: error: {one_line(line)}", file=sys.stderr)
        return EXIT_USAGE


if __name__ == "__main__":
    sys.exit(main())
