"""The result store of a sweep: one folder per run, each written atomically under its key.

Layout of a store folder::

    sweep.toml           the exact sweep file that produced it
    base_scenario.toml   the resolved base scenario
    plan.json            every run of the design: key, block, point, policy, seed
    runs/<key>/          one finished run: run.json, summary.json, scenario.toml, tables as Parquet;
                         run.json holds the sha256 of every other file of the run (``files``)
    failed/<key>.json    one failed run: its plan entry, the error and the traceback

A run's folder is filled under a temporary name and renamed into place, so ``runs/<key>``
exists only once every file is complete: a sweep killed at any moment leaves finished runs and,
at worst, a temporary folder that the next start removes. A run counts as done only while its
files match the checksums in its run.json (:meth:`ResultStore.check`): a truncated, missing or
edited file, an empty run folder or a lost run.json make it a damaged run, which ``sweep run``
runs again and ``sweep report`` never reads. A lock file keeps two sweeps from
writing the same store at once (the lock dies with its process).
"""

from __future__ import annotations

import fcntl
import hashlib
import json
import os
import shutil
import tempfile
from pathlib import Path
from typing import IO, Any

from safestop.errors import ConfigError
from safestop.io import atomic_write_text, claim_folder, dumps_json, lock_folder, make_public

__all__ = ["ResultStore"]

_TMP_SUFFIX = ".tmp"
# What a store holds at its top (the layout above, its lock, and the default `sweep report` folder)
_OWN = ("sweep.toml", "base_scenario.toml", "plan.json", "runs", "failed", ".lock", "report")


class ResultStore:
    """A sweep's result folder."""

    def __init__(self, root: Path | str) -> None:
        self.root = Path(root)
        self.runs_dir = self.root / "runs"
        self.failed_dir = self.root / "failed"
        self._lock: IO[str] | None = None

    # --- writing ---------------------------------------------------------------------------------
    def open(self, sweep_text: str, base_toml: str, plan: dict[str, Any], *, sweep_hash: str | None = None,
             overwrite: bool = False) -> None:
        """Create or reopen the store for writing: take the lock, clear leftovers, write the plan.

        With ``sweep_hash``, the folder must be new, empty or this sweep's store
        (:func:`safestop.io.claim_folder`); another sweep's store is replaced only with ``overwrite``.
        """
        if sweep_hash is not None:
            claim_folder(self.root, "sweep run", key=sweep_hash, name=str(plan.get("name", "")), overwrite=overwrite,
                         own=_OWN)
        elif self.root.exists() and not self.root.is_dir():
            raise ConfigError("exists and is not a folder", field="out")
        self._lock = lock_folder(self.root, fcntl.flock, unwritable=f"cannot write {self.root}",
                                 busy=f"{self.root} is in use by another running sweep",
                                 dirs=(self.runs_dir, self.failed_dir))
        for leftover in self.runs_dir.glob(f".*{_TMP_SUFFIX}"):
            shutil.rmtree(leftover, ignore_errors=True)
        for leftover in self.root.glob(f".*{_TMP_SUFFIX}"):
            leftover.unlink(missing_ok=True)
        for leftover in self.failed_dir.glob(f".*{_TMP_SUFFIX}"):
            leftover.unlink(missing_ok=True)
        atomic_write_text(self.root / "sweep.toml", sweep_text)
        atomic_write_text(self.root / "base_scenario.toml", base_toml)
        atomic_write_text(self.root / "plan.json", json.dumps(plan, separators=(",", ":")) + "\n")

    def close(self) -> None:
        """Release the lock."""
        if self._lock is not None:
            self._lock.close()
            self._lock = None

    def commit(self, key: str, files: dict[str, bytes], meta: dict[str, Any]) -> bool:
        """Write one finished run atomically; False if the key was already present."""
        final = self.runs_dir / key
        if final.exists():
            return False
        tmp = Path(tempfile.mkdtemp(prefix=f".{key}.", suffix=_TMP_SUFFIX, dir=self.runs_dir))
        try:
            for name, data in files.items():
                (tmp / name).write_bytes(data)
            sums = {name: hashlib.sha256(data).hexdigest() for name, data in sorted(files.items())}
            (tmp / "run.json").write_text(dumps_json({**meta, "files": sums}), encoding="utf-8")
            make_public(tmp)  # mkdtemp made it 700: give it the umask's modes
            os.rename(tmp, final)
        except OSError:
            shutil.rmtree(tmp, ignore_errors=True)
            if final.exists():  # another writer won the race: the run is there, complete
                return False
            raise
        (self.failed_dir / f"{key}.json").unlink(missing_ok=True)
        return True

    def record_failure(self, key: str, meta: dict[str, Any]) -> None:
        """Record a failed run with its error (replacing an earlier record)."""
        atomic_write_text(self.failed_dir / f"{key}.json", dumps_json(meta))

    # --- reading ---------------------------------------------------------------------------------
    def stored_keys(self) -> set[str]:
        """Keys of every run folder in the store, checked or not."""
        if not self.runs_dir.is_dir():
            return set()
        return {p.name for p in self.runs_dir.iterdir() if p.is_dir() and not p.name.startswith(".")}

    def check_run(self, key: str) -> str | None:
        """Return why the stored run ``key`` cannot be trusted (None: every file matches its checksum)."""
        from safestop.experiments.runner import verify_checksums

        folder = self.runs_dir / key
        try:
            meta = json.loads((folder / "run.json").read_text(encoding="utf-8"))
        except FileNotFoundError:
            return "run.json is missing" if any(folder.iterdir()) else "the run folder is empty"
        except (OSError, UnicodeDecodeError, json.JSONDecodeError):
            return "run.json is unreadable"
        sums = meta.get("files") if isinstance(meta, dict) else None
        if not isinstance(sums, dict) or not sums:
            return "run.json records no checksums (written by an older safestop)"
        if "summary.json" not in sums:
            return "summary.json is not among its files"
        return verify_checksums(folder, sums)

    def check(self) -> tuple[set[str], dict[str, str]]:
        """Check every stored run: the keys of the sound ones, and the damaged ones with the reason."""
        good: set[str] = set()
        bad: dict[str, str] = {}
        for key in self.stored_keys():
            problem = self.check_run(key)
            if problem is None:
                good.add(key)
            else:
                bad[key] = problem
        return good, bad

    def discard(self, key: str) -> None:
        """Remove a damaged run, so that it can be run and stored again."""
        final = self.runs_dir / key
        if final.is_dir():
            trash = Path(tempfile.mkdtemp(prefix=f".{key}.damaged.", suffix=_TMP_SUFFIX, dir=self.runs_dir))
            os.rename(final, trash / key)  # out of the way at once; a kill now leaves only a temporary
            shutil.rmtree(trash, ignore_errors=True)

    def done_keys(self) -> set[str]:
        """Keys of every finished run whose files pass their checksums."""
        return self.check()[0]

    def failed_keys(self) -> set[str]:
        """Keys of failed runs that have not since finished."""
        if not self.failed_dir.is_dir():
            return set()
        failed = {p.stem for p in self.failed_dir.glob("*.json") if not p.name.startswith(".")}
        return failed - self.stored_keys()

    def failure(self, key: str) -> dict[str, Any]:
        """Read the failure record of ``key``."""
        record: dict[str, Any] = json.loads((self.failed_dir / f"{key}.json").read_text(encoding="utf-8"))
        return record

    def plan(self) -> dict[str, Any]:
        """Read the stored plan; a folder that is not a sweep store is a :class:`ConfigError`."""
        path = self.root / "plan.json"
        if not path.is_file():
            raise ConfigError(f"{self.root} is not a sweep result folder (no plan.json); "
                              "write one with `safestop sweep run`")
        try:
            plan: dict[str, Any] = json.loads(path.read_text(encoding="utf-8"))
            return plan
        except (OSError, json.JSONDecodeError) as exc:
            raise ConfigError(f"{path}: cannot read: {exc}") from None

    def summary(self, key: str) -> dict[str, Any]:
        """Read the summary of a finished run (call only for a key that :meth:`check` found sound)."""
        summary: dict[str, Any] = json.loads((self.runs_dir / key / "summary.json").read_text(encoding="utf-8"))
        return summary

    def run_meta(self, key: str) -> dict[str, Any]:
        """Read the run.json of a finished run (its plan entry, where and how long it ran)."""
        meta: dict[str, Any] = json.loads((self.runs_dir / key / "run.json").read_text(encoding="utf-8"))
        return meta

    def sweep_text(self) -> str:
        """Read the exact sweep file the store was written from."""
        return (self.root / "sweep.toml").read_text(encoding="utf-8")
