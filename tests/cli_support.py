"""Running ``safestop`` in the test's own process, for the CLI tests."""

from __future__ import annotations

import pytest

from safestop.cli.main import main


def run_cli(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, str, str]:
    """Exit status, stdout and stderr of ``safestop argv...`` run in this process."""
    try:
        main(list(argv))
        code = 0
    except SystemExit as exc:
        code = int(exc.code or 0)
    out, err = capsys.readouterr()
    return code, out, err
