"""Faults at a chosen phase (issue 27, run safety round 2): a signal or a dead worker during start-up,
output preparation, env construction, a reset, stepping or writing ends in one line, the documented
exit code (130 after SIGINT, 143 after SIGTERM) and no partial or lost output.

The phase is chosen with ``IMAP_FAULT`` (imap/faults.py), so the tests do not race the command with
sleeps: the process sends itself the signal at the named point. docs/run_safety.md has the table."""

from __future__ import annotations

import hashlib
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from imap.cli.eval import main as eval_main
from imap.eval.protocols import INCOMPLETE_FILE

ROOT = Path(__file__).resolve().parents[1]
NAV = str(ROOT / "conf" / "nav.yaml")
EVAL = ["coverage", "--policies", "random", "--scenes", "tiny_kitchen", "--episodes", "1", "--steps", "5",
        "--no-progress", "--workers", "1"]


def _run(module: str, args: list[str], fault: str, once: Path | None = None, timeout: int = 240):
    env = dict(os.environ, IMAP_FAULT=fault, PYTHONWARNINGS="ignore::DeprecationWarning")
    env.pop("IMAP_FAULT_ONCE", None)
    if once is not None:
        env["IMAP_FAULT_ONCE"] = str(once)
    p = subprocess.run([sys.executable, "-m", module, *args], cwd=ROOT, env=env, capture_output=True, text=True,
                       timeout=timeout)
    return p.returncode, [line for line in p.stderr.splitlines() if line.strip()]


def _digest(root: Path) -> dict[str, str]:
    return {str(p.relative_to(root)): hashlib.md5(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file()}


def _no_leftovers(parent: Path) -> None:
    assert not [p.name for p in parent.iterdir() if "imap-eval" in p.name], list(parent.iterdir())


# --------------------------------------------------------------------------- a bare env stopped in a reset
_BARE_RESET = """
import signal, sys
signal.signal(signal.SIGTERM, lambda s, f: sys.exit(143))  # a script's own handler: SystemExit in the reset
from imap.envs.kitchen_env import KitchenEnv
env = KitchenEnv({"scenes": "tiny_kitchen"}, num_envs=1, seed=0)
env.reset()
print("the fault did not fire")
"""


def test_a_bare_env_stopped_through_sys_exit_inside_a_reset_exits_cleanly():
    """Issue 27: a KitchenEnv whose owner leaves through ``sys.exit`` while a reset is under way (the
    scene built, the episode not) must not crash in SAPIEN's teardown (an earlier probe: rc -11)."""
    env = dict(os.environ, IMAP_FAULT="env.reset:SIGTERM", PYTHONWARNINGS="ignore::DeprecationWarning")
    p = subprocess.run([sys.executable, "-c", _BARE_RESET], cwd=ROOT, env=env, capture_output=True, text=True,
                       timeout=240)
    assert p.returncode == 143, (p.returncode, p.stderr[-2000:])
    assert "did not fire" not in p.stdout and "Traceback" not in p.stderr


# --------------------------------------------------------------------------- imap-eval: a signal at each phase
@pytest.mark.parametrize("fault", [
    "cli.start:SIGTERM",  # the entry point, its imports done
    "eval.out:SIGINT",  # --out made, nothing run
    "eval.step:SIGTERM",  # stepping
])
def test_eval_signal_in_each_phase_is_one_line_and_leaves_no_partial_out(tmp_path, fault):
    out = tmp_path / "cov"
    rc, err = _run("imap.cli.eval", [*EVAL, "--out", str(out)], fault)
    signum = getattr(signal, fault.split(":")[1])
    assert rc == 128 + signum, (rc, err)
    assert len(err) == 1 and err[0].startswith(f"imap-eval: interrupted by {signal.Signals(signum).name}"), err
    assert not out.exists()  # a partial output would pass for a result
    _no_leftovers(tmp_path)


@pytest.mark.slow
def test_eval_overwrite_cut_off_restores_the_earlier_output(tmp_path):
    out = tmp_path / "cov"
    eval_main([*EVAL, "--out", str(out)])
    before = _digest(out)
    rc, err = _run("imap.cli.eval", [*EVAL, "--out", str(out), "--overwrite"], "eval.write:SIGTERM")
    assert rc == 143 and len(err) == 1 and "interrupted by SIGTERM" in err[0], (rc, err)
    assert "restored" in err[0] or str(out) in err[0], err
    assert _digest(out) == before  # the earlier results, byte for byte
    _no_leftovers(tmp_path)


def test_an_unfinished_output_is_refused_by_include(tmp_path):
    cut = tmp_path / "cut"
    cut.mkdir()
    (cut / "settings.json").write_text("{}")
    (cut / INCOMPLETE_FILE).write_text("")
    with pytest.raises(SystemExit) as exc:
        eval_main([*EVAL, "--out", str(tmp_path / "new"), "--include", str(cut)])
    msg = str(exc.value.code)
    assert "did not finish" in msg and "\n" not in msg, msg
    assert not (tmp_path / "new").exists()


# --------------------------------------------------------------------------- imap-eval: dead workers
@pytest.mark.slow
def test_a_dead_eval_worker_reruns_its_job_once_and_twice_is_one_line(tmp_path):
    """The process pool of imap-eval with jobs whose worker really dies (os._exit) — light jobs
    (tests/_pool_jobs.py), so no scene is built; the CLI maps WorkerDied to one line, exit 1."""
    import warnings

    from tqdm import tqdm

    from imap.process_pool import WorkerDied, run_in_pool
    from tests import _pool_jobs as pj

    jobs = [pj.Job(pj.Policy("a"), "s0"), pj.Job(pj.Policy("b"), "s1", die="once", flag=str(tmp_path / "f"))]
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        out = run_in_pool(jobs, 2, tqdm(total=2, disable=True), pj.run)
    assert [r["scene"] for r in out] == ["s0", "s1"]  # every job's result, in order
    assert any("an evaluation worker died; running again: b @ s1" in str(x.message) for x in w)
    jobs = [pj.Job(pj.Policy("a"), "s0"), pj.Job(pj.Policy("b"), "s1", die="always")]
    with pytest.raises(WorkerDied, match="an evaluation worker died twice") as exc:
        run_in_pool(jobs, 2, tqdm(total=2, disable=True), pj.run)
    assert "b @ s1" in str(exc.value) and "\n" not in str(exc.value)


# --------------------------------------------------------------------------- imap-train
TRAIN = [NAV, "env.scenes=tiny_kitchen", "env.num_envs=1", "env.num_workers=1", "train.steps_per_env=16",
         "train.minibatch=16", "train.epochs=1", "env.max_steps=20", "train.eval_every=0", "train.frames=64",
         "--no-progress"]


def test_train_signal_at_start_is_one_line(tmp_path):
    run = tmp_path / "run"
    rc, err = _run("imap.cli.train", [*TRAIN, f"run_dir={run}"], "cli.start:SIGTERM")
    assert rc == 143 and len(err) == 1 and err[0].startswith("imap-train: interrupted by SIGTERM"), (rc, err)
    assert not run.exists()


@pytest.mark.slow
def test_train_collector_worker_killed_is_one_line_with_the_cause(tmp_path):
    """A collector worker killed mid-collection (SIGKILL: the OOM killer) ends the run with one line that
    names the worker and how it ended (before: a traceback and a hang, or torchrl's unrelated
    "Cannot close a process while it is still running")."""
    run = tmp_path / "run"
    args = [NAV, "env.scenes=tiny_kitchen", "env.num_envs=2", "train.steps_per_env=16", "train.minibatch=16",
            "train.epochs=1", "env.max_steps=20", "train.eval_every=0", "train.frames=256", f"run_dir={run}",
            "--no-progress"]
    rc, err = _run("imap.cli.train", args, "env.step@40:SIGKILL", once=tmp_path / "once")
    assert rc != 0 and "Traceback" not in "\n".join(err), (rc, err)
    assert "SIGKILL" in err[-1] and err[-1].startswith("imap-train: "), err


# --------------------------------------------------------------------------- files imap reads, cut or of another kind
def _cuts(data: bytes) -> list[tuple[str, bytes]]:
    """The file empty, cut at a quarter, at half and one byte short."""
    n = len(data)
    return [("empty", b""), ("cut 1/4", data[: n // 4]), ("cut 1/2", data[: n // 2]), ("cut -1", data[:-1])]


@pytest.fixture(scope="module")
def made(tmp_path_factory) -> dict[str, Path]:
    """One real file of each kind: a training checkpoint, an exported policy, an eval shard, a config."""
    from imap.config import load_config
    from imap.rl.export import export_policy
    from imap.rl.trainer import train

    tmp = tmp_path_factory.mktemp("made")
    run = train(load_config(NAV, TRAIN[1:-1] + ["train.frames=16", f"run_dir={tmp}"]), progress=False)
    export_policy(str(run.latest), tmp / "exported.pt")
    eval_main([*EVAL, "--out", str(tmp / "cov")])
    return {"checkpoint": run.latest, "exported": tmp / "exported.pt", "shard": tmp / "cov" / "jobs.pkl.gz",
            "config": Path(NAV), "png": ROOT / "docs" / "images" / "gallery.png"}


def _one_line(fn) -> str:
    with pytest.raises((SystemExit, ValueError, OSError)) as exc:
        fn()
    msg = str(exc.value.code if isinstance(exc.value, SystemExit) else exc.value)
    assert msg and "\n" not in msg and "Traceback" not in msg, msg
    return msg


@pytest.mark.parametrize("kind", ["checkpoint", "exported"])
def test_a_cut_or_foreign_checkpoint_is_one_line_in_every_loader(made, tmp_path, kind):
    from imap.eval.policies import resolve_policy
    from imap.rl.checkpoint import CheckpointError, load_policy

    data = made[kind].read_bytes()
    for what, content in [*_cuts(data), ("a shard", made["shard"].read_bytes()), ("a png", made["png"].read_bytes())]:
        bad = tmp_path / "bad.pt"
        bad.write_bytes(content)
        for load in (load_policy, resolve_policy):
            with pytest.raises(CheckpointError) as exc:
                load(str(bad))
            assert "bad.pt" in str(exc.value) and "\n" not in str(exc.value), (what, exc.value)
        msg = _one_line(lambda: eval_main([*EVAL, "--policies", str(bad), "--out", str(tmp_path / "o")]))
        assert "bad.pt" in msg and not (tmp_path / "o").exists(), (what, msg)


def test_a_cut_or_foreign_shard_is_one_line_and_nothing_is_written(made, tmp_path):
    data = made["shard"].read_bytes()
    for what, content in [*_cuts(data), ("a checkpoint", made["checkpoint"].read_bytes())]:
        inc = tmp_path / f"inc_{what.replace(' ', '_').replace('/', '_')}"
        (inc).mkdir()
        for f in ("settings.json", "summary.json"):
            (inc / f).write_bytes((made["shard"].parent / f).read_bytes())
        (inc / "jobs.pkl.gz").write_bytes(content)
        before = _digest(inc)
        msg = _one_line(lambda: eval_main([*EVAL, "--include", str(inc), "--out", str(tmp_path / "o")]))
        assert "jobs.pkl.gz" in msg and "rerun" in msg, (what, msg)
        assert not (tmp_path / "o").exists() and _digest(inc) == before, what


def test_a_cut_or_foreign_config_is_one_line_before_any_run_directory(made, tmp_path):
    from imap.cli.train import main as train_main

    text = made["config"].read_bytes()
    runs = tmp_path / "runs"
    for what, content in [("empty", b""), ("cut mid-key", text[: text.index(b"\n", 40) + 4]),
                          ("a png", made["png"].read_bytes()), ("a checkpoint", made["checkpoint"].read_bytes())]:
        bad = tmp_path / "bad.yaml"
        bad.write_bytes(content)
        msg = _one_line(lambda: train_main([str(bad), f"run_dir={runs}", "train.frames=16", "--no-progress"]))
        assert "bad.yaml" in msg, (what, msg)
        assert not runs.exists(), what


def test_an_entry_point_called_in_process_gives_the_signals_back(tmp_path):
    """eval_main/train_main in a test or a notebook: the caller's SIGINT/SIGTERM handlers afterwards,
    whatever the outcome (an ignored SIGTERM left behind was inherited by every later subprocess)."""
    from imap.cli.train import main as train_main

    before = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    out = tmp_path / "cov"
    eval_main([*EVAL, "--out", str(out)])
    for argv in ([*EVAL, "--out", str(out)], [*EVAL, "--out", str(tmp_path / "x"), "--include", str(tmp_path)]):
        with pytest.raises(SystemExit):  # used --out; an --include that is not a run
            eval_main(argv)
    with pytest.raises(SystemExit):
        train_main([NAV, "train.frames=0", f"run_dir={tmp_path / 'r'}"])
    assert {s: signal.getsignal(s) for s in before} == before


def test_a_dead_worker_is_reported_by_its_own_error_when_it_has_one():
    """One 'says why' rule (imap.faults.says_why) for the trainer's message and the Ray start-up."""
    from imap.faults import says_why
    from imap.rl.stops import _worker_death

    class ActorDiedError(Exception):
        def __init__(self, msg, cause=None):
            super().__init__(msg)
            self.cause = cause

    bare = ActorDiedError("The actor died unexpectedly before finishing this task. More text")
    told = ActorDiedError("The actor died because of an error raised in its creation task",
                          cause=RuntimeError("RenderDeviceError: no Vulkan device\ndetails"))
    assert not says_why(bare) and says_why(told)
    assert _worker_death(bare) == "ActorDiedError: The actor died unexpectedly before finishing this task"
    assert _worker_death(told) == "ActorDiedError: RuntimeError: RenderDeviceError: no Vulkan device"
    assert _worker_death(ValueError("a learner bug")) is None


def test_a_cut_or_foreign_affordance_model_is_one_line_before_any_kitchen(made, tmp_path):
    """Issue 27's rule for the model file of ``env.affordance: learned``: cut at several offsets, empty,
    a policy checkpoint or a picture — one line naming the file and how to train one, from the config
    check, before a kitchen is built."""
    from imap.factory import build_env
    from imap.models.affordance import SHIPPED_MODEL

    data = Path(SHIPPED_MODEL).read_bytes()
    for what, content in [*_cuts(data), ("a policy", made["exported"].read_bytes()), ("a png", made["png"].read_bytes())]:
        bad = tmp_path / "bad_model.pt"
        bad.write_bytes(content)
        before = bad.read_bytes()
        msg = _one_line(lambda: build_env({"env": {"scenes": "tiny_kitchen", "affordance": "learned",
                                                   "affordance_model": str(bad)}}, num_envs=1, seed=0))
        assert "bad_model.pt" in msg and "python -m imap.rl.affordance" in msg, (what, msg)
        assert bad.read_bytes() == before, what


# --------------------------------------------------------------------------- the pixel networks' commands
@pytest.mark.slow
def test_the_pixel_network_commands_stop_with_one_line_keep_whole_files_and_resume(tmp_path, capsys):
    """``python -m imap.rl.segmentation`` (and the affordance command, the same code:
    imap/rl/pixelnet.py): SIGTERM while collecting leaves the whole shards as they were; SIGINT after an
    epoch keeps that epoch's state and no model, and the same command resumes it; a wrong destination is
    one line before any work."""
    from imap.rl.segmentation import collect
    from imap.rl.segmentation import main as segmentation_main

    data = collect(tmp_path / "data", scenes="tiny_kitchen", samples=20, envs=2, shard=20, progress=False,
                   max_steps=20)
    before = _digest(data)
    rc, err = _run("imap.rl.segmentation", ["collect", "--out", str(data), "--scenes", "tiny_kitchen", "--samples",
                                            "1000", "--envs", "1", "--no-progress"], "env.step@3:SIGTERM")
    assert rc == 143 and len(err) == 1 and err[0].startswith("imap-segmentation: interrupted by SIGTERM"), (rc, err)
    assert _digest(data) == before  # no new, cut or temporary shard

    model = tmp_path / "m.pt"
    args = ["train", "--data", str(data), "--out", str(model), "--epochs", "2", "--no-progress"]
    rc, err = _run("imap.rl.segmentation", args, "pixelnet.epoch:SIGINT")
    assert rc == 130 and len(err) == 1 and err[0].startswith("imap-segmentation: interrupted by SIGINT"), (rc, err)
    assert not model.exists() and (tmp_path / "m.pt.state").is_file()
    assert segmentation_main(args) == 0  # the same command, in-process (no second interpreter start)
    said = capsys.readouterr().out
    assert "resuming" in said and "after epoch 1" in said, said
    assert model.is_file() and not (tmp_path / "m.pt.state").exists()

    (tmp_path / "state_cut.pt.state").write_bytes(b"\x80\x02cut")  # a cut training state: one line
    for argv, why in ((["train", "--data", str(data), "--out", str(tmp_path)], "is a directory"),
                      (["train", "--data", str(data), "--out", str(tmp_path / "state_cut.pt")], "not a readable training state"),
                      (["collect", "--out", str(model), "--scenes", "tiny_kitchen"], "is a file, not a directory"),
                      (["evaluate", "--model", str(model), "--data", str(data), "--json", str(tmp_path)], "is a directory")):
        with pytest.raises(SystemExit) as stop:  # in-process: the same entry point, no interpreter start
            segmentation_main(argv)
        msg = str(stop.value.code)
        assert "\n" not in msg and why in msg and msg.startswith("imap-segmentation: "), (argv, msg)
