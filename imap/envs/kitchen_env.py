"""``KitchenEnv``: procedural SAPIEN kitchens as a batched, batch-locked TorchRL environment.

Several kitchens live in one process (``num_envs``); each has its own local random generator, so
the same seed and actions give identical observations in any process.

The env emits the reward *components* as separate keys (``new_interaction``: objects interacted
with for the first time this step, R_int; ``new_cell``: 1 on entering a grid cell for the first
time, R_nav) and a default, unweighted ``reward = new_interaction + new_cell``: the number of firsts
this step. It has no reward weights: the paper's ``R_tot = alpha * R_int + beta * R_nav`` is
computed once, by :class:`imap.transforms.InteractionNavigationReward`, which overwrites ``reward``
(``imap.factory.build_env`` always adds it, with the config's ``reward`` section).
"""

from __future__ import annotations

import dataclasses
from typing import Any, Mapping

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Binary, Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

from imap import faults, keys
from imap.sim.agent import CameraConfig
from imap.sim.world import KitchenWorld, WorldConfig

_INT_KEYS = (keys.INTERACTED_OBJECTS, keys.VISITED_CELLS, keys.REACHABLE_CELLS, keys.INTERACTABLE_OBJECTS)
_FLOAT_KEYS = (keys.NEW_INTERACTION, keys.NEW_CELL)


def check_seed(seed, name: str = "seed") -> None:
    """A seed is an integer (numpy's too) in [0, 2**63) or ``None``; anything else — a float that would
    be truncated, a string, a bool — is refused with a message naming the argument."""
    import numbers

    if seed is None:
        return
    if isinstance(seed, bool) or not isinstance(seed, numbers.Integral):
        raise TypeError(f"{name} must be an integer or None, got {type(seed).__name__} {seed!r}")
    if not 0 <= int(seed) < 2**63:
        raise ValueError(f"{name} must be in [0, 2**63), got {seed}")


def world_config(config: WorldConfig | Mapping[str, Any] | None = None, **overrides) -> WorldConfig:
    """Build a :class:`WorldConfig` from a dataclass, a mapping (e.g. a YAML section) and overrides.

    Raises:
        ValueError: for an unknown key (listing the valid ones) or an invalid value.
    """
    if isinstance(config, WorldConfig):
        cfg = dataclasses.replace(config)
        items = dict(overrides)
    else:
        cfg = WorldConfig()
        items = {**dict(config or {}), **overrides}
    from imap.config import dataclass_options

    for key, value in dataclass_options(WorldConfig, items, "env").items():
        if key == "camera":
            if isinstance(value, CameraConfig):
                cam = value
            else:
                cam = dataclasses.replace(cfg.camera, **dataclass_options(CameraConfig, value, "camera"))
            cfg.camera = cam
        else:
            if key == "scenes" and not isinstance(value, str):
                value = list(value)
            setattr(cfg, key, value)
    _check_types(cfg)
    cfg.validate()
    return cfg


def _check_types(cfg: WorldConfig) -> None:
    """The types of a WorldConfig built in Python (a config file's are OmegaConf's, imap.schema)."""
    for f in dataclasses.fields(WorldConfig):
        v = getattr(cfg, f.name)
        default = getattr(WorldConfig(), f.name)
        if v is None and ("None" in str(f.type) or "Optional" in str(f.type)):  # an optional field (e.g. enclosed_fraction: null)
            continue
        if isinstance(default, bool) and not isinstance(v, bool):
            raise ValueError(f"env option {f.name} must be true/false, got {v!r}")
        if isinstance(default, int) and not isinstance(default, bool) and (isinstance(v, bool) or not isinstance(v, int)):
            raise ValueError(f"env option {f.name} must be an integer, got {v!r}")
        if isinstance(default, float) and (isinstance(v, bool) or not isinstance(v, (int, float))):
            raise ValueError(f"env option {f.name} must be a number, got {v!r}")
    for name in ("width", "height"):
        v = getattr(cfg.camera, name)
        if isinstance(v, bool) or not isinstance(v, int):
            raise ValueError(f"camera {name} must be an integer, got {v!r}")


class KitchenEnv(EnvBase):
    """Procedural articulated kitchens with a kinematic camera agent (take / put / open / close).

    Args:
        config: a :class:`~imap.sim.world.WorldConfig` or a mapping of its fields.
        num_envs: kitchens in this process; ``batch_size = [num_envs]``. ``None`` makes an
            unbatched env (``batch_size = []``), as gymnasium expects.
        device: torch device of the outputs.
        seed: seed of the env's local generator (episode seeds are drawn from it).
        partition_scenes: give each of the ``num_envs`` kitchens its own share of the scene list
            (kitchen i draws from ``scenes[i::num_envs]``) instead of all of it, so that each one
            cycles through few scenes and its scene cache (``scene_cache``) avoids rebuilds; the
            batch as a whole still covers every scene.
        **overrides: fields of ``config`` to override.

    Examples:
        >>> from torchrl.envs.utils import check_env_specs
        >>> env = KitchenEnv({"scenes": "tiny_kitchen"}, num_envs=2, seed=0)  # doctest: +SKIP
        >>> td = env.rollout(10)                                               # doctest: +SKIP
        >>> td["next", "rgb"].shape                                            # doctest: +SKIP
        torch.Size([2, 10, 3, 80, 80])
    """

    batch_locked = True

    def __init__(self, config: WorldConfig | Mapping[str, Any] | None = None, num_envs: int | None = 1,
                 device: str | torch.device = "cpu", seed: int | None = None, partition_scenes: bool = False,
                 **overrides):
        if num_envs is not None and (isinstance(num_envs, bool) or not isinstance(num_envs, int) or num_envs < 1):
            raise ValueError(f"num_envs must be a positive integer or None (unbatched), got {num_envs!r}")
        check_seed(seed)
        if config is not None and not isinstance(config, (WorldConfig, Mapping)):
            hint = f" (for a scene name, pass {{'scenes': {config!r}}} or scenes={config!r})" if isinstance(config, str) else ""
            raise TypeError(f"config must be a WorldConfig, a mapping of its options (e.g. a YAML env section) or "
                            f"None, got {type(config).__name__}{hint}")
        cfg = world_config(config, **overrides)
        self.cfg = cfg
        self.batched = num_envs is not None
        self.n = num_envs or 1
        super().__init__(batch_size=torch.Size([self.n] if self.batched else []), device=device)
        from imap.sim.scenes import resolve_scenes

        names = resolve_scenes(cfg.scenes)
        if partition_scenes and len(names) >= self.n > 1:
            self.worlds = [KitchenWorld(dataclasses.replace(cfg, scenes=names[i :: self.n])) for i in range(self.n)]
        else:
            self.worlds = [KitchenWorld(cfg) for _ in range(self.n)]
        self.actions = cfg.actions
        self._last: list[dict | None] = [None] * self.n
        self._rng = torch.Generator()
        self._rng.manual_seed(0 if seed is None else int(seed))
        self._make_specs()

    # ------------------------------------------------------------------ specs
    def _make_specs(self) -> None:
        B = tuple(self.batch_size)
        c = self.cfg.camera
        H, W = c.height, c.width
        A = len(self.cfg.affordances)
        n_act = len(self.actions)
        dev = self.device
        self.observation_spec = Composite(
            {
                keys.RGB: Bounded(0, 255, B + (3, H, W), dtype=torch.uint8, device=dev),
                keys.DEPTH: Bounded(0.0, c.far * 2.0, B + (1, H, W), dtype=torch.float32, device=dev),
                # integer keys are Unbounded: TorchRL maps an integer Bounded spec to a float32 gym Box
                keys.INSTANCE: Unbounded(B + (1, H, W), dtype=torch.int32, device=dev),
                keys.AFFORDANCE: Bounded(0, 1, B + (A, H, W), dtype=torch.uint8, device=dev),
                keys.ACTION_MASK: Binary(n=n_act, shape=B + (n_act,), dtype=torch.bool, device=dev),
                keys.K: Unbounded(B + (3, 3), dtype=torch.float32, device=dev),
                keys.T_WORLD_CAM: Unbounded(B + (4, 4), dtype=torch.float32, device=dev),
                keys.T_WORLD_OBJ: Unbounded(B + (self.cfg.max_ids, 4, 4), dtype=torch.float32, device=dev),
                keys.HELD_OBJECT: Unbounded(B, dtype=torch.int64, device=dev),
                keys.ACTION_SUCCESS: Binary(n=1, shape=B + (1,), dtype=torch.bool, device=dev),
                **{k: Unbounded(B + (1,), dtype=torch.float32, device=dev) for k in _FLOAT_KEYS},
                **{k: Unbounded(B + (1,), dtype=torch.int64, device=dev) for k in _INT_KEYS},
            },
            shape=B,
            device=dev,
        )
        self.action_spec = Categorical(n_act, shape=B, dtype=torch.int64, device=dev)
        self.reward_spec = Unbounded(B + (1,), dtype=torch.float32, device=dev)
        self.full_done_spec = Composite(
            {k: Categorical(2, B + (1,), dtype=torch.bool, device=dev) for k in (keys.DONE, keys.TERMINATED, keys.TRUNCATED)},
            shape=B, device=dev,
        )

    # ------------------------------------------------------------------ TorchRL hooks
    def _set_seed(self, seed: int | None) -> None:
        self._rng.manual_seed(0 if seed is None else int(seed))

    def _draw_seed(self) -> int:
        return int(torch.randint(0, 2**31 - 1, (1,), generator=self._rng).item())

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        self._check_open()
        mask = None
        if tensordict is not None and "_reset" in tensordict.keys():
            mask = tensordict.get("_reset").reshape(-1).tolist()
        for i, world in enumerate(self.worlds):
            if mask is None or mask[i] or self._last[i] is None:
                self._last[i] = world.reset(self._draw_seed())
        return self._pack(self._last, with_reward=False)

    def _check_open(self) -> None:
        if getattr(self, "_closed", False):  # not EnvBase.is_closed: that one is True until first use
            raise RuntimeError("this KitchenEnv is closed (close() was called): make a new one")

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        self._check_open()
        # no auto-reset: a finished episode must be reset (TorchRL's rollout and collectors do, by index)
        ended = [i for i, o in enumerate(self._last) if o is not None and o["truncated"]]
        if ended:
            raise RuntimeError(f"the episode of env {ended} ended (max_steps={self.cfg.max_steps}): reset it before "
                               "stepping again (env.reset(), or a '_reset' mask for those envs)")
        action = tensordict.get(keys.ACTION, None)
        if action is None:
            raise KeyError(f"the tensordict has no {keys.ACTION!r} entry: set one index per env into "
                           f"{list(self.actions)}")
        if action.dtype.is_floating_point or action.dtype == torch.bool:
            raise TypeError(f"action must be an integer tensor (indices into {list(self.actions)}), got {action.dtype}")
        if tuple(action.shape) != tuple(self.batch_size):
            raise ValueError(f"action must have shape {tuple(self.batch_size)} (one index per env), "
                             f"got {tuple(action.shape)}")
        acts = action.reshape(-1).tolist()
        bad = [a for a in acts if not 0 <= a < len(self.actions)]
        if bad:
            raise ValueError(f"action out of range: {bad}; valid are 0..{len(self.actions) - 1} "
                             f"({', '.join(f'{i}={a}' for i, a in enumerate(self.actions))})")
        for i, (world, a) in enumerate(zip(self.worlds, acts)):
            self._last[i] = world.step(a)
        faults.point("env.step")  # tests: a signal or a death mid-collection
        return self._pack(self._last, with_reward=True)

    # ------------------------------------------------------------------ packing
    _ARRAY_KEYS = (keys.RGB, keys.DEPTH, keys.INSTANCE, keys.AFFORDANCE, keys.ACTION_MASK, keys.K, keys.T_WORLD_CAM,
                   keys.T_WORLD_OBJ)

    def _pack(self, obs: list[dict], with_reward: bool) -> TensorDictBase:
        """Stack per-world numpy observations into one TensorDict (few, large copies)."""
        if self.batched:
            out = {k: torch.from_numpy(np.stack([o[k] for o in obs])) for k in self._ARRAY_KEYS}
        else:
            out = {k: torch.from_numpy(np.ascontiguousarray(obs[0][k])) for k in self._ARRAY_KEYS}
        # scalar fields: one small array per dtype, then views
        floats = torch.from_numpy(np.array([[o[k] for k in _FLOAT_KEYS] for o in obs], dtype=np.float32))
        ints = torch.from_numpy(np.array([[o[k] for k in _INT_KEYS] + [o[keys.HELD_OBJECT]] for o in obs],
                                         dtype=np.int64))
        flags = torch.from_numpy(np.array([[o[keys.ACTION_SUCCESS], o[keys.TRUNCATED]] for o in obs], dtype=bool))
        if not self.batched:
            floats, ints, flags = floats[0], ints[0], flags[0]
        for j, k in enumerate(_FLOAT_KEYS):
            out[k] = floats[..., j : j + 1]
        for j, k in enumerate(_INT_KEYS):
            out[k] = ints[..., j : j + 1]
        out[keys.HELD_OBJECT] = ints[..., -1]
        out[keys.ACTION_SUCCESS] = flags[..., 0:1]
        truncated = flags[..., 1:2]
        out[keys.TRUNCATED] = truncated
        out[keys.TERMINATED] = torch.zeros_like(truncated)
        out[keys.DONE] = truncated.clone()
        if with_reward:  # the unweighted default (module docstring); weighting is the reward transform's job
            out[keys.REWARD] = out[keys.NEW_INTERACTION] + out[keys.NEW_CELL]
        return TensorDict(out, batch_size=self.batch_size, device=self.device)

    # ------------------------------------------------------------------ conveniences
    @property
    def kitchens(self):
        """The current :class:`~imap.sim.kitchen.Kitchen` of each env (ground truth)."""
        return [w.kitchen for w in self.worlds]

    def close(self, *, raise_if_closed: bool = True) -> None:  # noqa: D102
        for w in getattr(self, "worlds", []):
            w.close()
        self.worlds = []
        self._closed = True
        super().close(raise_if_closed=raise_if_closed)


def make_env(config: Mapping[str, Any] | WorldConfig | None = None, num_envs: int | None = 1, **kwargs) -> KitchenEnv:
    """A picklable factory (for ``ParallelEnv`` and collector workers): ``make_env(cfg)`` builds a KitchenEnv."""
    return KitchenEnv(config, num_envs=num_envs, **kwargs)
