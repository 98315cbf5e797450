"""The `m3l-eval` command line: thin, it parses, calls the library and prints.

Bad input ends with one line on stderr saying what is wrong and how to mend it, and exit status 2.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import sys

from m3l_eval import __version__
from m3l_eval.train import MAX_TRAIN_SEED

EXIT_USAGE = 2
MAX_SEED = 2 ** 63 - 1  # episode seeds go into the store's INTEGER columns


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


def _factor_names() -> str:
    from m3l_eval.perturb import FACTORS

    return ", ".join(FACTORS)


# Lists in help texts that come from a registry: a help text names the token, the formatter fills it in.
_REGISTRY_LISTS = {"{methods}": _method_names, "{factors}": _factor_names}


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


@contextlib.contextmanager
def _usage_errors(*kinds):
    """The library's errors of these kinds (its words for bad input) as the one-line usage error."""
    try:
        yield
    except kinds as err:
        raise UsageError(str(err)) from None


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
    from m3l_eval.models.frozen import FrozenEncoderError
    from m3l_eval.train import ppo
    from m3l_eval.train.checkpoint import CheckpointError
    from m3l_eval.train.config import ConfigError, prepare_run
    from m3l_eval.train.deadline import Deadline, StopByError, parse_stop_by

    with _usage_errors(StopByError):
        deadline = Deadline(parse_stop_by(args.stop_by)) if args.stop_by else None
    with _usage_errors(ConfigError, CheckpointError):
        run = prepare_run(args.task, args.method, args.seed, preset_name=args.preset, steps=args.steps, out=args.out,
                          resume=args.resume, sets=args.set, device=args.device, encoder=args.encoder)
    if run.note:
        print(run.note, file=sys.stderr)
    with _usage_errors(CheckpointError, FrozenEncoderError):
        path = ppo.train(run.task, args.method, args.seed, run.cfg, run.out, resume=args.resume, device=args.device,
                         preset_name=run.preset_name, encoder_path=args.encoder, deadline=deadline)
    _print_where_the_run_stands(path)
    _print_best_evaluation(path)
    return 0


def _print_where_the_run_stands(path) -> None:
    """"wrote PATH" for a run at its budget; for one that --stop-by ended short of it, where it stands."""
    from m3l_eval.train.checkpoint import read_metadata

    meta = read_metadata(path) if path.is_file() else None
    total = meta["train_config"].get("total_steps") if meta else None
    if meta and isinstance(total, int) and meta["env_steps"] < total:
        print(f"{path} at step {meta['env_steps']:,} of {total:,}: continue with --resume")
    elif meta:
        print(f"wrote {path}")
    else:
        print(f"nothing saved at {path}")


def _print_best_evaluation(path) -> None:
    from m3l_eval.train.checkpoint import read_metadata
    from m3l_eval.train.run_files import paths_for

    best = paths_for(path)["best"]
    if best.is_file():
        picked = read_metadata(best)["selection"]
        print(f"best evaluation: {best} ({picked['eval_success_rate']:.0%} of {picked['eval_episodes']} "
              f"at step {picked['env_steps']:,})")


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
    from m3l_eval.report.runs import UnknownColumn, matched_steps_table, run_table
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
    if args.by_steps is not None and args.by_steps < 1:
        raise UsageError(f"--by-steps must be at least 1 env step, got {args.by_steps}")
    try:
        if args.by_steps is None:
            table = run_table(paths, window=args.window)
        else:
            table = matched_steps_table(paths, args.by_steps, column=args.column)
    except (CheckpointError, UnknownColumn) as err:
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


def _check_episodes_arg(episodes: int) -> None:
    """--episodes, bounded before anything is allocated for it (10**12 is one line, not a MemoryError)."""
    from m3l_eval.evaluate.protocol import MAX_EPISODES

    if episodes < 1:
        raise UsageError(f"--episodes must be at least 1, got {episodes}")
    if episodes > MAX_EPISODES:
        raise UsageError(f"--episodes must be at most {MAX_EPISODES:,} (episodes per cell m3l-eval plans and "
                         f"stores), got {episodes}; split a larger study over several runs")


def _check_run_args(episodes, workers, backend: str, batch_size: int) -> None:
    """--episodes, --workers and --batch-size, checked before the store or any worker is touched."""
    from m3l_eval.evaluate.executors import ExecutorError, check_workers

    if episodes is not None:
        _check_episodes_arg(episodes)
    with _usage_errors(ExecutorError):
        check_workers(workers, backend)
    if batch_size < 1:
        raise UsageError(f"--batch-size must be at least 1, got {batch_size}")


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

    from tqdm import tqdm

    from m3l_eval.evaluate import expand_policy_args, load_protocol
    from m3l_eval.evaluate.protocol import shipped_protocols_dir
    from m3l_eval.evaluate.sweep import run_sweep

    path = args.protocol if args.command == "run" else str(shipped_protocols_dir() / SWEEPS[args.sweep])
    _check_run_args(args.episodes, args.workers, args.backend, args.batch_size)
    if args.out:
        _check_out(args.out)  # the folder's shape first, before any store is opened
        _check_out(args.out, store=_sweep_store_ref(args.store))
    with _sweep_errors(args.store):
        protocol = load_protocol(path)
        if args.episodes is not None:
            protocol = protocol.with_episodes(args.episodes)
        refs, options = expand_policy_args(args.policy), _policy_options(args)
        run = run_sweep(protocol, refs, args.store, task=args.task, deterministic=not args.stochastic,
                        batch_size=args.batch_size, options=options,
                        allow_provenance_change=args.allow_provenance_change, backend=args.backend,
                        workers=args.workers, address=args.address,
                        on_plan=lambda plan, store: _say_resuming(plan, args.store),
                        progress=lambda todo: tqdm(total=todo, unit="ep", desc=protocol.name,
                                                   disable=args.quiet or todo == 0),
                        command=shlex.join(["m3l-eval", *sys.argv[1:]]))
    try:
        _print_sweep(run, args.store, args.out)
    finally:
        run.close()
    return 0


@contextlib.contextmanager
def _sweep_errors(store_path):
    """A sweep's bad input as its one line: the library's words, with the way on where there is one."""
    from m3l_eval.envs import UnknownTaskError
    from m3l_eval.evaluate import PolicyLoadError, ProtocolError
    from m3l_eval.evaluate.executors import ExecutorError
    from m3l_eval.evaluate.policies import PolicyRunError
    from m3l_eval.evaluate.resume_checks import ProvenanceMismatchError
    from m3l_eval.store import StoreError

    try:
        yield
    except ProvenanceMismatchError as err:
        raise UsageError(f"{err}, or pass --allow-provenance-change to mix them on purpose") from None
    except PolicyRunError as err:  # a user's policy failed; the chunks finished before it are stored
        raise UsageError(f"{err}; the episodes finished before it are stored in {store_path}") from None
    except (ProtocolError, PolicyLoadError, StoreError, ExecutorError, UnknownTaskError) as err:
        raise UsageError(str(err)) from None


def _say_resuming(plan, store_path) -> None:
    if plan.skipped_episodes:
        print(f"resuming: {plan.skipped_episodes} of {plan.total_episodes} episodes already in {store_path}")


def _print_sweep(run, store_path, out) -> None:
    """A sweep's cells and where its episodes are stored; with --out, its report beside them."""
    from pathlib import Path

    from m3l_eval.report import format_cell_table, sweep_cells

    episodes = run.episodes
    table = sweep_cells(episodes, run.store.runs())
    print(format_cell_table(table))
    print(f"episodes stored in {store_path}: {run.written} new, {run.plan.skipped_episodes} already there "
          f"({len(episodes)} in this table; report them with m3l-eval report --store {store_path} --out DIR)")
    if out and not episodes.empty:
        stored = (f"; the episodes are stored in {store_path}: write the report with "
                  f"m3l-eval report --store {store_path} --out DIR")
        # success.csv: the sweep's own cells (this run's policies, seeds and mode) beside the report's.
        _write_report(run.store, episodes, Path(out), title=f"{run.plan.protocol.name}: m3l-eval report",
                      source=str(store_path), mend=stored, extra_csv={"success.csv": table})
        print(f"wrote {Path(out) / 'success.csv'}")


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
        from m3l_eval.evaluate import ProtocolError, load_protocol
        from m3l_eval.evaluate.protocol import shipped_protocols_dir

        with _usage_errors(ProtocolError):
            return load_protocol(path if path.is_file() else shipped_protocols_dir() / path.name).name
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
        from m3l_eval.report.build import SelectionError, select_episodes

        protocols = [_protocol_name(p) for p in args.protocol] if args.protocol else None
        with _usage_errors(SelectionError):
            episodes = select_episodes(store.episodes(), str(args.store), protocols, args.task)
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


@_stop_on_sigterm
def _cmd_regress(args) -> int:
    from m3l_eval.report.gate import GateInputError
    from m3l_eval.report.gate_run import regress

    _check_run_args(None, args.workers, "local", args.batch_size)
    with _usage_errors(GateInputError):
        return regress(args.baseline, out=print, protocol=args.protocol, policies=args.policy, update=args.update,
                       margin=args.margin, alpha=args.alpha, store_path=args.store, workers=args.workers,
                       batch_size=args.batch_size, allow_provenance_change=args.allow_provenance_change)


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
    train.add_argument("--stop-by", default=None, metavar="WHEN",
                       help="stop cleanly before WHEN (a session's or a scheduler's time limit): no update is "
                            "begun that would end after it, and the last one is saved; continue with --resume. "
                            "An ISO date-time (2026-12-24T04:20), a clock time (04:20, next occurrence) or a "
                            "duration (2h30m, 90m)")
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
    runs.add_argument("--by-steps", type=int, default=None, metavar="N",
                      help="instead, the runs side by side at matched env steps: --column averaged over each "
                           "bin of N env steps, with the count of curve rows in brackets")
    runs.add_argument("--column", default="eval_mean_return",
                      help="the curve column --by-steps averages (default: eval_mean_return; e.g. "
                           "eval_success_rate, entropy, approx_kl)")
    runs.add_argument("--csv", action="store_true", help="CSV instead of a Markdown table")
    runs.set_defaults(func=_cmd_runs)

    for command, protocol_file in SWEEPS.items():
        sweep = sub.add_parser(command, aliases=ALIASES.get(command, []),
                               help=f"run the shipped protocols/{protocol_file}")
        _add_sweep_options(sweep)
        sweep.set_defaults(func=_cmd_sweep, sweep=command)
    run = sub.add_parser("run", help="run a protocol file")
    run.add_argument("protocol", help="path to a protocol .toml; its axes vary the factors {factors}")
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
