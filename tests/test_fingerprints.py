"""The same seed gives the same tables as before (issue 13), on any machine (issue 20).

The fingerprints in ``tests/data/fingerprints.json`` were recorded on main before the package
was restructured, and recorded again with floats rounded to 1e-6 (``fingerprints.table_digest``)
once the unrounded ones were found to differ on another CPU in the last bit of a position; a rule
changed on purpose re-records the cases it changes, in its own commit.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

import numpy as np
import pandas as pd

from fingerprints import CASES, FLOAT_DECIMALS, fingerprint, table_digest

RECORDED = json.loads((Path(__file__).parent / "data" / "fingerprints.json").read_text())


@pytest.mark.parametrize("case", CASES)
def test_tables_match_the_recorded_fingerprints(case: str) -> None:
    assert case in RECORDED, f"no fingerprint recorded for {case}"
    assert fingerprint(*case.split("/")) == RECORDED[case]


def test_the_digest_ignores_a_last_bit_and_sees_a_changed_position() -> None:
    table = pd.DataFrame({"t_s": [0, 1, 2], "position_m": [0.0, 5.000000000000001, 10.123456789], "bus": [0, 0, 0]})
    digest = table_digest(table)
    last_bit = table.assign(position_m=np.nextafter(table["position_m"].to_numpy(), np.inf))
    assert table_digest(last_bit) == digest
    negative_zero = table.assign(position_m=[-1e-12, 5.0, 10.123456789])
    assert table_digest(negative_zero) == digest
    moved = table.assign(position_m=[0.0, 5.0, 10.123456789 + 10 ** -FLOAT_DECIMALS])
    assert table_digest(moved) != digest
    assert table_digest(table.assign(bus=[0, 0, 1])) != digest
