"""The whole package type-checks in mypy's strict mode; a ``type: ignore`` in it says why (issue 21).

The core layers (model, control, policies, plants) have no ``type: ignore`` at all (issue 13).
"""

from __future__ import annotations

import re
import subprocess
import sys
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SRC = ROOT / "src" / "safestop"
CORE = ("model", "control", "policies", "plants")
# `# type: ignore[code]  # why`: the error codes it silences, then a reason in words
_IGNORE = re.compile(r"#\s*type:\s*ignore(?P<codes>\[[a-z0-9_, -]+\])?(?P<rest>.*)$")


def _ignores() -> list[tuple[str, int, str]]:
    return [(path.relative_to(SRC).as_posix(), n, line) for path in sorted(SRC.rglob("*.py"))
            for n, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1) if "type: ignore" in line]


def test_no_type_ignore_in_the_core_layers() -> None:
    found = [f"{rel}:{n}" for rel, n, _ in _ignores() if rel.split("/")[0] in CORE]
    assert not found, f"`type: ignore` in the core layers: {found}"


def test_every_type_ignore_names_its_code_and_says_why() -> None:
    unexplained = []
    for rel, n, line in _ignores():
        m = _IGNORE.search(line)
        reason = m.group("rest").strip().removeprefix("#").strip() if m else ""
        if m is None or m.group("codes") is None or not m.group("rest").strip().startswith("#") or len(reason) < 8:
            unexplained.append(f"{rel}:{n}: {line.strip()}")
    assert not unexplained, f"`type: ignore` without an error code and a reason: {unexplained}"


def test_the_check_finds_an_unexplained_ignore() -> None:
    assert _IGNORE.search("x = 1  # type: ignore[misc]  # Click's class is replaced on purpose")
    bare = _IGNORE.search("x = 1  # type: ignore[misc]")
    assert bare is not None and not bare.group("rest").strip()
    plain = _IGNORE.search("x = 1  # type: ignore")
    assert plain is not None and plain.group("codes") is None


def test_mypy_is_strict_and_pinned() -> None:
    """`mypy src/safestop` is the strict check (pyproject), with the version the lock pins."""
    config = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))["tool"]["mypy"]
    assert config["strict"] is True and "warn_unused_ignores" not in config
    assert re.search(r"^mypy==\d+\.\d+(\.\d+)? \\$", (ROOT / "requirements-test.txt").read_text(), re.M)


def test_the_whole_package_passes_mypy_strict(tmp_path: Path) -> None:
    cmd = [sys.executable, "-m", "mypy", "--strict", "--config-file", str(ROOT / "pyproject.toml"),
           "--cache-dir", str(tmp_path), str(SRC)]
    done = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT)
    assert done.returncode == 0, done.stdout[-3000:]
