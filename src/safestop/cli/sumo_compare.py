"""The controller against the baseline on SUMO, the command line of :mod:`safestop.experiments.sumo_compare`.

python -m safestop.cli.sumo_compare --scenario bellaire --seeds 10 --out out/sumo-compare
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from safestop.errors import SafestopError
from safestop.experiments.sumo_compare import compare_on_sumo, comparison_markdown
from safestop.io import atomic_dir, check_out

__all__ = ["main"]

PROG = "python -m safestop.cli.sumo_compare"
FLAGS = {"controller": "--controller", "duration_s": "--duration", "out": "--out", "overwrite": "--overwrite",
         "scenario": "--scenario", "traffic": "--traffic", "horizon_s": "--horizon", "seed": "--seeds"}


def main(argv: list[str] | None = None) -> None:
    """Command line: run the comparison and write runs.csv and comparison.md."""
    parser = argparse.ArgumentParser(prog=PROG, description=(__doc__ or "").splitlines()[0])
    parser.add_argument("--scenario", default="bellaire")
    parser.add_argument("--traffic", default="none,light,medium,heavy", help="comma-separated presets or TOML files")
    parser.add_argument("--seeds", type=int, default=10, help="seeds 0 .. N-1")
    parser.add_argument("--controller", default="lookahead")
    parser.add_argument("--horizon", type=int, default=5)
    parser.add_argument("--duration", type=int, default=None, help="simulated seconds (default: service span)")
    parser.add_argument("--out", type=Path, default=Path("out/sumo-compare"))
    parser.add_argument("--overwrite", action="store_true", help="replace an earlier output in --out")
    args = parser.parse_args(argv)
    if args.seeds < 1:
        raise SystemExit(f"{PROG}: --seeds must be at least 1")
    try:
        check_out(args.out, "sumo compare", overwrite=args.overwrite)
        runs = compare_on_sumo(args.scenario, args.traffic.split(","), list(range(args.seeds)),
                               controller=args.controller, horizon_s=args.horizon, duration_s=args.duration)
    except SafestopError as exc:
        print(f"{PROG}: {exc.worded(FLAGS)}", file=sys.stderr)
        raise SystemExit(2) from None
    table = comparison_markdown(runs, args.controller)
    with atomic_dir(args.out, "sumo compare", overwrite=args.overwrite) as tmp:
        runs.to_csv(tmp / "runs.csv", index=False)
        (tmp / "comparison.md").write_text(table, encoding="utf-8")
    print(table, end="")
    means = runs.groupby(["traffic", "policy"], sort=False)["passenger_seconds"].agg(["mean", "std"])
    print(means.to_string(float_format=lambda v: f"{v:.0f}"))


if __name__ == "__main__":
    main()
