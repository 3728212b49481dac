"""Speed of the paths that map: evaluation with and without mapping and recordings, recording size,
and training with the voxel-gain reward beside training without mapping, all in one run.

``python -m imap.bench.eval [--scenes S ...] [--policies P ...] [--episodes E] [--steps T] [--workers N] [--quick]``
runs, after a warm-up job (shader compilation, imports), each protocol's jobs — one per (policy,
scene), their episodes side by side — through :func:`imap.eval.protocols.run_jobs`, exactly as
``imap-eval`` runs them (``--workers``: its default, one worker process per CPU), on the *same*
episodes (same scenes, seed and policies):

* ``coverage_steps_per_s``: the coverage protocol's jobs (no mapping);
* ``voxels_steps_per_s``: the voxels protocol at its defaults (mapping, completeness every
  ``DEFAULTS["voxels"]["completeness_every"]`` steps, every object evaluated at the end) without
  recordings;
* ``voxels_record_steps_per_s``: the same jobs writing a Rerun recording per episode, as
  ``imap-eval voxels`` does by default;
* ``rrd_mb_per_400_steps``: the mean size of those recordings, per 400 steps (MB = 10^6 bytes);

and then :mod:`imap.bench.train` on ``conf/interact_nav_voxel.yaml`` and on ``conf/interact_nav.yaml``
(``voxel_train_fps``, ``train_fps``). Steps/s are env steps (jobs x episodes x steps) over the whole
wall time of the run of the jobs: worker start-up, env construction, reset, the steps and the final
evaluation, what ``imap-eval`` spends. ``one_job_*`` keys give one job (the first scene and policy)
in this process, the figure of a single core.

Defaults are the voxels protocol's budget for a two-policy comparison (the five ``eval`` scenes,
the frontier and shipped ``interact_nav`` policies, 2 episodes of 400 steps: 8,000 env steps per
measurement, a few minutes on 2 cores with the training benchmark); ``--quick`` (one scene, 100
steps, one short training batch) is a ~2 minute smoke check. Last line:
``{"bench": "eval", "coverage_steps_per_s": ..., "voxels_steps_per_s": ..., "voxels_record_steps_per_s": ...,
"rrd_mb_per_400_steps": ..., "voxel_train_fps": ..., "train_fps": ..., "workers": ..., ...}``.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import tempfile
import time
from pathlib import Path


def _timed_jobs(jobs: list, workers: int | None) -> tuple[float, list[dict]]:
    from imap.eval.protocols import run_jobs

    t0 = time.perf_counter()
    results = run_jobs(jobs, workers=workers, progress=False)
    return time.perf_counter() - t0, results


def _train_fps(config: str, overrides: list[str], batches: int) -> dict:
    from imap.bench import train

    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):  # its table; we print our own
        out = train.main([config, *overrides, "--batches", str(batches)])
    return out


def _args(argv) -> argparse.Namespace:
    """The command line, checked (``--quick`` applied but for the scenes, which main cuts to one)."""
    from imap.eval.protocols import DEFAULTS

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--scenes", nargs="+", default=DEFAULTS["voxels"]["scenes"], help="scenes or splits (default eval)")
    p.add_argument("--policies", nargs="+", default=["frontier", "interact_nav"], help="imap-eval policy names")
    p.add_argument("--episodes", type=int, default=DEFAULTS["voxels"]["episodes"], help="episodes per job, side by side")
    p.add_argument("--steps", type=int, default=DEFAULTS["voxels"]["steps"], help="steps per episode")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--workers", type=int, default=None, help="worker processes (default: imap-eval's)")
    p.add_argument("--completeness-every", type=int, default=DEFAULTS["voxels"]["completeness_every"])
    p.add_argument("--train-batches", type=int, default=3, help="measured training batches per config")
    p.add_argument("--train-overrides", nargs="*", default=[], help="key=value for both training configs")
    p.add_argument("--no-train", action="store_true", help="skip the training benchmark (its keys are null)")
    p.add_argument("--no-one-job", action="store_true", help="skip the one-job, one-process figures")
    p.add_argument("--quick", action="store_true",
                   help="smoke check: the first scene, 100 steps, one training batch of 64 steps per env")
    args = p.parse_args(argv)
    if args.quick:
        args.steps = min(args.steps, 100)
        args.train_batches = 1
        args.train_overrides = ["train.steps_per_env=64", *args.train_overrides]
    for name in ("episodes", "steps", "train_batches"):
        if getattr(args, name) < 1:
            raise SystemExit(f"imap.bench.eval: --{name.replace('_', '-')} must be >= 1, got {getattr(args, name)}")
    if args.workers is not None and args.workers < 1:
        raise SystemExit(f"imap.bench.eval: --workers must be >= 1, got {args.workers}")
    return args


def _report(out: dict, args, policies, scenes, times: tuple[float, float, float], sizes: list[int]) -> None:
    """The human-readable table of :func:`main`'s figures."""
    t_cov, t_vox, t_rec = times
    print(f"{out['jobs']} jobs ({', '.join(p.label for p in policies)} on {', '.join(scenes)}), "
          f"{args.episodes} episodes x {args.steps} steps each, seed {args.seed}, {out['workers']} worker process(es), "
          f"completeness every {args.completeness_every} steps (wall time of each whole run of the jobs)")
    print(f"  coverage (no mapping)     {out['coverage_steps_per_s']:8.1f} steps/s  ({t_cov:.1f} s)")
    print(f"  voxels                    {out['voxels_steps_per_s']:8.1f} steps/s  ({t_vox:.1f} s)")
    print(f"  voxels + recordings       {out['voxels_record_steps_per_s']:8.1f} steps/s  ({t_rec:.1f} s)")
    print(f"  recording size            {out['rrd_mb_per_400_steps']:8.2f} MB per 400 steps "
          f"({min(sizes) / 1e6:.2f}-{max(sizes) / 1e6:.2f} MB over {len(sizes)} recordings)")
    if not args.no_one_job:
        print(f"  one job, one process:     coverage {out['one_job_coverage_steps_per_s']:.1f}, "
              f"voxels {out['one_job_voxels_steps_per_s']:.1f} steps/s")
    if not args.no_train:
        ratio = out["voxel_train_fps"] / out["train_fps"]
        print(f"  training, voxel gain      {out['voxel_train_fps']:8.1f} frames/s")
        print(f"  training, no mapping      {out['train_fps']:8.1f} frames/s  (ratio {ratio:.2f})")


def main(argv=None) -> dict:
    from imap.eval.policies import resolve_policy
    from imap.eval.protocols import auto_workers
    from imap.eval.runner import Job
    from imap.sim.scenes import resolve_scenes

    args = _args(argv)
    scenes = resolve_scenes(args.scenes)
    if args.quick:
        scenes = scenes[:1]
    policies = [resolve_policy(name) for name in args.policies]

    def jobs(**kw) -> list:
        return [Job(policy=pol, scene=sc, episodes=args.episodes, steps=args.steps, seed=args.seed, **kw)
                for pol in policies for sc in scenes]

    voxel_kw = {"mapping": True, "completeness_every": args.completeness_every, "keep_points": ("*objects",)}
    coverage_jobs, voxel_jobs = jobs(), jobs(**voxel_kw)
    workers = auto_workers(voxel_jobs) if args.workers is None else args.workers
    n = sum(j.total_steps for j in voxel_jobs)

    # warm-up of this process: the first picture compiles shaders; first imports of Open3D and Rerun
    with tempfile.TemporaryDirectory() as tmp:
        _timed_jobs([Job(policy=policies[0], scene="tiny_kitchen", episodes=1, steps=5, seed=0, mapping=True,
                         completeness_every=5, keep_points=("*objects",), record_dir=tmp)], 1)

    t_cov, _ = _timed_jobs(coverage_jobs, workers)
    t_vox, _ = _timed_jobs(voxel_jobs, workers)
    with tempfile.TemporaryDirectory() as tmp:
        t_rec, results = _timed_jobs(jobs(**voxel_kw, record_dir=tmp), workers)
        sizes = [Path(f).stat().st_size for r in results for f in r["recordings"]]
    mb_400 = sum(sizes) / len(sizes) / 1e6 * 400 / args.steps

    one = {"one_job_coverage_steps_per_s": None, "one_job_voxels_steps_per_s": None}
    if not args.no_one_job:
        n1 = coverage_jobs[0].total_steps
        one["one_job_coverage_steps_per_s"] = round(n1 / _timed_jobs(coverage_jobs[:1], 1)[0], 1)
        one["one_job_voxels_steps_per_s"] = round(n1 / _timed_jobs(voxel_jobs[:1], 1)[0], 1)

    train = {"voxel_train_fps": None, "train_fps": None}
    if not args.no_train:
        for key, config in (("voxel_train_fps", "conf/interact_nav_voxel.yaml"), ("train_fps", "conf/interact_nav.yaml")):
            train[key] = _train_fps(config, args.train_overrides, args.train_batches)["train_fps"]

    out = {"bench": "eval", "coverage_steps_per_s": round(n / t_cov, 1), "voxels_steps_per_s": round(n / t_vox, 1),
           "voxels_record_steps_per_s": round(n / t_rec, 1), "rrd_mb_per_400_steps": round(mb_400, 2), **train,
           "workers": workers, "jobs": len(voxel_jobs), "env_steps": n, **one}
    _report(out, args, policies, scenes, (t_cov, t_vox, t_rec), sizes)
    print(json.dumps(out))
    return out


if __name__ == "__main__":
    main()
