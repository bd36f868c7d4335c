"""The same seed gives the same tables as before (issue 13), on any machine (issue 20).

The fingerprints in ``tests/data/fingerprints.json`` were recorded on main before the package
was restructured, and recorded again with floats rounded to 1e-6 (``fingerprints.table_digest``)
once the unrounded ones were found to differ on another CPU in the last bit of a position; a rule
changed on purpose re-records the cases it changes, in its own commit.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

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


# --- every loop import of the shipped feeds gives the scenario it gave before out-and-back routes (issue 22) ------
# tests/data/gtfs-loop-imports.json: a digest of each loop pattern's scenario file (its lines but the comments,
# which name fields the scenario leaves unset), recorded with main's importer before issue 22 and re-recorded when
# issue 23 added four fields: link_time_cv = 0.0 and close_doors_when_ready = false (the rules as before) and the
# control points (control_stops, control_slack_s), which only the holding strategies read; with those four lines
# left out every digest was the one recorded before. Re-recorded on purpose when the import began to spread every
# 0 s run the route's pace needs more than the extra dwell for (docs/gtfs.md, "Times"; first only those out of the
# depot, AtB 2950 p2): AtB 0371 p1, 0600 p2, 1010 p1, 1012 p1-p3, 2950 p1-p2, 3012 p1 and Cairns 112 p1 have such
# runs inside their trips, the other loops none, and the loop guarantee was re-measured on those ten (docs/gtfs.md,
# "The guarantee today"). Re-recorded on purpose when the import began to set operations.late_from_s = 0 (a bus
# that stops after its departure time serves its doors, docs/model.md; Cairns 110's guarantee, docs/gtfs.md): with
# that one line left out every digest is the one recorded before, and the guarantee was re-measured on every loop
# and out-and-back route with it. The same scenario gives the same tables: the plant and the policies are the
# built-in scenarios' (the cases above).
LOOP_IMPORTS = json.loads((Path(__file__).parent / "data" / "gtfs-loop-imports.json").read_text())
FEEDS = Path(__file__).parent / "data" / "gtfs"


def _scenario_digest(text: str) -> str:
    import hashlib

    return hashlib.sha256("\n".join(line for line in text.splitlines()
                                    if not line.lstrip().startswith("#")).encode()).hexdigest()[:16]


def _loop_import_digests(feed: str) -> dict[str, str]:
    from safestop.cli.gtfs import FLAGS
    from safestop.errors import SafestopError
    from safestop.gtfs.importer import import_route, list_routes, load_feed

    fd = load_feed(FEEDS / feed)
    out = {}
    for r in list_routes(fd):
        try:
            imp = import_route(fd, r.route_id, pattern=str(r.pattern))
        except SafestopError as exc:  # the import refuses some patterns (recorded as refused, in the CLI's words)
            out[f"{feed}/{r.route_id}/p{r.pattern}"] = "refused: " + exc.worded(FLAGS)[:80]
            continue
        out[f"{feed}/{r.route_id}/p{r.pattern}"] = _scenario_digest(imp.scenario.to_toml())
    return out


def test_cairns_loop_imports_as_before() -> None:
    got = _loop_import_digests("cairns-translink-2014.zip")
    assert got == {k: v for k, v in LOOP_IMPORTS.items() if k.startswith("cairns")}


@pytest.mark.slow
def test_every_loop_of_the_shipped_feeds_imports_as_before() -> None:
    got: dict[str, str] = {}
    for feed in sorted(p.name for p in FEEDS.glob("*.zip")):
        got.update(_loop_import_digests(feed))
    assert got == LOOP_IMPORTS
