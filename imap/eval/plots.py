"""PNG plots of the evaluation protocols (matplotlib, headless)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402


def _colors(labels) -> dict:
    cmap = plt.get_cmap("tab10")
    return {lab: cmap(i % 10) for i, lab in enumerate(labels)}


def plot_curves(curves: dict, path: Path, title: str, ylabels: dict) -> Path:
    """One panel per metric, one curve (mean ± std band) per policy.

    Args:
        curves: ``{policy: {metric: (mean (T,), std (T,))}}``.
        ylabels: ``{metric: axis label}`` (also the panel order).
    """
    metrics = list(ylabels)
    colors = _colors(curves)
    fig, axes = plt.subplots(1, len(metrics), figsize=(5.2 * len(metrics), 4.0), squeeze=False)
    for ax, m in zip(axes[0], metrics):
        for label, c in curves.items():
            mean, std = c[m]
            t = np.arange(1, len(mean) + 1)
            ax.plot(t, mean, color=colors[label], label=label, lw=1.6)
            ax.fill_between(t, mean - std, mean + std, color=colors[label], alpha=0.15, lw=0)
        ax.set_xlabel("step")
        ax.set_ylabel(ylabels[m])
        ax.grid(alpha=0.3)
    axes[0][0].legend(fontsize=8)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_bars(values: dict, path: Path, ylabel: str) -> Path:
    """Grouped bars: ``{policy: {category: value}}``."""
    cats = sorted({c for v in values.values() for c in v})
    colors = _colors(values)
    width = 0.8 / max(len(values), 1)
    fig, ax = plt.subplots(figsize=(max(6.0, 0.45 * len(cats) * max(len(values), 1)), 4.0))
    x = np.arange(len(cats))
    for k, (label, v) in enumerate(values.items()):
        ax.bar(x + k * width, [v.get(c, 0.0) for c in cats], width, label=label, color=colors[label])
    ax.set_xticks(x + 0.4 - width / 2, cats, rotation=60, ha="right", fontsize=8)
    ax.set_ylabel(ylabel)
    ax.legend(fontsize=8)
    ax.grid(axis="y", alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_reconstructions(results: dict, path: Path, title: str, max_objects: int = 6, only=None) -> Path:
    """Figure 6: the observed voxels of a few objects (rows) for each policy (columns), next to the
    ground-truth surface; all from episode 0 of the same scene, so the objects are the same.

    Args:
        results: ``{policy: run_job result}`` with ``points``, ``gt`` and ``ids``.
        only: ``f(result) -> ids`` to show (default: the objects most observed by any policy).
    """
    from imap.mapping.metrics import sample_mesh_points

    labels = list(results)
    ref = results[labels[0]]
    names = {d["id"]: d["name"] for d in ref["ids"][0]}
    if only is not None:
        ids = [i for i in only(ref) if i in ref["gt"]][:max_objects]
    else:
        score = {i: max(len(r["points"].get(i, ())) for r in results.values()) for i in ref["gt"]}
        ids = [i for i in sorted(score, key=score.get, reverse=True) if score[i] > 0][:max_objects]
    if not ids:
        ids = list(ref["gt"])[:max_objects]
    colors = _colors(labels)
    cols = 1 + len(labels)
    fig = plt.figure(figsize=(2.4 * cols, 2.4 * max(len(ids), 1) + 0.4))
    for row, oid in enumerate(ids):
        V, F = ref["gt"][oid]
        gt = sample_mesh_points(V.astype(np.float64), F, 1500, seed=0)
        lo, hi = gt.min(0), gt.max(0)
        c, r = (lo + hi) / 2, max(float((hi - lo).max()) / 2 * 1.15, 0.02)
        panels = [("ground truth", gt, (0.55, 0.55, 0.55, 1.0))] + [
            (lab, results[lab]["points"].get(oid, np.zeros((0, 3))), colors[lab]) for lab in labels]
        for col, (lab, P, color) in enumerate(panels):
            ax = fig.add_subplot(len(ids), cols, row * cols + col + 1, projection="3d")
            if len(P):
                ax.scatter(P[:, 0], P[:, 1], P[:, 2], s=1.5, color=color, depthshade=False)
            ax.set_xlim(c[0] - r, c[0] + r)
            ax.set_ylim(c[1] - r, c[1] + r)
            ax.set_zlim(c[2] - r, c[2] + r)
            ax.view_init(elev=25, azim=-60)
            ax.set_axis_off()
            head = lab if row == 0 else ""
            ax.set_title(f"{head}\n{names.get(oid, oid)}: {len(P)} pts" if col else f"{head}\n{names.get(oid, oid)}",
                         fontsize=7)
    fig.suptitle(f"{title} — observed voxels per object (ground truth: mesh samples)", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
