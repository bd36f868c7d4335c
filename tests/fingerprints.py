"""Fingerprints of the output tables of every built-in scenario under every policy.

``tests/data/fingerprints.json`` holds them; ``test_fingerprints.py`` checks that the same seed still
gives the same tables, floats compared at a stated rounding (:func:`table_digest`) so that the test
fails on a changed rule and not on a changed last bit of another machine's float kernels. The
byte-identical promise for one machine and one lock is checked by the determinism tests. Run
this module as a script to print the current ones (re-record only where a rule changes on purpose,
and say so in the commit).
"""

from __future__ import annotations

import hashlib
import json
import sys

import pandas as pd

from safestop import BuiltinPlant, builtin_scenario, make_policy, simulate
from safestop.policies.holding import scenario_for

SCENARIOS = ("bellaire", "bellaire-4bus", "bellaire-peak", "bellaire-od")
POLICIES: dict[str, dict[str, object]] = {
    "baseline": {},
    "lookahead-5": {"horizon_s": 5},
    "lookahead-30": {"horizon_s": 30},
    "lookahead-trip": {"horizon_s": "trip"},
    "no-control": {},
    "forward-headway": {},
    "two-way": {},
    "self-coordinating": {},
    "lookahead-headway": {},
}
SEED = 3


def policy_name(key: str) -> str:
    return key.split("-")[0] if key.startswith("lookahead-") and key != "lookahead-headway" else key


FLOAT_DECIMALS = 6
"""Float columns are fingerprinted rounded to 1e-6 of their unit (metres, seconds, m/s, riders)."""

COST_DIGITS = 9
"""The run's total cost is fingerprinted to 9 significant digits (1e-9 relative)."""


def table_digest(table: pd.DataFrame) -> str:
    """sha256 of a table's CSV with its float columns rounded to :data:`FLOAT_DECIMALS` decimals.

    A changed rule moves a position by a metre or a departure by a second; a changed last bit (a
    different ``exp`` kernel on another CPU, docs/model.md "Floating point") moves a float by about
    1e-16 relative, which the rounding absorbs. ``+ 0.0`` turns a rounded ``-0.0`` into ``0.0``.
    """
    rounded = table.copy()
    floats = rounded.select_dtypes(include="floating").columns
    rounded[floats] = rounded[floats].round(FLOAT_DECIMALS) + 0.0
    return hashlib.sha256(rounded.to_csv(index=False).encode()).hexdigest()[:16]


def fingerprint(scenario: str, key: str, seed: int = SEED) -> dict[str, str]:
    """The digest of each table (without the wall-time column) and the run's total cost."""
    policy = make_policy(policy_name(key), **POLICIES[key])
    sc = scenario_for(builtin_scenario(scenario), policy)
    result = simulate(policy, BuiltinPlant(sc), seed=seed, record_timing=False)
    out: dict[str, str] = {}
    for name in ("trajectory", "passengers", "stops", "departures"):
        out[name] = table_digest(result.tables[name].drop(columns=["decision_ms"], errors="ignore"))
    out["cost"] = f"{float(result.cost.sum()):.{COST_DIGITS}g}"
    return out


# The whole-trip horizon takes 16-30 s a run on the 4-bus scenarios: it is fingerprinted on bellaire.
CASES = [f"{s}/{k}" for s in SCENARIOS for k in POLICIES if k != "lookahead-trip" or s == "bellaire"]


def all_fingerprints() -> dict[str, dict[str, str]]:
    return {case: fingerprint(*case.split("/")) for case in CASES}


if __name__ == "__main__":
    json.dump(all_fingerprints(), sys.stdout, indent=1, sort_keys=True)
    sys.stdout.write("\n")
