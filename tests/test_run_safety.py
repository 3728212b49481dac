"""Runs that cannot be silently wrong (issue 15): every bad input ends in a one-line error before any
work, every fault (kill -9, Ctrl-C, a corrupt checkpoint, a full disk, a read-only directory, a second
process) ends in correct behaviour with nothing lost or duplicated. Each test names the item of the
issue it covers; docs/run_safety.md has the table of what is guaranteed after which fault."""

from __future__ import annotations

import csv
import json
import math
import os
import shlex
import shutil
import signal
import subprocess
import sys
import time
import warnings
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import pytest
import torch

from imap.cli.eval import main as eval_main
from imap.cli.train import main as train_main
from imap.config import ConfigError, load_config, validate
from imap.rl.checkpoint import (CheckpointError, load_checkpoint, load_policy, previous_path, save_checkpoint,
                                shipped_checkpoints)
from imap.rl.trainer import RunPaths, Trainer, TrainingInterrupted, train

ROOT = Path(__file__).resolve().parents[1]
CONF = ROOT / "conf"
NAV = str(CONF / "nav.yaml")
# one env in-process, 16-frame batches, the final evaluation on one tiny episode
TINY = ["env.scenes=tiny_kitchen", "env.num_envs=1", "env.num_workers=1", "train.steps_per_env=16",
        "train.minibatch=16", "train.epochs=1", "env.max_steps=20", "train.eval_every=0", "train.eval_episodes=1",
        "train.eval_scenes=tiny_kitchen"]


# --------------------------------------------------------------------------- helpers
def _rows(root: Path) -> list[dict]:
    with open(root / "metrics.csv", newline="") as f:
        return list(csv.DictReader(f))


def _frames(root: Path) -> list[int]:
    return [int(r["frames"]) for r in _rows(root)]


def _tb(root: Path, tag: str) -> list[tuple[int, float]]:
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    from imap.rl.trackers import tag as grouped

    ea = EventAccumulator(str(root / "tb"), size_guidance={"scalars": 0})
    ea.Reload()
    tag = grouped(tag)  # train/..., eval/..., perf/...
    return [(e.step, e.value) for e in ea.Scalars(tag)] if tag in ea.Tags()["scalars"] else []


def _csv_and_tb_agree(root: Path) -> None:
    """metrics.csv holds each batch once, in order, and TensorBoard holds exactly the same points."""
    rows = _rows(root)
    frames = [int(r["frames"]) for r in rows]
    assert frames == sorted(set(frames)), f"duplicated or out-of-order rows: {frames}"
    for tag in ("loss_critic", "time_s", "lr"):
        want = [(int(r["frames"]), float(r[tag])) for r in rows if r[tag] not in ("", "nan")]
        got = _tb(root, tag)
        assert [s for s, _ in got] == [s for s, _ in want], (tag, got, want)
        np.testing.assert_allclose([v for _, v in got], [v for _, v in want], rtol=1e-6)


def _copy(run: Path, tmp_path: Path) -> Path:
    dst = tmp_path / run.name
    shutil.copytree(run, dst)
    return dst


def _fail(fn, *args) -> str:
    """The message of the SystemExit that ``fn(*args)`` must end in; it must be one line."""
    with pytest.raises(SystemExit) as exc:
        fn(*args)
    msg = str(exc.value.code)
    assert "\n" not in msg and "Traceback" not in msg, msg
    return msg


@contextmanager
def _read_only(path: Path):
    """``path`` made unwritable for real: chmod, and for root (who ignores modes) the immutable flag."""
    os.chmod(path, 0o555)
    immutable = False
    try:
        (path / ".probe").touch()
    except OSError:
        pass
    else:
        (path / ".probe").unlink()
        immutable = subprocess.run(["chattr", "+i", str(path)], capture_output=True).returncode == 0
        if not immutable:
            os.chmod(path, 0o755)
            pytest.skip("cannot make a read-only directory here (root without chattr)")
    try:
        yield path
    finally:
        if immutable:
            subprocess.run(["chattr", "-i", str(path)], check=True)
        os.chmod(path, 0o755)


@pytest.fixture(scope="module")
def run64(tmp_path_factory) -> Path:
    """One tiny real training run (4 batches of 16 frames, lr annealed), shared by the tests that
    copy it and damage the copy."""
    tmp = tmp_path_factory.mktemp("run64")
    cfg = load_config(NAV, TINY + ["train.frames=64", "train.anneal_lr=true", f"run_dir={tmp}"])
    return train(cfg, progress=False).root


# --------------------------------------------------------------------------- 1 and 5: bad configs
@pytest.mark.parametrize("overrides, match", [
    (["train.steps_per_env=64", "train.minibatch=128"], "train.minibatch (128) must be at most"),  # 1
    (["train.epochs=0"], "train.epochs must be a positive integer"),  # 1
    (["train.checkpoint_every=0"], "train.checkpoint_every must be a positive integer"),
    (["train.steps_per_env=0"], "train.steps_per_env must be a positive integer"),
    (["train.minibatch=0"], "train.minibatch must be a positive integer"),
    (["rollout.steps=-1"], "rollout.steps must be a positive integer"),
    (["train.gamma=5"], "train.gamma must be in [0, 1]"),
    (["train.clip=-1"], "train.clip must be a positive number"),
    (["train.frames=0"], "train.frames must be a positive integer"),
    (["train.frames=-5"], "train.frames must be a positive integer"),
    (["name=../../x"], "name must be a plain name"),
    (["device=banana"], "device must be one of cpu, cuda, auto or cuda:N"),
    (["env.num_envs=3", "env.num_workers=2"], "env.num_envs (3) must be a multiple of env.num_workers (2)"),
    (["reward.alpha=nan"], "reward.alpha must be a finite number"),  # Hydra's grammar: nan, inf (YAML's .nan is a string)
    (["resume="], "override 'resume=' has no value"),  # 4
    (["train.eval_scenes=nowhere"], "config section train.eval_scenes: unknown scene 'nowhere'"),
    (["env.reach=-1.0"], "config section env: reach must be"),
])
def test_bad_config_is_one_line_before_any_directory(overrides, match, tmp_path):
    runs = tmp_path / "runs"
    msg = _fail(train_main, [NAV, *TINY, "train.frames=16", *overrides, f"run_dir={runs}", "--no-progress"])
    assert match in msg and msg.startswith("imap-train: ")
    assert not runs.exists(), "a failed start left a directory behind"


def test_rollout_mode_checks_its_numbers_first(tmp_path):
    msg = _fail(train_main, [NAV, "--rollout", "rollout.image_every=0", f"run_dir={tmp_path / 'r'}"])
    assert "rollout.image_every must be a positive integer" in msg and not (tmp_path / "r").exists()


def test_an_empty_yaml_does_not_train_base(tmp_path):
    (tmp_path / "empty.yaml").write_text("")
    assert "is empty" in _fail(train_main, [str(tmp_path / "empty.yaml")])


def test_a_defaults_cycle_is_named_not_a_recursion_error(tmp_path):
    (tmp_path / "selfref.yaml").write_text("defaults:\n  - selfref\n  - _self_\n")
    msg = _fail(train_main, [str(tmp_path / "selfref.yaml")])
    assert "its defaults list includes itself" in msg and "recursion" not in msg


def test_validation_is_independent_of_how_the_config_was_composed():
    from omegaconf import OmegaConf

    cfg = OmegaConf.to_container(load_config(NAV, TINY))
    validate(cfg)  # a plain dict, as another loader (Hydra) would hand over
    cfg["train"]["minibatch"] = 17
    with pytest.raises(ConfigError, match="train.minibatch"):
        validate(cfg)
    with pytest.raises(ConfigError, match="train.gamma"):
        validate(OmegaConf.create({"train": {"gamma": 1.5}}))


def test_a_start_that_fails_leaves_no_run_directory(tmp_path, monkeypatch):
    from imap.sim.render import RenderDeviceError

    def no_device(self, total):
        raise RenderDeviceError("no Vulkan device")

    monkeypatch.setattr(Trainer, "make_collector", no_device)
    cfg = load_config(NAV, TINY + ["train.frames=32", f"run_dir={tmp_path}"])
    with pytest.raises(RenderDeviceError):
        train(cfg, progress=False)
    assert list(tmp_path.iterdir()) == []


def test_a_read_only_run_dir_is_one_line(tmp_path):
    with _read_only(tmp_path):
        msg = _fail(train_main, [NAV, *TINY, f"run_dir={tmp_path}/runs", "--no-progress"])
    assert "cannot create run directory" in msg


def test_a_multirun_run_dir_that_is_a_file_is_one_line_before_any_sweep(tmp_path):
    afile = tmp_path / "afile"
    afile.write_text("x")
    msg = _fail(train_main, [NAV, "-m", *TINY, f"run_dir={afile}", "--no-progress"])
    assert "is a file, not a directory" in msg
    assert afile.read_text() == "x" and sorted(p.name for p in tmp_path.iterdir()) == ["afile"]


# --------------------------------------------------------------------------- 1, 3, 5: a real run
def test_training_trains_and_anneals_the_learning_rate(run64):
    rows = _rows(run64)
    assert _frames(run64) == [16, 32, 48, 64]
    for r in rows:  # item 1: every batch ran minibatch updates
        assert math.isfinite(float(r["loss_critic"])) and math.isfinite(float(r["kl_approx"])), r
    # anneal_lr: linear from train.lr to 0 over train.frames, by the frames done before each update
    np.testing.assert_allclose([float(r["lr"]) for r in rows], [1e-4 * (1 - f / 64) for f in (0, 16, 32, 48)])
    ckpt = load_checkpoint(run64 / "checkpoints" / "latest.pt")
    fresh = Trainer(load_config(NAV, TINY), RunPaths(run64)).modules.state_dict()
    assert any(not torch.equal(fresh["trunk"][k], ckpt["modules"]["trunk"][k]) for k in fresh["trunk"])
    assert ckpt["row"]["frames"] == 64 and ckpt["time_s"] == pytest.approx(float(rows[-1]["time_s"]), abs=0.01)
    assert load_checkpoint(previous_path(run64 / "checkpoints" / "latest.pt"))["frames"] == 48
    _csv_and_tb_agree(run64)


# --------------------------------------------------------------------------- 2, 3, 7: kill -9, a second process, Ctrl-C
@pytest.mark.slow
def test_kill_9_second_process_and_ctrl_c_lose_and_duplicate_nothing(tmp_path):
    # 160 frames, killed before 96: the resumed run always has batches left when its Ctrl-C comes
    # (a signal after the last batch would test the shutdown, not the interrupt)
    args = [sys.executable, "-m", "imap.cli.train", NAV, *TINY, "train.frames=160", "train.anneal_lr=true",
            f"run_dir={tmp_path}", "--no-progress"]
    env = {**os.environ, "PYTHONPATH": str(ROOT)}

    def wait_for(proc, frames: int) -> Path:
        deadline = time.time() + 240
        while time.time() < deadline:
            assert proc.poll() is None, proc.stderr.read()
            runs = list(tmp_path.glob("nav__*/checkpoints/latest.pt"))
            if runs:
                try:
                    if load_checkpoint(runs[0])["frames"] >= frames:
                        return runs[0].parents[1]
                except (CheckpointError, FileNotFoundError):
                    pass
            time.sleep(0.3)
        raise AssertionError(f"no checkpoint of {frames} frames in 240 s")

    first = subprocess.Popen(args, cwd=ROOT, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        run = wait_for(first, 32)
        # frozen, not yet killed: it keeps its lock and PID while the check below runs, and it cannot
        # train on past 96 frames on a slow machine meanwhile (CI once saw 112)
        os.kill(first.pid, signal.SIGSTOP)
        # 2: a second imap-train on the same directory is refused with the first one's PID
        msg = _fail(train_main, [NAV, f"resume={run}", "--no-progress"])
        assert f"is in use by another imap-train (pid {first.pid})" in msg
        os.kill(first.pid, signal.SIGKILL)
        first.wait()
    finally:
        if first.poll() is None:
            first.kill()
    killed_at = load_checkpoint(run / "checkpoints" / "latest.pt")["frames"]
    assert killed_at < 96

    # 7: the resumed run (more epochs: the signal most likely lands in an update) gets Ctrl-C
    second = subprocess.Popen([sys.executable, "-m", "imap.cli.train", NAV, f"resume={run}", "train.epochs=20",
                               "--no-progress"], cwd=ROOT, env=env, stdout=subprocess.DEVNULL,
                              stderr=subprocess.PIPE, text=True)
    try:
        wait_for(second, killed_at + 16)
        time.sleep(0.5)
        second.send_signal(signal.SIGINT)
        _, err = second.communicate(timeout=120)
    finally:
        if second.poll() is None:
            second.kill()
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert second.returncode == 130, err
    assert len(lines) == 1 and "Traceback" not in err, err
    assert "Resume with: imap-train" in lines[0] and f"resume={run}" in lines[0], lines[0]

    # the printed command resumes; the run ends with every batch once in metrics.csv and TensorBoard
    cmd = shlex.split(lines[0].split("Resume with: ", 1)[1])
    assert cmd[0] == "imap-train"
    train_main(cmd[1:] + ["train.epochs=1", "--no-progress"])
    assert _frames(run) == list(range(16, 161, 16))
    _csv_and_tb_agree(run)
    times = [float(r["time_s"]) for r in _rows(run)]
    assert times == sorted(times), f"time_s restarted on resume: {times}"  # 3
    resumes = [json.loads(ln) for ln in (run / "resumes.jsonl").read_text().splitlines()]
    assert [r["changed"] for r in resumes] == [{"train.epochs": [1, 20]}, {"train.epochs": [20, 1]}]
    assert load_config(run / "config.yaml").train.epochs == 1


def test_ctrl_c_before_the_first_checkpoint_removes_the_run(tmp_path, monkeypatch):
    def interrupted(self, total):
        os.kill(os.getpid(), signal.SIGINT)  # as Ctrl-C while the envs are being built
        time.sleep(5)
        raise AssertionError("SIGINT did not interrupt")

    monkeypatch.setattr(Trainer, "make_collector", interrupted)
    cfg = load_config(NAV, TINY + [f"run_dir={tmp_path}"])
    with pytest.raises(TrainingInterrupted) as exc:
        train(cfg, progress=False)
    assert exc.value.removed and exc.value.checkpoint_frames is None and list(tmp_path.iterdir()) == []


# --------------------------------------------------------------------------- 3 and 4: lossless, idempotent resume
def test_a_row_lost_between_checkpoint_and_csv_is_restored(run64, tmp_path):
    from torch.utils.tensorboard import SummaryWriter

    run = _copy(run64, tmp_path)
    original = (run / "metrics.csv").read_text()
    lines = original.splitlines(keepends=True)
    # the state kills leave: latest.pt at 64 frames written but not its CSV row; a row and a
    # TensorBoard point of a later batch (checkpoint_every > 1) and a line cut short, to be dropped
    later = lines[-1].replace("64,4,", "80,5,", 1)
    (run / "metrics.csv").write_text("".join(lines[:-1]) + later + later[:40])
    with SummaryWriter(str(run / "tb")) as w:
        w.add_scalar("train/loss_critic", 123.0, 80)
    assert (80, 123.0) in _tb(run, "loss_critic")
    time.sleep(1.1)  # TensorBoard orders event files by their creation second
    train_main([NAV, f"resume={run}", "--no-progress"])
    assert (run / "metrics.csv").read_text() == original
    _csv_and_tb_agree(run)


@pytest.mark.parametrize("keep", [1, 3])
def test_a_last_row_cut_inside_its_last_field_is_dropped_and_restored_from_the_checkpoint(run64, tmp_path, keep):
    """A kill inside the last row's last field leaves a line with every field (the last one short):
    it is dropped, the checkpoint's own row restored whole, and export reads complete rows (issue 27)."""
    run = _copy(run64, tmp_path)
    original = (run / "metrics.csv").read_text()
    (run / "metrics.csv").write_text(original[:-keep])  # the newline and `keep - 1` characters gone
    from imap.rl.export import export_policy

    export_policy(run, tmp_path / "p.pt")  # the cut row does not reach the policy file's meta
    train_main([NAV, f"resume={run}", "--no-progress"])
    assert (run / "metrics.csv").read_text() == original
    _csv_and_tb_agree(run)


def test_resume_is_idempotent(run64, tmp_path):
    run = _copy(run64, tmp_path)
    before = (run / "metrics.csv").read_bytes()
    for _ in range(2):
        train_main([NAV, f"resume={run}", "--no-progress"])
    assert (run / "metrics.csv").read_bytes() == before
    _csv_and_tb_agree(run)
    assert [json.loads(ln)["changed"] for ln in (run / "resumes.jsonl").read_text().splitlines()] == [{}, {}]


def test_resume_restores_every_rng_state(run64):
    import random

    ckpt = load_checkpoint(run64 / "checkpoints" / "latest.pt")
    np.random.seed(123), random.seed(123), torch.manual_seed(123)
    Trainer(load_config(run64 / "config.yaml"), RunPaths(run64)).load(ckpt)
    assert np.array_equal(np.random.get_state()[1], ckpt["rng"]["numpy"]["key"].numpy().astype(np.uint32))
    assert np.random.get_state()[2] == ckpt["rng"]["numpy"]["pos"]
    assert random.getstate() == ckpt["rng"]["python"] and torch.equal(torch.get_rng_state(), ckpt["rng"]["torch"])


def test_a_checkpoint_of_the_old_format_still_resumes(run64, tmp_path):
    """Run directories written before this change (numpy RNG as an array, no row) keep resuming."""
    run = _copy(run64, tmp_path)
    ckpt = load_checkpoint(run / "checkpoints" / "latest.pt")
    np.random.seed(7)
    old = {k: ckpt[k] for k in ("modules", "optim", "frames", "batches", "best_eval", "config", "last")}
    old.update(torch_rng=torch.get_rng_state(), numpy_rng=np.random.get_state())
    torch.save(old, run / "checkpoints" / "latest.pt")
    with pytest.raises(Exception):
        torch.load(run / "checkpoints" / "latest.pt", weights_only=True)  # what plain weights_only says
    np.random.seed(0)
    train_main([NAV, f"resume={run}", "--no-progress"])
    assert np.array_equal(np.random.get_state()[1], old["numpy_rng"][1])
    _csv_and_tb_agree(run)


def test_resume_without_config_yaml_uses_the_checkpoints_config(run64, tmp_path, capsys):
    run = _copy(run64, tmp_path)
    saved = load_config(run / "config.yaml")
    (run / "config.yaml").unlink()
    train_main([NAV, f"resume={run}", "--no-progress"])
    assert "config.yaml is missing; using the config saved in" in capsys.readouterr().err
    assert load_config(run / "config.yaml") == saved


@pytest.mark.parametrize("text, why", [("", "is empty or not a mapping"), ("env: {scenes: [tiny\n  oops: ", "cannot be read"),
                                       ("- just\n- a list\n", "is empty or not a mapping")])
def test_resume_with_a_cut_or_broken_config_yaml_uses_the_checkpoints_config(run64, tmp_path, capsys, text, why):
    """A config.yaml that is cut, empty or not a mapping: one warning line and the checkpoint's copy (issue 27)."""
    run = _copy(run64, tmp_path)
    saved = load_config(run / "config.yaml")
    (run / "config.yaml").write_text(text)
    train_main([NAV, f"resume={run}", "--no-progress"])
    err = capsys.readouterr().err
    assert f"config.yaml {why}" in err and "using the config saved in" in err and "Traceback" not in err
    assert load_config(run / "config.yaml") == saved


def test_resume_with_a_different_network_is_refused_and_changes_nothing(run64, tmp_path):
    run = _copy(run64, tmp_path)
    before = {p: p.read_bytes() for p in (run / "metrics.csv", run / "config.yaml")}
    msg = _fail(train_main, [NAV, f"resume={run}", "model.hidden=256", "--no-progress"])
    assert "different network: model.hidden=256 (the checkpoint has 512)" in msg
    assert all(p.read_bytes() == b for p, b in before.items()) and not (run / "resumes.jsonl").exists()


def test_resume_of_a_directory_without_a_run_is_clear(tmp_path):
    assert "cannot resume: no checkpoint" in _fail(train_main, [NAV, f"resume={tmp_path}/nope"])
    (tmp_path / "empty").mkdir()
    assert "cannot resume: no checkpoint" in _fail(train_main, [NAV, f"resume={tmp_path}/empty"])


# --------------------------------------------------------------------------- 6: checkpoints
def test_a_corrupt_latest_falls_back_to_the_previous_one(run64, tmp_path, capsys):
    run = _copy(run64, tmp_path)
    latest = run / "checkpoints" / "latest.pt"
    latest.write_bytes(latest.read_bytes()[: latest.stat().st_size // 3])  # truncated
    train_main([NAV, f"resume={run}", "train.frames=48", "--no-progress"])
    err = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
    assert len(err) == 1 and "latest.pt is not a readable PyTorch checkpoint" in err[0], err
    assert "resuming from latest.prev.pt (48 frames) instead" in err[0]
    assert _frames(run) == [16, 32, 48]
    _csv_and_tb_agree(run)
    # both unreadable: one line naming both
    for p in (latest, previous_path(latest)):
        p.write_bytes(b"\0" * 100)
    msg = _fail(train_main, [NAV, f"resume={run}", "--no-progress"])
    assert "latest.pt is not a readable" in msg and "latest.prev.pt is not a readable" in msg


def test_a_full_disk_is_one_line_and_keeps_the_checkpoint(run64, tmp_path):
    run = _copy(run64, tmp_path)
    latest = run / "checkpoints" / "latest.pt"
    before = latest.read_bytes()
    os.symlink("/dev/full", latest.with_name("latest.pt.tmp"))  # every write to it: ENOSPC
    msg = _fail(train_main, [NAV, f"resume={run}", "train.frames=80", "--no-progress"])
    assert f"cannot write checkpoint {latest}: no space left on device" in msg and "latest.pt is unchanged" in msg
    assert latest.read_bytes() == before and _frames(run) == [16, 32, 48, 64]  # no row without its checkpoint
    _csv_and_tb_agree(run)


def test_a_read_only_checkpoint_directory_is_one_line(tmp_path):
    d = tmp_path / "ckpts"
    d.mkdir()
    with _read_only(d), pytest.raises(CheckpointError, match=r"cannot write checkpoint .*latest.pt: .*(permission|"
                                                            r"not permitted|read-only)") as exc:
        save_checkpoint({"x": torch.zeros(2)}, d / "latest.pt")
    assert "\n" not in str(exc.value)


def test_weights_only_never_runs_code_from_a_file(tmp_path):
    marker = tmp_path / "ran"

    class Evil:
        def __reduce__(self):
            return (os.system, (f"touch {marker}",))

    torch.save({"modules": Evil(), "config": {}}, tmp_path / "evil.pt")
    with pytest.raises(CheckpointError, match="holds Python objects.*weights_only=True"):
        load_checkpoint(tmp_path / "evil.pt")
    assert not marker.exists()


@pytest.mark.parametrize("name", sorted(shipped_checkpoints()))
def test_shipped_checkpoints_load_with_weights_only(name):
    torch.load(shipped_checkpoints()[name], weights_only=True)  # no conversion needed: tensors and plain data
    modules, cfg = load_policy(name)
    assert cfg.name and sum(p.numel() for p in modules.parameters()) > 1e6


def test_load_policy_takes_a_run_directory_a_file_or_a_name(run64):
    from tensordict import TensorDict

    from imap.models.policy import LOGITS

    from imap.rl.trainer import _obs_shape

    a, _ = load_policy(run64)  # its latest.pt (best.pt is selected on the eval scenes)
    b, cfg = load_policy(run64 / "checkpoints" / "latest.pt")
    channels = _obs_shape(cfg)[0]
    td = TensorDict({"rgb": torch.randint(0, 256, (2, 3, 80, 80), dtype=torch.uint8),
                     "affordance": torch.randint(0, 2, (2, channels - 3, 80, 80), dtype=torch.uint8)}, [2])
    la = a.actor_head(a.trunk(td.clone())).get(LOGITS)
    assert torch.equal(la, b.actor_head(b.trunk(td.clone())).get(LOGITS)) and cfg.name == "nav"


def test_every_loader_gives_one_line_for_a_corrupt_file(tmp_path):
    from imap.eval.policies import resolve_policy
    from imap.rl.export import export_policy
    from imap.rl.record import record_episode
    from imap.scanbot.learned_roi import load_global_policy

    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"PK\x03\x04 truncated zip")
    for load in (resolve_policy, load_policy, lambda p: export_policy(p, tmp_path / "out.pt"),
                 lambda p: record_episode(p, "tiny_kitchen", tmp_path / "rec"), load_global_policy):
        with pytest.raises(CheckpointError, match="bad.pt is not a readable PyTorch checkpoint") as exc:
            load(str(bad))
        assert "\n" not in str(exc.value)


# --------------------------------------------------------------------------- 8: env and gym
@pytest.fixture(scope="module")
def gym_env():
    import gymnasium

    import imap.envs.gym  # noqa: F401

    env = gymnasium.make("imap/Kitchen-v0", config={"scenes": "tiny_kitchen", "max_steps": 2})
    yield env
    env.close()


def test_kitchen_env_refuses_a_finished_episode_a_closed_env_and_a_missing_action():
    from imap.envs import KitchenEnv

    env = KitchenEnv({"scenes": "tiny_kitchen", "max_steps": 2}, num_envs=1)
    td = env.reset()
    with pytest.raises(KeyError, match="no 'action' entry"):
        env.step(td)
    for _ in range(2):
        td["action"] = torch.tensor([0])
        td = env.step(td)["next"]
    assert td["done"].all()
    visited = td["visited_cells"].clone()
    td["action"] = torch.tensor([0])
    with pytest.raises(RuntimeError, match=r"episode of env \[0\] ended .*reset it"):
        env.step(td)
    assert env.rollout(5, break_when_any_done=False).shape[-1] == 5  # TorchRL resets by index: fine
    td = env.reset()
    assert td["visited_cells"].item() <= visited.item()
    env.close()
    for call in (lambda: env.step(td), env.reset):
        with pytest.raises(RuntimeError, match="KitchenEnv is closed"):
            call()


@pytest.mark.parametrize("bad", [1.7, "1", True, np.float32(1.0), np.array([1, 2]), None])
def test_gym_rejects_non_integer_actions(gym_env, bad):
    gym_env.reset(seed=0)
    with pytest.raises(TypeError, match=r"action must be an integer in 0\.\.6"):
        gym_env.step(bad)
    with pytest.raises(ValueError, match="action must be an integer"):
        gym_env.step(9)


def test_gym_takes_integer_actions_and_refuses_a_finished_or_closed_env(gym_env):
    import gymnasium

    import imap.envs.gym  # noqa: F401

    gym_env.reset(seed=0)
    gym_env.step(np.int64(1))
    *_, truncated, _ = gym_env.step(np.array(1))
    assert truncated
    with pytest.raises(RuntimeError, match="ended .*reset it"):
        gym_env.step(0)
    gym_env.reset(seed=1)
    gym_env.step(0)  # a reset makes it usable again
    other = gymnasium.make("imap/Kitchen-v0", config={"scenes": "tiny_kitchen"})
    other.reset(seed=0)
    other.close()
    with pytest.raises(RuntimeError, match="closed"):
        other.step(0)


@pytest.mark.parametrize("kwargs, error, match", [
    ({"config": "tiny_kitchen"}, TypeError, "config must be a mapping of env options"),
    ({"render_mode": "human"}, ValueError, "render_mode must be None or one of \\['rgb_array'\\]"),
    ({"num_envs": 4}, ValueError, "one unbatched env: num_envs=4 is not an option; use gymnasium.make_vec"),
    ({"alpha": float("nan")}, ValueError, "alpha must be a finite number"),
])
def test_gym_constructor_errors_are_clear(kwargs, error, match):
    import gymnasium

    import imap.envs.gym  # noqa: F401

    with pytest.raises(error, match=match):
        gymnasium.make("imap/Kitchen-v0", **kwargs)


def test_gym_checker_finds_the_declared_dtypes(gym_env):
    from gymnasium.utils.env_checker import check_env

    space = gym_env.unwrapped.observation_space
    assert space["rgb"].dtype == np.uint8 and space["affordance"].dtype == np.uint8
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(gym_env.unwrapped, skip_render_check=True)
    assert not [w for w in caught if "dtype" in str(w.message)], [str(w.message) for w in caught]


# --------------------------------------------------------------------------- 9: imap-eval
EVAL = ["--scenes", "tiny_kitchen", "--episodes", "1", "--steps", "5", "--no-progress", "--no-record"]


def test_eval_checks_categories_before_running(tmp_path):
    out = tmp_path / "vox"
    msg = _fail(eval_main, ["voxels", "--policies", "random", "--categories", "Apple", "Unicorn", "--out", str(out),
                            *EVAL])
    assert "unknown --categories Unicorn: the objects in tiny_kitchen are of categories Apple, Bowl" in msg
    assert not out.exists()  # rejected before anything ran or was written
    msg = _fail(eval_main, ["coverage", "--policies", "random", "--categories", "Apple", "--out", str(out), *EVAL])
    assert "--categories works with the voxels protocol only" in msg


def test_eval_refuses_a_used_out_unless_overwrite(tmp_path):
    out = tmp_path / "cov"
    eval_main(["coverage", "--policies", "random", "--out", str(out), *EVAL])
    stale = out / "recordings" / "random" / "stale.rrd"
    stale.parent.mkdir(parents=True)
    stale.write_bytes(b"old")
    assert "is not empty" in _fail(eval_main, ["coverage", "--policies", "random", "--out", str(out), *EVAL])
    eval_main(["coverage", "--policies", "random", "--out", str(out), "--overwrite", *EVAL])
    assert not stale.exists() and (out / "summary.json").is_file()
    foreign = tmp_path / "mine"
    foreign.mkdir()
    (foreign / "thesis.tex").write_text("keep me")
    msg = _fail(eval_main, ["coverage", "--policies", "random", "--out", str(foreign), "--overwrite", *EVAL])
    assert "holds no imap-eval output" in msg and (foreign / "thesis.tex").exists()


def test_eval_file_or_read_only_out_is_one_line(tmp_path):
    f = tmp_path / "a_file"
    f.write_text("x")
    assert "is a file, not a directory" in _fail(eval_main, ["coverage", "--policies", "random", "--out", str(f),
                                                             *EVAL])
    ro = tmp_path / "ro"
    ro.mkdir()
    with _read_only(ro):
        msg = _fail(eval_main, ["coverage", "--policies", "random", "--out", str(ro / "out"), *EVAL])
    assert "cannot write to --out" in msg


def test_replay_out_that_is_a_file_is_one_line_before_the_episode(tmp_path):
    """imap-replay checks --out before it records (it failed after the episode, in the sink; issue 27)."""
    from imap.cli.replay import main as replay_main

    f = tmp_path / "afile"
    f.write_text("keep me")
    for out, match in ((f, "is a file, not a directory"), (f / "sub", "afile is a file, not a directory")):
        with pytest.raises(SystemExit, match=match):
            replay_main(["--policy", "random", "--scene", "tiny_kitchen", "--steps", "5", "--out", str(out), "--check"])
    assert f.read_text() == "keep me"
