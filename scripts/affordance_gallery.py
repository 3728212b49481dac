"""Predicted against simulator affordance channels on held-out kitchens: a PNG for docs/affordances.md.

    .venv/bin/python scripts/affordance_gallery.py --data DIR --models interaction=A.pt gt=B.pt \
        --out docs/images/affordance_predictions.png [--frames 6] [--seed 0]

Rows: frames drawn (with a local generator) from the samples whose simulator take or put channel is
non-empty; columns: the rgb, then the take/put channels over it (the replay's colours,
overlay: take green, put blue) from the simulator and from each model at its own thresholds. The centre cell, where take
and put aim, is outlined.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch


def main() -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from imap.models.affordance import load_affordance_model
    from imap.rl.affordance import load_samples, predict
    from imap.viz import affordance_overlay, save_grid

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data", type=Path, required=True)
    p.add_argument("--models", nargs="+", required=True, help="LABEL=MODEL_FILE ...")
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--frames", type=int, default=6)
    p.add_argument("--seed", type=int, default=0)
    a = p.parse_args()
    models = [m.split("=", 1) for m in a.models]
    if any(len(m) != 2 for m in models):
        raise SystemExit("affordance_gallery: --models takes LABEL=MODEL_FILE, e.g. interaction=unet.pt")
    data = load_samples(a.data)
    rng = np.random.default_rng(a.seed)
    candidates = np.flatnonzero(data["gt"].reshape(len(data["gt"]), -1).any(1))
    idx = np.sort(rng.choice(candidates, size=min(a.frames, len(candidates)), replace=False))
    rgb = torch.from_numpy(data["rgb"][idx])
    depth = torch.from_numpy(data["depth"][idx].astype(np.float32))
    columns = [("simulator", data["gt"][idx])]
    for label, path in models:
        net, thr, _ = load_affordance_model(path)
        prob = predict(net, rgb, depth).numpy()
        columns.append((f"{label} (learned)", prob >= np.array([thr["take"], thr["put"]]).reshape(1, 2, 1, 1)))
    rows = []
    for r, i in enumerate(idx):
        img = data["rgb"][i].transpose(1, 2, 0)
        rows.append((f"{data['scene_name'][i]} #{i}",
                     [("rgb", img)] + [(t, affordance_overlay(img, ch[r], ["take", "put"])) for t, ch in columns]))

    def centre_cell(ax):  # where take and put aim
        ax.add_patch(plt.Rectangle((31.5, 31.5), 16, 16, fill=False, ec="white", lw=0.8, ls="--"))

    save_grid(rows, a.out, scale=2.0, decorate=centre_cell,
              title="take (green) and put (blue): simulator vs learned, held-out kitchens")
    print(f"wrote {a.out}")


if __name__ == "__main__":
    main()
