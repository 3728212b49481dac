"""Issue 22's voxel-gain sweep as one markdown table: per run, its reward weights, the measure fixed
before the runs (voxels protocol, eval kitchens, 2 episodes x 1024 steps, cluttered world: final
observed object voxels, completeness, SC, OQ, takes per distinct object) and what it did in its last
training batches; then every run paired against a reference run on the same episodes,
kitchen-clustered (from ``imap-eval voxels --include`` of all the sweep's outputs).

Usage: python scripts/sweep22_table.py [--eval docs/data/eval/sweep22] [--runs docs/data/runs/sweep22]
       [--merged DIR] [--reference vg0]
"""

from __future__ import annotations

import argparse
import csv
import json
from pathlib import Path

import yaml


def _last(rows: list[dict], key: str, n: int = 5) -> float | None:
    vals = [float(r[key]) for r in rows if r.get(key) not in (None, "", "nan")]
    return sum(vals[-n:]) / len(vals[-n:]) if vals else None


def _f(x, fmt="{:.3f}") -> str:
    return "—" if x is None or x != x else fmt.format(x)


def _ci(d: dict | None, fmt: str) -> str:
    if not d or not d.get("kitchens"):
        return "—"
    k = d["kitchens"]
    lo, hi = k["ci95"]
    shown = "shown" if lo > 0 or hi < 0 else "not shown"
    return f"{fmt.format(k['mean'])} [{fmt.format(lo)}, {fmt.format(hi)}] ({shown})"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--eval", type=Path, default=Path("docs/data/eval/sweep22"))
    ap.add_argument("--runs", type=Path, default=Path("docs/data/runs/sweep22"))
    ap.add_argument("--merged", type=Path, default=None, help="an imap-eval voxels --include output of all runs")
    ap.add_argument("--reference", default="vg0", help="the run every other is paired against")
    args = ap.parse_args(argv)
    print("| run | voxel_gain | α | β | object voxels | completeness | SC | OQ | takes / object | "
          "train: R_int/step | train: R_nav/step | train: P(take) |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    for summary in sorted(args.eval.glob("*/summary.json")):
        s = json.loads(summary.read_text())
        for label, p in s["policies"].items():
            name = summary.parent.name
            cfg_path = args.runs / name / "config.yaml"
            rows, r = [], {}
            if cfg_path.exists():
                r = yaml.safe_load(cfg_path.read_text())["reward"]
                with open(args.runs / name / "metrics.csv", newline="") as f:
                    rows = list(csv.DictReader(f))
            take = (p.get("actions") or {}).get("take", {})
            print(f"| {label if name == 'frontier' else name} | {r.get('voxel_gain', '—')} | {r.get('alpha', '—')} | "
                  f"{r.get('beta', '—')} | {_f(p['observed_voxels_final']['mean'], '{:.0f}')} | "
                  f"{_f(p['completeness_final']['mean'])} | {_f(p['SC']['mean'])} | {_f(p['OQ']['mean'])} | "
                  f"{_f(take.get('per_object'), '{:.2f}')} | {_f(_last(rows, 'reward_int'), '{:.4f}')} | "
                  f"{_f(_last(rows, 'reward_nav'), '{:.4f}')} | {_f(_last(rows, 'take_chosen'), '{:.3f}')} |")
    if args.merged is not None:
        s = json.loads((args.merged / "summary.json").read_text())
        print(f"\nPaired on the same episodes (kitchen-clustered 95 % interval, {len(s['scenes'])} kitchens x "
              f"{s['episodes_per_scene']} episodes):\n")
        print("| pair | object voxels | completeness |")
        print("|---|---|---|")
        for pair, d in s["paired"].items():
            a, b = pair.split(" - ")
            if args.reference not in (a, b) and "frontier_look" not in (a, b):
                continue
            print(f"| {pair} | {_ci(d.get('observed_voxels'), '{:+.0f}')} | {_ci(d.get('completeness'), '{:+.3f}')} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
