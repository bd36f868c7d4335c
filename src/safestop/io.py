"""Safe output: every folder a command writes is marked as its own, refused when it holds anything else.

The rules, the same for every command that writes a folder (``simulate``, ``compare``,
``reproduce``, ``sweep run``, ``sweep report``) or a file (``gtfs import``):

* a new or empty folder is written;
* a folder that holds anything but an earlier output of the same command is refused, and
  nothing is touched (a user's files are never replaced);
* an earlier output of the same command is replaced only with ``overwrite`` (``--overwrite``), and
  never while it holds a file or folder the command did not write (the marker lists every file
  it wrote with its sha256: an added one is the user's and is never deleted); an earlier output
  whose files fail their checksums is named, with the damaged runs, when it is refused;
* ``.``, ``..``, the empty path, the working folder or one of its parents, a file, a read-only
  folder and a name too long for the file system (with the temporary's additions) are refused;
* a full disk while writing is one error naming the output, and nothing half-written is left;
* results are written under a temporary name beside the target and renamed into place when
  complete. The temporary's name holds the writer's process id, so the next run removes the
  temporaries of writers that died (a killed run) and never those of one still running.

Each output folder holds a small marker, :data:`MARKER`, naming the command that wrote it (and,
for a sweep store, the sweep's hash): that is how a command recognises its own. Folders and
files get the user's usual permissions (the umask), not the 700/600 of :mod:`tempfile`.
"""

from __future__ import annotations

import errno
import fcntl
import hashlib
import json
import os
import re
import shutil
import tempfile
from collections.abc import Callable, Collection, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import IO, Any, TypeVar

from safestop.errors import ConfigError

_T = TypeVar("_T")

__all__ = [
    "MARKER",
    "atomic_dir",
    "atomic_write_bytes",
    "atomic_write_text",
    "check_out",
    "check_out_file",
    "claim_folder",
    "damaged_runs",
    "disk_full",
    "foreign_entries",
    "listing",
    "MAX_INPUT_BYTES",
    "dumps_json",
    "make_public",
    "read_input_file",
    "read_marker",
    "remove_stale_temporaries",
    "lock_folder",
]

MARKER = ".safestop-output.json"

_BUSY = {errno.EACCES, errno.EAGAIN, errno.EWOULDBLOCK}


def lock_folder(folder: Path, primitive: Callable[[IO[str], int], object], *, unwritable: str, busy: str,
                dirs: Collection[Path] = ()) -> IO[str]:
    """``folder/.lock``, made with ``folder`` and ``dirs`` and locked by ``primitive`` without waiting.

    The caller holds the open file until it is done with the folder. ``primitive`` is ``fcntl.lockf``
    (a POSIX record lock, which forked workers do not inherit, so it ends with the process that took
    it) or ``fcntl.flock`` (a lock of the open file, which forked workers share). A
    :class:`ConfigError` of field ``out``: ``busy`` where another process holds the lock,
    ``unwritable`` and the system's reason where the folder, the file or the lock cannot be made.
    """
    try:
        for path in (folder, *dirs):
            path.mkdir(parents=True, exist_ok=True)
        lock = open(folder / ".lock", "a+", encoding="utf-8")  # noqa: SIM115 - the caller holds it open
    except OSError as exc:
        raise ConfigError(f"{unwritable}: {exc.strerror}", field="out") from None
    try:
        primitive(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError as exc:
        lock.close()
        raise ConfigError(busy if exc.errno in _BUSY else f"{unwritable}: {exc.strerror}", field="out") from None
    return lock

# Outputs written before the marker existed, recognised by the files only that command writes.
_LEGACY = {
    "simulate": ("summary.json", "scenario.toml", "trajectory.parquet"),
    "compare": ("compare.json", "report.md"),
    "reproduce": ("reproduce.json", "report.md"),
    "sweep run": ("plan.json", "sweep.toml"),
    "sweep report": ("aggregates.csv", "report.md"),
}

# .<name>.<pid>.<anything>.tmp (a folder or a file being written) and .<name>.old-<pid> (a replaced one)
_TEMPORARY = re.compile(r"^\.(?P<name>.+)\.(?:(?P<pid>\d+)\..*\.tmp|old-(?P<old>\d+))$")


def _umask() -> int:
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def _alive(pid: int) -> bool:
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # another user's live process
        return True
    return True


def remove_stale_temporaries(folder: Path | str, name: str | None = None) -> list[Path]:
    """Remove the temporaries in ``folder`` (of ``name`` only, if given) whose writer is gone.

    A temporary of a live process (this one included) is kept: it may still be written.
    Return what was removed.
    """
    folder = Path(folder)
    removed: list[Path] = []
    try:
        entries = list(folder.iterdir())
    except OSError:
        return removed
    for entry in entries:
        match = _TEMPORARY.match(entry.name)
        if match is None or (name is not None and match["name"] != name):
            continue
        if _alive(int(match["pid"] or match["old"])):
            continue
        if entry.is_dir() and not entry.is_symlink():
            shutil.rmtree(entry, ignore_errors=True)
        else:
            entry.unlink(missing_ok=True)
        removed.append(entry)
    return removed


def read_marker(folder: Path | str) -> dict[str, Any] | None:
    """The marker of a safestop output folder; ``None`` if there is none (or it is unreadable)."""
    folder = Path(folder)
    try:
        data = json.loads((folder / MARKER).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        data = None
    if isinstance(data, dict) and isinstance(data.get("command"), str):
        return data
    for command, files in _LEGACY.items():
        if all((folder / f).is_file() for f in files):
            return {"command": command}
    return None


def _visible_entries(folder: Path) -> list[Path]:
    """What a folder holds, leaving out dead writers' temporaries (removed on the way)."""
    remove_stale_temporaries(folder)
    return list(folder.iterdir())


# Bytes safestop adds to an output's name for what it writes beside it: .NAME.<pid>.<random>.tmp,
# .NAME.old-<pid>, .NAME.resume (a process id has at most 7 digits on Linux).
NAME_SPARE = 24
# A write that fails for want of room: one line naming the output, not a traceback.
_DISK_FULL = frozenset({errno.ENOSPC, errno.EDQUOT, errno.EFBIG})


def _check_name(target: Path) -> None:
    """Refuse a name the file system cannot hold once the temporary's additions are made to it."""
    try:
        name_max = os.pathconf(target.parent if str(target.parent) else ".", "PC_NAME_MAX")
    except (OSError, ValueError):
        name_max = 255
    size = len(os.fsencode(target.name))
    if size > name_max - NAME_SPARE:
        raise ConfigError(f": its name is {size} bytes long, more than the {name_max - NAME_SPARE} an output's name "
                          f"may have (the file system allows {name_max}, and the temporary written beside it adds "
                          f"up to {NAME_SPARE})", field="out")


def disk_full(exc: BaseException, target: Path | str) -> ConfigError | None:
    """The one-line error of a write into ``target`` that failed for want of room; None for any other error."""
    if isinstance(exc, OSError) and exc.errno in _DISK_FULL:
        # os.strerror: a library's OSError (pyarrow's) may carry its own long text for the same errno
        return ConfigError(f": cannot write {target}: {os.strerror(exc.errno or 0)}; free some space and run it "
                           "again", field="out")
    return None


def _sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def listing(folder: Path) -> tuple[dict[str, str], list[str]]:
    """Every file under ``folder`` with its sha256, and every folder (relative POSIX paths; the marker left out)."""
    files: dict[str, str] = {}
    folders: list[str] = []
    for root, dirs, names in os.walk(folder):
        dirs.sort()
        base = Path(root)
        for d in dirs:
            folders.append((base / d).relative_to(folder).as_posix())
        for name in sorted(names):
            rel = (base / name).relative_to(folder).as_posix()
            if rel != MARKER:
                files[rel] = _sha256(base / name)
    return files, folders


def foreign_entries(folder: Path, marker: dict[str, Any]) -> list[str] | None:
    """What ``folder`` holds that the command did not write (its marker's list); None if the marker lists nothing."""
    files, folders = marker.get("files"), marker.get("folders")
    if not isinstance(files, dict) or not isinstance(folders, list):
        return None
    known = set(folders)
    found: list[str] = []
    for root, dirs, names in os.walk(folder):
        base = Path(root)
        for d in list(dirs):
            rel = (base / d).relative_to(folder).as_posix()
            if rel not in known or (base / d).is_symlink():
                found.append(rel + "/")
                dirs.remove(d)  # nothing under it is ours
        for name in names:
            rel = (base / name).relative_to(folder).as_posix()
            if rel != MARKER and (rel not in files or (base / name).is_symlink()):
                found.append(rel)
    return sorted(found)


def damaged_runs(folder: Path, marker: dict[str, Any]) -> list[str]:
    """The files of an earlier output that fail the checksums of its marker, grouped by run folder (``runs/...``)."""
    files = marker.get("files")
    if not isinstance(files, dict):
        return []
    by_place: dict[str, list[str]] = {}
    for rel, digest in sorted(files.items()):
        path = folder / rel
        try:
            problem = None if _sha256(path) == digest else "does not match its checksum"
        except FileNotFoundError:
            problem = "is missing"
        except OSError as exc:
            problem = f"cannot be read ({exc.strerror})"
        if problem is None:
            continue
        parent = Path(rel).parent.as_posix()
        place = parent if rel.startswith("runs/") else ""
        by_place.setdefault(place, []).append(f"{Path(rel).name if place else rel} {problem}")
    return [f"{place}: {', '.join(what)}" if place else ", ".join(what) for place, what in by_place.items()]


def _some(items: list[str], limit: int = 3) -> str:
    shown = "; ".join(items[:limit])
    return shown + (f"; and {len(items) - limit} more" if len(items) > limit else "")


def check_out(target: Path | str, command: str, *, overwrite: bool = False, key: str | None = None,
              resume: bool = False) -> bool:
    """Refuse an output path that the rules above forbid; return whether it holds an earlier output.

    ``key`` (a sweep's hash) must match the earlier output's. With ``resume``, an earlier output
    of the same key is accepted without ``overwrite`` (a sweep store is filled in many runs).
    Nothing is created or changed (but dead writers' temporaries inside it, which are removed).
    """
    return _check_path(target, "a new folder",
                       lambda path: _check_existing(path, command, overwrite=overwrite, key=key, resume=resume))


def _check_path(target: Path | str, what: str, check: Callable[[Path], _T]) -> _T:
    """``check(path)`` of an output path that names something (``what``: "a new folder", "a file").

    Its OSError (a component too long, a loop of links, a folder that cannot be read) is the
    output's error.
    """
    raw = str(target)
    path = Path(target)
    if raw.strip() == "" or path.name in ("", ".", ".."):
        raise ConfigError(f"must name {what}, not {raw!r}", field="out")
    _check_name(path)
    try:
        return check(path)
    except OSError as exc:
        raise ConfigError(f": cannot use {path}: {exc.strerror}", field="out") from None


def _check_existing(target: Path, command: str, *, overwrite: bool, key: str | None, resume: bool) -> bool:
    resolved, here = target.resolve(), Path.cwd().resolve()
    if resolved == here or resolved in here.parents:
        raise ConfigError(f"{target} is the working folder or one of its parents; name a new folder", field="out")
    if target.is_symlink():
        raise ConfigError(f"{target} is a symbolic link; name the folder itself", field="out")
    if target.exists() and not target.is_dir():
        raise ConfigError(f"{target} exists and is not a folder", field="out")
    if not target.exists():
        return False
    # the mode bits too: os.access says yes to root whatever they are
    if not os.access(target, os.W_OK | os.X_OK) or not target.stat().st_mode & 0o200:
        raise ConfigError(f"{target} is read-only; choose another folder", field="out")
    try:
        entries = _visible_entries(target)
    except OSError as exc:
        raise ConfigError(f"cannot read {target}: {exc.strerror}", field="out") from None
    if not entries:
        return False
    marker = read_marker(target)
    if marker is None or marker.get("command") != command:
        what = "files safestop did not write" if marker is None else f"the output of `safestop {marker['command']}`"
        raise ConfigError(f"{target} is not empty and holds {what}; choose a new or empty folder", field="out")
    if key is not None and marker.get("key") not in (None, key):
        if overwrite:
            return True
        raise ConfigError(f"{target} holds another sweep ({marker.get('name', 'unnamed')}); choose another folder, "
                          "or add {overwrite} to replace it", field="out", mentions=("overwrite",))
    if resume:  # a store filled over many runs (a sweep's): it keeps what it holds
        return True
    _refuse_foreign(target, command, marker)
    if overwrite:
        return True
    damaged = damaged_runs(target, marker)
    if damaged:
        raise ConfigError(f"{target} holds an earlier output of `safestop {command}` whose files fail their "
                          f"checksums ({_some(damaged)}); add {{overwrite}} to replace it", field="out",
                          mentions=("overwrite",))
    raise ConfigError(f"{target} holds an earlier output of `safestop {command}`; add {{overwrite}} to replace it",
                      field="out", mentions=("overwrite",))


def _refuse_foreign(target: Path, command: str, marker: dict[str, Any]) -> None:
    """Refuse an earlier output that holds what the command did not write: replacing it would delete it."""
    foreign = foreign_entries(target, marker)
    if foreign is None:
        raise ConfigError(f"{target} holds an output of `safestop {command}` from an older safestop, which did not "
                          "list the files it wrote, so files of yours in it cannot be told from its own; remove it "
                          "yourself or choose another folder", field="out")
    if foreign:
        raise ConfigError(f"{target} holds an earlier output of `safestop {command}` and {len(foreign)} file(s) "
                          f"safestop did not write ({_some(foreign)}); move them out or choose another folder, "
                          "nothing in it was touched", field="out")


def check_out_file(path: Path | str, command: str, first_line: str, *, overwrite: bool = False) -> None:
    """The rules of :func:`check_out` for a command that writes one file (``gtfs import``).

    A file is the command's own when its first line starts with ``first_line``.
    """
    _check_path(path, "a file", lambda file: _check_existing_file(file, command, first_line, overwrite=overwrite))


def _check_existing_file(path: Path, command: str, first_line: str, *, overwrite: bool) -> None:
    if path.is_dir():
        raise ConfigError(f"{path} is a folder; give a file name such as {path / 'route.toml'}", field="out")
    if not path.exists() and not path.is_symlink():
        return
    if path.is_symlink() or not path.is_file():
        raise ConfigError(f"{path} exists and is not a regular file", field="out")
    if not os.access(path, os.W_OK) or not path.stat().st_mode & 0o200:
        raise ConfigError(f"{path} is read-only; choose another file", field="out")
    try:
        with open(path, "rb") as fh:
            head = fh.read(len(first_line.encode("utf-8")) + 3).decode("utf-8-sig", errors="replace")
    except OSError as exc:
        raise ConfigError(f"cannot read {path}: {exc.strerror}", field="out") from None
    if not head.startswith(first_line):
        raise ConfigError(f"{path} exists and is not a file that `safestop {command}` wrote; choose a new file",
                          field="out")
    if not overwrite:
        raise ConfigError(f"{path} holds an earlier output of `safestop {command}`; add {{overwrite}} to replace "
                          "it", field="out", mentions=("overwrite",))


def _marker_text(command: str, extra: dict[str, Any] | None) -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        ours = version("safestop")
    except PackageNotFoundError:  # pragma: no cover - running from a source tree
        ours = "unknown"
    return dumps_json({"command": command, "safestop": ours, **(extra or {})})


def make_public(path: Path) -> None:
    """Give a folder tree made by tempfile (700/600) the modes the user's umask asks for."""
    mask = _umask()
    for root, dirs, files in os.walk(path):
        os.chmod(root, 0o777 & ~mask)
        for d in dirs:
            p = os.path.join(root, d)
            if not os.path.islink(p):
                os.chmod(p, 0o777 & ~mask)
        for f in files:
            p = os.path.join(root, f)
            if not os.path.islink(p):
                mode = os.stat(p).st_mode
                os.chmod(p, (0o777 if mode & 0o100 else 0o666) & ~mask)


@contextmanager
def atomic_dir(target: Path | str, command: str = "simulate", *, overwrite: bool = False,
               marker: dict[str, Any] | None = None) -> Iterator[Path]:
    """Yield a temporary folder beside ``target``; on success it becomes ``target``.

    ``target`` must be new, empty, or (with ``overwrite``) an earlier output of ``command``
    (:func:`check_out`). On any error the temporary folder is removed and ``target`` is left as
    it was. ``marker`` adds entries to the folder's marker.
    """
    target = Path(target)
    check_out(target, command, overwrite=overwrite)
    parent = target.parent
    remove_stale_temporaries(parent, target.name)
    try:
        parent.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=f".{target.name}.{os.getpid()}.", suffix=".tmp", dir=parent))
    except OSError as exc:
        raise ConfigError(f"cannot create {target}: {exc.strerror}", field="out") from None
    try:
        yield tmp
        files, folders = listing(tmp)  # what the command wrote: anything else found here later is the user's
        (tmp / MARKER).write_text(_marker_text(command, {**(marker or {}), "files": files, "folders": folders}),
                                  encoding="utf-8")
        make_public(tmp)
        old = None
        if target.exists():
            earlier = read_marker(target)
            if earlier is not None:  # files added to it while this command ran are the user's too
                _refuse_foreign(target, command, earlier)
            old = parent / f".{target.name}.old-{os.getpid()}"
            target.rename(old)
        tmp.rename(target)
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
    except BaseException as exc:
        shutil.rmtree(tmp, ignore_errors=True)
        full = disk_full(exc, target)
        if full is not None:
            raise full from None
        raise


def claim_folder(root: Path | str, command: str, *, key: str, name: str, overwrite: bool = False,
                 own: Collection[str] = ()) -> None:
    """Make ``root`` a store that commands fill over many runs (a sweep): one store, one ``key``.

    A new or empty folder is marked with ``key``; the store of the same key is reopened; the
    store of another key is refused, or with ``overwrite`` emptied first, unless it holds an entry
    that is none of ``own`` (the names a store holds at its top): that is the user's, and nothing is
    deleted. Everything else is refused as :func:`check_out` does.
    """
    root = Path(root)
    earlier = check_out(root, command, overwrite=overwrite, key=key, resume=True)
    marker = read_marker(root) if earlier else None
    if marker is not None and marker.get("key") not in (None, key):
        foreign = sorted(p.name for p in _visible_entries(root) if p.name not in {*own, MARKER})
        if foreign:
            raise ConfigError(f"{root} holds another sweep ({marker.get('name', 'unnamed')}) and {len(foreign)} "
                              f"file(s) safestop did not write ({_some(foreign)}); move them out or choose another "
                              "folder, nothing in it was touched", field="out")
        # --overwrite on another sweep's store: move it aside whole, then delete it
        old = root.parent / f".{root.name}.old-{os.getpid()}"
        root.rename(old)
        shutil.rmtree(old, ignore_errors=True)
    try:
        root.mkdir(parents=True, exist_ok=True)
        atomic_write_text(root / MARKER, _marker_text(command, {"key": key, "name": name}))
    except OSError as exc:
        raise ConfigError(f"cannot write {root}: {exc.strerror}", field="out") from None


def atomic_write_bytes(path: Path | str, data: bytes) -> None:
    """Write ``data`` to ``path`` through a temporary file and a rename, with the umask's mode."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    remove_stale_temporaries(path.parent, path.name)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.{os.getpid()}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
        os.chmod(tmp, 0o666 & ~_umask())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def atomic_write_text(path: Path | str, text: str) -> None:
    """Write ``text`` (UTF-8) atomically."""
    atomic_write_bytes(path, text.encode("utf-8"))


def dumps_json(data: Any) -> str:
    """Stable, readable JSON (sorted keys are not used: the order is the measures' order)."""
    return json.dumps(data, indent=2, allow_nan=False) + "\n"


MAX_INPUT_BYTES = 4 * 1024 * 1024  # a scenario or sweep file; the largest GTFS import is well under 1 MiB


def read_input_file(path: Path | str, error: Callable[[str], Exception] = ConfigError,
                    limit_bytes: int = MAX_INPUT_BYTES) -> str:
    """Read a UTF-8 input file (a byte-order mark is allowed), refusing what cannot be one.

    A FIFO, a device or a folder is refused before it is opened (reading a FIFO blocks for ever),
    and so is a file over ``limit_bytes``. Every refusal is ``error`` with one line.
    """
    import stat

    path = Path(path)
    try:
        info = path.stat()
    except OSError as exc:
        raise error(f"{path}: cannot read: {exc.strerror}") from None
    if not stat.S_ISREG(info.st_mode):
        kind = "a folder" if stat.S_ISDIR(info.st_mode) else "not a regular file (a pipe, socket or device)"
        raise error(f"{path}: cannot read: it is {kind}")
    if info.st_size > limit_bytes:
        raise error(f"{path}: cannot read: {info.st_size / 2**20:.1f} MiB is over the limit of "
                    f"{limit_bytes / 2**20:g} MiB for an input file")
    try:
        with open(path, "rb") as fh:
            data = fh.read(limit_bytes + 1)
    except OSError as exc:
        raise error(f"{path}: cannot read: {exc.strerror}") from None
    if len(data) > limit_bytes:  # it grew since stat
        raise error(f"{path}: cannot read: over the limit of {limit_bytes / 2**20:g} MiB for an input file")
    try:
        return data.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise error(f"{path}: cannot read: not UTF-8 text (byte {exc.start})") from None
