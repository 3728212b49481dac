"""``InteractionNavigationReward``: the paper's R_tot = alpha * R_int + beta * R_nav (+ an optional voxel term)."""

from __future__ import annotations

import math
import warnings

import torch
from tensordict import TensorDictBase, unravel_key
from tensordict.utils import NestedKey

from imap import keys
from imap.schema import RewardSection
from imap.transforms._base import StepTransform


def _finite(name: str, value) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ValueError(f"{name} must be a finite number, got {value!r}")
    return float(value)


class InteractionNavigationReward(StepTransform):
    """Write ``reward = alpha * new_interaction + beta * new_cell (+ voxel_gain * next[voxel_key])``.

    ``new_interaction`` counts objects interacted with for the first time this episode (R_int),
    ``new_cell`` is 1 when the agent enters a grid cell for the first time (R_nav). The voxel term is
    added only when ``voxel_gain > 0`` and ``voxel_key`` is present (written by a mapping transform
    placed *before* this one); if the weight is positive but the key is missing, it warns once and
    leaves the term out. The reward spec is unchanged (float32 ``(..., 1)``). Stateless.

    Args:
        alpha: weight of ``new_interaction``.
        beta: weight of ``new_cell``.
        voxel_gain: weight of ``voxel_key`` (0 disables it).
        voxel_key: the entry holding the per-step voxel gain.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> t = InteractionNavigationReward(alpha=1.0, beta=0.5)
        >>> td = TensorDict({"new_interaction": torch.ones(2, 1), "new_cell": torch.ones(2, 1)}, [2])
        >>> t(td)["reward"].squeeze(-1).tolist()
        [1.5, 1.5]
    """

    def __init__(self, alpha: float = RewardSection.alpha, beta: float = RewardSection.beta,
                 voxel_gain: float = RewardSection.voxel_gain, voxel_key: NestedKey = keys.VOXEL_GAIN):
        self.alpha = _finite("alpha", alpha)
        self.beta = _finite("beta", beta)
        self.voxel_gain = _finite("voxel_gain", voxel_gain)
        if not isinstance(voxel_key, (str, tuple)):
            raise ValueError(f"voxel_key must be a (nested) key, got {voxel_key!r}")
        self.voxel_key = unravel_key(voxel_key)
        in_keys = [keys.NEW_INTERACTION, keys.NEW_CELL] + ([self.voxel_key] if self.voxel_gain > 0 else [])
        super().__init__(in_keys=in_keys, out_keys=[keys.REWARD])
        self._warned = False

    def _transform_td(self, td: TensorDictBase, strict: bool) -> TensorDictBase:
        ni, nc = td.get(keys.NEW_INTERACTION, None), td.get(keys.NEW_CELL, None)
        if ni is None or nc is None:
            if strict and not self.missing_tolerance:
                raise KeyError(f"{type(self).__name__}: {keys.NEW_INTERACTION!r} and {keys.NEW_CELL!r} "
                               f"are needed, got {list(td.keys())}")
            return td
        reward = self.alpha * ni.to(torch.float32) + self.beta * nc.to(torch.float32)
        if self.voxel_gain > 0:
            gain = td.get(self.voxel_key, None)
            if gain is not None:
                reward = reward + self.voxel_gain * gain.to(torch.float32).reshape(reward.shape)
            elif not self._warned:
                warnings.warn(f"{type(self).__name__}: voxel_gain={self.voxel_gain} but {self.voxel_key!r} is "
                              "missing (add the mapping transform before this one); the voxel term is left out",
                              stacklevel=2)
                self._warned = True
        td.set(keys.REWARD, reward)
        return td

    compute_on_reset = False  # no reward at reset

    @property
    def probe_key(self):
        return keys.NEW_CELL

    def __repr__(self) -> str:
        return (f"{type(self).__name__}(alpha={self.alpha}, beta={self.beta}, voxel_gain={self.voxel_gain}, "
                f"voxel_key={self.voxel_key!r})")
