"""A pool of spawned worker processes that survives their deaths: the evaluation's jobs (``imap-eval
--workers N``) run here. Light on purpose (no torch, SAPIEN or imap.eval at import): a spawned worker
imports this module to start, and only what its jobs need after that.

Kept as our own code beside :class:`concurrent.futures.ProcessPoolExecutor` (which it uses): the
executor fails every pending job when one worker dies (``BrokenProcessPool``); this keeps the finished
results, runs the rest again in a new pool once, and names a job whose worker dies twice.
"""

from __future__ import annotations

import signal
import time
import warnings

from imap import faults

_COUNTER = None


class WorkerDied(RuntimeError):
    """An evaluation worker process died (a crash, a kill) twice on the same job."""


def _init_worker(counter) -> None:
    global _COUNTER
    _COUNTER = counter
    # Ctrl-C reaches the whole process group: the parent ends the workers (and says so in one line);
    # a worker left to the default handler would print a KeyboardInterrupt traceback of its own
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def report(n: int) -> None:
    """In a worker: ``n`` more steps done, for the parent's progress bar."""
    with _COUNTER.get_lock():
        _COUNTER.value += n


def run_in_pool(jobs: list, workers: int, bar, run) -> list[dict]:
    """``[run(job) for job in jobs]`` in ``workers`` spawned processes (each job has ``policy.label``,
    ``scene`` and ``total_steps``; ``run`` is a module-level function and may call :func:`report`).
    A worker that dies (a segfault, the OOM killer, a ``kill``) breaks the whole pool: the jobs already
    finished are kept, the rest run again in a new pool, once; a job whose worker dies twice ends the
    run with one line naming it (:class:`WorkerDied`)."""
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor
    from concurrent.futures.process import BrokenProcessPool

    ctx = mp.get_context("spawn")  # SAPIEN and torch do not survive fork
    results: dict[int, dict] = {}
    tries: dict[int, int] = {}
    while len(results) < len(jobs):
        todo = [i for i in range(len(jobs)) if i not in results]
        for i in todo:
            tries[i] = tries.get(i, 0) + 1
        counter = ctx.Value("q", 0)
        done_steps = sum(jobs[i].total_steps for i in results)
        pool = ProcessPoolExecutor(max_workers=min(workers, len(todo)), mp_context=ctx,
                                   initializer=_init_worker, initargs=(counter,))
        broken: list[int] = []
        try:
            futures = {i: pool.submit(run, jobs[i]) for i in todo}
            while futures:
                time.sleep(0.5)
                faults.point("eval.pool")  # tests: a signal to the parent while its workers run
                bar.update(min(done_steps + counter.value, bar.total) - bar.n)
                for i, f in list(futures.items()):
                    if not f.done():
                        continue
                    del futures[i]
                    err = f.exception()
                    if err is None:
                        results[i] = f.result()
                    elif isinstance(err, BrokenProcessPool):
                        broken.append(i)
                    else:  # fail fast: the job's own error
                        raise err
        except BaseException:  # an error, Ctrl-C or SIGTERM: do not leave workers running
            for proc in list(getattr(pool, "_processes", {}).values()):
                proc.terminate()
            pool.shutdown(wait=False, cancel_futures=True)
            raise
        finally:
            pool.shutdown(wait=True)
        twice = [i for i in broken if tries[i] >= 2]
        if twice:  # a broken pool fails every job it was running: name them all
            names = ", ".join(f"{jobs[i].policy.label} @ {jobs[i].scene}" for i in twice)
            raise WorkerDied(f"an evaluation worker died twice (a crash or a kill, not an error of a job) while "
                             f"running {names}; {len(results)} of {len(jobs)} jobs had finished; run again, or with "
                             "--workers 1 to see the crash")
        if broken:
            names = ", ".join(f"{jobs[i].policy.label} @ {jobs[i].scene}" for i in broken)
            warnings.warn(f"an evaluation worker died; running again: {names}", RuntimeWarning, stacklevel=2)
    bar.update(bar.total - bar.n)
    return [results[i] for i in range(len(jobs))]
