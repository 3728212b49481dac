"""Ray (the dist extra): training with the env workers as Ray actors, evaluation as Ray tasks, and a
node without a Vulkan device, on a private local cluster bound to 127.0.0.1 with 2 CPUs."""

from __future__ import annotations

import csv
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

ray = pytest.importorskip("ray")

from imap.cli.eval import main as eval_main  # noqa: E402
from imap.config import load_config  # noqa: E402
from imap.distributed import ImapRayCollector, ray_session  # noqa: E402
from imap.rl.trainer import METRIC_FIELDS, Trainer, resume_config, train  # noqa: E402

pytestmark = pytest.mark.slow
ROOT = Path(__file__).resolve().parents[1]
CONF = ROOT / "conf"
TINY = ["env.scenes=tiny_kitchen", "env.num_envs=2", "env.num_workers=2", "train.steps_per_env=32",
        "train.minibatch=32", "train.epochs=1", "env.max_steps=40", "train.eval_episodes=1"]


def _non_loopback_listeners() -> list:
    """TCP listeners of this process and its descendants (Ray's GCS, raylet, workers) on an address
    other than loopback: what another host could connect to (``ss -ltnp``, by process tree)."""
    import ipaddress

    import psutil

    def loopback(ip: str) -> bool:
        a = ipaddress.ip_address(ip.split("%")[0])
        return (a.ipv4_mapped or a).is_loopback if a.version == 6 else a.is_loopback  # ::ffff:127.0.0.1

    me = psutil.Process()
    pids = {me.pid, *(p.pid for p in me.children(recursive=True))}
    return sorted({(c.pid, psutil.Process(c.pid).name(), c.laddr.ip, c.laddr.port)
                   for c in psutil.net_connections("tcp")
                   if c.status == psutil.CONN_LISTEN and c.pid in pids and not loopback(c.laddr.ip)})


@pytest.fixture(scope="module")
def cluster():
    """One private local cluster for the tests of this module (Ray's own footprint: 2 CPUs, no
    dashboard, a small object store), shut down after them."""
    with ray_session(None, num_cpus=2) as r:
        nodes = r.nodes()
        assert [n["NodeManagerAddress"] for n in nodes] == ["127.0.0.1"]  # loopback only
        yield r
    assert not ray.is_initialized()


def test_ray_training_checkpoints_resumes_and_logs_like_local(tmp_path, cluster, monkeypatch):
    cfg = load_config(CONF / "interact_nav.yaml", TINY + ["+collector=ray", "train.frames=128",
                                                         "train.eval_every=0", f"run_dir={tmp_path}"])
    make, probed = Trainer.make_collector, []

    def make_and_probe(trainer, total_frames):
        """The run's own collector (of the start and of the resume), checked before its first batch:
        new weights reach every worker (through Ray's object store), and nothing of this run listens
        on a non-loopback interface (issue 27: TorchRL's default weight sync opened a TCPStore on every
        interface). The run's weights are put back before it collects."""
        collector = make(trainer, total_frames)
        assert isinstance(collector, ImapRayCollector) and collector.stats()["workers_alive"] == 2
        policy = trainer.actor.collect_policy
        before = {k: v.clone() for k, v in policy.state_dict().items()}
        with torch.no_grad():
            for p in policy.parameters():
                p.add_(0.5)
        collector.update_policy_weights_()
        want = policy.state_dict()
        for remote in collector.remote_collectors:
            got = ray.get(remote.state_dict.remote())["policy_state_dict"]
            for k, v in want.items():
                torch.testing.assert_close(got[k], v, msg=k)
        policy.load_state_dict(before)
        collector.update_policy_weights_()
        assert _non_loopback_listeners() == []
        probed.append(total_frames)
        return collector

    monkeypatch.setattr(Trainer, "make_collector", make_and_probe)
    run = train(cfg, progress=False)
    ckpt = torch.load(run.latest, weights_only=False)
    assert ckpt["frames"] == 128 and ckpt["config"]["collector"]["backend"] == "ray"
    cfg2 = resume_config(run.root, ["train.frames=192"], schema=CONF / "base.yaml")
    assert cfg2.collector.backend == "ray"
    train(cfg2, resume=run.root, progress=False)
    assert torch.load(run.latest, weights_only=False)["frames"] == 192
    with open(run.metrics) as f:
        reader = csv.DictReader(f)
        rows = list(reader)
        assert reader.fieldnames == METRIC_FIELDS  # the columns of a local run
    assert [int(r["frames"]) for r in rows] == [64, 128, 192]
    for r in rows:
        for k in ("collect_fps", "loss_objective", "loss_critic", "kl_approx", "entropy"):
            assert np.isfinite(float(r[k])), (k, r[k])
    assert rows[-1]["eval_return"] != ""  # evaluated at the end, in this (the learner's) process
    assert probed == [128, 64]  # the start's collector and the resume's, each probed
    assert ray.is_initialized()  # the cluster of the fixture is left running


def test_ray_evaluation_gives_the_in_process_arrays(tmp_path, cluster):
    common = ["coverage", "--policies", "random", "frontier", "--scenes", "tiny_kitchen", "--episodes", "2",
              "--steps", "20", "--no-progress"]
    eval_main(common + ["--out", str(tmp_path / "here")])
    eval_main(common + ["--ray", "--workers", "2", "--out", str(tmp_path / "ray")])
    here, there = np.load(tmp_path / "here" / "arrays.npz"), np.load(tmp_path / "ray" / "arrays.npz")
    assert sorted(here.files) == sorted(there.files) and len(here.files) == 4
    for k in here.files:
        np.testing.assert_array_equal(here[k], there[k])
    a, b = (json.loads((tmp_path / d / "summary.json").read_text()) for d in ("here", "ray"))
    assert a["policies"] == b["policies"]


def test_a_node_without_vulkan_fails_with_the_lavapipe_message(tmp_path):
    """The env workers of a private cluster inherit this environment: no Vulkan driver for them."""
    env = {**os.environ, "VK_ICD_FILENAMES": "/nonexistent.json", "VK_DRIVER_FILES": "/nonexistent.json"}
    out = subprocess.run([sys.executable, "-m", "imap.cli.train", str(CONF / "nav.yaml"), *TINY, "+collector=ray",
                          "train.frames=64", f"run_dir={tmp_path}", "--no-progress"],
                         cwd=ROOT, capture_output=True, text=True, env=env, timeout=300)  # not a hang
    assert out.returncode != 0
    last = out.stderr.strip().splitlines()[-1]
    assert last.startswith("imap-train: a Ray env worker on node 127.0.0.1: SAPIEN found no Vulkan"), last
    assert "lavapipe" in last and "24.3" in last and "bootstrap.sh" in last


def _faulted(args: list[str], fault: str, once: Path | None) -> subprocess.CompletedProcess:
    env = {**os.environ, "IMAP_FAULT": fault}
    env.pop("IMAP_FAULT_ONCE", None)
    if once is not None:
        env["IMAP_FAULT_ONCE"] = str(once)
    return subprocess.run([sys.executable, *args], cwd=ROOT, capture_output=True, text=True, env=env, timeout=300)


def test_a_dead_ray_evaluation_worker_reruns_its_job_and_keeps_the_finished_ones(tmp_path):
    """A Ray task whose worker process dies is run again, once (issue 27: a 44-line dump, every finished
    job discarded); dying twice is one line."""
    common = ["-m", "imap.cli.eval", "coverage", "--policies", "random", "frontier", "--scenes", "tiny_kitchen",
              "--episodes", "1", "--steps", "5", "--no-progress", "--ray", "--workers", "2"]
    out = _faulted([*common, "--out", str(tmp_path / "a")], "eval.step:exit", tmp_path / "once")
    assert out.returncode == 0, out.stderr[-2000:]
    assert "a Ray evaluation worker died (WorkerCrashedError); running again" in out.stderr
    assert (tmp_path / "a" / "summary.json").is_file()
    out = _faulted([*common, "--out", str(tmp_path / "b")], "eval.step:exit", None)
    last = out.stderr.strip().splitlines()[-1]
    assert out.returncode == 1 and "died twice" in last and last.startswith("imap-eval: "), out.stderr[-2000:]
    assert "Traceback" not in out.stderr and not (tmp_path / "b").exists()


def test_a_killed_ray_env_worker_is_one_line_with_the_cause(tmp_path):
    """A Ray env worker killed mid-collection: one line naming it (issue 27: a 20-line traceback)."""
    out = _faulted(["-m", "imap.cli.train", str(CONF / "nav.yaml"), *TINY, "+collector=ray", "train.frames=256",
                    "train.eval_every=0", f"run_dir={tmp_path}", "--no-progress"], "env.step@40:SIGKILL",
                   tmp_path / "once")
    last = out.stderr.strip().splitlines()[-1]
    assert out.returncode == 1 and last.startswith("imap-train: a collector worker died at"), out.stderr[-3000:]
    assert "Traceback" not in out.stderr


def test_ray_collects_for_the_recurrent_policy(tmp_path, cluster):
    """model.memory=gru through Ray actors: the env workers carry the GRU state (the primer comes with
    the factories) and the learner trains on their sequences."""
    cfg = load_config(CONF / "interact_nav.yaml", TINY + ["+collector=ray", "+model=gru", "train.sequence=16",
                                                         "train.frames=64", "train.eval_every=0",
                                                         f"run_dir={tmp_path}"])
    run = train(cfg, progress=False)
    ckpt = torch.load(run.latest, weights_only=False)
    assert ckpt["frames"] == 64 and ckpt["config"]["model"]["memory"] == "gru"
    assert any("gru" in k for k in ckpt["modules"]["trunk"])
