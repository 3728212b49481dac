"""Export a trained policy: the network weights and the config it was trained with, without the
optimiser state — what ``imap-eval`` needs, at a third of a training checkpoint's size.

Usage::

    python -m imap.rl.export runs/interact_nav__0__20261213-192309 imap/checkpoints/interact_nav.pt
    python -m imap.rl.export runs/<run>/checkpoints/best.pt out.pt
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from imap.rl.checkpoint import load_checkpoint, save_checkpoint

FORMAT = "imap-policy/1"


def _source(path: Path, which: str) -> Path:
    if path.is_dir():
        f = path / "checkpoints" / f"{which}.pt"
        if not f.is_file():
            raise FileNotFoundError(f"{path} has no checkpoints/{which}.pt")
        return f
    if not path.is_file():
        raise FileNotFoundError(f"no such checkpoint or run directory: {path}")
    return path


def _wall_seconds(run_dir: Path, frames: int) -> float | None:
    """Training wall time up to ``frames`` from the run's metrics.csv (its ``time_s`` column)."""
    from imap.rl.trainer import _read_rows

    rows = [r for r in _read_rows(run_dir / "metrics.csv") if int(r["frames"]) <= frames]  # complete rows only
    try:
        return float(rows[-1]["time_s"]) if rows and "time_s" in rows[-1] else None
    except (TypeError, ValueError):
        return None


def export_policy(source: str | Path, out: str | Path, which: str = "latest", name: str | None = None) -> dict:
    """Write ``{"format", "modules", "config", "frames", "meta"}`` to ``out``; returns its meta.

    ``source`` is a training checkpoint or a run directory (then its ``checkpoints/<which>.pt``);
    ``name`` replaces the config's ``name`` (the label of a policy file in ``imap-eval``), e.g. for
    a run of ``conf/interact_nav.yaml`` started under another name; ``meta["run"]`` keeps the run's.
    """
    src = _source(Path(source), which)
    ckpt = load_checkpoint(src, policy=True)
    frames = int(ckpt.get("frames", 0))
    run_dir = src.parent.parent
    meta = {"source": str(src), "run": run_dir.name, "frames": frames, "batches": int(ckpt.get("batches", 0)),
            "best_eval": ckpt.get("best_eval"), "train_wall_s": _wall_seconds(run_dir, frames),
            "exported": time.strftime("%Y-%m-%d %H:%M:%S")}
    config = dict(ckpt["config"])
    if name is not None:
        meta["trained_as"] = config.get("name")
        config["name"] = name
    save_checkpoint({"format": FORMAT, "modules": ckpt["modules"], "config": config, "frames": frames,
                     "meta": meta}, out)
    return meta


def main(argv=None) -> None:
    p = argparse.ArgumentParser(prog="python -m imap.rl.export", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("source", help="a run directory or a training checkpoint")
    p.add_argument("out", help="the exported policy file (.pt)")
    p.add_argument("--which", choices=("latest", "best"), default="latest",
                   help="for a run directory: the last checkpoint or the best evaluated one")
    p.add_argument("--name", default=None, help="the config name to store (default: the run's)")
    args = p.parse_args(argv)
    try:
        meta = export_policy(args.source, args.out, args.which, args.name)
    except (FileNotFoundError, ValueError) as err:
        sys.exit(f"export: {err}")
    print(f"wrote {args.out}: {meta}")


if __name__ == "__main__":
    main()
