"""Pictures of observations: RGB, depth, instance and affordance panels (matplotlib, PNG); the
one colour of each policy in every imap figure."""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

import numpy as np

# One colour per policy in every imap figure (evaluation plots, learning curves): a policy keeps its
# colour whichever others share the plot. Labels such as "interact_nav#2" or "interact_nav (seed 1)"
# take their base name's colour; unknown labels take the remaining tab10 colours in order.
POLICY_COLORS = {
    "interact_nav": "tab:red", "nav": "tab:blue", "interact": "tab:green", "random": "tab:gray",
    "frontier": "tab:orange", "autoscan": "tab:purple", "interact_nav_openclose": "tab:brown",
    "interact_nav_voxel": "tab:pink", "interact_nav_masked": "tab:olive", "interact_nav_masked_vtrace": "tab:cyan",
}


def policy_color(label: str):
    """The fixed colour of ``label`` (see :data:`POLICY_COLORS`), or ``None`` if it has none."""
    base = str(label).split("#")[0].split(" (")[0]
    return POLICY_COLORS.get(base)


def instance_colors(instance: np.ndarray, seed: int = 0) -> np.ndarray:
    """(H, W) ids → (H, W, 3) uint8 with a fixed random colour per id (0 is black)."""
    rng = np.random.default_rng(seed)
    palette = rng.integers(40, 255, size=(int(instance.max()) + 1, 3), dtype=np.uint8)
    palette[0] = 0
    return palette[instance]


#: the colour of each affordance channel in recordings and videos (channels not named here: white)
AFFORDANCE_RGB = {"take": (40, 230, 60), "put": (40, 150, 255), "open": (255, 170, 30), "close": (235, 50, 210)}


def affordance_overlay(rgb: np.ndarray, affordance: np.ndarray, names: Sequence[str] | None = None,
                       dim: float = 0.45, opacity: float = 0.65) -> np.ndarray:
    """(H, W, 3) uint8 rgb dimmed by ``dim``, each affordance channel's pixels (``affordance`` (A, H,
    W), nonzero = yes) blended with its colour (:data:`AFFORDANCE_RGB` by ``names``; later channels
    over earlier ones): what the policy's affordance input marks, where, in one picture.

    Raises:
        ValueError: when the channels' image size differs from the rgb's.
    """
    rgb = np.asarray(rgb)
    aff = np.asarray(affordance)
    if aff.ndim != 3 or aff.shape[1:] != rgb.shape[:2]:
        raise ValueError(f"affordance_overlay: affordance must be (A, {rgb.shape[0]}, {rgb.shape[1]}) for an rgb "
                         f"of {rgb.shape}, got {aff.shape}")
    names = list(names) if names is not None else []
    out = rgb.astype(np.float32) * dim
    for a in range(aff.shape[0]):
        colour = np.array(AFFORDANCE_RGB.get(names[a] if a < len(names) else "", (255, 255, 255)), np.float32)
        on = aff[a] > 0
        out[on] = out[on] * (1 - opacity) + colour * opacity
    return np.clip(out + 0.5, 0, 255).astype(np.uint8)


def observation_panels(obs: dict, affordance_names: Sequence[str]) -> list[tuple[str, np.ndarray]]:
    """Named images of one observation (channels-first numpy arrays as the env returns them)."""
    rgb = np.asarray(obs["rgb"]).transpose(1, 2, 0)
    depth = np.asarray(obs["depth"])[0]
    inst = np.asarray(obs["instance"])[0]
    panels = [("rgb", rgb), ("depth [m]", depth), ("instance", instance_colors(inst))]
    aff = np.asarray(obs["affordance"])
    for name, channel in zip(affordance_names, aff):
        overlay = rgb.copy() // 3
        overlay[channel > 0] = (0, 255, 0)
        panels.append((f"{name} affordance", overlay))
    return panels


def save_grid(rows: Sequence[tuple[str, list[tuple[str, np.ndarray]]]], path: str | Path, scale: float = 1.6,
              title: str | None = None, cmap: str = "viridis", vmin: float | None = None, vmax: float | None = None,
              decorate=None) -> Path:
    """Save a grid of panels: one row per (row title, panels) to ``path`` (PNG). Single-channel panels
    are drawn with ``cmap`` over ``[vmin, vmax]`` (default: each panel's range); ``decorate(ax)``, when
    given, draws over every panel (e.g. the cell take and put aim at); ``title`` above the grid."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n_cols = max(len(p) for _, p in rows)
    fig, axes = plt.subplots(len(rows), n_cols, figsize=(scale * n_cols, scale * len(rows) + 0.3), squeeze=False)
    for r, (row_title, panels) in enumerate(rows):
        for c in range(n_cols):
            ax = axes[r][c]
            ax.axis("off")
            if c < len(panels):
                name, img = panels[c]
                ax.imshow(img, cmap=cmap if img.ndim == 2 else None, vmin=vmin, vmax=vmax, interpolation="nearest")
                if decorate is not None:
                    decorate(ax)
                if r == 0:
                    ax.set_title(name, fontsize=7)
        axes[r][0].text(-0.08, 0.5, row_title, transform=axes[r][0].transAxes, rotation=90, va="center", ha="right",
                        fontsize=7)
    if title:
        fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
