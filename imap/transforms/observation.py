"""``AffordanceObservation``: the policy's image input, RGB in [0, 1] followed by 0/1 affordance masks.

The paper's agent sees a ``(3 + A, H, W)`` float image: the RGB frame scaled to [0, 1] and one binary
mask per interaction action (take, put[, open, close]) that marks where that action would succeed.
Masks are *not* divided by 255 and are resized with nearest-neighbour interpolation, so they stay
exactly 0/1 (the traps of ``ToTensorImage`` and ``Resize`` that STYLE.md warns about).
"""

from __future__ import annotations

from typing import Sequence

import torch
import torch.nn.functional as F
from tensordict import TensorDictBase, unravel_key
from tensordict.utils import NestedKey
from torchrl.data import Bounded, Composite, TensorSpec

from imap import keys
from imap.transforms._base import StepTransform


def _check_size(size) -> tuple[int, int] | None:
    if size is None:
        return None
    if isinstance(size, int) and not isinstance(size, bool):
        size = (size, size)
    try:
        h, w = size
    except (TypeError, ValueError):
        raise ValueError(f"size must be None, an int or a pair (h, w), got {size!r}") from None
    for v in (h, w):
        if isinstance(v, bool) or not isinstance(v, int) or v < 1:
            raise ValueError(f"size must hold positive integers (h, w), got {size!r}")
    return int(h), int(w)


def _resize(x: torch.Tensor, size: tuple[int, int], mode: str) -> torch.Tensor:
    """Resize the last two dims of ``(..., C, H, W)``; any number of leading dims (F.interpolate wants 4-D)."""
    if tuple(x.shape[-2:]) == size:
        return x
    lead = x.shape[:-3]
    flat = x.reshape(-1, *x.shape[-3:])
    if mode == "bilinear":
        out = F.interpolate(flat, size=size, mode="bilinear", align_corners=False, antialias=False)
    else:
        out = F.interpolate(flat, size=size, mode="nearest-exact")
    return out.reshape(*lead, *out.shape[-3:])


class AffordanceObservation(StepTransform):
    """Concatenate ``rgb / 255`` and the 0/1 ``affordance`` masks into one float32 image.

    Output ``out_key`` is float32 ``(..., 3 + A, h, w)``: channels 0-2 are RGB in [0, 1], channels
    ``3..3+A-1`` the affordance masks (exactly 0 or 1) in the env's order (take, put[, open, close]).
    With ``interaction=False`` (A = 0) or without an ``affordance`` entry, the output is RGB only.
    Works on any leading dims (``(B, T, C, H, W)`` from rollouts and replay buffers); ``forward``
    (no env) also converts a ``"next"`` sub-tensordict when it holds the inputs.

    Args:
        in_keys: ``(rgb_key, affordance_key)``.
        out_key: where the image is written.
        size: optional output ``(h, w)`` (or an int for square): RGB is resized bilinearly
            (no antialiasing), masks with nearest neighbour so they stay binary.
        del_keys: remove the two inputs from the output and from the specs.
        channels_last: allocate the output with channels-last strides (the logical shape stays
            ``(..., C, H, W)``), which convolutions prefer. Best effort: stacking in a rollout or
            copying into a buffer may make it contiguous again.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> t = AffordanceObservation(size=(40, 40))
        >>> td = TensorDict({"rgb": torch.full((3, 80, 80), 255, dtype=torch.uint8),
        ...                  "affordance": torch.ones(2, 80, 80, dtype=torch.uint8)}, [])
        >>> t(td)["observation"].shape
        torch.Size([5, 40, 40])
        >>> float(td["observation"].max())
        1.0
    """

    def __init__(self, in_keys: Sequence[NestedKey] = (keys.RGB, keys.AFFORDANCE),
                 out_key: NestedKey = keys.OBSERVATION, size: int | tuple[int, int] | None = None, *,
                 del_keys: bool = False, channels_last: bool = False):
        if isinstance(in_keys, str) or len(in_keys) != 2:
            raise ValueError(f"in_keys must be (rgb_key, affordance_key), got {in_keys!r}")
        super().__init__(in_keys=[unravel_key(k) for k in in_keys], out_keys=[unravel_key(out_key)])
        self.size = _check_size(size)
        self.del_keys = bool(del_keys)
        self.channels_last = bool(channels_last)

    # ------------------------------------------------------------------ the computation
    def _convert(self, rgb: torch.Tensor, aff: torch.Tensor | None) -> torch.Tensor:
        if rgb.ndim < 3 or rgb.shape[-3] != 3:
            raise ValueError(f"{self.in_keys[0]!r} must be (..., 3, H, W), got {tuple(rgb.shape)}")
        rgb = rgb.to(torch.float32).div_(255.0) if not rgb.is_floating_point() else rgb.to(torch.float32)
        if aff is not None:
            if aff.shape[:-3] != rgb.shape[:-3] or aff.shape[-2:] != rgb.shape[-2:]:
                raise ValueError(f"{self.in_keys[1]!r} must be (..., A, H, W) matching rgb {tuple(rgb.shape)}, "
                                 f"got {tuple(aff.shape)}")
            if aff.shape[-3] == 0:
                aff = None
        if self.size is not None:
            rgb = _resize(rgb, self.size, "bilinear")
            if aff is not None:
                # nearest on uint8/bool keeps the masks binary and is cheaper than on float
                aff = _resize(aff.to(torch.uint8), self.size, "nearest")
        n_aff = 0 if aff is None else aff.shape[-3]
        lead, (h, w) = rgb.shape[:-3], rgb.shape[-2:]
        if self.channels_last:
            out = torch.empty((*lead, h, w, 3 + n_aff), dtype=torch.float32, device=rgb.device).movedim(-1, -3)
        else:
            out = torch.empty((*lead, 3 + n_aff, h, w), dtype=torch.float32, device=rgb.device)
        out[..., :3, :, :] = rgb
        if aff is not None:
            out[..., 3:, :, :] = aff  # 0/1 as they are: no division by 255
        return out

    def _transform_td(self, td: TensorDictBase, strict: bool) -> TensorDictBase:
        rgb_key, aff_key = self.in_keys
        rgb = td.get(rgb_key, None)
        if rgb is None:
            if strict and not self.missing_tolerance:
                raise KeyError(f"{type(self).__name__}: {rgb_key!r} not found in {td}")
            return td
        td.set(self.out_keys[0], self._convert(rgb, td.get(aff_key, None)))
        if self.del_keys:
            td.exclude(*(k for k in self.in_keys if k != self.out_keys[0]), inplace=True)
        return td

    def transform_observation_spec(self, observation_spec: TensorSpec) -> TensorSpec:
        rgb_key, aff_key = self.in_keys
        if not isinstance(observation_spec, Composite) or rgb_key not in observation_spec.keys(True):
            raise KeyError(f"{type(self).__name__}: {rgb_key!r} not in the observation spec")
        rgb_spec = observation_spec[rgb_key]
        lead, (H, W) = rgb_spec.shape[:-3], rgb_spec.shape[-2:]
        n_aff = observation_spec[aff_key].shape[-3] if aff_key in observation_spec.keys(True) else 0
        h, w = self.size if self.size is not None else (H, W)
        observation_spec[self.out_keys[0]] = Bounded(0.0, 1.0, shape=(*lead, 3 + n_aff, h, w),
                                                     dtype=torch.float32, device=rgb_spec.device)
        if self.del_keys:
            for k in self.in_keys:
                if k != self.out_keys[0] and k in observation_spec.keys(True):
                    del observation_spec[k]
        return observation_spec

    def __repr__(self) -> str:
        return (f"{type(self).__name__}(in_keys={self.in_keys}, out_key={self.out_keys[0]!r}, size={self.size}, "
                f"del_keys={self.del_keys}, channels_last={self.channels_last})")
