"""The affordance network: :class:`~imap.models.unet.UNet` from the camera's rgb and depth to the
affordance channels (``take``, ``put``), and its model file.

The paper's policy reads ground-truth affordance masks from the simulator; *Learning Affordance
Landscapes for Interaction Exploration* (Nagarajan & Grauman, NeurIPS 2020) learns them from the
agent's own interactions instead. This is the network of that idea sized for imap's 80 x 80 camera
(:mod:`imap.models.unet`).

The model file (:func:`save_affordance_model`, :func:`load_affordance_model`) holds the weights, the
channels it predicts, each channel's threshold and how it was trained; a missing or foreign file is
one line naming the command that makes one.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from imap.models.unet import DEPTH_SCALE_M, UNet, load_model_file, network_input, save_model_file

__all__ = ["AffordanceUNet", "DEPTH_SCALE_M", "MODEL_FORMAT", "SHIPPED_MODEL", "TRAIN_COMMAND", "affordance_model_path",
           "load_affordance_model", "network_input", "save_affordance_model"]

MODEL_FORMAT = "imap-affordance-unet/1"
SHIPPED_MODEL = Path(__file__).resolve().parents[1] / "checkpoints" / "affordance_unet.pt"
TRAIN_COMMAND = "python -m imap.rl.affordance collect && python -m imap.rl.affordance train"

#: the affordance network is the generic U-Net with the take and put channels
AffordanceUNet = UNet


def save_affordance_model(path: str | Path, model: UNet, thresholds: dict[str, float],
                          info: dict[str, Any]) -> Path:
    """Write the model file atomically: weights, channels, thresholds, ``info`` on how it was made."""
    return save_model_file(path, model, MODEL_FORMAT, thresholds, info)


def affordance_model_path(path: str | Path | None) -> Path:
    """``env.affordance_model``: a model file, or ``None`` for the shipped one."""
    return SHIPPED_MODEL if path in (None, "", "shipped") else Path(path)


def load_affordance_model(path: str | Path) -> tuple[UNet, dict[str, float], dict]:
    """``(model in eval mode, thresholds per channel, info)`` from a model file.

    Raises:
        ValueError: (one line) no such file, not an imap affordance model, or a file of another version;
            the message names the command that trains one.
    """
    return load_model_file(affordance_model_path(path), MODEL_FORMAT, "affordance model",
                           f"train one with: {TRAIN_COMMAND} (docs/affordances.md)")
