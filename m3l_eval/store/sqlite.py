"""The results store: SQLite, one row per episode, a unique key per episode, provenance per run.

A chunk of episodes is written in one transaction, so a sweep killed at any moment leaves only
whole chunks behind; re-running the same command skips the episodes already stored and inserts
nothing twice (the unique key makes a duplicate impossible, not just unlikely).

The unique key holds the protocol's *name* and the cell's axis levels, not the axes' factors and
parameters: before resuming, a sweep compares its protocol's definition with the protocol text
each run keeps (`protocol_runs`, `m3l_eval.evaluate.definitions`) and refuses a changed one.
"""

from __future__ import annotations

import functools
import json
import os
import sqlite3
import time
from dataclasses import dataclass
from pathlib import Path
from urllib.parse import quote

SCHEMA_VERSION = 1

SCHEMA = """
CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS runs (
    run_id INTEGER PRIMARY KEY AUTOINCREMENT,
    started_at REAL NOT NULL,
    protocol TEXT NOT NULL,
    protocol_digest TEXT NOT NULL,
    protocol_text TEXT NOT NULL,
    provenance TEXT NOT NULL              -- JSON: versions, git commit, task digests, executor, ...
);
CREATE TABLE IF NOT EXISTS policies (
    policy_digest TEXT PRIMARY KEY,
    source TEXT NOT NULL,
    task TEXT,
    method TEXT NOT NULL,
    training_seed INTEGER NOT NULL,
    env_steps INTEGER NOT NULL,
    metadata TEXT NOT NULL                -- JSON
);
CREATE TABLE IF NOT EXISTS episodes (
    episode_id INTEGER PRIMARY KEY AUTOINCREMENT,
    run_id INTEGER NOT NULL REFERENCES runs(run_id),
    policy_digest TEXT NOT NULL REFERENCES policies(policy_digest),
    task TEXT NOT NULL,
    method TEXT NOT NULL,
    training_seed INTEGER NOT NULL,
    protocol TEXT NOT NULL,
    cell TEXT NOT NULL,                   -- JSON of the non-default axis levels; '{}' is clean
    factor TEXT NOT NULL,                 -- the cell's perturbed axes joined by '+', or 'clean'
    level TEXT NOT NULL,                  -- JSON of the level(s)
    episode_seed INTEGER NOT NULL,
    deterministic INTEGER NOT NULL,
    success INTEGER NOT NULL,
    episode_return REAL NOT NULL,
    length INTEGER NOT NULL,
    realized TEXT NOT NULL,               -- JSON: what the task and the factors really used
    UNIQUE (policy_digest, task, protocol, cell, episode_seed, deterministic)
);
CREATE INDEX IF NOT EXISTS episodes_by_cell ON episodes (protocol, task, cell);
"""

EPISODE_COLUMNS = ("run_id", "policy_digest", "task", "method", "training_seed", "protocol", "cell", "factor",
                   "level", "episode_seed", "deterministic", "success", "episode_return", "length", "realized")


class StoreError(ValueError):
    """The store file is not a results store this version can use, or cannot be opened as one."""


# Columns a store this version wrote has in each table (the schema above): checked, read-only, before
# anything is written to a file that already exists.
TABLE_COLUMNS = {
    "meta": {"key", "value"},
    "runs": {"run_id", "started_at", "protocol", "protocol_digest", "protocol_text", "provenance"},
    "policies": {"policy_digest", "source", "task", "method", "training_seed", "env_steps", "metadata"},
    "episodes": {"episode_id", *EPISODE_COLUMNS},
}


def _no_tables(db: sqlite3.Connection) -> bool:
    return db.execute("SELECT COUNT(*) FROM sqlite_master").fetchone()[0] == 0


def _sqlite_cause(err: BaseException) -> sqlite3.DatabaseError | None:
    """The SQLite error behind `err` (pandas wraps it in its own DatabaseError), or None."""
    for _ in range(8):  # a short explicit chain (`raise ... from err`), never an unrelated __context__
        if err is None or isinstance(err, sqlite3.DatabaseError):
            return err
        err = err.__cause__
    return None


def fault_line(path, err: sqlite3.DatabaseError, doing: str) -> str:
    """The one line for an SQLite error after the store was opened: a damaged file, a full disk, a lock."""
    text, name = str(err), getattr(err, "sqlite_errorname", "")
    store = f"the results store {path}" if path else "the results store"
    if name.startswith("SQLITE_FULL") or "disk is full" in text or "No space left" in text:
        return (f"cannot {doing} {store}: the disk is full; free some space and rerun the same command "
                f"(every finished chunk is stored, and a rerun resumes after it)")
    if name.startswith(("SQLITE_CORRUPT", "SQLITE_NOTADB")) or "malformed" in text or "not a database" in text:
        return (f"{store} is damaged ({text}); restore it from a copy or give a new --store "
                f"(sqlite3 {path or 'STORE'} .recover may salvage its episodes)")
    if "locked" in text or "busy" in text:
        return (f"{store} is locked by another process (another sweep writing to it?); "
                f"wait for it to finish, or give another --store")
    if name.startswith("SQLITE_IOERR") or "disk I/O error" in text:
        return (f"cannot {doing} {store}: disk I/O error ({text}); check the disk and rerun the same command "
                f"(a rerun resumes after the last stored chunk)")
    return f"cannot {doing} {store} ({text}); check the file or give another --store"


def _faults(doing: str):
    """A store method whose SQLite errors (a damaged file, a full disk) become one-line StoreErrors.
    The failed write's transaction is rolled back (`with self.db`), so nothing stored is lost."""
    def decorate(method):
        @functools.wraps(method)
        def guarded(self, *args, **kwargs):
            try:
                return method(self, *args, **kwargs)
            except StoreError:
                raise
            except Exception as err:
                cause = _sqlite_cause(err)
                if cause is None:
                    raise
                raise StoreError(fault_line(self.path, cause, doing)) from None
        return guarded
    return decorate


@dataclass(frozen=True)
class EpisodeKey:
    policy_digest: str
    task: str
    protocol: str
    cell: str
    episode_seed: int
    deterministic: bool


class ResultsStore:
    """A results store at `path`, created when missing (or empty).

    An existing file is first checked on a read-only connection (its tables, columns and schema
    version): a file that is not a store of this version is refused unchanged, no journal-mode switch
    and no table added. ``readonly=True`` opens an existing store read-only and never writes (what
    reports and figures need: a store on a read-only mount or another user's works).
    """

    def __init__(self, path, *, readonly: bool = False, timeout: float = 60.0):
        self.path = Path(path)
        self.readonly = readonly
        if self.path.is_dir():
            raise StoreError(f"{self.path} is a directory; give a file path for the results store")
        existed = self.path.is_file() and self.path.stat().st_size > 0
        if readonly and not existed:
            raise StoreError(f"{self.path} is empty: it holds no episodes; run a sweep into it first"
                             if self.path.is_file() else f"no results store at {self.path}; give the --store a "
                             f"sweep wrote")
        self.db = None
        try:
            if existed:
                check = self._connect_readonly(timeout)
                if not readonly and _no_tables(check):
                    # Another process may be creating this store this moment (its schema is not
                    # committed yet): wait for its write lock, then look again, instead of refusing
                    # the half-made file as foreign. A file still without tables is refused as before.
                    check.close()
                    self._wait_for_writer(timeout)
                    check = self._connect_readonly(timeout)
                try:
                    self._check_existing(check)
                except BaseException:
                    check.close()
                    raise
                if readonly:
                    self.db = check
                    return
                check.close()
                self._check_writable()
            else:
                self._prepare_new()
            self.db = sqlite3.connect(self.path, timeout=timeout)
            self.db.execute("PRAGMA journal_mode=WAL")
            self.db.execute("PRAGMA synchronous=NORMAL")
            # One write transaction, statement by statement (executescript would commit each on its
            # own): it also finds out, here and not mid-sweep, whether the file can be written.
            self.db.execute("BEGIN IMMEDIATE")
            for statement in _statements(SCHEMA):
                self.db.execute(statement)
            self.db.execute("INSERT OR IGNORE INTO meta VALUES ('schema_version', ?)", (str(SCHEMA_VERSION),))
            self.db.commit()
        except sqlite3.DatabaseError as err:
            self._abandon()
            raise StoreError(self._explain(err, existed)) from None
        except StoreError:
            self._abandon()
            raise

    def _wait_for_writer(self, timeout: float) -> None:
        """Take and release the store's write lock (waiting up to `timeout` for a writer), writing nothing."""
        db = sqlite3.connect(self.path, timeout=timeout)
        try:
            db.execute("BEGIN IMMEDIATE")
            db.rollback()
        finally:
            db.close()

    def _abandon(self) -> None:
        if self.db is not None:
            try:
                self.db.rollback()
                self.db.close()
            except sqlite3.Error:
                pass
            self.db = None

    def _check_writable(self) -> None:
        """Before the first write to an existing store (SQLite's own errors would not say which is wrong)."""
        if not os.access(self.path, os.W_OK):
            raise StoreError(self._explain(sqlite3.OperationalError("readonly"), True))
        if not os.access(self.path.parent, os.W_OK | os.X_OK):
            error = sqlite3.OperationalError("readonly directory")
            error.sqlite_errorname = "SQLITE_READONLY_DIRECTORY"
            raise StoreError(self._explain(error, True))

    def _prepare_new(self) -> None:
        """A new store's folder: created if missing; refused in one line if it cannot be."""
        parent = self.path.parent
        existing = next((p for p in (parent, *parent.parents) if p.exists()), None)
        if existing is not None and not existing.is_dir():
            raise StoreError(f"cannot create the results store {self.path}: {existing} is a file, not a folder; "
                             f"give another --store")
        if existing is not None and not os.access(existing, os.W_OK | os.X_OK):
            raise StoreError(f"cannot create the results store {self.path}: {existing} is not writable; "
                             f"give a --store in a folder you can write")
        try:
            parent.mkdir(parents=True, exist_ok=True)
        except OSError as err:
            raise StoreError(f"cannot create the folder {parent} for the results store ({err.strerror}); "
                             f"give another --store") from None

    def _connect_readonly(self, timeout: float) -> sqlite3.Connection:
        if not os.access(self.path, os.R_OK):
            raise StoreError(f"cannot read the results store {self.path}: permission denied; make it readable "
                             f"(e.g. chmod u+r) or copy it somewhere you can read")
        uri = "file:" + quote(str(self.path.resolve()))
        try:
            db = sqlite3.connect(uri + "?mode=ro", uri=True, timeout=timeout)
            db.execute("SELECT name FROM sqlite_master LIMIT 1").fetchall()
            return db
        except sqlite3.OperationalError as err:
            # A WAL store in a folder nobody may write (its -shm cannot be made): with no -wal file
            # there is nothing but the main file to read, and it cannot change under us.
            wal = self.path.with_name(self.path.name + "-wal")
            name = getattr(err, "sqlite_errorname", "")
            cannot = name.startswith(("SQLITE_CANTOPEN", "SQLITE_READONLY")) or "unable to open" in str(err)
            if not cannot or (wal.exists() and wal.stat().st_size > 0):
                raise
        return sqlite3.connect(uri + "?mode=ro&immutable=1", uri=True, timeout=timeout)

    def _check_existing(self, db: sqlite3.Connection) -> None:
        tables = {r[0] for r in db.execute("SELECT name FROM sqlite_master WHERE type='table'")}
        if "meta" not in tables or "episodes" not in tables:
            raise StoreError(f"{self.path} is an SQLite file but not an m3l-eval results store; "
                             f"give a new path with --store")
        row = db.execute("SELECT value FROM meta WHERE key='schema_version'").fetchone()
        if row is None:
            raise StoreError(f"{self.path} has no store schema_version: it is not a store m3l-eval wrote; "
                             f"give a new path with --store")
        try:
            version = int(row[0])
        except (TypeError, ValueError):
            raise StoreError(f"{self.path} has a store schema_version of {row[0]!r}, not a number: it is not a "
                             f"store m3l-eval wrote; give a new path with --store") from None
        if version != SCHEMA_VERSION:
            raise StoreError(f"{self.path} has store schema {version}, this m3l-eval reads schema {SCHEMA_VERSION}; "
                             f"use the m3l-eval version that wrote it, or give a new path with --store")
        for table, wanted in TABLE_COLUMNS.items():
            have = {r[1] for r in db.execute(f"PRAGMA table_info({table})")}
            if not wanted <= have:
                what = f"its {table} table lacks {', '.join(sorted(wanted - have))}" if have else f"no {table} table"
                raise StoreError(f"{self.path} is not an m3l-eval results store of schema {SCHEMA_VERSION} ({what}); "
                                 f"give a new path with --store")

    def _explain(self, err: sqlite3.DatabaseError, existed: bool) -> str:
        """The one line for an SQLite error while opening: what is wrong with the file, and the mend."""
        text, name = str(err), getattr(err, "sqlite_errorname", "")
        folder = self.path.parent
        folder_locked = not os.access(folder, os.W_OK | os.X_OK)
        if name == "SQLITE_READONLY_DIRECTORY" or ("unable to open" in text and folder_locked):
            return (f"cannot open the results store {self.path}: its folder {folder} is not writable (SQLite keeps "
                    f"-wal and -shm files beside the store); make the folder writable or copy the store elsewhere")
        if "readonly" in text or "read-only" in text:
            return (f"the results store {self.path} is read-only; make it writable (e.g. chmod u+w) or give "
                    f"another --store (report and figures only need to read it)")
        if "locked" in text or "busy" in text:
            return (f"the results store {self.path} is locked by another process (another sweep writing to it?); "
                    f"wait for it to finish, or give another --store")
        if "unable to open" in text:
            return f"cannot open the results store {self.path} ({text}); check its permissions or give another --store"
        if not existed:
            return f"cannot create the results store {self.path} ({text}); give another --store"
        return f"{self.path} is not an m3l-eval results store ({text}); give a new path with --store"

    def close(self) -> None:
        self.db.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    # ---- writing ----------------------------------------------------------------------------------
    @_faults("write")
    def start_run(self, protocol: str, protocol_digest: str, protocol_text: str, provenance: dict) -> int:
        with self.db:
            cur = self.db.execute(
                "INSERT INTO runs (started_at, protocol, protocol_digest, protocol_text, provenance) VALUES (?,?,?,?,?)",
                (time.time(), protocol, protocol_digest, protocol_text, json.dumps(provenance, sort_keys=True)))
        return int(cur.lastrowid)

    @_faults("write")
    def add_policy(self, digest: str, source: str, task, method: str, training_seed: int, env_steps: int,
                   metadata: dict) -> None:
        with self.db:
            self.db.execute("INSERT OR IGNORE INTO policies VALUES (?,?,?,?,?,?,?)",
                            (digest, source, task, method, int(training_seed), int(env_steps),
                             json.dumps(metadata, sort_keys=True, default=str)))

    @_faults("write")
    def add_episodes(self, rows: list[dict], before_write=None) -> int:
        """Insert a chunk atomically; rows already stored are skipped. Returns how many were new.
        `before_write()`, if given, runs first inside the same write transaction (holding the store's
        write lock), so what it checks cannot change before the rows are in; raising refuses the chunk."""
        values = [tuple(_column(row, c) for c in EPISODE_COLUMNS) for row in rows]
        with self.db:
            if before_write is not None:
                if not self.db.in_transaction:
                    self.db.execute("BEGIN IMMEDIATE")
                before_write()
            before = self.db.total_changes
            self.db.executemany(
                f"INSERT OR IGNORE INTO episodes ({', '.join(EPISODE_COLUMNS)}) "
                f"VALUES ({', '.join('?' * len(EPISODE_COLUMNS))})", values)
            return self.db.total_changes - before

    # ---- reading ----------------------------------------------------------------------------------
    @_faults("read")
    def done_keys(self, policy_digest: str, task: str, protocol: str, deterministic: bool) -> set[tuple[str, int]]:
        rows = self.db.execute(
            "SELECT cell, episode_seed FROM episodes WHERE policy_digest=? AND task=? AND protocol=? AND deterministic=?",
            (policy_digest, task, protocol, int(deterministic)))
        return {(cell, int(seed)) for cell, seed in rows}

    @_faults("read")
    def protocol_runs(self, protocol: str) -> list[tuple[int, str, str]]:
        """(run_id, protocol_text, provenance) of the runs that stored episodes under `protocol`,
        oldest first: what a resume compares its protocol's definition against."""
        rows = self.db.execute(
            "SELECT run_id, protocol_text, provenance FROM runs WHERE run_id IN "
            "(SELECT DISTINCT run_id FROM episodes WHERE protocol = ?) ORDER BY run_id", (protocol,))
        return [(int(run_id), text, prov) for run_id, text, prov in rows]

    @_faults("read")
    def runs_named(self, protocol: str, after: int = 0) -> list[tuple[int, str, str]]:
        """(run_id, protocol_text, provenance) of every run of `protocol` after `after`, stored episodes
        or not (one started by a sweep running beside this one has none yet)."""
        rows = self.db.execute("SELECT run_id, protocol_text, provenance FROM runs WHERE protocol = ? AND run_id > ? "
                               "ORDER BY run_id", (protocol, int(after)))
        return [(int(run_id), text, prov) for run_id, text, prov in rows]

    @_faults("read")
    def run_has_episodes(self, run_id: int, protocol: str) -> bool:
        return self.db.execute("SELECT 1 FROM episodes WHERE protocol = ? AND run_id = ? LIMIT 1",
                               (protocol, int(run_id))).fetchone() is not None

    @_faults("read")
    def episode_runs(self, protocol: str, policy_digest: str, task: str, deterministic: bool
                     ) -> list[tuple[int, str, int]]:
        """(run_id, provenance, episodes) of the runs that stored this policy's episodes of `protocol`
        on `task`, oldest first: what a resume compares its simulator and task assets against."""
        rows = self.db.execute(
            "SELECT r.run_id, r.provenance, COUNT(*) FROM episodes e JOIN runs r ON r.run_id = e.run_id "
            "WHERE e.protocol = ? AND e.policy_digest = ? AND e.task = ? AND e.deterministic = ? "
            "GROUP BY r.run_id ORDER BY r.run_id", (protocol, policy_digest, task, int(deterministic)))
        return [(int(run_id), prov, int(count)) for run_id, prov, count in rows]

    @_faults("read")
    def policy_metadata(self, policy_digest: str) -> dict:
        """The metadata a sweep stored with a policy (obs_keys, frame_stack, ...); {} if none."""
        row = self.db.execute("SELECT metadata FROM policies WHERE policy_digest = ?", (policy_digest,)).fetchone()
        if row is None:
            return {}
        try:
            value = json.loads(row[0])
        except ValueError:
            return {}
        return value if isinstance(value, dict) else {}

    @_faults("read")
    def count(self) -> int:
        return int(self.db.execute("SELECT COUNT(*) FROM episodes").fetchone()[0])

    @_faults("read")
    def episodes(self, protocol: str | None = None):
        """All episodes (optionally of one protocol) as a pandas DataFrame."""
        import pandas as pd

        query = "SELECT * FROM episodes" + (" WHERE protocol = ?" if protocol else "") + " ORDER BY episode_id"
        frame = pd.read_sql_query(query, self.db, params=(protocol,) if protocol else ())
        frame["success"] = frame["success"].astype(bool)
        frame["deterministic"] = frame["deterministic"].astype(bool)
        return frame

    @_faults("read")
    def identity(self) -> str | None:
        """What names this store in the folders drawn from it: a digest of its first run, which is written
        once and never changed, so a copied or moved store keeps it and two stores differ (their first
        runs differ in start time, command and provenance). None before the first run."""
        import hashlib

        row = self.db.execute("SELECT run_id, started_at, protocol, protocol_digest, provenance FROM runs "
                              "ORDER BY run_id LIMIT 1").fetchone()
        if row is None:
            return None
        return hashlib.sha256(json.dumps([str(v) for v in row]).encode("utf-8")).hexdigest()[:16]

    @_faults("read")
    def runs(self):
        import pandas as pd

        return pd.read_sql_query("SELECT * FROM runs ORDER BY run_id", self.db)

    def export(self, path) -> Path:
        """Write all episodes to CSV or Parquet, by the file's suffix."""
        path = Path(path)
        frame = self.episodes()
        if path.suffix == ".csv":
            frame.to_csv(path, index=False)
        elif path.suffix in (".parquet", ".pq"):
            frame.to_parquet(path, index=False)
        else:
            raise StoreError(f"cannot export to {path.name!r}: use a .csv or .parquet file name")
        return path


def _statements(script: str) -> list[str]:
    """The SQL statements of a script (comments may hold semicolons)."""
    out, buffer = [], ""
    for line in script.splitlines(keepends=True):
        buffer += line
        if sqlite3.complete_statement(buffer):
            out.append(buffer.strip())
            buffer = ""
    return out


def _column(row: dict, column: str):
    value = row[column]
    if column == "realized":
        return json.dumps(value, sort_keys=True, default=str)
    if isinstance(value, bool):
        return int(value)
    return value
