"""A run's metrics: ``metrics.csv`` (the record a resume relies on: each row written whole and
fsynced, rows after the resumed checkpoint dropped, the checkpoint's own row restored) and
TensorBoard (purged from the resumed step on), kept equal after any kill."""

from __future__ import annotations

import csv
import io
import os
from pathlib import Path

from imap.rl.rundir import _atomic_text
from imap.rl.trackers import scalars

METRIC_FIELDS = ["frames", "batch", "time_s", "fps", "collect_fps", "update_fps", "loss_objective", "loss_critic",
                 "loss_entropy", "entropy", "kl_approx", "clip_fraction", "explained_variance", "lr",
                 "episode_return", "object_coverage", "position_coverage", "episodes",
                 "eval_return", "eval_object_coverage", "eval_position_coverage", "feasible_mass",
                 # what the policy does with interaction (see Trainer.action_stats) and the two reward terms
                 "take_chosen", "take_feasible", "take_chosen_if_feasible", "put_feasible", "put_chosen_if_feasible",
                 "adv_take_if_feasible", "adv_other_if_take_feasible", "reward_int", "reward_nav", "reward_voxel",
                 # the machine: torch threads of the update and CPU cores other processes used meanwhile
                 "threads", "cpu_others"]

def _read_rows(path: Path) -> list[dict]:
    """The complete rows of ``metrics.csv``: a line cut short by a kill is dropped — the last line when
    the file does not end in a newline (cut inside a field, however many fields it has), and any line
    with too few or too many fields or no frame count."""
    if not path.exists():
        return []
    text = path.read_text(errors="replace")
    if text and not text.endswith("\n"):
        text = text[: text.rfind("\n") + 1]  # every row is written whole, newline last
    rows = []
    with io.StringIO(text, newline="") as f:
        for r in csv.DictReader(f):
            try:
                int(r["frames"])
            except (KeyError, TypeError, ValueError):
                continue
            if None in r.values() or None in r:  # too few or too many fields
                continue
            rows.append(r)
    return rows


def _csv_row(row: dict, fields=METRIC_FIELDS) -> dict:
    return {k: row.get(k, "") for k in fields}


def _restore_metrics(path: Path, frames: int, ckpt_row: dict | None, fields=METRIC_FIELDS) -> dict | None:
    """Make ``metrics.csv`` end at the checkpoint of ``frames``: drop later rows, add the checkpoint's
    own row if a kill lost it; returns that row (for TensorBoard), ``None`` if neither has it."""
    rows = [r for r in _read_rows(path) if int(r["frames"]) <= frames]
    have = next((r for r in rows if int(r["frames"]) == frames), None)
    if have is None and ckpt_row is not None:
        rows.append(_csv_row(ckpt_row, fields))
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=fields, extrasaction="ignore")
    w.writeheader()
    w.writerows(rows)
    _atomic_text(path, buf.getvalue())
    if ckpt_row is not None:
        return dict(ckpt_row)
    return dict(have) if have is not None else None


def _tb_row(writer, row: dict, step: int) -> None:
    for name, x in scalars(row).items():
        writer.add_scalar(name, x, step)


class MetricsLog:
    """``metrics.csv`` and TensorBoard of a run, opened for appending at ``frames``.

    On a resume (``resuming``) the CSV has been cut back to the checkpoint by :func:`_restore_metrics`;
    TensorBoard (tags grouped ``train/``, ``eval/``, ``perf/``: :func:`imap.rl.trackers.tag`) is purged
    from that step on and given the checkpoint's row (``row_at_checkpoint``)
    again, so both hold the same rows, each once. ``fields``: the CSV's columns; ``tensorboard=False``:
    the CSV only (the ScanBot trainer)."""

    def __init__(self, root: Path, frames: int, resuming: bool, row_at_checkpoint: dict | None = None,
                 fields=METRIC_FIELDS, tensorboard: bool = True, trackers=None):
        root = Path(root)
        self.trackers = trackers  # imap.rl.trackers.Trackers: W&B / MLflow, after the CSV and TensorBoard
        self.csv_path, self.fields = root / "metrics.csv", list(fields)
        self.writer = None
        if tensorboard:
            from torch.utils.tensorboard import SummaryWriter

            self.writer = SummaryWriter(str(root / "tb"), purge_step=frames if resuming else None)
            if row_at_checkpoint is not None:
                _tb_row(self.writer, row_at_checkpoint, frames)
            self.writer.flush()
        new_file = not self.csv_path.exists()
        self.f = open(self.csv_path, "a", newline="")
        self.w = csv.DictWriter(self.f, fieldnames=self.fields)
        if new_file:
            self.w.writeheader()
            self.f.flush()

    def write(self, row: dict, frames: int) -> None:
        """One batch's row: on disk (fsynced) before TensorBoard, so a kill -9 loses no TensorBoard
        point that metrics.csv has."""
        self.w.writerow(_csv_row(row, self.fields))
        self.f.flush()
        os.fsync(self.f.fileno())
        if self.writer is not None:
            _tb_row(self.writer, row, frames)
            self.writer.flush()
        if self.trackers is not None:
            self.trackers.write(row, frames)

    def close(self) -> None:
        self.f.close()
        if self.writer is not None:
            self.writer.close()
        if self.trackers is not None:
            self.trackers.close()
