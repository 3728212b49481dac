"""SIGINT and SIGTERM at any phase of a command: one line, exit code 128 + the signal, no traceback.

Each ``imap-*`` entry point calls :func:`install` first thing, so a signal during its imports, its
argument checks, its env construction, its stepping or its writing raises :class:`Interrupted` (a
``KeyboardInterrupt``, so code that already cleans up on Ctrl-C cleans up on SIGTERM too); the entry
point undoes what it had begun (removes a partial output, restores one it was replacing) and calls
:func:`exit_interrupted`, which prints the one line and leaves through ``os._exit``. That last step
is deliberate: a normal interpreter exit runs the destructors of whatever SAPIEN/Vulkan objects were
half built when the signal came, and that teardown is what crashed (rc -11) in issue 27's probes.
Library code (the trainer) may install its own handlers for its own phase and restore these after.

Exit codes (documented in docs/run_safety.md): 130 after SIGINT (Ctrl-C), 143 after SIGTERM.
"""

from __future__ import annotations

import os
import signal
import sys
import threading

SIGNALS = (signal.SIGINT, signal.SIGTERM)


class Interrupted(KeyboardInterrupt):
    """A signal stopped the command. ``signum``: which one."""

    def __init__(self, signum: int):
        super().__init__(signal.Signals(signum).name)
        self.signum = int(signum)


def signum_of(err: BaseException) -> int:
    """The signal behind an interrupt (a bare ``KeyboardInterrupt`` is Python's own SIGINT)."""
    return int(getattr(err, "signum", signal.SIGINT))


def install() -> dict:
    """Raise :class:`Interrupted` on SIGINT/SIGTERM from now on (once; repeats while the command shuts
    down are ignored). A signal the parent shell ignores stays ignored (``imap-train ... &``).
    Returns the handlers it replaced, for :func:`restore`: an entry point called in-process (tests,
    notebooks) must give the caller its signals back — an ignored SIGTERM would be inherited by every
    process the caller starts later."""
    if threading.current_thread() is not threading.main_thread():  # signals can only be set there
        return {}
    saved = {s: signal.getsignal(s) for s in SIGNALS}
    got: list[int] = []

    def handler(signum, frame):
        if got:
            return
        got.append(signum)
        raise Interrupted(signum)

    for s in SIGNALS:
        if signal.getsignal(s) is not signal.SIG_IGN:
            signal.signal(s, handler)
    return saved


def restore(saved: dict) -> None:
    """Put back the handlers :func:`install` replaced."""
    if threading.current_thread() is threading.main_thread():
        for s, h in saved.items():
            signal.signal(s, h if h is not None else signal.SIG_DFL)


def ignore() -> None:
    """From now on ignore both signals (while undoing a partial output, so it is undone whole)."""
    if threading.current_thread() is threading.main_thread():
        for s in SIGNALS:
            signal.signal(s, signal.SIG_IGN)


def exit_interrupted(prog: str, signum: int, what: str = "") -> None:
    """Print ``prog: interrupted by SIGTERM; <what>`` to stderr and end the process with 128 + signum."""
    ignore()
    line = f"{prog}: interrupted by {signal.Signals(signum).name}" + (f"; {what}" if what else "")
    try:
        sys.stdout.flush()
        print(line, file=sys.stderr, flush=True)
    except (OSError, ValueError):  # a closed pipe: the exit code still tells
        pass
    try:  # unlink the semaphores of multiprocessing pools (else the resource tracker warns of leaks)
        from multiprocessing import util

        util._run_finalizers(0)  # private but stable since Python 2; what a normal exit would run
    except Exception:
        pass
    os._exit(128 + int(signum))
