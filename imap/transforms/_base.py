"""The shared mechanics of imap's stateless transforms."""

from __future__ import annotations

from tensordict import TensorDictBase
from tensordict.utils import NestedKey
from torchrl.envs.transforms import Transform


def reset_mask(tensordict: TensorDictBase | None) -> list[bool] | None:
    """Which envs a reset resets (TorchRL's ``"_reset"`` entry, flattened), ``None`` for all of them:
    for transforms that keep per-env state (maps, recorders) and must restart only those envs."""
    if tensordict is not None and "_reset" in tensordict.keys():
        return tensordict.get("_reset").reshape(-1).tolist()
    return None


def reset_envs(tensordict: TensorDictBase | None, tensordict_reset: TensorDictBase) -> tuple[int, list[bool] | None, list[int]]:
    """``(envs in the batch, the reset mask or None, the indices of the envs being reset)``: what a
    transform with per-env state needs in ``_reset``."""
    import math

    n = max(1, math.prod(tensordict_reset.batch_size))
    mask = reset_mask(tensordict)
    return n, mask, [i for i in range(n) if mask is None or mask[i]]


class StepTransform(Transform):
    """A transform computed from the keys of one TensorDict level by ``_transform_td(td, strict)``.

    ``_call`` applies it to every step (``strict``: inputs must be there), ``_reset`` to the reset
    data (set ``compute_on_reset = False`` to leave resets alone), and ``forward`` — offline data,
    e.g. in a replay buffer — to the root and, when it holds the inputs (``probe_key``), to ``"next"``.
    """

    compute_on_reset = True

    def _transform_td(self, td: TensorDictBase, strict: bool) -> TensorDictBase:
        raise NotImplementedError

    @property
    def probe_key(self) -> NestedKey:
        """An input key whose presence in ``"next"`` marks step data."""
        return self.in_keys[0]

    def _call(self, next_tensordict: TensorDictBase) -> TensorDictBase:
        return self._transform_td(next_tensordict, strict=True)

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        if not self.compute_on_reset:
            return tensordict_reset
        # the reset data needs the outputs too (the base Transform._reset does nothing)
        return self._transform_td(tensordict_reset, strict=False)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Compute on the root, and on ``"next"`` if it holds the inputs (offline data)."""
        nxt = tensordict.get("next", None)
        has_next = isinstance(nxt, TensorDictBase) and self.probe_key in nxt.keys(True)
        self._transform_td(tensordict, strict=not has_next)
        if has_next:
            self._transform_td(nxt, strict=True)
        return tensordict
