"""``QualityMap``: a ScanBot-style top-down map of what the agent has seen, and how well, as a
TorchRL transform.

A thin layer over :class:`imap.mapping.quality_grid.QualityGrid` (the map of one env: channels,
cells, direction bins and the egocentric crop are documented there): one grid per env, fed every
frame's ``depth``, ``instance``, ``K``, ``T_world_cam`` (and ``held_object``, whose pixels are left
out), reset with the env, its crop written to ``quality_map``. Its origin and the semantic
categories of the ids come from the ground truth of the :class:`~imap.envs.KitchenEnv` it wraps.
"""

from __future__ import annotations

import warnings
from typing import Any, Mapping

import numpy as np
import torch
from tensordict import TensorDictBase
from torchrl.data import Bounded, Composite
from torchrl.envs.transforms import Transform

from imap import keys
from imap.transforms._base import reset_mask
from imap.mapping.quality_grid import QualityGrid, QualityMapConfig, heading_of, quality_map_config, semantic_lut


class QualityMap(Transform):
    """Accumulate a top-down exploration / obstacle / semantic / trajectory / view-quality map per env.

    Writes ``quality_map`` float32 ``(..., C, crop_size, crop_size)`` in [0, 1] at reset and every
    step: the egocentric crop of each env's full map (channels and conventions: module docstring;
    names: :attr:`channel_names`). The full maps stay in the process of the env (inside a
    ``ParallelEnv`` or collector worker when the transform is part of the env factory):
    :meth:`full_map` and :attr:`grids` give them, with their origin and cell size, to a planner.
    A (partial) reset clears the reset envs' maps only.

    It reads ground truth from the :class:`~imap.envs.KitchenEnv` it is attached to (instance id
    -> category for the semantic channels, the room for ``center="room"``), so it must wrap a
    ``KitchenEnv`` directly (in a batched env: inside the worker factory).

    Args:
        config: a :class:`QualityMapConfig` or a mapping of its fields.
        out_key: the output key.

    Raises:
        ValueError: for an unknown or invalid option.

    Examples:
        >>> from torchrl.envs import TransformedEnv                                              # doctest: +SKIP
        >>> env = TransformedEnv(KitchenEnv({"scenes": "tiny_kitchen"}, num_envs=2), QualityMap())  # doctest: +SKIP
        >>> env.rollout(4)["next", "quality_map"].shape                                          # doctest: +SKIP
        torch.Size([2, 4, 21, 64, 64])
        >>> env.transform.full_map(0).shape, env.transform.grids[0].origin                        # doctest: +SKIP
        ((21, 120, 120), (-4.55, -4.55))
    """

    def __init__(self, config: QualityMapConfig | Mapping[str, Any] | None = None, out_key: str = keys.QUALITY_MAP):
        super().__init__(in_keys=[keys.DEPTH, keys.INSTANCE, keys.K, keys.T_WORLD_CAM], out_keys=[out_key])
        self.config = quality_map_config(config)
        self._grids: list[QualityGrid] = []
        self._warned_size = False

    @property
    def channel_names(self) -> tuple[str, ...]:
        """The names of the output channels, in order."""
        return self.config.channel_names

    @property
    def num_channels(self) -> int:
        return len(self.config.channel_names)

    @property
    def grids(self) -> list[QualityGrid]:
        """The per-env maps of this process (``.origin``, ``.cell``, ``world_to_cell``, ``cell_center``)."""
        return self._grids

    def full_map(self, env_index: int = 0) -> np.ndarray:
        """The full allocentric map of env ``env_index``, float32 ``(C, nx, ny)``; its origin: ``grids[i].origin``."""
        return self._grids[env_index].full_map()

    # ------------------------------------------------------------------ helpers
    def _base(self):
        env = self.parent
        if env is None:
            raise RuntimeError("QualityMap needs to be attached to a KitchenEnv (it reads the ground truth)")
        base = env.base_env
        if not hasattr(base, "kitchens"):
            raise RuntimeError(f"QualityMap must wrap a KitchenEnv directly (put it in the worker's env factory), "
                               f"got {type(base).__name__}")
        return base

    def _ensure(self, n: int) -> None:
        while len(self._grids) < n:
            self._grids.append(QualityGrid(self.config))

    def _start_episode(self, i: int, kitchen, T_world_cam: np.ndarray) -> None:
        cfg = self.config
        if cfg.center == "room":
            sx, sy = kitchen.spec.size
            if max(sx, sy) > cfg.extent and not self._warned_size:
                warnings.warn(f"QualityMap: room {sx} x {sy} m is larger than extent={cfg.extent} m; "
                              f"points outside the map are dropped", stacklevel=3)
                self._warned_size = True
            # centred on the room, with the room's corner (x = 0, y = 0) at a cell centre: walls whose
            # faces lie on the room boundary then fill one cell, not two half-cells
            k = round((cfg.extent / 2 - sx / 2) / cfg.cell), round((cfg.extent / 2 - sy / 2) / cfg.cell)
            origin = (-(k[0] + 0.5) * cfg.cell, -(k[1] + 0.5) * cfg.cell)
        else:
            origin = (float(T_world_cam[0, 3]) - cfg.extent / 2, float(T_world_cam[1, 3]) - cfg.extent / 2)
        self._grids[i].reset(origin, semantic_lut(kitchen, cfg.categories))

    def _frames(self, td: TensorDictBase):
        """The inputs as numpy arrays with one flat env dim (only these keys are reshaped, not the whole td)."""
        missing = [k for k in self.in_keys if k not in td.keys()]
        if missing:
            raise KeyError(f"QualityMap: missing {missing} in {td}")
        nb = td.batch_dims

        def get(key, tail):
            return td.get(key).reshape(-1, *tail).cpu().numpy()

        depth = get(keys.DEPTH, td.get(keys.DEPTH).shape[nb:])
        inst = get(keys.INSTANCE, td.get(keys.INSTANCE).shape[nb:])
        K = get(keys.K, (3, 3))
        T = get(keys.T_WORLD_CAM, (4, 4)).astype(np.float64)
        n = T.shape[0]
        held = get(keys.HELD_OBJECT, ()).reshape(n) if keys.HELD_OBJECT in td.keys() else np.zeros(n, np.int64)
        return depth, inst, K, T, held

    def _write(self, td: TensorDictBase, T: np.ndarray) -> TensorDictBase:
        s = self.config.crop_size
        crops = np.empty((T.shape[0], self.num_channels, s, s), dtype=np.float32)
        for i in range(T.shape[0]):
            self._grids[i].crop(T[i, 0, 3], T[i, 1, 3], heading_of(T[i]), out=crops[i])
        out = torch.from_numpy(crops).reshape(*td.batch_size, *crops.shape[1:])
        td.set(self.out_keys[0], out.to(td.device) if td.device is not None else out)
        return td

    # ------------------------------------------------------------------ Transform hooks
    def _call(self, next_tensordict: TensorDictBase) -> TensorDictBase:
        depth, inst, K, T, held = self._frames(next_tensordict)
        self._ensure(T.shape[0])
        for i in range(T.shape[0]):
            self._grids[i].integrate(depth[i, 0], inst[i, 0], K[i], T[i], int(held[i]))
        return self._write(next_tensordict, T)

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        base = self._base()
        depth, inst, K, T, held = self._frames(tensordict_reset)
        n = T.shape[0]
        self._ensure(n)
        mask = reset_mask(tensordict)
        for i in range(n):
            # envs that are not reset keep their map; their frame was integrated at their last step
            if mask is None or mask[i] or self._grids[i].steps == 0:
                self._start_episode(i, base.kitchens[i], T[i])
                self._grids[i].integrate(depth[i, 0], inst[i, 0], K[i], T[i], int(held[i]))
        return self._write(tensordict_reset, T)

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        B = tuple(observation_spec.shape)
        s = self.config.crop_size
        observation_spec[self.out_keys[0]] = Bounded(0.0, 1.0, B + (self.num_channels, s, s), dtype=torch.float32,
                                                     device=observation_spec.device)
        return observation_spec

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        raise RuntimeError("QualityMap keeps per-env map state: use it inside a TransformedEnv, not on stored data")

    def __repr__(self) -> str:
        c = self.config
        return (f"{type(self).__name__}(out_key={self.out_keys[0]!r}, channels={self.num_channels}, "
                f"cell={c.cell}, extent={c.extent}, crop={c.crop}@{c.crop_size})")
