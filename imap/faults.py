"""Named fault points: deterministic timing for the fault-injection tests (tests/test_faults.py).

A command run with ``IMAP_FAULT=<point>[@<n>]:<SIGNAL>`` (e.g. ``IMAP_FAULT=env.reset:SIGTERM``,
``IMAP_FAULT=env.step@200:SIGKILL``) sends itself that signal the ``n``-th time (default: the
first) it passes ``point(<point>)``, so a test can stop a command in a chosen phase (start-up, env
construction, a reset, stepping, writing) without racing it with sleeps. ``...:exit`` ends the
process there at once (``os._exit(70)``: no handler runs). Each process fires once; with
``IMAP_FAULT_ONCE=<file>`` only the first process of a whole run does (the one that creates the
file), so that a spawned worker kills itself and the job's retry in a new worker passes.
Unset (always, outside tests), a point costs one comparison: the variable is read at import.

Points: ``cli.start`` (an entry point, after its signal handlers), ``eval.out`` (``--out`` prepared,
nothing run), ``env.reset`` (inside a reset, the scene built, the episode not), ``env.step`` (an env
step done), ``eval.pool`` (the parent, its worker processes running), ``eval.step`` (after a job's
first env step), ``eval.write`` (the results computed, before ``summary.json``), ``pixelnet.epoch``
(``python -m imap.rl.{affordance,segmentation} train``: an epoch's state saved).
"""

from __future__ import annotations

import os
import signal

_SPEC = os.environ.get("IMAP_FAULT") or None
_count: dict[str, int] = {}
_fired = False


def point(name: str) -> None:
    if _SPEC is None:
        return
    global _fired
    where, _, what = _SPEC.partition(":")
    where, _, n = where.partition("@")
    if where != name or _fired:
        return
    _count[name] = _count.get(name, 0) + 1
    if _count[name] < int(n or 1):
        return
    _fired = True
    once = os.environ.get("IMAP_FAULT_ONCE")
    if once:
        try:
            os.close(os.open(once, os.O_CREAT | os.O_EXCL | os.O_WRONLY))
        except FileExistsError:
            return
    if what == "exit":
        os._exit(70)
    os.kill(os.getpid(), getattr(signal, what or "SIGTERM"))


def says_why(err: BaseException) -> bool:
    """Whether a worker's failure carries its reason: a Ray error with the remote exception as its
    ``cause`` (an actor whose task raised), or a render-device failure named in its text. An actor
    that *aborted* (SAPIEN aborts at exit after a failed Vulkan start) dies without either. The one
    rule of the Ray collector's start-up (:mod:`imap.distributed`: which of several failures to
    report) and of the trainer's dead-worker message (:mod:`imap.rl.stops`: report the cause)."""
    return getattr(err, "cause", None) is not None or "RenderDeviceError" in str(err)
