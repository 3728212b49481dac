"""The trainer's view of the machine: CPUs it may use and CPU taken by other processes."""

from __future__ import annotations

import subprocess
import sys
import time

from imap.rl.cpu import CpuMonitor, CpuSample, available_cpus


def test_threads_never_exceed_the_free_cpus():
    m = CpuMonitor()
    assert 1 <= m.cpus == available_cpus()
    quiet = CpuSample(ours=0.0, others=0.0, cpus=4)
    busy = CpuSample(ours=1.0, others=2.6, cpus=4)
    m.cpus = 4
    assert m.threads(8, quiet) == 4 and m.threads(2, quiet) == 2
    assert m.threads(4, busy) == 1 and busy.oversubscribed and not quiet.oversubscribed
    assert m.threads(4, CpuSample(0.0, 9.0, 4)) == 1  # never zero


def test_a_busy_process_outside_our_tree_counts_as_others():
    # a busy loop that is not our child (its parent shell exits at once): psutil sees it as foreign
    code = "import time; t = time.time()\nwhile time.time() - t < 4: pass"
    subprocess.run(["bash", "-c", f"{sys.executable} -c '{code}' >/dev/null 2>&1 & disown"], check=True)
    m = CpuMonitor()
    time.sleep(0.3)
    m.sample()
    time.sleep(1.5)
    s = m.sample()
    assert s.others > 0.6 and s.oversubscribed, s
    assert s.ours < 0.3, s
    assert m.threads(m.cpus, s) <= max(1, m.cpus - 1)
