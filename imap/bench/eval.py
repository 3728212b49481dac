"""Speed of the paths that map: evaluation with and without mapping and recordings, recording size,
and training with the voxel-gain reward beside training without mapping, all in one run.

``python -m imap.bench.eval [--scene S] [--policy P] [--episodes E] [--steps T] [--quick]``
runs, after a warm-up job (shader compilation, imports), one :func:`imap.eval.runner.run_job` per
protocol on the *same* episodes (same scene, seed and policy; the episodes run side by side as in
``imap-eval``):

* ``coverage_steps_per_s``: the coverage protocol's job (no mapping);
* ``voxels_steps_per_s``: the voxels protocol's job at its defaults (mapping, completeness every
  ``DEFAULTS["voxels"]["completeness_every"]`` steps, every object evaluated at the end) without
  recordings;
* ``voxels_record_steps_per_s``: the same job writing a Rerun recording per episode, as
  ``imap-eval voxels`` does by default;
* ``rrd_mb_per_400_steps``: the mean size of those recordings, per 400 steps (MB = 10^6 bytes);

and then :mod:`imap.bench.train` on ``conf/interact_nav_voxel.yaml`` and on ``conf/interact_nav.yaml``
(``voxel_train_fps``, ``train_fps``). Steps/s are env steps (episodes x steps) over the job's whole
wall time: env construction, reset, the steps and the final evaluation, what ``imap-eval`` spends.

Defaults are the issue's measurement (``kitchen_eval_00``, the frontier policy, 2 episodes of 400
steps, training benchmark at its defaults: a few minutes on 2 cores); ``--quick`` (100 steps, one
short training batch) is a ~2 minute smoke check. Last line:
``{"bench": "eval", "coverage_steps_per_s": ..., "voxels_steps_per_s": ..., "voxels_record_steps_per_s": ...,
"rrd_mb_per_400_steps": ..., "voxel_train_fps": ..., "train_fps": ...}``.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import tempfile
import time
from pathlib import Path


def _timed_job(**kw) -> tuple[float, dict]:
    from imap.eval.runner import Job, run_job

    job = Job(**kw)
    t0 = time.perf_counter()
    result = run_job(job)
    return time.perf_counter() - t0, result


def _train_fps(config: str, overrides: list[str], batches: int) -> dict:
    from imap.bench import train

    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):  # its table; we print our own
        out = train.main([config, *overrides, "--batches", str(batches)])
    return out


def main(argv=None) -> dict:
    from imap.eval.policies import resolve_policy
    from imap.eval.protocols import DEFAULTS

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--scene", default="kitchen_eval_00")
    p.add_argument("--policy", default="frontier", help="an imap-eval policy name (default frontier)")
    p.add_argument("--episodes", type=int, default=DEFAULTS["voxels"]["episodes"], help="episodes, side by side")
    p.add_argument("--steps", type=int, default=DEFAULTS["voxels"]["steps"], help="steps per episode")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--completeness-every", type=int, default=DEFAULTS["voxels"]["completeness_every"])
    p.add_argument("--train-batches", type=int, default=3, help="measured training batches per config")
    p.add_argument("--train-overrides", nargs="*", default=[], help="key=value for both training configs")
    p.add_argument("--no-train", action="store_true", help="skip the training benchmark (its keys are null)")
    p.add_argument("--quick", action="store_true",
                   help="smoke check: 100 steps, one training batch of 64 steps per env")
    args = p.parse_args(argv)
    if args.quick:
        args.steps = min(args.steps, 100)
        args.train_batches = 1
        args.train_overrides = ["train.steps_per_env=64", *args.train_overrides]
    for name in ("episodes", "steps", "train_batches"):
        if getattr(args, name) < 1:
            raise SystemExit(f"imap.bench.eval: --{name.replace('_', '-')} must be >= 1, got {getattr(args, name)}")
    policy = resolve_policy(args.policy)
    common = {"policy": policy, "scene": args.scene, "episodes": args.episodes, "steps": args.steps,
              "seed": args.seed}
    n = args.episodes * args.steps

    # warm-up: the process's first picture compiles shaders; first imports of Open3D and Rerun
    with tempfile.TemporaryDirectory() as tmp:
        _timed_job(policy=policy, scene="tiny_kitchen", episodes=1, steps=5, seed=0, mapping=True,
                   completeness_every=5, keep_points=("*objects",), record_dir=tmp)

    t_cov, _ = _timed_job(**common)
    voxel_job = {**common, "mapping": True, "completeness_every": args.completeness_every,
                 "keep_points": ("*objects",)}
    t_vox, _ = _timed_job(**voxel_job)
    with tempfile.TemporaryDirectory() as tmp:
        t_rec, r = _timed_job(**voxel_job, record_dir=tmp)
        sizes = [Path(f).stat().st_size for f in r["recordings"]]
    mb_400 = sum(sizes) / len(sizes) / 1e6 * 400 / args.steps

    train = {"voxel_train_fps": None, "train_fps": None}
    if not args.no_train:
        for key, config in (("voxel_train_fps", "conf/interact_nav_voxel.yaml"), ("train_fps", "conf/interact_nav.yaml")):
            train[key] = _train_fps(config, args.train_overrides, args.train_batches)["train_fps"]

    out = {"bench": "eval", "coverage_steps_per_s": round(n / t_cov, 1), "voxels_steps_per_s": round(n / t_vox, 1),
           "voxels_record_steps_per_s": round(n / t_rec, 1), "rrd_mb_per_400_steps": round(mb_400, 2), **train}
    print(f"{args.scene}, policy {policy.label}, {args.episodes} episodes x {args.steps} steps, seed {args.seed}, "
          f"completeness every {args.completeness_every} steps (wall time of each whole job)")
    print(f"  coverage (no mapping)     {out['coverage_steps_per_s']:8.1f} steps/s  ({t_cov:.1f} s)")
    print(f"  voxels                    {out['voxels_steps_per_s']:8.1f} steps/s  ({t_vox:.1f} s)")
    print(f"  voxels + recordings       {out['voxels_record_steps_per_s']:8.1f} steps/s  ({t_rec:.1f} s)")
    print(f"  recording size            {out['rrd_mb_per_400_steps']:8.2f} MB per 400 steps "
          f"({', '.join(f'{s / 1e6:.2f}' for s in sizes)} MB)")
    if not args.no_train:
        ratio = out["voxel_train_fps"] / out["train_fps"]
        print(f"  training, voxel gain      {out['voxel_train_fps']:8.1f} frames/s")
        print(f"  training, no mapping      {out['train_fps']:8.1f} frames/s  (ratio {ratio:.2f})")
    print(json.dumps(out))
    return out


if __name__ == "__main__":
    main()
