"""Experiment trackers of a run beside its ``metrics.csv`` (the record a resume relies on) and
``tb/``: Weights & Biases and MLflow through TorchRL's loggers (``torchrl.record.loggers``).

``logger.backends`` lists them (``csv`` and ``tensorboard`` always run: :class:`~imap.rl.metrics_log.MetricsLog`);
``+logger=wandb`` / ``+logger=mlflow`` (``conf/logger/``) add one, several at once by listing them.
Each tracker gets the run's config as hyperparameters at the start, then every metrics row under
grouped tags (:func:`tag`: ``train/``, ``eval/``, ``perf/``) at the run's frame count. A resume
continues the same tracker run: its id is kept in ``<run>/trackers.json`` (W&B ``resume="allow"``,
MLflow ``start_run(run_id=...)``). W&B keeps the first value of a step, so the batches a resume
redoes (those after the last checkpoint) keep their first points there; MLflow keeps both.

``wandb`` and ``mlflow-skinny`` are the optional ``trackers`` extra; a backend whose package is
missing is refused in one line before the run starts.
"""

from __future__ import annotations

import json
import math
import uuid
from pathlib import Path

TRACKERS = ("csv", "tensorboard", "wandb", "mlflow")
PERF = {"time_s", "fps", "collect_fps", "update_fps", "threads", "cpu_others"}
_PACKAGES = {"wandb": "wandb", "mlflow": "mlflow"}


def tag(name: str) -> str:
    """The tracker tag of a metrics column: ``eval/...`` for evaluation figures, ``perf/...`` for
    speed and machine figures, ``train/...`` for the rest."""
    if name.startswith("eval_"):
        return f"eval/{name[5:]}"
    return f"perf/{name}" if name in PERF else f"train/{name}"


def scalars(row: dict) -> dict[str, float]:
    """The finite numbers of a metrics row under their tracker tags (``frames``, ``batch``: the step)."""
    out = {}
    for k, v in row.items():
        if k in ("frames", "batch"):
            continue
        try:
            x = float(v)
        except (TypeError, ValueError):
            continue
        if math.isfinite(x):
            out[tag(k)] = x
    return out


def check_backends(backends) -> list[str]:
    """``logger.backends``, checked: known names whose packages are installed (one-line ValueError)."""
    from imap.config import ConfigError

    names = [str(b) for b in (backends or [])]
    bad = [b for b in names if b not in TRACKERS]
    if bad:
        raise ConfigError(f"logger.backends: unknown {', '.join(bad)} (allowed: {', '.join(TRACKERS)})")
    import importlib.util

    missing = [b for b in names if b in _PACKAGES and importlib.util.find_spec(_PACKAGES[b]) is None]
    if missing:
        raise ConfigError(f"logger.backends: {', '.join(missing)} is not installed: pip install -e '.[trackers]'")
    return names


def _mlflow_logger(exp_name: str, tracking_uri: str, run_id: str | None):
    from torchrl.record.loggers.mlflow import MLFlowLogger

    class _Resumable(MLFlowLogger):
        """TorchRL's MLFlowLogger always starts a new MLflow run; a resumed imap run continues its own."""

        def _create_experiment(self):
            import mlflow

            if run_id is None:
                return super()._create_experiment()
            run = mlflow.start_run(run_id=run_id)
            self.id = run.info.experiment_id
            return run

    return _Resumable(exp_name, tracking_uri)


class Trackers:
    """The run's W&B / MLflow loggers (none when ``logger.backends`` lists neither)."""

    def __init__(self, root: Path, cfg, resuming: bool):
        from imap.config import to_container

        root = Path(root)
        lc = cfg.get("logger") or {}
        self.backends = check_backends(lc.get("backends", ["csv", "tensorboard"]))
        self.path = root / "trackers.json"
        saved = json.loads(self.path.read_text()) if resuming and self.path.is_file() else {}
        ids = dict(saved)
        self.loggers = []
        if "wandb" in self.backends:
            from torchrl.record.loggers.wandb import WandbLogger

            ids.setdefault("wandb", uuid.uuid4().hex[:16])
            w = lc.get("wandb") or {}
            self.loggers.append(WandbLogger(root.name, offline=bool(w.get("offline", False)), save_dir=str(root),
                                            id=ids["wandb"], project=str(lc.get("project", "imap")),
                                            resume="allow", log_env_packages=False))
        if "mlflow" in self.backends:
            m = lc.get("mlflow") or {}
            uri = m.get("tracking_uri") or (root / "mlruns").resolve().as_uri()
            if str(uri).startswith("file:"):
                # MLflow 3 refuses file stores unless told (its database stores need SQLAlchemy, which
                # mlflow-skinny leaves out); a file store inside the run directory is what we want here
                import os

                os.environ.setdefault("MLFLOW_ALLOW_FILE_STORE", "true")
            logger = _mlflow_logger(str(lc.get("project", "imap")), str(uri), saved.get("mlflow"))
            ids["mlflow"] = logger.experiment.info.run_id
            self.loggers.append(logger)
        if ids != saved:
            from imap.rl.rundir import _atomic_text

            _atomic_text(self.path, json.dumps(ids))
        if self.loggers and not resuming:
            flat = _flat(to_container(cfg))
            for lg in self.loggers:
                lg.log_hparams(flat)

    def write(self, row: dict, frames: int) -> None:
        if not self.loggers:
            return
        values = scalars(row)
        for lg in self.loggers:
            lg.log_metrics(values, step=int(frames))

    def log_video(self, path: str | Path, frames: int) -> None:
        """An evaluation episode's video: W&B as ``eval/video`` (a ``wandb.Video`` of the file), MLflow
        as an artifact under ``videos/``; the file itself stays in the run directory."""
        for lg in self.loggers:
            if "wandb" in type(lg).__module__:
                import wandb

                lg.experiment.log({"eval/video": wandb.Video(str(path), format="webm")}, step=int(frames))
            else:
                import mlflow

                mlflow.log_artifact(str(path), artifact_path=f"videos/eval_{int(frames):09d}")

    def close(self) -> None:
        for lg in self.loggers:
            try:
                if "wandb" in type(lg).__module__:
                    lg.experiment.finish()
                else:
                    import mlflow

                    mlflow.end_run()
            except Exception:  # a tracker's shutdown must not hide the run's own result
                pass


def _flat(d: dict) -> dict:
    """``{"train.lr": 1e-4, ...}`` (:func:`imap.rl.checkpoint._flat`), values MLflow takes (lists as text)."""
    from imap.rl.checkpoint import _flat as flat

    return {k: v if isinstance(v, (int, float, str, bool)) or v is None else str(v) for k, v in flat(d).items()}
