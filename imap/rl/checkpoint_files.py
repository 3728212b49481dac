"""Where checkpoints are: the shipped policies and the forms a checkpoint may be named by (pathlib
only, so a command can check a ``--policy``/``--checkpoint`` argument before its heavy imports)."""

from __future__ import annotations

from pathlib import Path

CHECKPOINT_DIR = Path(__file__).resolve().parent.parent / "checkpoints"
#: Files of imap/checkpoints/ that are not policies: the affordance model
#: (:data:`imap.models.affordance.SHIPPED_MODEL`, read by ``env.affordance: learned``) and the
#: segmentation model (:data:`imap.models.segmentation.SHIPPED_MODEL`, ``mapping.segmentation: learned``).
NOT_POLICIES = frozenset({"affordance_unet", "segmentation_unet"})


def shipped_checkpoints() -> dict[str, Path]:
    """The policies shipped with imap: ``{name: path}`` of ``imap/checkpoints/*.pt`` but
    :data:`NOT_POLICIES`."""
    return {p.stem: p for p in sorted(CHECKPOINT_DIR.glob("*.pt")) if p.stem not in NOT_POLICIES}


def checkpoint_file(spec: str | Path) -> Path:
    """The checkpoint file named by ``spec``: a shipped policy name, a file, or a run directory
    (its ``checkpoints/latest.pt``, the policy the run ended with, else ``checkpoints/best.pt``).

    Not ``best.pt`` first: it is chosen by the evaluation return on the eval scenes, the scenes the
    ``imap-eval`` protocols run on, so evaluating it there would select on the test set. Name
    ``RUN/checkpoints/best.pt`` to evaluate it.

    Raises:
        FileNotFoundError: naming the accepted forms.
    """
    spec = str(spec)
    shipped = shipped_checkpoints()
    if spec in shipped:
        return shipped[spec]
    p = Path(spec)
    if p.is_dir():
        for cand in (p / "checkpoints" / "latest.pt", p / "checkpoints" / "best.pt", p / "latest.pt", p / "best.pt"):
            if cand.is_file():
                return cand
        raise FileNotFoundError(f"run directory {p} has no checkpoints/latest.pt or checkpoints/best.pt")
    if p.is_file():
        return p
    raise FileNotFoundError(f"no such checkpoint {spec!r}: not a file, not a run directory and not a shipped policy "
                            f"({', '.join(shipped) or 'none in ' + str(CHECKPOINT_DIR)})")
