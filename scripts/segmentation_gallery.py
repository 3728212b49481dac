"""The segmentation network's instances against the simulator's, on held-out kitchens: a PNG for
docs/mapping.md.

    .venv/bin/python scripts/segmentation_gallery.py --data DIR --model FILE \
        --out docs/images/segmentation_predictions.png [--frames 6] [--seed 0]

Rows: frames drawn (with a local generator) from those with at least two visible objects; columns:
the rgb, the simulator's objects (one colour per instance), the network's object and edge
probabilities, and its instances (:class:`imap.models.segmentation.Segmenter`; one colour per
instance, matched to nothing: the colours of the two instance columns are not related).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch


def _colour(labels: np.ndarray) -> np.ndarray:
    rng = np.random.default_rng(1)
    lut = np.concatenate([[[0, 0, 0]], rng.uniform(0.25, 1.0, (int(labels.max()) + 1, 3))])
    return lut[labels]


def main() -> None:
    from imap.models.segmentation import Segmenter, load_segmentation_model
    from imap.rl.segmentation import load_frames, predict
    from imap.viz import save_grid

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data", type=Path, required=True)
    p.add_argument("--model", type=Path, required=True)
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--frames", type=int, default=6)
    p.add_argument("--seed", type=int, default=0)
    a = p.parse_args()
    data = load_frames(a.data)
    inst = data["instance"][:, 0].astype(np.int64)
    objects = np.where(data["object"], inst, 0)
    count = np.array([len(np.unique(o)) - 1 for o in objects])
    candidates = np.flatnonzero(count >= 2)
    rng = np.random.default_rng(a.seed)
    idx = np.sort(rng.choice(candidates, size=min(a.frames, len(candidates)), replace=False))
    net, thr, _ = load_segmentation_model(a.model)
    rgb = torch.from_numpy(data["rgb"][idx])
    depth = torch.from_numpy(data["depth"][idx].astype(np.float32))
    prob = predict(net, rgb, depth)
    labels = Segmenter(net, thr)(rgb, depth)
    rows = []
    for r, i in enumerate(idx):
        _, gt_lab = np.unique(objects[i], return_inverse=True)
        rows.append((f"{data['scene'][i]} #{i}", [
            ("rgb", data["rgb"][i].transpose(1, 2, 0)), ("simulator's objects", _colour(gt_lab.reshape(80, 80))),
            (f"object p (thr {thr['object']:.2f})", prob[r, 0]), (f"edge p (thr {thr['edge']:.2f})", prob[r, 1]),
            ("network's instances", _colour(labels[r]))]))
    save_grid(rows, a.out, scale=2.0, cmap="magma", vmin=0, vmax=1,
              title="instances: simulator vs segmentation network, held-out kitchens")
    print(f"wrote {a.out}")


if __name__ == "__main__":
    main()
