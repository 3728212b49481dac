"""How a training run stops early and says why: SIGINT/SIGTERM as :class:`TrainingInterrupted`, a
dead collector worker (a process or a Ray actor) as :class:`WorkerDied`, each with the frames of the
last intact checkpoint; the signal handling of the learner and its spawned workers."""

from __future__ import annotations

import signal
import threading
from contextlib import contextmanager
from pathlib import Path


class TrainingInterrupted(KeyboardInterrupt):
    """Ctrl-C (SIGINT) or SIGTERM stopped a run; the last checkpoint is intact.

    Attributes:
        run: the run directory. frames: frames trained when it stopped. checkpoint_frames: frames of
        the last checkpoint (``None``: none was written). removed: the run had no checkpoint yet and
        its directory was removed. signum: the signal.
    """

    def __init__(self, run: Path, frames: int, checkpoint_frames: int | None, signum: int):
        super().__init__(f"interrupted at {frames} frames")
        self.run, self.frames, self.checkpoint_frames, self.signum = run, frames, checkpoint_frames, signum
        self.removed = False


class WorkerDied(RuntimeError):
    """A collector worker (a process, or a Ray actor) died mid-run — a crash, the OOM killer, a kill —
    so the collector cannot go on; the last checkpoint is intact and the run resumes from it.

    Attributes: run, frames, checkpoint_frames (``None``: none yet), detail (what the collector said),
    removed (the run had no checkpoint and its directory was removed)."""

    def __init__(self, run: Path, frames: int, checkpoint_frames: int | None, detail: str):
        super().__init__(f"a collector worker died at {frames} frames ({detail})")
        self.run, self.frames, self.checkpoint_frames, self.detail = run, frames, checkpoint_frames, detail
        self.removed = False


_DEATHS = ("ActorDiedError", "RayActorError", "WorkerCrashedError", "ActorUnavailableError", "OwnerDiedError")


def _dead_workers(collector) -> str | None:
    """``worker 1 ended by SIGKILL`` for the worker processes of ``collector`` that are gone."""
    import signal as _signal

    dead = []
    for i, proc in enumerate(getattr(collector, "procs", None) or []):
        try:
            code = proc.exitcode
        except ValueError:  # closed by TorchRL's own check: it was found dead
            dead.append(f"worker {i} ended")
            continue
        if code is not None:
            how = (f"by {_signal.Signals(-code).name}" if code < 0 and -code in _signal.valid_signals()
                   else f"with exit code {code}")
            dead.append(f"worker {i} ended {how}")
    # TorchRL terminates the other workers once it sees one dead: name the cause, not those SIGTERMs
    cause = [d for d in dead if not d.endswith("by SIGTERM")]
    return ", ".join(cause or dead) or None


def _worker_death(err: BaseException, collector=None) -> str | None:
    """A short description when ``err`` (raised by a collector call) means a worker died, else ``None``."""
    if collector is not None and (dead := _dead_workers(collector)):
        return dead
    # an error raised "from None" has said why in its own words (imap.distributed.explain: a node
    # without Vulkan): the Ray death it hides is its consequence, not the cause to report
    context = None if err.__suppress_context__ else err.__context__
    for e in (err, err.__cause__, context):
        if e is None:
            continue
        text = str(e).strip()
        name, msg = type(e).__name__, (text.splitlines()[0].split(". ")[0] if text else "")
        if name in _DEATHS:
            from imap.faults import says_why

            cause = getattr(e, "cause", None)
            if says_why(e) and isinstance(cause, BaseException):  # the worker's own error says why it died
                why = (str(cause).strip().splitlines() or [""])[0]
                return f"{name}: {type(cause).__name__}: {why}" if why else f"{name}: {type(cause).__name__}"
            return f"{name}: {msg}" if msg else name
        if isinstance(e, (EOFError, BrokenPipeError, ConnectionResetError)):
            return f"{name}: the pipe to a worker closed"
        low = msg.lower()
        if isinstance(e, RuntimeError) and "worker" in low and any(w in low for w in ("fail", "crash", "died", "dead")):
            return msg
    return None


def _takes_timeout(fn) -> bool:
    import inspect

    try:
        return "timeout" in inspect.signature(fn).parameters
    except (TypeError, ValueError):
        return False


def _end_children() -> None:
    """Terminate this process's remaining worker processes (a collector whose worker died leaves
    the others waiting, and the interpreter would wait for them at exit)."""
    import multiprocessing as mp

    for child in mp.active_children():
        child.terminate()
    for child in mp.active_children():
        child.join(timeout=5)
        if child.is_alive():
            child.kill()

@contextmanager
def _workers_ignore_sigint():
    """Spawned collector workers inherit an ignored SIGINT (Python keeps it ignored): Ctrl-C reaches
    the main process only, which shuts the workers down, instead of a traceback from each worker.
    (A Ctrl-C during the few seconds the workers start is ignored with them.)"""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)


@contextmanager
def _stop_on_signals():
    """SIGINT and SIGTERM raise ``KeyboardInterrupt`` once and are noted in the yielded list (the
    exception may surface wrapped in another one, e.g. from inside TensorDict); repeats are ignored
    while the run shuts down."""
    got: list[int] = []
    if threading.current_thread() is not threading.main_thread():
        yield got
        return

    def handler(signum, frame):
        if got:
            return
        got.append(signum)
        raise KeyboardInterrupt

    # a signal the parent process ignores stays ignored (e.g. SIGINT of a background job `imap-train ... &`)
    previous = {s: signal.signal(s, handler) for s in (signal.SIGINT, signal.SIGTERM)
                if signal.getsignal(s) is not signal.SIG_IGN}
    try:
        yield got
    finally:
        for s, h in previous.items():
            signal.signal(s, h)


def _shut_down_dead(collector) -> None:
    """Shut down a collector one of whose workers died, without waiting on it, and end the rest."""
    try:
        if _takes_timeout(collector.shutdown):
            collector.shutdown(timeout=10, raise_on_error=False)
        else:
            collector.shutdown()
    except Exception:
        pass
    _end_children()
