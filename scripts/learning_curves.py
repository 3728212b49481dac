"""Learning curves of training runs: OC, PC and return (training episodes and evaluations) against
frames, one PNG per config, with the paper's final numbers as reference lines, and a markdown table
of the last values. Regenerates the figures of docs/results.md from the run directories.

Usage: python scripts/learning_curves.py RUN_DIR [RUN_DIR ...] [--out docs/images] [--prefix learning_]
Runs are grouped by their config's ``name``; a group with several seeds draws one line per seed.
"""

from __future__ import annotations

import argparse
import csv
import sys
from collections import defaultdict
from pathlib import Path

import yaml

from imap.eval.plots import PAPER_COVERAGE, plot_learning_curves


def _read(run: Path) -> tuple[str, int, list[dict]]:
    cfg = yaml.safe_load((run / "config.yaml").read_text())
    with open(run / "metrics.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    return str(cfg["name"]), int(cfg.get("seed", 0)), rows


def _last(rows: list[dict], key: str, n: int = 1) -> float | None:
    vals = [float(r[key]) for r in rows if r.get(key) not in (None, "", "nan")]
    return sum(vals[-n:]) / len(vals[-n:]) if vals else None


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", nargs="+", type=Path)
    ap.add_argument("--out", type=Path, default=Path("docs/images"))
    ap.add_argument("--prefix", default="learning_")
    ap.add_argument("--together-ref", default=None, help="with --together: the paper's numbers of this config")
    ap.add_argument("--together", metavar="NAME", default=None,
                    help="draw every run in one figure <prefix><NAME>.png (e.g. ablations of one config)")
    args = ap.parse_args(argv)
    bad = [str(r) for r in args.runs if not (r / "metrics.csv").is_file() or not (r / "config.yaml").is_file()]
    if bad:
        print(f"error: not a run directory (needs config.yaml and metrics.csv): {', '.join(bad)}", file=sys.stderr)
        return 2
    args.out.mkdir(parents=True, exist_ok=True)
    groups: dict[str, dict[str, list[dict]]] = defaultdict(dict)
    for run in args.runs:
        name, seed, rows = _read(run)
        label = f"{name} (seed {seed})"
        if args.together:
            name = args.together
        while label in groups[name]:
            label += "'"
        groups[name][label] = rows
    print("| config | run | frames | train OC | train PC | train return | eval OC | eval PC | eval return |")
    print("|---|---|---|---|---|---|---|---|---|")
    for name, runs in sorted(groups.items()):
        ref = PAPER_COVERAGE.get(name) or (PAPER_COVERAGE.get(args.together_ref) if args.together_ref else None)
        path = plot_learning_curves(runs, args.out / f"{args.prefix}{name}.png", f"{name}: learning curves", ref)
        for label, rows in runs.items():
            f = lambda v, pct=True: "—" if v is None else (f"{100 * v:.1f} %" if pct else f"{v:.2f}")  # noqa: E731
            # training values: the mean over the last 5 batches' finished episodes
            print(f"| {name} | {label} | {int(float(rows[-1]['frames'])):,} | {f(_last(rows, 'object_coverage', 5))} "
                  f"| {f(_last(rows, 'position_coverage', 5))} | {f(_last(rows, 'episode_return', 5), False)} "
                  f"| {f(_last(rows, 'eval_object_coverage'))} | {f(_last(rows, 'eval_position_coverage'))} "
                  f"| {f(_last(rows, 'eval_return'), False)} |")
        print(f"<!-- {path} -->")
    return 0


if __name__ == "__main__":
    sys.exit(main())
