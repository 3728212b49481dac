"""Record a mapping episode of any ``imap-eval`` policy (a shipped checkpoint name, a checkpoint
file, a run directory, or a built-in: ``random``, ``frontier``, ``autoscan``) as a Rerun file."""

from __future__ import annotations

from pathlib import Path


def record_episode(checkpoint: str | Path | None, scene: str, out_dir: str | Path, seed: int = 0,
                   steps: int | None = None, mesh_every: int = 10) -> Path:
    """Run one episode on ``scene`` with a policy, mapping every frame, and write its recording into
    ``out_dir``; returns the path (a new file: an earlier recording there is never overwritten).

    The policy is resolved as ``imap-eval`` resolves it (:func:`imap.eval.policies.resolve_policy`;
    ``None`` is ``random``) and the episode is run by :func:`imap.eval.runner.run_job`, so it is
    episode 0 of ``imap-eval``'s episodes for this ``seed`` and scene. A checkpoint maps with the
    mapping options it was trained with; ``steps`` defaults to its episode length (400 otherwise).
    """
    from imap.eval.policies import load_checkpoint, resolve_policy
    from imap.eval.runner import Job, run_job

    spec = resolve_policy("random" if checkpoint is None else str(checkpoint))
    mapping_options, max_steps = {}, 400
    if spec.kind == "checkpoint":
        cfg = load_checkpoint(spec.path)["config"]
        mapping_options = {k: v for k, v in dict(cfg.get("mapping") or {}).items()
                           if k not in ("enabled", "completeness_every")}
        max_steps = int(dict(cfg.get("env") or {}).get("max_steps", max_steps))
    job = Job(spec, scene, episodes=1, steps=int(steps or max_steps), seed=int(seed), mapping=True,
              record_dir=str(out_dir), mesh_every=int(mesh_every), mapping_options=mapping_options)
    return Path(run_job(job)["recordings"][-1])
