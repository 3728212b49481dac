"""Learning curves of unmasked PPO, masked PPO and masked PPO with the V-trace correction.

Trains ``conf/interact_nav.yaml``, ``conf/interact_nav_masked.yaml`` and
``conf/interact_nav_masked_vtrace.yaml`` with the same seed and frame budget as one Hydra sweep
(``imap-train -m CONFIG ... train.frames=N seed=S``: the basic launcher runs them one after another;
``hydra/launcher=submitit_slurm`` among the overrides sends them to Slurm), then plots episode
return, object coverage (OC) and position coverage (PC) against frames from each run's
``metrics.csv`` and writes a JSON summary.

Usage:
    python scripts/compare_masking.py --frames 12288 env.scenes=tiny_kitchen env.num_envs=4 \\
        env.num_workers=1 train.eval_every=1000000000
    python scripts/compare_masking.py --plot-only     # re-plot the newest run of each config

Writes ``<out>/compare_masking.png`` and ``<out>/summary.json``; the runs go to ``<out>/<name>__<seed>__<time>``
and the sweep's record to ``<out>/multirun/`` (default ``<out>``: ``runs/compare_masking``).
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import re
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
CONFIGS = ("interact_nav", "interact_nav_masked", "interact_nav_masked_vtrace")
LABELS = {"interact_nav": "unmasked PPO", "interact_nav_masked": "masked PPO",
          "interact_nav_masked_vtrace": "masked PPO + V-trace"}
CURVES = (("episode_return", "episode return"), ("object_coverage", "object coverage (OC)"),
          ("position_coverage", "position coverage (PC)"), ("feasible_mass", "π mass on feasible actions"))


def run_sweep(configs: list[str], frames: int, seed: int, out: Path, overrides: list[str]) -> tuple[dict, float]:
    """Train ``configs`` as one ``imap-train -m`` sweep; returns ``{config: run directory}`` and the
    sweep's wall time in seconds."""
    cmd = [sys.executable, "-m", "imap.cli.train", "-m", *[str(ROOT / "conf" / f"{c}.yaml") for c in configs],
           f"train.frames={frames}", f"seed={seed}", f"run_dir={out}", *overrides, "--no-progress"]
    print("$", " ".join(cmd), flush=True)
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        sys.exit(f"the sweep failed ({proc.returncode}):\n{proc.stderr[-3000:]}")
    sweeps = re.findall(r"^sweep directory: (.+)$", proc.stdout, re.M)  # one per config, in order
    runs = {c: Path((Path(d) / "0" / "run_dir.txt").read_text().strip()) for c, d in zip(configs, sweeps)}
    for c, run in runs.items():
        print(f"  {c}: {run}", flush=True)
    return runs, wall


def newest_run(out: Path, config: str) -> Path:
    runs = sorted(out.glob(f"{config}__*"), key=lambda p: p.stat().st_mtime)
    if not runs:
        sys.exit(f"no run of {config} under {out}")
    return runs[-1]


def read_metrics(run: Path) -> list[dict[str, float]]:
    def num(x: str) -> float:
        return float(x) if x not in ("", None) else math.nan

    with open(run / "metrics.csv", newline="") as f:
        return [{k: num(v) for k, v in row.items()} for row in csv.DictReader(f)]


def summarise(config: str, run: Path, rows: list[dict[str, float]], wall: float | None) -> dict:
    """Final and late-training figures of one run. Episode figures come from the batches in which
    episodes ended (the CSV repeats the last value in batches where none did)."""
    ended = [r for r in rows if r.get("episodes", 0) > 0]
    late = ended[len(ended) * 3 // 4:] if ended else []
    evals = [r for r in rows if not math.isnan(r.get("eval_return", math.nan))]
    s = {"config": config, "label": LABELS.get(config, config), "run_dir": str(run),
         "wall_s": wall if wall is not None else (rows[-1]["time_s"] if rows else None),
         "frames": int(rows[-1]["frames"]) if rows else 0, "batches": len(rows),
         "episodes": int(sum(r.get("episodes", 0) for r in rows)),
         "mean_fps": sum(r["fps"] for r in rows) / len(rows) if rows else math.nan}
    for k, _ in CURVES[:3]:
        s[f"final_{k}"] = ended[-1][k] if ended else math.nan
        s[f"late_mean_{k}"] = sum(r[k] for r in late) / len(late) if late else math.nan
    s["final_feasible_mass"] = rows[-1].get("feasible_mass", math.nan) if rows else math.nan
    for k in ("eval_return", "eval_object_coverage", "eval_position_coverage"):
        s[f"final_{k}"] = evals[-1][k] if evals else math.nan
    for k in ("kl_approx", "clip_fraction", "explained_variance"):
        s[f"mean_{k}"] = sum(r[k] for r in rows) / len(rows) if rows else math.nan
    return s


def plot(runs: dict[str, list[dict[str, float]]], path: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from imap.eval.plots import policy_color  # one colour per policy in every imap figure

    fig, axes = plt.subplots(1, len(CURVES), figsize=(4.2 * len(CURVES), 3.6), constrained_layout=True)
    for ax, (key, name) in zip(axes, CURVES):
        for config, rows in runs.items():
            pts = [(r["frames"], r[key]) for r in rows
                   if not math.isnan(r.get(key, math.nan)) and (key == "feasible_mass" or r.get("episodes", 0) > 0)]
            if pts:
                ax.plot(*zip(*pts), marker=".", label=LABELS.get(config, config), color=policy_color(config))
        ax.set_xlabel("frames")
        ax.set_title(name)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    fig.suptitle(title, fontsize=9)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--frames", type=int, help="training frames per variant (required unless --plot-only)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", type=Path, default=ROOT / "runs" / "compare_masking")
    p.add_argument("--configs", nargs="+", default=list(CONFIGS), help="configs under conf/ (without .yaml)")
    p.add_argument("--plot-only", action="store_true", help="no training: plot the newest run of each config")
    p.add_argument("overrides", nargs="*", help="dotted overrides for every run, e.g. env.num_envs=4")
    args = p.parse_intermixed_args(argv)
    if not args.plot_only and not args.frames:
        p.error("--frames is required unless --plot-only")
    args.out.mkdir(parents=True, exist_ok=True)
    runs, summary = {}, []
    if args.plot_only:
        dirs, sweep_wall = {config: newest_run(args.out, config) for config in args.configs}, None
    else:
        dirs, sweep_wall = run_sweep(list(args.configs), args.frames, args.seed, args.out, list(args.overrides))
    for config, run in dirs.items():
        runs[config] = read_metrics(run)
        summary.append(summarise(config, run, runs[config], None))  # wall: the run's training time
    title = (f"seed {args.seed}, {summary[0]['frames']} frames each"
             + (f"; {' '.join(args.overrides)}" if args.overrides else ""))
    png = args.out / "compare_masking.png"
    plot(runs, png, title)
    meta = {"seed": args.seed, "frames": args.frames, "overrides": list(args.overrides), "sweep_wall_s": sweep_wall,
            "runs": summary}
    (args.out / "summary.json").write_text(json.dumps(meta, indent=2, allow_nan=True) + "\n")
    for s in summary:
        print(f"{s['label']:>22}: return {s['final_episode_return']:.3f}  OC {s['final_object_coverage']:.3f}  "
              f"PC {s['final_position_coverage']:.3f}  eval return {s['final_eval_return']:.3f}  "
              f"feasible mass {s['final_feasible_mass']:.3f}  wall {s['wall_s'] or float('nan'):.0f} s")
    print(f"wrote {png} and {args.out / 'summary.json'}")


if __name__ == "__main__":
    main()
