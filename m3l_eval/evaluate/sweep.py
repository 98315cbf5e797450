"""A sweep: a protocol run for a set of policies, resumable, written to the results store.

Planning refuses a protocol whose name the store already holds with another definition (see
`m3l_eval.evaluate.definitions`), and leaves out, per policy, the cells that cannot change what
the policy reads (factors only on modalities it does not observe, e.g. a camera pose for a touch-only
policy; one line says so).

An episode's batch is fixed by the seed list, the batch size and the seed's position in the list:
`--episodes` (or another `seeds` list) regroups the seeds, and a resumed chunk that was partial is
rerun in a larger batch while its stored episodes are kept, so a network policy's returns can differ
from a fresh run's in the last bits (~1e-10 relative; success and length matched where measured).
"""

from __future__ import annotations

import os
import sys
import time
from contextlib import closing, nullcontext
from dataclasses import dataclass, field
from typing import Callable, ContextManager

import pandas as pd

from m3l_eval.envs import get_task
from m3l_eval.evaluate.definitions import OBSERVATION_ORDER, definition_conflict
from m3l_eval.evaluate.episodes import Chunk
from m3l_eval.evaluate.loading import PolicyLoadError, PolicyOptions, is_builtin, load_policy
from m3l_eval.evaluate.protocol import Cell, Protocol, ProtocolError
from m3l_eval.evaluate.resume_checks import builtin_policy_version, check_resume_provenance, note_checkpoint_versions
from m3l_eval.perturb import cell_applies
from m3l_eval.store import ResultsStore, provenance

DEFAULT_BATCH = 8


@dataclass(frozen=True)
class PlannedPolicy:
    ref: str
    task: str
    method: str
    training_seed: int
    digest: str


@dataclass
class SweepPlan:
    protocol: Protocol
    policies: list[PlannedPolicy]
    chunks: list[Chunk]
    total_episodes: int
    skipped_episodes: int
    cells: dict[str, tuple[str, ...]] = field(default_factory=dict)  # policy digest -> keys of the cells it runs


def _stderr(line: str) -> None:
    print(line, file=sys.stderr)


@dataclass(frozen=True)
class ResolvedPolicy:
    """A policy loaded and checked against the protocol, before any store is opened."""
    ref: str
    run_ref: str  # the reference workers load (a built-in names the task it runs on)
    task: str
    info: object  # the loaded policy's PolicyInfo
    digest: str


def resolve_policies(protocol: Protocol, policy_refs: list[str], *, task: str | None = None,
                     log: Callable[[str], None] = _stderr, options: PolicyOptions | None = None
                     ) -> list[ResolvedPolicy]:
    """Load each policy and check it against the protocol and `task`, touching no store: a sweep refused
    here (`--policy GOOD --policy BAD`, a policy for another task) has created and written nothing."""
    options = options or PolicyOptions()
    resolved = []
    for ref in policy_refs:
        # A format that records no task (an SB3 zip) is rebuilt for the protocol's or --task's.
        policy = load_policy(ref, task=protocol.task or task, options=options)
        note_checkpoint_versions(ref, log)
        info = policy.info
        names = [n for n in (protocol.task, task, info.task) if n is not None]
        if not names:
            raise ProtocolError(f"{ref}: the policy names no task and neither does protocol {protocol.name!r}; "
                                f"pass --task")
        chosen = get_task(info.task or names[0]).name
        if task is not None and get_task(task).name != chosen:
            raise ProtocolError(f"{ref}: --task {task!r} differs from the policy's task {chosen!r}")
        protocol.check_task(chosen)
        if info.method == "expert":
            from m3l_eval.envs.experts import EXPERTS

            if chosen not in EXPERTS:
                raise ProtocolError(f"task {chosen!r} has no scripted expert (experts: {', '.join(sorted(EXPERTS))}); "
                                    f"use a trained policy or 'random'")
        # A policy that names no task runs on the one it is given: make that part of its digest (and of a
        # built-in's name, which is how a worker learns it; other references get it from their chunk).
        run_ref = f"{ref.partition(':')[0]}:{chosen}" if not info.task and is_builtin(ref) else ref
        digest = info.digest if info.task else f"{info.digest}:{chosen}"
        resolved.append(ResolvedPolicy(ref, run_ref, chosen, info, digest))
    return resolved


def plan_sweep(protocol: Protocol, policy_refs: list[str], store: ResultsStore, *, task: str | None = None,
               deterministic: bool = True, batch_size: int = DEFAULT_BATCH,
               log: Callable[[str], None] = _stderr, options: PolicyOptions | None = None,
               allow_provenance_change: bool = False, resolved: list[ResolvedPolicy] | None = None) -> SweepPlan:
    """Resolve each policy's task, check it against the protocol, and list the chunks still to run.
    `options` (trust, labels) load every policy, here and in the workers alike. Resuming onto episodes
    made with another MuJoCo, task-asset digest or built-in policy version is refused unless
    `allow_provenance_change` (`m3l_eval.evaluate.resume_checks`). `resolved`: what `resolve_policies`
    returned for `policy_refs` (a caller that checks the policies before opening the store)."""
    options = options or PolicyOptions()
    if batch_size < 1:
        raise ProtocolError(f"batch size must be at least 1, got {batch_size}")
    check_stored_definition(protocol, store)
    if resolved is None:
        resolved = resolve_policies(protocol, policy_refs, task=task, log=log, options=options)
    planned, chunks, total, skipped, cells_of, rows = [], [], 0, 0, {}, []
    for policy in resolved:
        ref, run_ref, chosen, info, digest = policy.ref, policy.run_ref, policy.task, policy.info, policy.digest
        _check_stored_labels(store, digest, info, ref)
        rows.append((digest, info.source or ref, chosen, info.method, info.training_seed, info.env_steps,
                     {"obs_keys": list(info.obs_keys), "frame_stack": info.frame_stack, **info.extra}))
        planned.append(PlannedPolicy(run_ref, chosen, info.method, info.training_seed, digest))
        cells = _applicable_cells(protocol, info.obs_keys, ref, log)
        cells_of[digest] = tuple(cell.key for cell in cells)
        done = store.done_keys(digest, chosen, protocol.name, deterministic)
        if done:
            check_resume_provenance(store, protocol.name, digest, chosen, deterministic, ref, builtin=is_builtin(ref),
                                    allow=allow_provenance_change)
        for cell in cells:
            key = cell.key  # computed once per cell, not once per seed
            # Fixed chunk boundaries over the protocol's seeds: the batch an episode runs in never
            # depends on workers or on what a previous run finished. Chunks are stored whole.
            for start in range(0, len(protocol.seeds), batch_size):
                seeds = protocol.seeds[start: start + batch_size]
                total += len(seeds)
                if done and all((key, s) in done for s in seeds):
                    skipped += len(seeds)
                    continue
                chunks.append(Chunk(run_ref, chosen, protocol, cell, tuple(seeds), deterministic, options))
    # Only once every policy passed its checks: a sweep refused for its second policy stores nothing
    # of its first (`--policy GOOD --policy BAD` used to leave GOOD's row behind).
    for row in rows:
        store.add_policy(*row)
    return SweepPlan(protocol, planned, chunks, total, skipped, cells_of)


def _check_stored_labels(store: ResultsStore, digest: str, info, ref: str) -> None:
    """Refuse to store a policy under other labels than the store holds it by: its episodes already
    stored would keep the old method and seed, and the resumed ones take the new (labels given by
    --method/--seed, or by a Python policy whose code changed, can differ between runs)."""
    row = store.db.execute("SELECT method, training_seed FROM policies WHERE policy_digest = ?", (digest,)).fetchone()
    if row is not None and (row[0], int(row[1])) != (info.method, int(info.training_seed)):
        raise PolicyLoadError(f"{ref}: {store.path} holds this policy as method {row[0]!r} training seed {row[1]}, "
                              f"not {info.method!r} seed {info.training_seed}; pass --method {row[0]} --seed {row[1]} "
                              f"to add to it, or use another --store")


def check_stored_definition(protocol: Protocol, store: ResultsStore) -> None:
    """Refuse to reuse or add to episodes stored under this protocol's name with other axes: the
    store keys them by name and cell levels alone, so they would pass for this protocol's."""
    conflict = definition_conflict(protocol.raw, store.protocol_runs(protocol.name), here="in this protocol")
    if conflict:
        raise ProtocolError(f"the protocol {protocol.name!r} in this store was defined differently ({conflict}); "
                            f"rename it or use a new store")


def _applicable_cells(protocol: Protocol, obs_keys, ref: str, log) -> list[Cell]:
    """The cells that can change what a policy reading `obs_keys` is shown; says which are left out."""
    def axes(cell):
        return [(protocol.axes[a].factor.name, protocol.axes[a].factor.params, level) for a, level in cell.levels]

    # One pass, no list-membership test: planning stays linear in the number of cells.
    keep, left_out = [], []
    for cell in protocol.cells:
        (keep if cell_applies(axes(cell), obs_keys) else left_out).append(cell)
    if left_out:
        names = sorted({a for cell in left_out for a, _ in cell.levels})
        acted = sorted({k for cell in left_out for a, level in cell.levels
                        for k in protocol.axes[a].factor.acts_on(level)})
        log(f"{ref}: skipping {len(left_out)} of {len(protocol.cells)} cells of protocol {protocol.name!r} "
            f"(axes {', '.join(names)}): they perturb only {', '.join(acted)}, which this policy does not read "
            f"(it reads {', '.join(obs_keys)}), so they would store clean episodes under a perturbed label")
    return keep


def execute_sweep(plan: SweepPlan, store: ResultsStore, executor, *, progress=None, command: str = "") -> int:
    """Run the planned chunks, writing each finished chunk in one transaction. Returns new episodes."""
    protocol = plan.protocol
    check_stored_definition(protocol, store)  # again: another sweep may have written since planning
    if not plan.chunks:  # a resumed sweep with nothing left: no run row, the store is left as it was
        return 0
    by_ref = {p.ref: p for p in plan.policies}
    run_id = store.start_run(protocol.name, protocol.digest, _protocol_text(protocol),
                             provenance(command=command, executor=executor.describe(),
                                        batch_size=max((len(c.seeds) for c in plan.chunks), default=0),
                                        observation_order=OBSERVATION_ORDER,
                                        builtin_policy_version=builtin_policy_version(),
                                        started=time.strftime("%Y-%m-%dT%H:%M:%S")))
    guard = _DefinitionGuard(protocol, store, run_id)
    written = 0
    # closing(): when storing a chunk fails or is interrupted, the executor hears of it at once (a
    # local pool then stops its workers), not only when the generator is collected.
    with closing(executor.map(plan.chunks)) as finished:
        for chunk, results in finished:
            policy = by_ref[chunk.policy_ref]
            rows = [{
                "run_id": run_id, "policy_digest": policy.digest, "task": chunk.task, "method": policy.method,
                "training_seed": policy.training_seed, "protocol": protocol.name, "cell": chunk.cell.key,
                "factor": chunk.cell.factor_label, "level": chunk.cell.level_label, "episode_seed": r.seed,
                "deterministic": chunk.deterministic, "success": r.success, "episode_return": r.episode_return,
                "length": r.length, "realized": r.realized,
            } for r in results]
            written += store.add_episodes(rows, before_write=guard.check)
            if progress is not None:
                progress.update(len(rows))
    return written


@dataclass
class SweepRun:
    """A finished sweep: its plan, the episodes it stored, and the plan's episodes as the store holds
    them (this run's and earlier runs' alike)."""

    plan: SweepPlan
    written: int
    episodes: pd.DataFrame  # the planned cells of the plan's policies, the protocol's seeds, this mode
    store: ResultsStore
    owns_store: bool = False  # opened from a path by run_sweep: close() closes it

    def close(self) -> None:
        if self.owns_store:
            self.store.close()


def run_sweep(protocol: Protocol, policy_refs: list[str], store: ResultsStore | str | os.PathLike, *,
              task: str | None = None, deterministic: bool = True, batch_size: int = DEFAULT_BATCH,
              options: PolicyOptions | None = None, allow_provenance_change: bool = False, executor=None,
              backend: str = "local", workers: int | None = 1, address: str | None = None,
              log: Callable[[str], None] = _stderr, on_plan: Callable[[SweepPlan, ResultsStore], None] | None = None,
              progress: Callable[[int], ContextManager] | None = None, command: str = "") -> SweepRun:
    """The episode path of every evaluation (protocol -> cells -> episodes -> store): resolve the
    policies, plan, make the executor, run, and read back the plan's episodes.

    `store`: an open store, or a path, opened only once every policy is resolved (a sweep refused for
    one of them creates no store); the caller calls `close()` on the result. `executor`: one to run on
    (left open), else one made from `backend`, `workers` (None: all cores) and `address`, closed at the
    end. `on_plan(plan, store)` runs once the plan is made and before any episode, and may refuse it by
    raising; `progress(episodes to run)` gives a context manager whose value has `update(n)` (a bar).
    The libraries' own errors pass through: ProtocolError (and ProvenanceMismatchError),
    PolicyLoadError, StoreError, ExecutorError, UnknownTaskError, PolicyRunError."""
    from m3l_eval.evaluate.executors import make_executor

    options = options or PolicyOptions()
    opened = not isinstance(store, ResultsStore)
    resolved = resolve_policies(protocol, policy_refs, task=task, log=log, options=options) if opened else None
    if opened:
        store = ResultsStore(store)
    own_executor = executor is None
    try:
        plan = plan_sweep(protocol, policy_refs, store, task=task, deterministic=deterministic, batch_size=batch_size,
                          log=log, options=options, allow_provenance_change=allow_provenance_change,
                          resolved=resolved)
        executor = make_executor(backend, workers, address) if own_executor else executor
        try:
            if on_plan is not None:
                on_plan(plan, store)
            todo = plan.total_episodes - plan.skipped_episodes
            with (progress(todo) if progress is not None else nullcontext()) as bar:
                written = execute_sweep(plan, store, executor, progress=bar, command=command)
        finally:
            if own_executor:
                executor.close()
        return SweepRun(plan, written, plan_episodes(plan, store, deterministic), store, opened)
    except BaseException:
        if opened:
            store.close()
        raise


def plan_episodes(plan: SweepPlan, store: ResultsStore, deterministic: bool = True) -> pd.DataFrame:
    """The stored episodes of `plan`: its policies' planned cells only (none of an axis or level since
    removed from the protocol, nor of a modality the policy does not read), its seeds, its mode."""
    protocol = plan.protocol
    episodes = store.episodes(protocol.name)
    planned = {(digest, cell) for digest, cells in plan.cells.items() for cell in cells}
    in_plan = [(d, c) in planned for d, c in zip(episodes["policy_digest"], episodes["cell"])]
    return episodes[pd.Series(in_plan, index=episodes.index, dtype=bool)
                    & episodes["episode_seed"].isin(protocol.seeds)
                    & (episodes["deterministic"] == deterministic)]


class _DefinitionGuard:
    """Checked in each chunk's write transaction: no other run of this protocol name with another
    definition has stored episodes. Two sweeps started together (each planned before the other wrote)
    both pass the check at their start; under the store's write lock, the first to write wins and the
    other is refused in one line before it stores anything under the name. Runs that agree are
    compared once; only disagreeing ones (usually none) are looked at again, in case they write later."""

    def __init__(self, protocol: Protocol, store: ResultsStore, run_id: int):
        self.protocol, self.store, self.run_id = protocol, store, run_id
        self.last_seen = 0
        self.rivals: list[int] = []

    def check(self) -> None:
        name = self.protocol.name
        for run_id, text, prov in self.store.runs_named(name, after=self.last_seen):
            self.last_seen = max(self.last_seen, run_id)
            if run_id != self.run_id and definition_conflict(self.protocol.raw, [(run_id, text, prov)],
                                                             here="in this protocol"):
                self.rivals.append(run_id)
        for run_id in self.rivals:
            if self.store.run_has_episodes(run_id, name):
                why = definition_conflict(self.protocol.raw, self.store.runs_named(name, after=run_id - 1)[:1],
                                          here="in this protocol")
                raise ProtocolError(f"the protocol {name!r} in this store was defined differently by a sweep "
                                    f"running beside this one ({why}); rename it or use a new store")


def _protocol_text(protocol: Protocol) -> str:
    """The text the protocol was parsed from (not the file as it is now: it may have been edited)."""
    if protocol.text:
        return protocol.text
    import json

    return json.dumps(protocol.raw, sort_keys=True, default=str)
