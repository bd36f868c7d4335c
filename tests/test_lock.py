"""The lock files cover pyproject.toml: every dependency pinned, in range, hashed.

The locks: ``requirements.txt`` (the package), ``requirements-test.txt`` (with every extra the suite
uses) and ``requirements-sb3.txt`` (the training extra), made by ``uv pip compile`` (``make lock``).

``make run`` and ``make test`` install from the lock alone (``pip --require-hashes``), so a
dependency added to ``pyproject.toml`` without refreshing the lock would be missing on a fresh
machine; this test says so at once, naming the package.
"""

from __future__ import annotations

import re
import tomllib
from pathlib import Path

import pytest
from packaging.markers import default_environment
from packaging.requirements import Requirement
from packaging.utils import canonicalize_name
from packaging.version import Version

ROOT = Path(__file__).parents[1]
PYPROJECT = tomllib.loads((ROOT / "pyproject.toml").read_text())
LOCKED_EXTRAS = ("test", "sumo", "gtfs", "serve", "rl", "dev")  # what make test installs (Makefile)
ENTRY = re.compile(r"^([A-Za-z0-9._-]+)==([^\s;]+)\s*(?:;\s*([^\\]+?))?\s*\\?$")


def _pins(name: str) -> dict[str, tuple[Version, list[str]]]:
    """Package -> (version, hashes) of a lock file, for this interpreter's environment markers."""
    pins: dict[str, tuple[Version, list[str]]] = {}
    current: str | None = None
    for line in (ROOT / name).read_text().splitlines():
        match = ENTRY.match(line)
        if match:
            package, version, marker = match.groups()
            current = None
            if marker:
                from packaging.markers import Marker
                if not Marker(marker).evaluate(default_environment()):
                    continue
            current = canonicalize_name(package)
            pins[current] = (Version(version), [])
        elif current and line.strip().startswith("--hash=sha256:"):
            pins[current][1].append(line.strip())
    return pins


def _requirements(extras: tuple[str, ...]) -> list[Requirement]:
    project = PYPROJECT["project"]
    reqs = [Requirement(r) for r in project["dependencies"]]
    for extra in extras:
        reqs += [Requirement(r) for r in project["optional-dependencies"][extra]]
    return reqs


@pytest.mark.parametrize(("lock", "extras"), [
    ("requirements.txt", ()), ("requirements-test.txt", LOCKED_EXTRAS), ("requirements-sb3.txt", ("sb3",))])
def test_every_dependency_is_pinned_in_range_with_hashes(lock: str, extras: tuple[str, ...]) -> None:
    pins = _pins(lock)
    for req in _requirements(extras):
        if req.marker is not None and not req.marker.evaluate(default_environment()):
            continue
        name = canonicalize_name(req.name)
        assert name in pins, f"{req.name} is in pyproject.toml but not in {lock}: run make lock"
        version, hashes = pins[name]
        assert req.specifier.contains(version, prereleases=True), (
            f"{lock} pins {req.name}=={version}, outside pyproject.toml's {req.specifier}")
        assert hashes, f"{lock} has no hash for {req.name}"
    assert "setuptools" in pins, "the editable install is built without isolation: setuptools must be locked"


def test_the_run_lock_is_the_test_lock_less_the_extras() -> None:
    run, test = _pins("requirements.txt"), _pins("requirements-test.txt")
    for name, (version, _) in run.items():
        assert name in test and test[name][0] == version, (
            f"{name}: requirements.txt has {version}, requirements-test.txt {test.get(name)}")


def test_the_training_lock_keeps_the_test_locks_versions() -> None:
    # make sb3 installs it over the suite's environment: a package in both must not move
    sb3, test = _pins("requirements-sb3.txt"), _pins("requirements-test.txt")
    for name, (version, _) in sb3.items():
        if name in test:
            assert test[name][0] == version, (
                f"{name}: requirements-sb3.txt has {version}, requirements-test.txt {test[name][0]}")
