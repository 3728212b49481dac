"""The CPUs a training may use, and whether something else on the machine is using them.

A PPO update on a few cores slows down sharply when its torch threads must share those cores with
other processes (a test suite, an evaluation): every thread waits at each barrier for the slowest
one. With ``train.adapt_threads`` the trainer therefore sizes its torch threads to the CPUs actually
free — the CPUs this process may run on (affinity and cgroup quota) minus what other processes used
since the last sample; by default it keeps them fixed (PyTorch's results depend on the thread count,
docs/run_safety.md) and only says in its progress bar when the machine is oversubscribed.

Examples:
    >>> monitor = CpuMonitor()          # doctest: +SKIP
    >>> monitor.sample().others         # doctest: +SKIP
    0.04
"""

from __future__ import annotations

import math
import os
import time
from dataclasses import dataclass

import psutil


def available_cpus() -> int:
    """CPUs this process may use: its affinity mask, capped by a cgroup v2 CPU quota if there is one."""
    try:
        n = len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        n = os.cpu_count() or 1
    try:
        quota, period = open("/sys/fs/cgroup/cpu.max").read().split()
        if quota != "max":
            n = min(n, max(1, math.floor(int(quota) / int(period))))
    except (OSError, ValueError):
        pass
    return max(1, n)


@dataclass(frozen=True)
class CpuSample:
    """CPU use over the interval since the previous sample, in cores."""

    ours: float  # this process and its children (collector workers)
    others: float  # every other process on the machine
    cpus: int  # the CPUs we may use

    @property
    def free(self) -> float:
        return max(0.0, self.cpus - self.others)

    @property
    def oversubscribed(self) -> bool:
        """Other processes took more than half a core: our timings are not a quiet machine's."""
        return self.others > 0.5


class CpuMonitor:
    """Samples machine-wide and own CPU time (``psutil``) to tell how much of the machine is ours."""

    def __init__(self) -> None:
        self.cpus = available_cpus()
        self._proc = psutil.Process()
        self._t, self._busy, self._own = self._read()

    def _read(self) -> tuple[float, float, float]:
        t = time.monotonic()
        ct = psutil.cpu_times()
        busy = sum(ct) - ct.idle - getattr(ct, "iowait", 0.0)
        own = 0.0
        for p in [self._proc, *self._proc.children(recursive=True)]:
            try:
                c = p.cpu_times()
                own += c.user + c.system
            except (psutil.NoSuchProcess, psutil.AccessDenied):
                pass
        return t, busy, own

    def sample(self) -> CpuSample:
        """CPU use since the previous call (or construction)."""
        t, busy, own = self._read()
        dt = max(t - self._t, 1e-6)
        # children that exited since the last sample take their CPU time with them: clamp at 0
        ours = max(0.0, own - self._own) / dt
        others = max(0.0, (busy - self._busy) / dt - ours)
        self._t, self._busy, self._own = t, busy, own
        return CpuSample(ours=ours, others=others, cpus=self.cpus)

    def threads(self, requested: int, sample: CpuSample | None = None) -> int:
        """Torch threads for the next update: ``requested``, but no more than the CPUs free of others."""
        free = self.cpus if sample is None else sample.free
        return max(1, min(int(requested), self.cpus, int(round(free))))
