"""Experiment trackers (issue 24): W&B (offline) and MLflow (a file store) through TorchRL's loggers,
beside metrics.csv and TensorBoard; the config as hyperparameters, tags grouped train/ eval/ perf/,
a resume continuing the same tracker runs; a missing package refused in one line."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from imap.config import ConfigError, load_config
from imap.rl.trackers import check_backends, tag
from imap.rl.trainer import resume_config, train

CONF = Path(__file__).resolve().parents[1] / "conf"
TINY = ["env.scenes=tiny_kitchen", "env.num_envs=1", "env.num_workers=1", "train.steps_per_env=16",
        "train.minibatch=16", "train.epochs=1", "env.max_steps=20", "train.eval_every=32", "train.eval_episodes=1"]


def test_tags_are_grouped():
    assert (tag("loss_critic"), tag("eval_return"), tag("fps"), tag("object_coverage")) == \
        ("train/loss_critic", "eval/return", "perf/fps", "train/object_coverage")


def test_an_unknown_or_missing_backend_is_one_line(monkeypatch):
    with pytest.raises(ConfigError, match="logger.backends: unknown neptune \\(allowed: csv, tensorboard, wandb, mlflow\\)"):
        check_backends(["csv", "neptune"])
    import importlib.util

    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda n, *a: None if n == "wandb" else real(n, *a))
    with pytest.raises(ConfigError, match=r"wandb is not installed: pip install -e '.\[trackers\]'"):
        check_backends(["wandb"])


@pytest.mark.slow
def test_wandb_offline_and_mlflow_follow_the_run_and_its_resume(tmp_path, monkeypatch):
    from mlflow.tracking import MlflowClient

    monkeypatch.setenv("WANDB_MODE", "offline")
    monkeypatch.setenv("WANDB_SILENT", "true")
    cfg = load_config(CONF / "nav.yaml", TINY + ["train.frames=32", f"run_dir={tmp_path}",
                                                 "logger.backends=[csv,tensorboard,wandb,mlflow]",
                                                 "logger.wandb.offline=true", "train.eval_video=true"])
    run = train(cfg, progress=False)
    ids = json.loads((run.root / "trackers.json").read_text())
    assert set(ids) == {"wandb", "mlflow"}
    assert list((run.root / "wandb").glob(f"offline-run-*-{ids['wandb']}"))  # W&B's offline run, our id
    train(resume_config(run.root, ["train.frames=64"]), resume=run.root, progress=False)
    assert json.loads((run.root / "trackers.json").read_text()) == ids  # the same tracker runs continue
    client = MlflowClient(tracking_uri=(run.root / "mlruns").resolve().as_uri())
    mrun = client.get_run(ids["mlflow"])
    assert mrun.data.params["train.lr"] == str(cfg.train.lr) and mrun.data.params["env.scenes"] == "tiny_kitchen"
    assert [m.step for m in client.get_metric_history(ids["mlflow"], "train/loss_critic")] == [16, 32, 48, 64]
    assert [m.step for m in client.get_metric_history(ids["mlflow"], "eval/return")] == [32, 64]
    assert client.get_metric_history(ids["mlflow"], "perf/fps")
    assert len(client.search_runs([mrun.info.experiment_id])) == 1  # no second run for the resume
    # train.eval_video: each evaluation's first episode, in the run directory and in both trackers
    films = sorted(p.relative_to(run.root).as_posix() for p in (run.root / "videos").rglob("*.webm"))
    assert films == ["videos/eval_000000032/nav_env0_ep0000.webm", "videos/eval_000000064/nav_env0_ep0000.webm"]
    assert [a.path for a in client.list_artifacts(ids["mlflow"], "videos/eval_000000032")] == \
        ["videos/eval_000000032/nav_env0_ep0000.webm"]
    assert list((run.root / "wandb").glob(f"offline-run-*-{ids['wandb']}/files/media/videos/eval/*.webm"))
