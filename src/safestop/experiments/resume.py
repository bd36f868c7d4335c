"""What an interrupted ``safestop reproduce`` or ``safestop compare`` keeps, so that running it again resumes it.

Each finished run is stored, the moment its worker finishes it, in a folder beside the output::

    <parent>/.<out>.resume/
        .lock                 held by the running command (it dies with its process)
        <key>/                one finished run, renamed into place when complete
            run/              the run's folder, as it goes under runs/ in the output
            digest.pkl        what the report needs of it (the command's own record of the run)
            checksums.json    sha256 of every file above

The key (:func:`run_key`) hashes what the command says makes the run (its spec: scenario, policy,
parameters, seed, duration, plant, timing, figures) and the safestop version, so a changed setting
or program never reuses a run. A run
whose files fail their checksums is run again. The store sits *outside* the output's atomic
temporary folder (``.<out>.XXXX.tmp``, which a later run may remove as the debris of a dead
writer) and ends in ``.resume``, not ``.tmp``, so no temporary-folder cleanup takes it for
debris. Once the output folder is complete the store is removed; the output's run folders are
hard links to its files (copies where the file system has no links).
"""

from __future__ import annotations

import fcntl
import hashlib
import json
import os
import pickle
import shutil
from collections.abc import Callable, Iterable, Sequence
from importlib.metadata import version
from pathlib import Path
from typing import IO, Any, TypeVar

from safestop.experiments.runner import ProgressHook, file_checksums, verify_checksums
from safestop.io import lock_folder

__all__ = ["RESUME_SUFFIX", "ResumeStore", "partial_folder", "resume_folder", "resumed_line", "run_key", "run_missing",
           "save_run"]

R = TypeVar("R")

RESUME_SUFFIX = ".resume"
_SUMS = "checksums.json"
_DIGEST = "digest.pkl"


def resume_folder(out: Path) -> Path:
    """Where the finished runs of an unfinished reproduction into ``out`` are kept."""
    return (out.parent if str(out.parent) else Path(".")) / f".{out.name}{RESUME_SUFFIX}"


def run_key(what: dict[str, Any]) -> str:
    """The store key of a run: a hash of ``what`` makes it (JSON values) and of the safestop version."""
    text = json.dumps({**what, "safestop": version("safestop")}, sort_keys=True)
    return hashlib.sha256(text.encode("utf-8")).hexdigest()[:24]


class ResumeStore:
    """The finished runs of a command into ``out`` that has not written its folder yet.

    ``kind`` names the command's work in messages: ``reproduction`` or ``comparison``.
    """

    def __init__(self, out: Path, kind: str = "reproduction") -> None:
        self.out = out
        self.kind = kind
        self.root = resume_folder(out)
        self._lock: IO[str] | None = None
        self.damaged: dict[str, str] = {}  # the stored runs load() found damaged (and removed), and why

    def open(self) -> None:
        """Take the store for this process and remove what killed workers left half-written."""
        # A POSIX record lock, not flock(): forked workers do not inherit it, so it ends with this
        # process even if a worker outlives it for a moment.
        self._lock = lock_folder(self.root, fcntl.lockf, unwritable=f": cannot write beside {self.out}",
                                 busy=f": {self.out} is being written by another running {self.kind}")
        for leftover in self.root.glob(".*"):
            if leftover.name != ".lock":
                shutil.rmtree(leftover, ignore_errors=True)

    def close(self) -> None:
        """Release the store, removing what a stopped run left half-written; a store of no finished run goes too.

        The command's workers are stopped by then (:func:`safestop.experiments.runner.run_pool`).
        """
        if self._lock is not None:
            for leftover in self.root.glob(".*"):
                if leftover.name != ".lock":
                    shutil.rmtree(leftover, ignore_errors=True)
            if not self.finished():
                shutil.rmtree(self.root, ignore_errors=True)
            self._lock.close()
            self._lock = None

    def remove(self) -> None:
        """Delete the store (the output folder is complete)."""
        self.close()
        shutil.rmtree(self.root, ignore_errors=True)

    def finished(self) -> int:
        """Count the runs in the store (checked or not)."""
        return sum(1 for p in self.root.iterdir() if p.is_dir() and not p.name.startswith(".")) if (
            self.root.is_dir()) else 0

    def holds(self, key: str) -> bool:
        """Whether the store has the run ``key`` (checked or not)."""
        return (self.root / key).is_dir()

    def load(self, key: str) -> Any:
        """The digest of run ``key`` if the store holds it with every file intact, else None.

        A damaged entry is removed (the run is then run again).
        """
        entry = self.root / key
        if not entry.is_dir():
            return None
        try:
            sums = json.loads((entry / _SUMS).read_text(encoding="utf-8"))
            problem = verify_checksums(entry, sums)
            if problem is None:
                with open(entry / _DIGEST, "rb") as fh:
                    return pickle.load(fh)  # noqa: S301 - our own file, checksummed
        except (OSError, ValueError, pickle.UnpicklingError, EOFError) as exc:
            problem = f"{_SUMS} or {_DIGEST} cannot be read ({type(exc).__name__})"
        self.damaged[key] = problem
        shutil.rmtree(entry, ignore_errors=True)
        return None

    def link_into(self, key: str, folder: Path) -> None:
        """Put the stored run's folder at ``folder`` (hard links to the store's files, copies where links fail)."""
        shutil.copytree(self.root / key / "run", folder, copy_function=_link_or_copy)


def resumed_line(kept: int, total: int, kind: str, store: ResumeStore) -> str:
    """What a resumed command says: the runs it reuses, and the damaged stored runs it runs again."""
    line = f"resuming: {kept} of {total} runs were finished by an interrupted {kind} (kept in {store.root})"
    if store.damaged:
        line += f"; {len(store.damaged)} stored run(s) failed their checksums and run again"
    return line


def run_missing(keys: Sequence[str], store: ResumeStore | None,
                run: Callable[[list[int], ProgressHook | None], Iterable[R]], *, progress: ProgressHook | None = None,
                echo: Callable[[str], None] | None = None, first: Callable[[int], float] | None = None) -> list[R]:
    """The records of the runs ``keys``, those ``store`` holds sound loaded, the others run; in the keys' order.

    ``run(todo, hook)`` runs the runs at the indices ``todo`` and returns their records in that order
    (``hook(done, n)`` counts the finished ones); ``first`` orders ``todo`` (smallest first).
    ``echo`` is told how many sound runs the store held (a damaged one is run again, and counted so),
    ``progress(done, total)`` counts the kept runs as done.
    """
    found: dict[int, R] = {}
    if store is not None:
        for i, key in enumerate(keys):
            kept: R | None = store.load(key)
            if kept is not None:
                found[i] = kept
        if (found or store.damaged) and echo is not None:
            echo(resumed_line(len(found), len(keys), store.kind, store))
    todo = sorted((i for i in range(len(keys)) if i not in found), key=first)
    if todo:
        kept_n = len(found)
        hook = None if progress is None else (lambda done, _n: progress(kept_n + done, len(keys)))
        found.update(zip(todo, run(todo, hook), strict=True))
    elif progress is not None:
        progress(len(keys), len(keys))
    return [found[i] for i in range(len(keys))]


def save_run(store_root: Path, key: str, digest: Any, folder: Path) -> None:
    """Worker side: ``folder`` (written under :func:`partial_folder`) and its digest become the stored run."""
    entry = folder.parent
    with open(entry / _DIGEST, "wb") as fh:
        pickle.dump(digest, fh, protocol=pickle.HIGHEST_PROTOCOL)
    (entry / _SUMS).write_text(json.dumps(file_checksums(entry), indent=1), encoding="utf-8")
    final = store_root / key
    try:
        os.rename(entry, final)
    except OSError:
        if not final.is_dir():
            raise
        shutil.rmtree(entry, ignore_errors=True)  # the same run stored already (a rerun of a retimed run)


def partial_folder(store_root: Path, key: str) -> Path:
    """A fresh folder for a worker to write run ``key`` into (under a dot name: half-written)."""
    entry = store_root / f".{key}.{os.getpid()}.partial"
    shutil.rmtree(entry, ignore_errors=True)
    entry.mkdir(parents=True)
    return entry / "run"


def _link_or_copy(src: str, dst: str) -> None:
    try:
        os.link(src, dst)
    except OSError:
        shutil.copy2(src, dst)
