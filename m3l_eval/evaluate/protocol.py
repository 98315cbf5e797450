"""Protocols: declarative TOML files that name a task, factors with their levels, and episode seeds.

    name = "noise"
    description = "Gaussian noise at inference on vision, touch and both"
    task = "insertion"          # optional: omitted, each policy is run on its own task
    episodes = 50               # per cell
    first_seed = 10000          # episode seeds first_seed, first_seed + 1, ... (or: seeds = [...])
    design = "sweep"            # sweep | grid | cells

    [axes.vision]               # an axis: one factor with fixed parameters, varied over its levels
    factor = "gaussian_noise"
    modality = "vision"         # any other key is a parameter of the factor
    levels = [0.0, 0.05, 0.1]

Designs: `sweep` varies each axis alone with the others at their default; `grid` is the product of
all axes' levels; `cells` lists cells explicitly (`[[cells]]` tables of axis = level). The clean
cell (every axis at its default) is always included, and every cell uses the same episode seeds,
so each perturbed episode is paired with a clean one from the same initial state.

A cell that combines factors means the same whatever the design: its scene factors merge into one
set of reset options (two axes of a cell may not set the same thing, e.g. two azimuth offsets), and
its observation factors are applied in one fixed order, modality ablations (constant_vision,
zero/frozen_tactile, tactile_dropout) first, then gaussian_noise, ties by factor then axis name
(`Protocol.observation_factors`). So a cell's key (its axes and levels) names one condition.

Everything is validated when the file is loaded, before anything runs; named scene levels
(colours, object sets) are checked against the task there, or, for a protocol without a task,
against each policy's task when the sweep is planned.
"""

from __future__ import annotations

import functools
import hashlib
import itertools
import json
import sys
from dataclasses import dataclass, field, replace
from pathlib import Path

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

from m3l_eval.envs import UnknownTaskError, get_task
from m3l_eval.perturb import Factor, FactorError, get_factor

TOP_KEYS = {"name", "description", "task", "episodes", "first_seed", "seeds", "design", "axes", "cells"}
DESIGNS = ("sweep", "grid", "cells")


class ProtocolError(ValueError):
    """A protocol file is invalid; the message names the file, the place and the fix."""


@dataclass(frozen=True)
class Axis:
    name: str
    factor: Factor
    levels: tuple  # canonical levels

    def is_default(self, level) -> bool:
        return self.factor.is_default(level)


@dataclass(frozen=True)
class Cell:
    """A condition: the non-default level of each perturbed axis (empty for the clean cell)."""

    levels: tuple[tuple[str, object], ...]

    @functools.cached_property  # computed once: planning reads it per cell and chunk (fields are frozen)
    def key(self) -> str:
        return json.dumps(dict(self.levels), sort_keys=True, separators=(",", ":"))

    @property
    def is_clean(self) -> bool:
        return not self.levels

    @property
    def factor_label(self) -> str:
        return "+".join(axis for axis, _ in self.levels) or "clean"

    @property
    def level_label(self) -> str:
        if not self.levels:
            return "0"
        values = [level for _, level in self.levels]
        return json.dumps(values[0] if len(values) == 1 else values, sort_keys=True)


@dataclass(frozen=True)
class Protocol:
    name: str
    description: str
    task: str | None
    seeds: tuple[int, ...]
    axes: dict[str, Axis]
    cells: tuple[Cell, ...]
    digest: str
    source: str = ""
    design: str = "sweep"
    raw: dict = field(default_factory=dict, compare=False)
    text: str = field(default="", compare=False)  # the file as parsed, kept with each run in the store

    def with_episodes(self, episodes: int) -> "Protocol":
        """The same protocol on `episodes` seeds: the first ones of its seed list, or a longer range."""
        _check_episode_count(episodes, f"{self.source or self.name}: --episodes")
        if episodes <= len(self.seeds):
            seeds = self.seeds[:episodes]
        else:
            seeds = tuple(range(self.seeds[0], self.seeds[0] + episodes)) if self.seeds == tuple(
                range(self.seeds[0], self.seeds[0] + len(self.seeds))) else None
            if seeds is None:
                raise ProtocolError(f"{self.source or self.name}: lists {len(self.seeds)} seeds explicitly; "
                                    f"--episodes can be at most that")
        return replace(self, seeds=seeds)

    def check_task(self, task: str) -> None:
        """Raise ProtocolError if the protocol cannot run on `task` (e.g. the policy's task)."""
        where = self.source or self.name
        if self.task is not None and get_task(self.task).name != get_task(task).name:
            raise ProtocolError(f"{where}: protocol is for task {self.task!r}, but the policy is for {task!r}; "
                                f"pick a policy trained on {self.task!r} or a protocol without a fixed task")
        _check_task(self.axes, self.cells, get_task(task).name, where)

    def reset_options(self, cell: Cell, task: str) -> dict:
        options: dict = {}
        for axis_name, level in cell.levels:
            axis = self.axes[axis_name]
            if axis.factor.kind == "scene":
                for key, value in axis.factor.reset_options(level, get_task(task).name).items():
                    # Two camera axes of a cell each give part of the `camera` option: merge, never replace.
                    both = isinstance(value, dict) and isinstance(options.get(key), dict)
                    options[key] = {**options[key], **value} if both else value
        return options

    def observation_factors(self, cell: Cell) -> list[tuple[str, Factor, object]]:
        """(axis, factor, level) of the cell's observation factors, in the order they are applied:
        by stage (ablations, then noise), factor name and axis name, never by design or declaration."""
        found = [(name, self.axes[name].factor, level) for name, level in cell.levels
                 if self.axes[name].factor.kind == "observation"]
        return sorted(found, key=lambda item: (item[1].stage, item[1].name, item[0]))

    def describe(self, cell: Cell) -> dict:
        return {axis: self.axes[axis].factor.describe(level) for axis, level in cell.levels}


def _err(where: str, message: str) -> ProtocolError:
    return ProtocolError(f"{where}: {message}")


MAX_NAME_CHARS = 200  # protocol and axis names: shown in tables, reports and error lines


def _check_name(name: str, what: str, where: str) -> None:
    """A protocol or axis name is printed raw in tables and reports: no control characters (escape
    sequences, a screen clear, a line break that forges a table row) and not too long to read."""
    shown = ascii(name[:60]) + ("..." if len(name) > 60 else "")
    if not name.isprintable():
        raise _err(where, f"{what} {shown} has control characters (line breaks, escapes); use printable text")
    if len(name) > MAX_NAME_CHARS:
        raise _err(where, f"{what} {shown} is {len(name)} characters long; keep it to {MAX_NAME_CHARS}")


def shipped_protocols_dir() -> Path:
    """The protocols/ folder shipped beside the package (else ./protocols)."""
    shipped = Path(__file__).resolve().parents[2] / "protocols"
    return shipped if shipped.is_dir() else Path.cwd() / "protocols"


def find_protocol(value) -> Path:
    """A protocol file named by path, else the shipped protocol of that file name, else the path as given
    (which load_protocol then reports missing)."""
    path = Path(value)
    if path.is_file():
        return path
    shipped = shipped_protocols_dir() / path.name
    return shipped if shipped.is_file() else path


def load_protocol(path) -> Protocol:
    """Load and check a protocol file; a file that exists but cannot be read is a ProtocolError too."""
    try:
        return _load_protocol(Path(path))
    except OSError as err:  # the line names the path as given
        raise ProtocolError(f"{path}: cannot read the protocol file ({err.strerror or err}); make it readable "
                            f"or give another .toml") from None


def _load_protocol(path: Path) -> Protocol:
    if not path.is_file():
        raise ProtocolError(f"{path}: no such protocol file; give a path to a .toml file (see protocols/)")
    text = path.read_bytes()
    try:
        raw = tomllib.loads(text.decode("utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as err:
        raise ProtocolError(f"{path}: not valid TOML: {err}") from None
    return replace(parse_protocol(raw, source=str(path), digest_of=text), text=text.decode("utf-8"))


def parse_protocol(raw: dict, source: str = "<protocol>", digest_of: bytes | None = None) -> Protocol:
    where = source
    unknown = set(raw) - TOP_KEYS
    if unknown:
        raise _err(where, f"unknown key(s) {sorted(unknown)}; a protocol takes {sorted(TOP_KEYS)}")
    name = raw.get("name")
    if not isinstance(name, str) or not name.strip():
        raise _err(where, "needs a non-empty `name`")
    _check_name(name, "`name`", where)
    task = raw.get("task")
    if task is not None:
        try:
            task = get_task(str(task)).name
        except UnknownTaskError as err:
            raise _err(where, str(err)) from None
    seeds = _seeds(raw, where)
    design = raw.get("design", "sweep")
    if design not in DESIGNS:
        raise _err(where, f"design must be one of {list(DESIGNS)}, got {design!r}")
    axes = _axes(raw.get("axes"), where)
    cells = _cells(design, axes, raw.get("cells"), where)
    if task is not None:
        _check_task(axes, cells, task, where)
    digest = hashlib.sha256(digest_of if digest_of is not None
                            else json.dumps(raw, sort_keys=True, default=str).encode()).hexdigest()
    return Protocol(name=name, description=str(raw.get("description", "")), task=task, seeds=seeds, axes=axes,
                    cells=cells, digest=digest, source=source, design=design, raw=raw,
                    text=json.dumps(raw, sort_keys=True, default=str))


def _check_task(axes: dict[str, Axis], cells, task: str, where: str) -> None:
    """Every axis applies to `task` and every level it can take (its own, and those `cells` name)
    exists there, so a typo such as "held_out" fails here in one line, not mid-sweep."""
    levels = {name: list(axis.levels) for name, axis in axes.items()}
    for cell in cells:
        for name, level in cell.levels:
            levels[name].append(level)
    for name, axis in axes.items():
        try:
            axis.factor.check_task(task)
            for level in levels[name]:
                axis.factor.check_level_for_task(level, task)
        except FactorError as err:
            raise _err(where, f"axes.{name}: {err}") from None


SEED_LIMIT = 2 ** 63  # episode seeds are stored in the store's (signed 64-bit) INTEGER columns
# Episodes per cell: the plan holds every seed, the store one row per episode. Checked before any
# list of seeds is built, so 10**12 is one line, not a MemoryError.
MAX_EPISODES = 1_000_000


def _check_episode_count(episodes, what: str) -> None:
    if not isinstance(episodes, int) or isinstance(episodes, bool) or episodes < 1:
        raise ProtocolError(f"{what} must be a positive integer, got {episodes!r}")
    if episodes > MAX_EPISODES:
        raise ProtocolError(f"{what} is {episodes}, more than the {MAX_EPISODES:,} episodes per cell m3l-eval plans "
                            f"and stores; give at most {MAX_EPISODES:,} (split a larger study over protocols)")


def _seeds(raw: dict, where: str) -> tuple[int, ...]:
    if "seeds" in raw and ("first_seed" in raw or "episodes" in raw):
        raise _err(where, "give either `seeds = [...]` or `episodes` (with optional `first_seed`), not both")
    if "seeds" in raw:
        seeds = raw["seeds"]
        if isinstance(seeds, list) and len(seeds) > MAX_EPISODES:
            raise _err(where, f"`seeds` lists {len(seeds)} seeds, more than the {MAX_EPISODES:,} episodes per cell "
                              f"m3l-eval plans and stores; give at most {MAX_EPISODES:,}")
        if not isinstance(seeds, list) or not seeds or not all(
                isinstance(s, int) and not isinstance(s, bool) and 0 <= s < SEED_LIMIT for s in seeds):
            raise _err(where, "`seeds` must be a non-empty list of integers in [0, 2**63)")
        if len(set(seeds)) != len(seeds):
            raise _err(where, "`seeds` has duplicates; each episode seed must appear once")
        return tuple(seeds)
    episodes = raw.get("episodes")
    _check_episode_count(episodes, f"{where}: `episodes`")
    first = raw.get("first_seed", 0)
    if not isinstance(first, int) or isinstance(first, bool) or first < 0:
        raise _err(where, f"`first_seed` must be a non-negative integer, got {first!r}")
    if first + episodes > SEED_LIMIT:
        raise _err(where, f"`first_seed` + `episodes` must be at most 2**63 (the last episode seed must fit the "
                          f"store's integers), got first_seed {first}")
    return tuple(range(first, first + episodes))


def _axes(raw_axes, where: str) -> dict[str, Axis]:
    if raw_axes is None:
        return {}
    if not isinstance(raw_axes, dict):
        raise _err(where, "`axes` must be a table of [axes.NAME] tables")
    axes = {}
    for axis_name, spec in raw_axes.items():
        _check_name(axis_name, "an axis name", where)
        here = f"{where}: axes.{axis_name}"
        if not isinstance(spec, dict):
            raise ProtocolError(f"{here}: must be a table with `factor` and `levels`")
        params = dict(spec)
        factor_name = params.pop("factor", None)
        levels = params.pop("levels", None)
        if factor_name is None:
            raise ProtocolError(f"{here}: needs `factor` (the name of a registered factor)")
        if not isinstance(levels, list) or not levels:
            raise ProtocolError(f"{here}: `levels` must be a non-empty list (an empty grid runs nothing)")
        try:
            factor = get_factor(factor_name)(**params)
            canonical = tuple(factor.check_level(level) for level in levels)
        except FactorError as err:
            raise ProtocolError(f"{here}: {err}") from None
        keys = [json.dumps(level, sort_keys=True) for level in canonical]
        if len(set(keys)) != len(keys):
            raise ProtocolError(f"{here}: `levels` has duplicates")
        axes[axis_name] = Axis(axis_name, factor, canonical)
    return axes


def _cell(pairs, axes: dict[str, Axis], where: str) -> Cell:
    cell = Cell(tuple((name, level) for name, level in pairs if not axes[name].is_default(level)))
    setters: dict[str, str] = {}
    for name, level in cell.levels:
        for target in sorted(axes[name].factor.option_targets(level)):
            if target in setters:  # merged reset options would keep only one of the two values
                raise _err(where, f"cell {cell.key}: axes {setters[target]!r} and {name!r} both set the {target} "
                                  f"(one would silently win); merge them into one axis or keep them in separate cells")
            setters[target] = name
    return cell


def _cells(design: str, axes: dict[str, Axis], raw_cells, where: str) -> tuple[Cell, ...]:
    if design != "cells" and raw_cells is not None:
        raise _err(where, f"`cells` is only read with design = \"cells\" (this protocol's design is {design!r})")
    cells = [Cell(())]
    if design == "sweep":
        for axis in axes.values():
            cells += [_cell([(axis.name, level)], axes, where) for level in axis.levels]
    elif design == "grid":
        names = list(axes)
        for combo in itertools.product(*(axes[n].levels for n in names)):
            cells.append(_cell(zip(names, combo), axes, where))
    else:
        if not isinstance(raw_cells, list) or not raw_cells:
            raise _err(where, "design \"cells\" needs a non-empty list of [[cells]] tables")
        for i, raw in enumerate(raw_cells):
            if not isinstance(raw, dict) or not raw:
                raise _err(where, f"cells[{i}] must be a table of axis = level")
            unknown = set(raw) - set(axes)
            if unknown:
                raise _err(where, f"cells[{i}] names unknown axis(es) {sorted(unknown)}; axes: {sorted(axes)}")
            try:
                pairs = [(name, axes[name].factor.check_level(level)) for name, level in raw.items()]
            except FactorError as err:
                raise _err(where, f"cells[{i}]: {err}") from None
            cells.append(_cell(sorted(pairs), axes, where))
    unique: dict[str, Cell] = {}
    for cell in cells:
        unique.setdefault(cell.key, cell)
    return tuple(unique.values())
