"""The evaluation protocols of ``imap-eval``: coverage, voxels, occlusion (the paper's Figures 4–7).

Each protocol turns settings into :class:`~imap.eval.runner.Job` s (one per policy and scene), runs
them (in this process or in worker processes), and writes into its output directory:

* ``settings.json``: the arguments, the resolved policies (env options, checkpoint file, frames).
* ``*.csv``: per-step curves (mean and standard deviation over episodes) and per-episode rows.
* ``summary.json``: the headline numbers per policy.
* ``*.png``: the plots; ``arrays.npz``: the raw per-step arrays.
* ``recordings/<policy>/<scene>/*.rrd`` (voxels, occlusion): every episode's map for ``imap-replay``.
* ``videos/<policy>/<scene>/*.webm`` (any protocol, ``--video N``): the first N episodes filmed, rgb
  beside the affordance channels, with a banner of the step, OC, PC and the return.
* ``jobs.pkl.gz``: every job and its raw result, so that runs of the same protocol and episodes —
  shards by policy or by scene, from other machines — merge into one (``include``).

Jobs run in this process, in worker processes (``workers``) or as Ray tasks on a cluster (``ray``).
"""

from __future__ import annotations

import csv
import gzip
import json
import os
import pickle
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np

from imap import faults
from imap.eval.defaults import CLAIM_SETTINGS, DEFAULTS, PROTOCOLS  # noqa: F401 (re-exported)
from imap.eval.policies import PolicySpec
from imap.eval.runner import Job, run_job
from imap.process_pool import WorkerDied, report, run_in_pool


@dataclass
class EvalSettings:
    """What one ``imap-eval`` run does.

    Attributes:
        protocol: ``coverage``, ``voxels`` or ``occlusion``.
        policies: the resolved policies (:func:`imap.eval.policies.resolve_policies`).
        out_dir: where the outputs go.
        seed: evaluation seed: it fixes every episode (scene placement, start pose) and the
            policies' action sampling.
        scenes: scene names (a split is resolved by the CLI).
        episodes: episodes per scene (run side by side in one env batch).
        steps: steps per episode.
        workers: processes to run jobs in (1: this process; ``None``: :func:`auto_workers`).
        completeness_every: steps between completeness evaluations (voxels, occlusion).
        record: write a Rerun recording of every episode (voxels, occlusion).
        categories: restrict the voxels protocol to these object categories (empty: every movable object).
        progress: show a progress bar.
        include: directories of earlier runs of the same protocol, seed and budget (shards: other
            policies, or other scenes of the same policies) whose jobs join this run's tables and
            plots without being rerun; their ``jobs.pkl.gz`` holds the raw results. Coverage runs
            made before that file existed join with their policies' arrays and tables.
        ray: run the jobs as Ray tasks: ``local`` (a private cluster of ``workers`` CPUs on
            127.0.0.1), ``auto`` or ``host:port`` (an existing cluster); ``None``: no Ray.
        config: the config sections every job's env is built from (``env``, ``reward``,
            ``mapping``, as in ``conf/base.yaml``; ``imap-eval --config``): one mapper for every
            policy, so their maps compare. Empty: the defaults.
    """

    protocol: str
    policies: list[PolicySpec]
    out_dir: Path
    seed: int = 0
    scenes: list[str] = field(default_factory=list)
    episodes: int = 10
    steps: int = 1024
    workers: int | None = None
    completeness_every: int = 20
    record: bool = True
    categories: list[str] = field(default_factory=list)
    progress: bool = True
    include: list[str] = field(default_factory=list)
    config: dict = field(default_factory=dict)
    ray: str | None = None
    video: int = 0


# --------------------------------------------------------------------------- running jobs
def _run_in_worker(job: Job) -> dict:
    """A job in a worker of :func:`imap.process_pool.run_in_pool`: one core, its steps reported."""
    import torch

    torch.set_num_threads(1)
    return run_job(job, progress=report)


def _run_as_ray_task(job: Job) -> dict:
    import torch

    torch.set_num_threads(1)  # as in the worker processes: one core per job
    return run_job(job)


def _run_on_ray(jobs: list[Job], workers: int, address: str, bar) -> list[dict]:
    """Each job a Ray task of one CPU, wherever the cluster has one; results in the order of ``jobs``."""
    from imap.distributed import LOCAL, check_cpus, explain, ray_session

    with ray_session(None if address == LOCAL else address, num_cpus=workers, what="imap-eval --ray") as ray:
        check_cpus(ray, 1, "imap-eval --ray")
        task = ray.remote(num_cpus=1, max_retries=0)(_run_as_ray_task)
        pending = {task.remote(j): i for i, j in enumerate(jobs)}
        tries = dict.fromkeys(range(len(jobs)), 1)
        results: list = [None] * len(jobs)
        # a worker that died (crash, kill, OOM, its node lost) is not the job's error: run the job again,
        # once, as the process pool does; the job's own exception (RayTaskError) fails fast
        died = (ray.exceptions.WorkerCrashedError, ray.exceptions.NodeDiedError, ray.exceptions.ObjectLostError,
                ray.exceptions.OutOfMemoryError)
        try:
            while pending:
                done, _ = ray.wait(list(pending), num_returns=1, timeout=1.0)
                for ref in done:
                    i = pending.pop(ref)
                    try:
                        results[i] = ray.get(ref)
                    except died as err:
                        j = jobs[i]
                        if tries[i] >= 2:
                            finished = sum(r is not None for r in results)
                            raise WorkerDied(f"the Ray worker running {j.policy.label} @ {j.scene} died twice "
                                             f"({type(err).__name__}); {finished} of {len(jobs)} jobs had finished; "
                                             "run again, or without --ray to see the crash") from None
                        tries[i] += 1
                        import warnings

                        warnings.warn(f"a Ray evaluation worker died ({type(err).__name__}); running again: "
                                      f"{j.policy.label} @ {j.scene}", RuntimeWarning, stacklevel=2)
                        pending[task.remote(j)] = i
                        continue
                    bar.set_postfix_str(f"{jobs[i].policy.label} @ {jobs[i].scene}")
                    bar.update(jobs[i].total_steps)
        except ray.exceptions.RayError as err:
            for ref in pending:
                ray.cancel(ref, force=True)
            raise explain(err, "a Ray evaluation worker") from None
        except BaseException:  # WorkerDied, Ctrl-C, SIGTERM: no task left running
            for ref in pending:
                ray.cancel(ref, force=True)
            raise
        return results


# A worker process costs ~5-8 s before its first step (spawn, imports, shader compilation): below
# this many env steps in all (~15 s of one core), one process finishes first.
AUTO_MIN_STEPS = 3000


def auto_workers(jobs: list[Job]) -> int:
    """Worker processes for ``jobs`` when none are asked for: one per CPU this process may use, at
    most one per job, and 1 for runs shorter than :data:`AUTO_MIN_STEPS` env steps."""
    from imap.rl.cpu import available_cpus

    if sum(j.total_steps for j in jobs) < AUTO_MIN_STEPS:
        return 1
    return max(1, min(available_cpus(), len(jobs)))


def run_jobs(jobs: list[Job], workers: int | None = 1, progress: bool = True, desc: str = "eval",
             ray: str | None = None) -> list[dict]:
    """Run ``jobs`` (in order of the returned list), with a progress bar over env steps: in this
    process, in ``workers`` processes (``None``: :func:`auto_workers`), or with ``ray`` (an
    address, or ``local``) as Ray tasks."""
    from tqdm.auto import tqdm

    if workers is None:
        workers = auto_workers(jobs) if ray is None else None

    total = sum(j.total_steps for j in jobs)
    bar = tqdm(total=total, desc=desc, unit="step", disable=not progress, dynamic_ncols=True)
    try:
        if ray is not None and jobs:
            return _run_on_ray(jobs, workers, ray, bar)
        if workers <= 1 or len(jobs) == 1:
            results = []
            for j in jobs:
                bar.set_postfix_str(f"{j.policy.label} @ {j.scene}")
                results.append(run_job(j, progress=bar.update))
            return results
        return run_in_pool(jobs, workers, bar, _run_in_worker)
    finally:
        bar.close()


# --------------------------------------------------------------------------- outputs
from imap.eval.tables import write_csv as _write_csv  # noqa: E402


def _mean_std(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    return x.mean(axis=0), x.std(axis=0)


def _stats(x: np.ndarray) -> dict:
    x = np.asarray(x, np.float64)
    return {"mean": float(x.mean()), "std": float(x.std()), "n": int(x.size)}


from imap.eval.stats import compare, paired_difference  # noqa: E402,F401 (paired_difference: re-exported)


def _families(per: dict) -> dict[str, str]:
    """``{label: family}`` for checkpoints (their training config's name): several seeds of one config
    are one family, compared with :func:`imap.eval.stats.seed_level_difference`."""
    out = {}
    for label, items in per.items():
        p = items[0][0].policy
        if p.kind == "checkpoint" and p.meta.get("config"):
            out[label] = _family(p.meta)
    return out


def _family(meta: dict) -> str:
    """The training family of a checkpoint's ``meta``: read again from its checkpoint file while the
    file is there (so that outputs merged by ``--include`` from older imap versions, whose stored
    ``meta["family"]`` may be digested differently or missing, group their seeds with today's rule);
    else the stored family, else the config name."""
    from imap.eval.policies import training_family
    from imap.rl.checkpoint import load_checkpoint, policy_config

    try:
        return training_family(policy_config(load_checkpoint(Path(meta["file"]), policy=True)))
    except Exception:  # noqa: BLE001 (a missing or foreign file: the stored family, or the config name)
        return str(meta.get("family") or meta["config"])


def _policy_info(p: PolicySpec) -> dict:
    return {"kind": p.kind, "env": p.env, "deterministic": p.deterministic, **({"checkpoint": p.meta} if p.meta else {})}


def _write_settings(s: EvalSettings) -> None:
    d = asdict(s)
    d["out_dir"] = str(s.out_dir)
    d["policies"] = [{"label": p.label, **_policy_info(p), "path": p.path} for p in s.policies]
    try:
        import subprocess

        d["git_commit"] = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True,
                                         cwd=Path(__file__).parent, timeout=10).stdout.strip() or None
    except Exception:  # not a checkout
        d["git_commit"] = None
    d["machine"] = {"cpus": os.cpu_count(), "node": os.uname().nodename}
    (s.out_dir / "settings.json").write_text(json.dumps(d, indent=2))


def _jobs(s: EvalSettings, extra=None) -> list[Job]:
    """One job per (policy, scene); ``extra(policy, scene)`` gives further :class:`Job` fields."""
    def video(p, scene) -> dict:
        if not s.video:
            return {}
        return {"video_dir": str(s.out_dir / "videos" / p.label / scene), "video_episodes": min(int(s.video), s.episodes)}

    return [Job(p, scene, s.episodes, s.steps, s.seed, config=s.config, **video(p, scene),
                **(extra(p, scene) if extra else {})) for p in s.policies for scene in s.scenes]


def _by_policy(s: EvalSettings, jobs: list[Job], results: list[dict]) -> dict[str, list[tuple[Job, dict]]]:
    """``{policy label: [(job, result), ...]}``, policies in the order of their first job."""
    out: dict[str, list] = {}
    for j, r in zip(jobs, results):
        out.setdefault(j.policy.label, []).append((j, r))
    return out


# --------------------------------------------------------------------------- shards
SHARD_FILE = "jobs.pkl.gz"
INCOMPLETE_FILE = "INCOMPLETE"  # in an output whose run has not finished


def _shard_settings(s: EvalSettings) -> dict:
    """What makes two runs' jobs the same episodes (and their results comparable)."""
    d = {"protocol": s.protocol, "seed": s.seed, "episodes": s.episodes, "steps": s.steps, "config": s.config}
    if s.protocol in ("voxels", "occlusion"):
        d["completeness_every"] = s.completeness_every
    if s.protocol == "voxels":
        d["categories"] = sorted(c.lower() for c in s.categories)
    return d


_EPISODE_SECTIONS = ("env", "mapping", "reward")


def _episode_config(config: dict | None) -> dict:
    """What of a shard's config decides its episodes and their figures: its ``env``, ``mapping`` and
    ``reward`` sections in today's schema (options they predate get the values they had,
    :func:`imap.rl.migrate.migrate`); the rest (trackers, collectors, paths, the learner's
    device, training settings) touches no episode. So an output written before an option existed
    still pairs with one written after."""
    from imap.rl.migrate import migrate

    c = migrate(config) if config else {}
    return {k: c[k] for k in _EPISODE_SECTIONS if k in c}


def _save_shard(s: EvalSettings, jobs: list[Job], results: list[dict]) -> None:
    tmp = s.out_dir / f".{SHARD_FILE}.tmp"  # written whole, then renamed: never a cut shard
    with gzip.open(tmp, "wb", compresslevel=1) as f:  # the arrays are mostly zeros
        pickle.dump({"version": 1, "settings": _shard_settings(s), "jobs": jobs, "results": results}, f,
                    protocol=pickle.HIGHEST_PROTOCOL)
    os.replace(tmp, s.out_dir / SHARD_FILE)


_SHARDS: dict[tuple, dict] = {}  # shards read in this process (checked before the run, used in it)


def _check_finished(d) -> None:
    """Refuse an ``--include`` whose run has not finished (it still holds ``INCOMPLETE``)."""
    if (Path(d) / INCOMPLETE_FILE).is_file():
        raise ValueError(f"--include {d}: that run did not finish (it holds {INCOMPLETE_FILE}): rerun it")


def _load_shard(d: Path, s: EvalSettings) -> dict:
    path = Path(d) / SHARD_FILE
    _check_finished(d)
    if not path.is_file():
        raise FileNotFoundError(f"--include {d}: not a finished {s.protocol} run ({path.name} is missing)")
    st = path.stat()
    key = (path.resolve(), st.st_size, st.st_mtime_ns)  # a file rewritten since is read again
    if key not in _SHARDS:
        try:
            with gzip.open(path, "rb") as f:
                # read to the end so that gzip checks its CRC and length: a file cut only in its
                # trailer would otherwise unpickle whole and pass for a finished copy
                _SHARDS[key] = pickle.loads(f.read())  # our own output, like a checkpoint
        except (EOFError, OSError, pickle.UnpicklingError, AttributeError, ImportError, ValueError) as err:
            raise ValueError(f"--include {d}: {path.name} is cut or not an imap-eval shard "
                             f"({type(err).__name__}: {err}); rerun that evaluation") from None
    shard = _SHARDS[key]
    if not isinstance(shard, dict) or not {"settings", "jobs", "results"} <= set(shard):
        raise ValueError(f"--include {d}: {path.name} is not an imap-eval shard; rerun that evaluation")
    want, have = _shard_settings(s), shard["settings"]
    same = lambda k, a, b: _episode_config(a) == _episode_config(b) if k == "config" else a == b  # noqa: E731
    diff = {k: (have.get(k), v) for k, v in want.items() if not same(k, have.get(k), v)}
    if "config" in diff:  # name the config entries that differ, not the two whole configs
        from imap.rl.checkpoint import config_changes

        a, b = (_episode_config(c) for c in diff.pop("config"))
        if not a or not b:  # one was run without --config (the built-in defaults)
            diff["--config"] = ("none" if not a else "one", "none" if not b else "one")
        for key, (x, y) in (config_changes(a, b).items() if a and b else ()):
            diff[f"config {key}"] = (x, y)
    if diff:
        raise ValueError(f"--include {d}: different episodes, cannot be compared: "
                         + "; ".join(f"{k} {a!r} there vs {b!r} here" for k, (a, b) in diff.items()))
    return shard


def check_includes(s: EvalSettings) -> None:
    """Read and check every ``--include`` of ``s`` (same protocol, seed, episodes, config; not cut)
    before anything is written or removed: the CLI calls this before it prepares ``--out``."""
    for d in s.include:  # also the legacy coverage outputs, which _load_shard never reads
        _check_finished(d)
    if s.protocol == "coverage":
        legacy = [d for d in s.include if not (Path(d) / SHARD_FILE).is_file()]
        T = s.steps
        _load_included(s, sorted({m for m in (100, 200, 400, T) if m <= T}), legacy)
        dirs = [d for d in s.include if d not in legacy]
    else:
        dirs = list(s.include)
    for d in dirs:
        _load_shard(d, s)


def _with_shards(s: EvalSettings, jobs: list[Job], desc: str, dirs: list[str] | None = None
                 ) -> tuple[EvalSettings, list[Job], list[dict]]:
    """Run ``jobs``, add the jobs of the runs in ``dirs`` (default ``s.include``) that this run does
    not have (by policy and scene), save them all as this run's shard. Returns the settings with
    the merged scenes, the jobs and their results. Every policy must end up with the same scenes
    (checked, with the settings of every shard, before anything runs)."""
    shards = [_load_shard(d, s) for d in (s.include if dirs is None else dirs)]
    seen = {(j.policy.label, j.scene) for j in jobs}
    extra = []
    for shard in shards:
        for j, r in zip(shard["jobs"], shard["results"]):
            if (j.policy.label, j.scene) not in seen:
                seen.add((j.policy.label, j.scene))
                extra.append((j, r))
    everything = list(jobs) + [j for j, _ in extra]
    scenes_of: dict[str, list[str]] = {}
    for j in everything:
        scenes_of.setdefault(j.policy.label, []).append(j.scene)
    present = list(dict.fromkeys(j.scene for j in everything))
    scenes = [sc for sc in s.scenes if sc in present] + [sc for sc in present if sc not in s.scenes]
    for label, sc in scenes_of.items():
        if set(sc) != set(scenes):
            raise ValueError(f"policy {label!r} has scenes {sorted(sc)} but the merged runs have {scenes}: "
                             f"every policy needs the same scenes (include the missing shards)")
    results = run_jobs(jobs, s.workers, s.progress, desc=desc, ray=s.ray) if jobs else []
    pairs = list(zip(jobs, results)) + extra
    labels, order = list(scenes_of), {sc: k for k, sc in enumerate(scenes)}
    pairs.sort(key=lambda jr: (labels.index(jr[0].policy.label), order[jr[0].scene]))  # as one run orders them
    s = replace(s, scenes=scenes)
    jobs, results = [j for j, _ in pairs], [r for _, r in pairs]
    if jobs:
        _save_shard(s, jobs, results)
    return s, jobs, results


# --------------------------------------------------------------------------- coverage
def _load_included(s: EvalSettings, marks: list[int], dirs: list[str]) -> dict:
    """Policies of earlier coverage runs without a ``jobs.pkl.gz`` (made before shards) with the
    same seed, scenes and budget: their arrays and tables, not their jobs."""
    out = {}
    for d in dirs:
        d = Path(d)
        try:
            prev = json.loads((d / "summary.json").read_text())
            arrays = np.load(d / "arrays.npz")
            with open(d / "coverage_episodes.csv") as f:
                rows = list(csv.reader(f))[1:]
        except FileNotFoundError as err:
            raise FileNotFoundError(f"--include {d}: not a finished coverage run ({err.filename} is missing)") from None
        want = {"protocol": "coverage", "seed": s.seed, "scenes": s.scenes, "episodes_per_scene": s.episodes,
                "steps": s.steps}
        diff = {k: (prev.get(k), v) for k, v in want.items() if prev.get(k) != v}
        if diff:
            raise ValueError(f"--include {d}: different episodes, cannot be compared: "
                             + "; ".join(f"{k} {a!r} there vs {b!r} here" for k, (a, b) in diff.items()))
        for label, summ in prev["policies"].items():
            if label in out or label in (p.label for p in s.policies):
                continue
            out[label] = {"oc": arrays[f"{label}/object_coverage"], "pc": arrays[f"{label}/position_coverage"],
                          "summary": {**summ, "from": str(d)}, "episode_rows": [r for r in rows if r[0] == label]}
    return out


def coverage(s: EvalSettings) -> dict:
    """OC and PC per step over ``scenes × episodes`` episodes of ``steps`` steps (Figure 4a/4b);
    policies of earlier runs in ``s.include`` join the tables and the plot."""
    from imap.eval.actions import action_statistics
    from imap.eval.plots import plot_curves

    T = s.steps
    marks = sorted({m for m in (100, 200, 400, T) if m <= T})
    legacy = [d for d in s.include if not (Path(d) / SHARD_FILE).is_file()]
    included = _load_included(s, marks, legacy)  # checked before anything runs
    s, jobs, results = _with_shards(s, _jobs(s), "coverage", [d for d in s.include if d not in legacy])
    pol = {}
    for label, items in _by_policy(s, jobs, results).items():
        oc = np.concatenate([r["object_coverage"] for _, r in items])
        pc = np.concatenate([r["position_coverage"] for _, r in items])
        rows = [(label, j.scene, e, int(r["episode_seeds"][e]), int(r["interactable"][e]), int(r["reachable"][e]),
                 *[v for m in marks for v in (r["object_coverage"][e, m - 1], r["position_coverage"][e, m - 1])])
                for j, r in items for e in range(j.episodes)]
        p = items[0][0].policy  # the spec the jobs ran
        summ = {**_policy_info(p), **{f"OC@{m}": _stats(oc[:, m - 1]) for m in marks},
                **{f"PC@{m}": _stats(pc[:, m - 1]) for m in marks},
                "per_scene": {j.scene: {"OC": float(r["object_coverage"][:, -1].mean()),
                                        "PC": float(r["position_coverage"][:, -1].mean())} for j, r in items},
                "actions": action_statistics([r for _, r in items])}
        pol[label] = {"oc": oc, "pc": pc, "summary": summ, "episode_rows": rows}
    for label, d in included.items():  # this run's and its shards' policies come first
        pol.setdefault(label, d)
    if not pol:
        raise ValueError("nothing to evaluate: give --policies (or --include earlier coverage runs)")
    curve_rows, episode_rows, arrays, curves = [], [], {}, {}
    for label, d in pol.items():
        arrays[f"{label}/object_coverage"], arrays[f"{label}/position_coverage"] = d["oc"], d["pc"]
        (ocm, ocs), (pcm, pcs) = _mean_std(d["oc"]), _mean_std(d["pc"])
        curves[label] = {"OC": (ocm, ocs), "PC": (pcm, pcs)}
        curve_rows += [(label, t + 1, ocm[t], ocs[t], pcm[t], pcs[t]) for t in range(T)]
        episode_rows += d["episode_rows"]
    _write_csv(s.out_dir / "coverage_curves.csv", ["policy", "step", "oc_mean", "oc_std", "pc_mean", "pc_std"],
               curve_rows)
    _write_csv(s.out_dir / "coverage_episodes.csv",
               ["policy", "scene", "episode", "episode_seed", "interactable_objects", "reachable_cells"]
               + [f"{k}@{m}" for m in marks for k in ("oc", "pc")], episode_rows)
    np.savez_compressed(s.out_dir / "arrays.npz", **arrays)
    plot_curves(curves, s.out_dir / "coverage.png",
                title=f"coverage: {len(s.scenes)} scenes x {s.episodes} episodes x {T} steps (mean ± std)",
                ylabels={"OC": "object coverage", "PC": "position coverage"})
    first = [r for r in episode_rows if r[0] == next(iter(pol))]
    k = 6 + 2 * (len(marks) - 1)  # OC@T, PC@T in an episode row
    by_episode = {f"{m}@{T}": {label: {(r[1], int(r[2])): float(r[k + j]) for r in d["episode_rows"]}
                               for label, d in pol.items()} for j, m in enumerate(("OC", "PC"))}
    fam = {label: _family(d["summary"]["checkpoint"]) for label, d in pol.items()
           if d["summary"].get("kind") == "checkpoint" and d["summary"].get("checkpoint", {}).get("config")}
    return {"protocol": "coverage", "seed": s.seed, "scenes": s.scenes, "episodes_per_scene": s.episodes,
            "steps": T, "reachable_cells_mean": float(np.mean([int(r[5]) for r in first])),
            "interactable_objects_mean": float(np.mean([int(r[4]) for r in first])),
            "policies": {label: d["summary"] for label, d in pol.items()},
            "paired": compare(by_episode, list(pol), fam)}


# --------------------------------------------------------------------------- voxels
def _selected(ids: list[dict], categories: list[str], kinds=("object",)) -> np.ndarray:
    cats = {c.lower() for c in categories}
    return np.array([d["id"] for d in ids if d["kind"] in kinds and (not cats or d["category"].lower() in cats)],
                    np.int64)


def _completeness_filled(c: np.ndarray) -> np.ndarray:
    """Completeness with never-evaluated (NaN) entries as 0."""
    return np.nan_to_num(c.astype(np.float32), nan=0.0)


def _write_voxels(s: EvalSettings, what: str, per: dict, curve_rows: list, object_rows: list, scene_rows: list,
                  arrays: dict, curves: dict, by_cat: dict) -> None:
    """The voxels protocol's tables (curves, objects, scenes), arrays and figures (5, 6 and by category)."""
    from imap.eval.plots import plot_bars, plot_curves, plot_reconstructions

    _write_csv(s.out_dir / "voxels_curves.csv",
               ["policy", "step", "voxels_mean", "voxels_std", "completeness_mean", "completeness_std"], curve_rows)
    _write_csv(s.out_dir / "voxels_objects.csv", ["policy", "scene", "episode", "object", "category",
                                                  "observed_voxels", "completeness", "accuracy", "interacted"],
               object_rows)
    _write_csv(s.out_dir / "voxels_scene.csv", ["policy", "scene", "episode", "SC", "OQ"], scene_rows)
    np.savez_compressed(s.out_dir / "arrays.npz", **arrays)
    plot_curves(curves, s.out_dir / "voxels.png",
                title=f"{what}: {len(s.scenes)} scenes x {s.episodes} episodes (mean ± std per episode)",
                ylabels={"voxels": "observed object voxels (sum)", "completeness": "mean object completeness"})
    plot_bars(by_cat, s.out_dir / "voxels_by_category.png", ylabel="observed voxels per object (final, mean)")
    # Figure 6: the reconstructed objects of the first scene's first episode, side by side per policy
    first = {label: items[0][1] for label, items in per.items()}
    plot_reconstructions(first, s.out_dir / "reconstructions.png", title=f"{s.scenes[0]}, episode 0")


def voxels(s: EvalSettings) -> dict:
    """Observed voxels and completeness of the selected objects over time (Figures 5 and 6)."""
    from imap.eval.actions import action_statistics

    def extra(p, scene):
        rec = str(s.out_dir / "recordings" / p.label / scene) if s.record else None
        return {"mapping": True, "completeness_every": s.completeness_every, "record_dir": rec,
                "keep_points": ("*objects",)}

    s, jobs, results = _with_shards(s, _jobs(s, extra), "voxels")
    if not jobs:
        raise ValueError("nothing to evaluate: give --policies (or --include earlier voxels runs)")
    per = _by_policy(s, jobs, results)
    curve_rows, object_rows, scene_rows, summary, curves, arrays, by_cat = [], [], [], {}, {}, {}, {}
    by_episode: dict[str, dict[str, dict]] = {"observed_voxels": {}, "completeness": {}}  # final, per episode
    for label, items in per.items():
        vox, comp, sc, oq = [], [], [], []
        cat_vox: dict[str, list[float]] = {}
        for metric in by_episode.values():
            metric[label] = {}
        for j, r in items:
            for e in range(j.episodes):
                sel = _selected(r["ids"][e], s.categories)
                if len(sel) == 0:
                    continue
                vox.append(r["observed_voxels"][e][:, sel].sum(axis=1))
                comp.append(_completeness_filled(r["completeness"][e][:, sel]).mean(axis=1))
                by_episode["observed_voxels"][label][(j.scene, e)] = float(vox[-1][-1])
                by_episode["completeness"][label][(j.scene, e)] = float(comp[-1][-1])
                final = r["final"][e]
                m = r["scene_metrics"][e]
                sc.append(m["SC"])
                oq.append(m["OQ"])
                scene_rows.append((label, j.scene, e, m["SC"], m["OQ"]))
                names = {d["id"]: d for d in r["ids"][e]}
                for oid in sel:
                    d, f = names[int(oid)], final.get(int(oid), {})
                    object_rows.append((label, j.scene, e, d["name"], d["category"],
                                        int(r["observed_voxels"][e][-1, oid]), float(f.get("completeness", 0.0)),
                                        float(f.get("accuracy", 0.0)), bool(r["interacted"][e, oid])))
                    cat_vox.setdefault(d["category"], []).append(float(r["observed_voxels"][e][-1, oid]))
        if not vox:
            raise ValueError(f"no object of categories {s.categories} in scenes {s.scenes}")
        vox, comp = np.stack(vox).astype(np.float64), np.stack(comp)
        arrays[f"{label}/observed_voxels"], arrays[f"{label}/completeness"] = vox, comp
        (vm, vs), (cm, cs) = _mean_std(vox), _mean_std(comp)
        curves[label] = {"voxels": (vm, vs), "completeness": (cm, cs)}
        curve_rows += [(label, t + 1, vm[t], vs[t], cm[t], cs[t]) for t in range(s.steps)]
        by_cat[label] = {c: float(np.mean(v)) for c, v in cat_vox.items()}
        rows = [r for r in object_rows if r[0] == label]
        p = items[0][0].policy  # the spec the jobs ran
        summary[label] = {
            **_policy_info(p),
            "observed_voxels_final": _stats(vox[:, -1]),
            "completeness_final": _stats(comp[:, -1]),
            "SC": _stats(sc),
            "OQ": _stats(oq),
            "objects_observed_fraction": float(np.mean([r[5] > 0 for r in rows])),
            "objects_interacted_fraction": float(np.mean([r[8] for r in rows])),
            # take successes per distinct object taken ("take"/"per_object"; 1: nothing taken twice)
            "actions": action_statistics([r for _, r in items]),
            "recordings": [rec for _, r in items for rec in r.get("recordings", [])],
        }
    what = ", ".join(s.categories) if s.categories else "all movable objects"
    _write_voxels(s, what, per, curve_rows, object_rows, scene_rows, arrays, curves, by_cat)
    # paired differences on the same episodes: every pair of policies, in the order given
    paired = compare(by_episode, list(per), _families(per))
    return {"protocol": "voxels", "seed": s.seed, "scenes": s.scenes, "episodes_per_scene": s.episodes,
            "steps": s.steps, "objects": what, "policies": summary, "paired": paired}


# --------------------------------------------------------------------------- occlusion
def occlusion_groups(scenes: list[str]) -> dict:
    """``{scene: {"hidden": names, "occluders": names, "shelf": [fixture name]}}``; a clear error for a
    scene without these groups."""
    from imap.sim.scenes import get_scene

    groups = {}
    for scene in scenes:
        spec = get_scene(scene)
        if "hidden" not in spec.groups or "occluders" not in spec.groups:
            raise ValueError(f"the occlusion protocol needs a scene with 'hidden' and 'occluders' object groups "
                             f"(occlusion_shelf); {scene!r} has {sorted(spec.groups) or 'none'}")
        groups[scene] = {g: [spec.object_names[k] for k in spec.groups[g]] for g in ("hidden", "occluders")}
        groups[scene]["shelf"] = [next(f.name for f in spec.fixtures if f.name.startswith("bookcase"))]
    return groups


def occlusion(s: EvalSettings) -> dict:
    """Hidden objects behind occluders on a shelf, with and without interaction (Figure 7)."""
    from imap.eval.plots import plot_curves, plot_reconstructions

    groups = occlusion_groups(s.scenes)
    def extra(p, scene):
        return {"mapping": True, "completeness_every": s.completeness_every,
                "record_dir": str(s.out_dir / "recordings" / p.label / scene) if s.record else None,
                "keep_points": tuple(n for g in ("hidden", "occluders", "shelf") for n in groups[scene][g])}

    s, jobs, results = _with_shards(s, _jobs(s, extra), "occlusion")
    if not jobs:
        raise ValueError("nothing to evaluate: give --policies (or --include earlier occlusion runs)")
    groups = occlusion_groups(s.scenes)  # the merged scenes
    per = _by_policy(s, jobs, results)
    curve_rows, episode_rows, summary, curves, arrays = [], [], {}, {}, {}
    for label, items in per.items():
        series = {"hidden_voxels": [], "hidden_completeness": [], "shelf_voxels": []}
        fin = {"hidden_completeness": [], "shelf_completeness": [], "hidden_seen": [], "occluders_taken": []}
        for j, r in items:
            names = {d["name"]: d["id"] for d in r["ids"][0]}
            hid = np.array([names[n] for n in groups[j.scene]["hidden"]])
            occ = np.array([names[n] for n in groups[j.scene]["occluders"]])
            shelf = names[groups[j.scene]["shelf"][0]]
            for e in range(j.episodes):
                ov = r["observed_voxels"][e]
                series["hidden_voxels"].append(ov[:, hid].sum(axis=1))
                series["hidden_completeness"].append(_completeness_filled(r["completeness"][e][:, hid]).mean(axis=1))
                series["shelf_voxels"].append(ov[:, shelf])
                f = r["final"][e]
                hc = float(np.mean([f[int(h)]["completeness"] for h in hid]))
                sc = float(f[int(shelf)]["completeness"])
                seen = int((ov[-1, hid] > 0).sum())
                taken = int(r["interacted"][e, occ].sum())
                fin["hidden_completeness"].append(hc)
                fin["shelf_completeness"].append(sc)
                fin["hidden_seen"].append(seen)
                fin["occluders_taken"].append(taken)
                episode_rows.append((label, j.scene, e, int(ov[-1, hid].sum()), hc, seen, len(hid), taken,
                                     int(ov[-1, shelf]), sc))
        arr = {k: np.stack(v).astype(np.float64) for k, v in series.items()}
        for k, v in arr.items():
            arrays[f"{label}/{k}"] = v
        curves[label] = {k: _mean_std(v) for k, v in arr.items()}
        hv, hc, sv = (curves[label][k] for k in ("hidden_voxels", "hidden_completeness", "shelf_voxels"))
        curve_rows += [(label, t + 1, hv[0][t], hv[1][t], hc[0][t], hc[1][t], sv[0][t], sv[1][t])
                       for t in range(s.steps)]
        p = items[0][0].policy  # the spec the jobs ran
        summary[label] = {
            **_policy_info(p),
            "hidden_observed_voxels_final": _stats(arr["hidden_voxels"][:, -1]),
            "hidden_completeness_final": _stats(fin["hidden_completeness"]),
            "episodes_with_a_hidden_object_seen": float(np.mean(np.asarray(fin["hidden_seen"]) > 0)),
            "hidden_objects_seen_mean": float(np.mean(fin["hidden_seen"])),
            "occluders_taken_mean": float(np.mean(fin["occluders_taken"])),
            "shelf_observed_voxels_final": _stats(arr["shelf_voxels"][:, -1]),
            "shelf_completeness_final": _stats(fin["shelf_completeness"]),
        }
    _write_csv(s.out_dir / "occlusion_curves.csv",
               ["policy", "step", "hidden_voxels_mean", "hidden_voxels_std", "hidden_completeness_mean",
                "hidden_completeness_std", "shelf_voxels_mean", "shelf_voxels_std"], curve_rows)
    _write_csv(s.out_dir / "occlusion_episodes.csv",
               ["policy", "scene", "episode", "hidden_voxels", "hidden_completeness", "hidden_seen", "hidden_total",
                "occluders_taken", "shelf_voxels", "shelf_completeness"], episode_rows)
    np.savez_compressed(s.out_dir / "arrays.npz", **arrays)
    plot_curves(curves, s.out_dir / "occlusion.png",
                title=f"{', '.join(s.scenes)}: {s.episodes} episodes x {s.steps} steps (mean ± std)",
                ylabels={"hidden_voxels": "hidden objects: observed voxels", "hidden_completeness":
                         "hidden objects: completeness", "shelf_voxels": "shelf: observed voxels (5 cm)"})
    first = {label: items[0][1] for label, items in per.items()}
    plot_reconstructions(first, s.out_dir / "reconstructions.png", title=f"{s.scenes[0]}, episode 0",
                         only=lambda r: [d["id"] for d in r["ids"][0] if d["name"] in
                                         groups[s.scenes[0]]["hidden"] + groups[s.scenes[0]]["occluders"]])
    by_episode = {m: {label: {(r[1], int(r[2])): float(r[c]) for r in episode_rows if r[0] == label} for label in per}
                  for m, c in (("hidden_voxels", 3), ("hidden_completeness", 4))}
    return {"protocol": "occlusion", "seed": s.seed, "scenes": s.scenes, "episodes_per_scene": s.episodes,
            "steps": s.steps, "groups": groups, "policies": summary,
            "paired": compare(by_episode, list(per), _families(per))}


def ceiling(s: EvalSettings) -> dict:
    """The visibility ceilings of the initial worlds (:mod:`imap.eval.ceiling`); no policies."""
    from imap.eval.ceiling import ceiling_protocol

    return ceiling_protocol(s)


RUNNERS = {"coverage": coverage, "voxels": voxels, "occlusion": occlusion, "ceiling": ceiling}


def run_protocol(s: EvalSettings) -> dict:
    """Run ``s.protocol``, write its outputs into ``s.out_dir`` and return (and write) its summary."""
    if s.protocol not in RUNNERS:
        raise ValueError(f"unknown protocol {s.protocol!r}; choose one of {', '.join(PROTOCOLS)}")
    if s.protocol == "occlusion":
        occlusion_groups(s.scenes)  # fail before anything is written
    s.out_dir.mkdir(parents=True, exist_ok=True)
    marker = s.out_dir / INCOMPLETE_FILE  # until summary.json is written: refused by --include
    marker.write_text("an imap-eval run that has not finished (or was stopped): rerun it\n")
    _write_settings(s)
    t0 = time.time()
    summary = RUNNERS[s.protocol](s)
    summary["wall_s"] = round(time.time() - t0, 1)
    faults.point("eval.write")
    _write_atomic(s.out_dir / "summary.json", json.dumps(summary, indent=2))
    marker.unlink()
    return summary


def _write_atomic(path: Path, text: str) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(text)
    os.replace(tmp, path)
