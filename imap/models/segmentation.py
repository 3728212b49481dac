"""The segmentation network of the mapper without ground-truth instances, and its model file.

:class:`~imap.models.unet.UNet` with two channels from rgb and depth: ``object`` (the pixel shows a
movable object, class-agnostic) and ``edge`` (it lies on an object's rim: a 4-neighbour belongs to
another instance or to no object). Trained on the simulator's instance masks
(``python -m imap.rl.segmentation``); :class:`Segmenter` turns its output into a frame's instances
with :func:`imap.mapping.segmented.split_instances` (edges and depth jumps separate touching objects).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import torch

from imap.mapping.segmented import split_instances
from imap.models.unet import UNet, load_model_file, save_model_file

MODEL_FORMAT = "imap-segmentation-unet/1"
CHANNELS = ("object", "edge")
SHIPPED_MODEL = Path(__file__).resolve().parents[1] / "checkpoints" / "segmentation_unet.pt"
TRAIN_COMMAND = "python -m imap.rl.segmentation collect && python -m imap.rl.segmentation train"


def segmentation_model_path(path: str | Path | None) -> Path:
    """``mapping.segmentation_model``: a model file, or ``None`` for the shipped one."""
    return SHIPPED_MODEL if path in (None, "", "shipped") else Path(path)


def save_segmentation_model(path: str | Path, model: UNet, thresholds: dict[str, float], info: dict[str, Any]) -> Path:
    """Write the model file atomically: weights, channels, thresholds, ``info`` on how it was made."""
    if tuple(model.channels) != CHANNELS:
        raise ValueError(f"a segmentation model predicts {CHANNELS}, got {tuple(model.channels)}")
    return save_model_file(path, model, MODEL_FORMAT, thresholds, info)


def load_segmentation_model(path: str | Path | None) -> tuple[UNet, dict[str, float], dict]:
    """``(model in eval mode, thresholds per channel, info)``; one-line ``ValueError`` naming the
    command that trains one for a missing, cut or foreign file."""
    return load_model_file(segmentation_model_path(path), MODEL_FORMAT, "segmentation model",
                           f"train one with: {TRAIN_COMMAND} (docs/mapping.md)")


class Segmenter:
    """A frame batch's instances from the segmentation network.

    Args:
        net: the :class:`~imap.models.unet.UNet` of :data:`CHANNELS`.
        thresholds: ``{"object": p, "edge": p}``: a pixel is an object (edge) pixel at this probability or above.
        min_pixels: smallest instance kept (pixels).

    Call it with the env's ``rgb`` uint8 (N, 3, H, W) and ``depth`` float32 metres (N, 1, H, W)
    tensors; it returns int32 (N, H, W) numpy labels (0: no object, 1..n per frame).
    """

    def __init__(self, net: UNet, thresholds: dict[str, float], min_pixels: int = 4) -> None:
        if tuple(net.channels) != CHANNELS:
            raise ValueError(f"a segmentation model predicts {CHANNELS}, got {tuple(net.channels)}")
        self.net = net.eval()
        self.thresholds = (float(thresholds["object"]), float(thresholds["edge"]))
        self.min_pixels = int(min_pixels)

    @torch.inference_mode()
    def probabilities(self, rgb: torch.Tensor, depth_m: torch.Tensor) -> np.ndarray:
        """(N, 2, H, W) float32 object and edge probabilities."""
        return self.net.probabilities(rgb, depth_m).numpy()

    def __call__(self, rgb: torch.Tensor, depth_m: torch.Tensor) -> np.ndarray:
        p = self.probabilities(rgb, depth_m)
        z = depth_m.reshape(-1, *depth_m.shape[-2:]).numpy()
        return np.stack([split_instances(p[i, 0] >= self.thresholds[0], z[i], p[i, 1] >= self.thresholds[1],
                                         min_pixels=self.min_pixels) for i in range(len(p))])
