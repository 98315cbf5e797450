"""Where reports and figures may be written: checked before any work, so nothing is overwritten
that m3l-eval did not write, a bad --out is one line, not a traceback after the sweep, and no folder
holds the drawing of two stores.

A folder may receive a report when it is new, empty, or holds an earlier report (its report.json);
the paper figures when it is new, empty, or holds earlier paper figures (their figures.json; a
folder drawn before that file existed is known by its README.md, whose first line is PAPER_TITLE).
Anything else, e.g. a project folder with its own README.md, is refused.

The marker records the store the folder was drawn from (:func:`store_ref`: its path and its
identity, a digest of the store's first run, so a copied or moved store is the same store), and the
files the drawing wrote. A folder drawn from one store is refused to another: a redraw from the same
store replaces its files and removes those of the earlier drawing it no longer makes, so a folder
never shows two stores' figures side by side.
"""

from __future__ import annotations

import json
import os
import shlex
from dataclasses import asdict, dataclass
from pathlib import Path

REPORT_MARKER = "report.json"
PAPER_MARKER = "figures.json"
PAPER_TITLE = "# Paper figures (appendix of M3L)"


@dataclass(frozen=True)
class StoreRef:
    """Which store a folder is drawn from: the path as given and the store's identity (a marker
    records these two; no machine's absolute path goes into a committed folder)."""

    path: str
    identity: str | None

    def same_as(self, recorded: dict | None) -> bool | None:
        """Whether a marker's recorded store is this one: by identity, or, for a marker that records
        only a path (an older one), by where that path leads from here; None when it records neither."""
        if not recorded:
            return None
        if recorded.get("identity") and self.identity:
            return recorded["identity"] == self.identity
        if recorded.get("path"):
            return Path(recorded["path"]).resolve() == Path(self.path).resolve()
        return None


def store_ref(store) -> StoreRef:
    """The :class:`StoreRef` of an open :class:`m3l_eval.store.ResultsStore`."""
    return StoreRef(str(store.path), store.identity())


def path_ref(path) -> StoreRef:
    """A store known only by its path (one a sweep has not created yet has no identity)."""
    return StoreRef(str(path), None)


class OutputError(ValueError):
    """An output path that cannot or must not be written; the message says how to mend it."""


def read_marker(folder, kind: str) -> dict | None:
    """The marker of a folder m3l-eval drew (kind "report" or "figures"), or None. A paper folder drawn
    before figures.json existed gives a marker rebuilt from its README (its store from the command
    line the README shows)."""
    folder = Path(folder)
    name = REPORT_MARKER if kind == "report" else PAPER_MARKER
    try:
        meta = json.loads((folder / name).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        meta = None
    if kind == "report":
        return meta if isinstance(meta, dict) and {"generated", "figures"} <= set(meta) else None
    if isinstance(meta, dict) and meta.get("kind") == "paper figures":
        return meta
    return _legacy_paper_marker(folder)


def _legacy_paper_marker(folder: Path) -> dict | None:
    try:
        with open(folder / "README.md", encoding="utf-8") as readme:
            lines = readme.read().splitlines()
    except (OSError, ValueError):
        return None
    if not lines or lines[0] != PAPER_TITLE:
        return None
    store = None
    for line in lines:
        if line.strip().startswith("m3l-eval figures"):
            try:
                words = shlex.split(line)
            except ValueError:
                break
            if "--store" in words[:-1]:
                store = {"path": words[words.index("--store") + 1]}
            break
    # Its figures are the README's sections: their PNG, PDF and CSV are the files it wrote.
    names = [line[3:].strip() for line in lines if line.startswith("## ") and not line.startswith("## Not made")]
    files = ["README.md"] + [f"{name}.{ext}" for name in names for ext in ("png", "pdf", "csv")]
    return {"kind": "paper figures", "store": store, "files": files, "legacy": True}


def is_report_folder(folder) -> bool:
    """Holds a report m3l-eval wrote (its report.json)."""
    return read_marker(folder, "report") is not None


def is_paper_folder(folder) -> bool:
    """Holds paper figures m3l-eval drew (their figures.json, or the README of an older drawing)."""
    return read_marker(folder, "figures") is not None


def recorded_store(marker: dict) -> dict | None:
    """The store a marker records: ``store`` since markers record it, else an older report's ``source``."""
    if marker.get("store"):
        return marker["store"]
    source = marker.get("source")
    return {"path": source} if source else None


def _nearest_existing(path: Path) -> Path:
    return next((p for p in (path, *path.parents) if p.exists()), Path("."))


def check_creatable(path: Path, flag: str) -> None:
    """A path that does not exist yet: its nearest existing ancestor must be a folder we can write."""
    ancestor = _nearest_existing(path.parent)
    if not ancestor.is_dir():
        raise OutputError(f"{flag} {path}: {ancestor} is a file, not a folder; give another {flag}")
    if not os.access(ancestor, os.W_OK | os.X_OK):
        raise OutputError(f"{flag} {path}: cannot create it, {ancestor} is not writable; give a place you can write")


def check_output_folder(out, kind: str = "report", flag: str = "--out", store: StoreRef | None = None) -> Path:
    """Refuse, in one line, an output folder that is a file, cannot be written, already holds files
    m3l-eval did not write there (`kind` "report" or "figures" says which marker makes it ours), or,
    given the `store` it is to be drawn from, was drawn from another store."""
    out = Path(out)
    what = "report" if kind == "report" else "paper figures"
    if not out.exists():
        check_creatable(out, flag)
        return out
    if not out.is_dir():
        raise OutputError(f"{flag} {out} is a file, not a folder; give a folder for the {what} (a new one is created)")
    if not os.access(out, os.W_OK | os.X_OK):
        raise OutputError(f"{flag} {out} is not writable; make it writable or give another folder")
    try:
        empty = next(out.iterdir(), None) is None
    except OSError as err:
        raise OutputError(f"{flag} {out} cannot be read ({err.strerror}); give another folder") from None
    if empty:
        return out
    marker = read_marker(out, kind)
    if marker is None:
        hint = (f"no {REPORT_MARKER} of an earlier report" if kind == "report"
                else f"no {PAPER_MARKER} or README.md of earlier paper figures, first line {PAPER_TITLE!r}")
        raise OutputError(f"{flag} {out} holds files m3l-eval did not write there ({hint}); the {what} would "
                          f"overwrite them (README.md, ...): give an empty or new folder")
    if store is not None:
        recorded = recorded_store(marker)
        same = store.same_as(recorded)
        if same is None:
            raise OutputError(f"{flag} {out} holds {what} that do not record the store they were drawn from; "
                              f"give a new or empty folder (the default output is not a committed one)")
        if not same:
            raise OutputError(f"{flag} {out} holds {what} drawn from another store ({recorded.get('path')}), not "
                              f"{store.path}: one folder is drawn from one store; give a new or empty folder, or "
                              f"--store {recorded.get('path')}")
    return out


def claim_folder(out: Path, kind: str, store: StoreRef | None) -> list[str]:
    """Mark ``out`` as this kind's before anything is drawn, so a run killed half-way leaves a folder
    the same command may draw into again, and return the files the earlier drawing wrote (kept in the
    interim marker, so a killed redraw still knows them)."""
    out.mkdir(parents=True, exist_ok=True)
    marker = read_marker(out, kind) or {}
    earlier = [f for f in marker.get("files", []) if isinstance(f, str)]
    interim = {"generated": None, "figures": [], "complete": False, "files": earlier,
               "store": asdict(store) if store is not None else recorded_store(marker) if marker else None}
    if kind == "figures":
        interim = {"kind": "paper figures", **interim}
    (out / (REPORT_MARKER if kind == "report" else PAPER_MARKER)).write_text(json.dumps(interim, indent=2),
                                                                           encoding="utf-8")
    return earlier


def prune_earlier_files(out: Path, earlier: list[str], written: list[str]) -> list[str]:
    """Remove the files an earlier drawing wrote that this one did not (only files a marker lists, inside
    ``out``: a store or a note kept in the folder stays). Returns the removed names."""
    keep = set(written) | {REPORT_MARKER, PAPER_MARKER}
    removed = []
    root = out.resolve()
    for name in earlier:
        path = (out / name).resolve()
        if name in keep or root not in path.parents or not path.is_file():
            continue
        path.unlink()
        removed.append(name)
    return removed


def store_record(store: StoreRef | None) -> dict | None:
    return asdict(store) if store is not None else None


def check_output_file(path, flag: str) -> Path:
    """A file to be written atomically (a .tmp beside it, renamed over it): not a folder, and its
    folder writable."""
    path = Path(path)
    if path.is_dir():
        raise OutputError(f"{flag} {path} is a folder; give a file path")
    if path.exists():
        folder = path.parent
        if not os.access(folder, os.W_OK | os.X_OK):
            raise OutputError(f"{flag} {path}: its folder {folder} is not writable; make it writable or give "
                              f"another {flag}")
        if not os.access(path, os.W_OK):
            raise OutputError(f"{flag} {path} is not writable; make it writable or give another {flag}")
    else:
        check_creatable(path, flag)
    return path
