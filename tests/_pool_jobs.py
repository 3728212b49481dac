"""Light jobs for the process-pool fault tests (tests/test_faults.py): importable by a spawned
worker without SAPIEN, so the pool's death handling is tested without building scenes."""

from __future__ import annotations

import os
from dataclasses import dataclass


@dataclass
class Policy:
    label: str


@dataclass
class Job:
    policy: Policy
    scene: str
    die: str = ""  # "": finish; "once": the first worker to run it dies; "always": every one does
    flag: str = ""  # the file that marks "died once"
    total_steps: int = 1


def run(job: Job) -> dict:
    if job.die == "always":
        os._exit(70)
    if job.die == "once":
        try:
            os.close(os.open(job.flag, os.O_CREAT | os.O_EXCL | os.O_WRONLY))
            os._exit(70)  # the first time: a crash, not an error of the job
        except FileExistsError:
            pass
    return {"scene": job.scene, "pid": os.getpid()}
