"""PNG plots of the evaluation protocols (matplotlib, headless)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from imap.viz import POLICY_COLORS, policy_color  # noqa: E402,F401 (one colour per policy; re-exported)




def _colors(labels) -> dict:
    # policies without a fixed colour: hues apart from tab10's (POLICY_COLORS takes all ten), then
    # tab20's light half; never a colour of POLICY_COLORS, so an unknown run is not drawn as `nav`
    from matplotlib.colors import to_hex

    used = {to_hex(c) for c in POLICY_COLORS.values()}
    named = ("black", "gold", "teal", "magenta", "navy", "lime", "maroon", "darkkhaki")
    spare = [c for c in (*named, *plt.get_cmap("tab20").colors[1::2]) if to_hex(c) not in used]
    out, k = {}, 0
    for lab in labels:
        c = policy_color(lab)
        if c is None:
            c, k = spare[k % len(spare)], k + 1
        out[lab] = c
    return out


# The paper's final coverage (interaction + navigation, navigation only, interaction only), after
# 1024-step evaluation episodes: reference lines in the learning curves.
PAPER_COVERAGE = {"interact_nav": {"object_coverage": 0.45, "position_coverage": 0.55},
                  "nav": {"object_coverage": 0.0, "position_coverage": 0.75},
                  "interact": {"object_coverage": 0.30, "position_coverage": 0.10}}


def plot_learning_curves(runs: dict, path: Path, title: str, reference: dict | None = None) -> Path:
    """Training and evaluation OC, PC and return against frames, one line per run.

    Args:
        runs: ``{label: rows}`` with the rows of a run's ``metrics.csv`` (dicts of strings).
        reference: ``{metric: value}`` drawn as a dotted line (e.g. the paper's final numbers).
    """
    panels = [("object_coverage", "OC"), ("position_coverage", "PC"), ("episode_return", "return")]
    fig, axes = plt.subplots(1, 3, figsize=(15.0, 4.0))
    colors = _colors(runs)
    styles = ["-", "--", ":", "-."]
    for k, (label, rows) in enumerate(runs.items()):
        ls = styles[k % len(styles)] if len({colors[lab] for lab in runs}) < len(runs) else "-"
        for ax, (m, name) in zip(axes, panels):
            tr = [(float(r["frames"]), float(r[m])) for r in rows if r.get(m) not in (None, "", "nan")]
            ev = [(float(r["frames"]), float(r["eval_" + m.replace("episode_", "")]))
                  for r in rows if r.get("eval_" + m.replace("episode_", "")) not in (None, "", "nan")]
            if tr:
                x, y = np.array(tr).T
                ax.plot(x, y, color=colors[label], ls=ls, lw=1.0, alpha=0.45)
                w = max(1, len(y) // 15)  # a running mean over ~1/15 of the run
                ax.plot(x[w - 1:], np.convolve(y, np.ones(w) / w, mode="valid"), color=colors[label], ls=ls, lw=1.8,
                        label=f"{label} train")
            if ev:
                x, y = np.array(ev).T
                ax.plot(x, y, color=colors[label], ls=ls, marker="o", ms=4, lw=1.0, label=f"{label} eval")
            ax.set_title(name, fontsize=9)
    for ax, (m, name) in zip(axes, panels):
        if reference and m in reference:
            ax.axhline(reference[m], color="k", ls=":", lw=1.2, label=f"paper {reference[m]:.0%} (1024-step eval)")
        ax.set_xlabel("frames")
        # thousands: matplotlib's offset notation appears only past 1e6, and 100000 200000 ... collide
        ax.xaxis.set_major_formatter(matplotlib.ticker.FuncFormatter(lambda x, _: f"{x / 1e3:.0f}k" if x else "0"))
        ax.set_ylabel(name)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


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
