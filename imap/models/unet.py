"""A small U-Net from the camera's rgb and depth to per-pixel channels, and its model file.

Sized for imap's 80 x 80 camera: three down and three up levels with skip connections on the input
pooled to 40 x 40, ~0.12 M parameters, one logit per channel and pixel. Two networks use it: the
affordance channels (:mod:`imap.models.affordance`) and the class-agnostic object segmentation of
the mapper without ground-truth instances (:mod:`imap.models.segmentation`). Written here rather
than taken from ``segmentation-models-pytorch``: that library brings ``timm`` and its encoders for a
network this small, and nothing may be downloaded at run time anyway.

A model file (:func:`save_model_file`, :func:`load_model_file`) holds the weights, the channels it
predicts, each channel's threshold and how it was trained, under a format name of its kind; a
missing, cut or foreign file is one line naming the command that makes one.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import torch
from torch import nn

DEPTH_SCALE_M = 5.0  # depth is given to the network as depth_m / 5 m


def _block(c_in: int, c_out: int) -> nn.Sequential:
    return nn.Sequential(nn.Conv2d(c_in, c_out, 3, padding=1), nn.BatchNorm2d(c_out), nn.ReLU(inplace=True),
                         nn.Conv2d(c_out, c_out, 3, padding=1), nn.BatchNorm2d(c_out), nn.ReLU(inplace=True))


class UNet(nn.Module):
    """(B, 4, H, W) rgb in [0, 1] and depth / 5 m -> (B, C, H, W) logits.

    The input is average-pooled by ``downsample`` first and the logits are upsampled back
    (bilinear): the channels mark objects and surfaces, not single pixels, and at 40 x 40 the
    network costs a quarter of 80 x 80 (it runs once per env step in every env worker). H and W
    must be multiples of ``downsample * 2 ** levels``.

    Args:
        channels: the channels predicted (names; the affordance channels in the env's order).
        width: channels of the first level (doubled at each level below).
        levels: down / up levels around the bottleneck.
        downsample: input pooling factor.
    """

    def __init__(self, channels: tuple[str, ...] = ("take", "put"), width: int = 8, levels: int = 3,
                 downsample: int = 2):
        super().__init__()
        self.channels, self.width, self.levels, self.downsample = tuple(channels), int(width), int(levels), int(downsample)
        ws = [self.width * 2 ** k for k in range(self.levels + 1)]
        self.enc = nn.ModuleList([_block(4 if k == 0 else ws[k - 1], ws[k]) for k in range(self.levels)])
        self.mid = _block(ws[self.levels - 1], ws[self.levels])
        self.up = nn.ModuleList([nn.ConvTranspose2d(ws[k + 1], ws[k], 2, stride=2) for k in reversed(range(self.levels))])
        self.dec = nn.ModuleList([_block(2 * ws[k], ws[k]) for k in reversed(range(self.levels))])
        self.head = nn.Conv2d(ws[0], len(self.channels), 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        size = x.shape[-2:]
        if self.downsample > 1:
            x = nn.functional.avg_pool2d(x, self.downsample)
        skips = []
        for enc in self.enc:
            x = enc(x)
            skips.append(x)
            x = nn.functional.max_pool2d(x, 2)
        x = self.mid(x)
        for up, dec, skip in zip(self.up, self.dec, reversed(skips)):
            x = dec(torch.cat([up(x), skip], dim=1))
        x = self.head(x)
        if self.downsample > 1:
            x = nn.functional.interpolate(x, size=size, mode="bilinear", align_corners=False)
        return x

    def probabilities(self, rgb: torch.Tensor, depth_m: torch.Tensor) -> torch.Tensor:
        """Sigmoid probabilities (N, C, H, W) from the env's ``rgb`` uint8 (..., 3, H, W) and ``depth``
        metres (..., 1, H, W)."""
        return torch.sigmoid(self(network_input(rgb, depth_m)))

    def hyperparameters(self) -> dict:
        return {"channels": list(self.channels), "width": self.width, "levels": self.levels,
                "downsample": self.downsample}


def network_input(rgb: torch.Tensor, depth_m: torch.Tensor) -> torch.Tensor:
    """The network's input from the env's keys: ``rgb`` uint8 (..., 3, H, W) and ``depth`` float32
    metres (..., 1, H, W) -> float32 (N, 4, H, W)."""
    rgb = rgb.reshape(-1, *rgb.shape[-3:]).to(torch.float32) / 255.0
    depth = depth_m.reshape(-1, *depth_m.shape[-3:]).to(torch.float32) / DEPTH_SCALE_M
    return torch.cat([rgb, depth.clamp(0, 2)], dim=1)


def save_model_file(path: str | Path, model: UNet, fmt: str, thresholds: dict[str, float], info: dict[str, Any]) -> Path:
    """Write a model file of format ``fmt`` atomically (a temporary file renamed over ``path``: a kill
    never leaves a cut one): weights, channels, thresholds, ``info`` on how it was made."""
    import os
    import tempfile

    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=p.parent, prefix=f".{p.name}.", suffix=".tmp")
    state = {"format": fmt, "network": model.hyperparameters(),
             "thresholds": {k: float(v) for k, v in thresholds.items()}, "info": dict(info),
             "state_dict": {k: v.detach().cpu() for k, v in model.state_dict().items()}}
    try:
        with os.fdopen(fd, "wb") as f:
            torch.save(state, f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, p)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return p


def load_model_file(path: str | Path, fmt: str, what: str, hint: str) -> tuple[UNet, dict[str, float], dict]:
    """``(model in eval mode, thresholds per channel, info)`` from a model file of format ``fmt``.

    Raises:
        ValueError: (one line) no such file, not a model of ``fmt`` (``what`` names the kind), or
            weights that do not fit; ``hint`` (the command that trains one) ends the message.
    """
    p = Path(path)
    if not p.is_file():
        raise ValueError(f"no {what} at {p}: {hint}")
    try:
        state = torch.load(p, map_location="cpu", weights_only=True)
    except Exception as err:  # cut, empty or not a torch file
        raise ValueError(f"{p} is not a readable {what} ({type(err).__name__}): {hint}") from None
    if not isinstance(state, dict) or state.get("format") != fmt:
        got = state.get("format") if isinstance(state, dict) else type(state).__name__
        raise ValueError(f"{p} is not an imap {what} of format {fmt} (got {got!r}): {hint}")
    try:
        net = dict(state["network"])
        model = UNet(tuple(net.pop("channels")), **net)
        model.load_state_dict(state["state_dict"])
    except (KeyError, TypeError, RuntimeError) as err:
        raise ValueError(f"{p}: its weights do not fit the network ({str(err).splitlines()[0]}): {hint}") from None
    model.eval()
    return model, dict(state["thresholds"]), dict(state.get("info") or {})


# --------------------------------------------------------------------------- inference runtimes
#: how a network runs in the env workers (``env.affordance_runtime``): PyTorch's eager forward, or the
#: same network exported to ONNX and run by ONNX Runtime (the ``onnx`` extra)
RUNTIMES = ("torch", "onnxruntime")
ONNX_EXTRA = "pip install -e '.[onnx]'"


def require_runtime(runtime: str) -> None:
    """Raise a one-line ``ValueError`` unless ``runtime`` is one of :data:`RUNTIMES` and installed."""
    if runtime not in RUNTIMES:
        raise ValueError(f"the network runtime must be one of {', '.join(RUNTIMES)}, got {runtime!r}")
    if runtime == "onnxruntime":
        import importlib.util

        missing = [m for m in ("onnxruntime", "onnx") if importlib.util.find_spec(m) is None]
        if missing:
            raise ValueError(f"runtime onnxruntime needs {' and '.join(missing)} (the onnx extra: {ONNX_EXTRA}); "
                             "or run the network with PyTorch (runtime torch)")


def inference_net(net: UNet, runtime: str = "torch") -> nn.Module:
    """``net`` for inference with ``runtime`` (:data:`RUNTIMES`): itself, or :class:`OnnxRuntimeUNet`.
    Both have ``channels`` and ``probabilities(rgb, depth_m)``."""
    require_runtime(runtime)
    return net.eval() if runtime == "torch" else OnnxRuntimeUNet(net)


class _Probabilities(nn.Module):
    """What :class:`OnnxRuntimeUNet` exports: the env's keys to probabilities, the input's scaling and
    the sigmoid included, so that one ONNX Runtime call does the whole step."""

    def __init__(self, net: UNet):
        super().__init__()
        self.net = net

    def forward(self, rgb: torch.Tensor, depth_m: torch.Tensor) -> torch.Tensor:
        return self.net.probabilities(rgb, depth_m)


class OnnxRuntimeUNet(nn.Module):
    """:meth:`UNet.probabilities` run by ONNX Runtime on one thread.

    Why not PyTorch: at these sizes (a batch of a few 80 x 80 frames, 8-64 channels) PyTorch's CPU
    convolutions take ATen's slow im2col path for 14 of the U-Net's 15 layers and the eager forward is
    overhead-bound; ONNX Runtime runs the same graph ~4x faster (docs/affordances.md). The network is
    exported from the PyTorch weights in memory on the first call, at that call's image size (batch
    size free), so the model file stays the one source of truth; the session is not pickled (a copy
    exports again). The probabilities equal PyTorch's to ~1e-6, not bitwise: a run keeps its runtime
    (``env.affordance_runtime`` is part of its config).
    """

    def __init__(self, net: UNet):
        super().__init__()
        require_runtime("onnxruntime")
        self.net, self.channels = net.eval(), net.channels
        self._session, self._size = None, None

    def __getstate__(self):
        return {**self.__dict__, "_session": None, "_size": None}

    def _export(self, shape_rgb: torch.Size, shape_depth: torch.Size):
        import io
        import warnings

        import onnxruntime

        buf = io.BytesIO()
        with torch.inference_mode(False), torch.no_grad(), warnings.catch_warnings():
            warnings.simplefilter("ignore")  # the exporter's notes on tracing and on its own deprecation
            rgb = torch.zeros(tuple(shape_rgb), dtype=torch.uint8)
            depth = torch.ones(tuple(shape_depth), dtype=torch.float32)
            torch.onnx.export(_Probabilities(self.net), (rgb, depth), buf, dynamo=False, opset_version=17,
                              input_names=["rgb", "depth_m"], output_names=["p"],
                              dynamic_axes={"rgb": {0: "n"}, "depth_m": {0: "n"}, "p": {0: "n"}})
        opts = onnxruntime.SessionOptions()
        opts.intra_op_num_threads = opts.inter_op_num_threads = 1  # an env worker steps on one thread
        opts.log_severity_level = 3
        return onnxruntime.InferenceSession(buf.getvalue(), opts, providers=["CPUExecutionProvider"])

    def probabilities(self, rgb: torch.Tensor, depth_m: torch.Tensor) -> torch.Tensor:
        rgb = rgb.reshape(-1, *rgb.shape[-3:]).contiguous()
        depth_m = depth_m.reshape(-1, *depth_m.shape[-3:]).to(torch.float32).contiguous()
        if self._session is None or self._size != tuple(rgb.shape[-2:]):
            self._session, self._size = self._export(rgb.shape, depth_m.shape), tuple(rgb.shape[-2:])
        (p,) = self._session.run(None, {"rgb": rgb.numpy(), "depth_m": depth_m.numpy()})
        return torch.from_numpy(p)
