"""Gymnasium registration: ``gymnasium.make("imap/Kitchen-v0", config={...})``.

Importing :mod:`imap.envs` (or this module) registers the id. The gymnasium env wraps an
unbatched :class:`~imap.envs.KitchenEnv` and returns numpy dictionaries, so Stable-Baselines3-style
code can use it directly.

TorchRL's own ``EnvBase.register_gym`` wrapper (0.15) does not seed gymnasium's ``np_random`` and
returns rewards and flags as arrays, so it fails ``gymnasium.utils.env_checker.check_env``; this
thin wrapper keeps TorchRL's spec → space conversion and fixes those two points, and a third: that
conversion declares integer ``Bounded`` specs (``rgb``, ``affordance``: uint8) as float32 boxes, so
the boxes here take the dtype of the spec again.

Actions are integers (Python ``int``, a numpy integer or a 0-d integer array/tensor); ``bool``,
float and string actions raise ``TypeError``. After ``terminated or truncated`` (or ``close()``),
``step`` raises until ``reset()``: there is no auto-reset (``gymnasium.make_vec`` gives several envs).
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import gymnasium
import numpy as np
import torch
from torchrl.envs.libs.gym import _torchrl_to_gym_spec_transform
from torchrl.envs.utils import step_mdp

from imap import keys
from imap.envs.kitchen_env import KitchenEnv
from imap.sim.world import WorldConfig

GYM_ID = "imap/Kitchen-v0"


class KitchenGymEnv(gymnasium.Env):
    """A gymnasium view of one :class:`~imap.envs.KitchenEnv` (dict observations, discrete actions).

    Examples:
        >>> import gymnasium, imap.envs.gym                                            # doctest: +SKIP
        >>> env = gymnasium.make("imap/Kitchen-v0", config={"scenes": "tiny_kitchen"})  # doctest: +SKIP
        >>> obs, info = env.reset(seed=0)                                              # doctest: +SKIP
    """

    metadata = {"render_modes": ["rgb_array"]}

    def __init__(self, config=None, render_mode: str | None = None, **kwargs):
        if config is not None and not isinstance(config, (Mapping, WorldConfig)):
            raise TypeError(f"config must be a mapping of env options (e.g. {{'scenes': {config!r}}}) or a "
                            f"WorldConfig, got {type(config).__name__} {config!r}")
        if render_mode not in (None, *self.metadata["render_modes"]):
            raise ValueError(f"render_mode must be None or one of {self.metadata['render_modes']} (imap renders "
                             f"off-screen; there is no window), got {render_mode!r}")
        if kwargs.get("num_envs", None) is not None:
            raise ValueError(f"imap/Kitchen-v0 is one unbatched env: num_envs={kwargs['num_envs']!r} is not an option; "
                             "use gymnasium.make_vec('imap/Kitchen-v0', num_envs=N, ...) for several")
        for k in ("alpha", "beta"):
            if k in kwargs and (isinstance(kwargs[k], bool) or not isinstance(kwargs[k], (int, float))
                                or not math.isfinite(kwargs[k])):
                raise ValueError(f"{k} must be a finite number, got {kwargs[k]!r}")
        kwargs["num_envs"] = None
        self.torchrl_env = KitchenEnv(config, **kwargs)
        self.observation_space = _spaces_with_spec_dtypes(
            _torchrl_to_gym_spec_transform(self.torchrl_env.observation_spec), self.torchrl_env.observation_spec)
        self.action_space = gymnasium.spaces.Discrete(len(self.torchrl_env.actions))
        self.render_mode = render_mode
        self._td = None

    def _action(self, action) -> int:
        """``action`` as an index, or a TypeError/ValueError saying what is accepted."""
        n = len(self.torchrl_env.actions)
        valid = f"an integer in 0..{n - 1} ({', '.join(f'{i}={a}' for i, a in enumerate(self.torchrl_env.actions))})"
        a = action
        if isinstance(a, (np.ndarray, torch.Tensor)) and a.ndim == 0:
            a = a.item()
        if isinstance(a, (bool, np.bool_)) or not isinstance(a, (int, np.integer)):
            raise TypeError(f"action must be {valid}, got {type(action).__name__} {action!r}")
        if not 0 <= int(a) < n:
            raise ValueError(f"action must be {valid}, got {int(a)}")
        return int(a)

    @staticmethod
    def _numpy(td) -> dict:
        return {k: v.numpy() for k, v in td.items() if k in _OBS_KEYS}

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        if seed is not None:
            self.torchrl_env.set_seed(seed)
        self._td = self.torchrl_env.reset()
        return self._numpy(self._td), {}

    def step(self, action):
        if self._td is None:
            raise RuntimeError("call reset() before step()")
        td = self._td.set(keys.ACTION, torch.as_tensor(self._action(action), dtype=torch.int64))
        td = self.torchrl_env.step(td)
        nxt = td.get("next")
        obs = self._numpy(nxt)
        reward = float(nxt.get(keys.REWARD).item())
        terminated = bool(nxt.get(keys.TERMINATED).item())
        truncated = bool(nxt.get(keys.TRUNCATED).item())
        self._td = step_mdp(td, keep_other=False)
        return obs, reward, terminated, truncated, {}

    def render(self):
        if self._td is None:
            return None
        return np.ascontiguousarray(self._td.get(keys.RGB).numpy().transpose(1, 2, 0))

    def close(self):
        # not ``is_closed``: TorchRL's EnvBase starts with it True, so the scenes were never closed
        if not getattr(self.torchrl_env, "_closed", False):
            self.torchrl_env.close(raise_if_closed=False)


def _spaces_with_spec_dtypes(space: gymnasium.spaces.Dict, spec) -> gymnasium.spaces.Dict:
    """Boxes with the dtype of their TorchRL spec (TorchRL 0.15 declares integer ``Bounded`` specs
    as float32 boxes, so gymnasium's checker warned that the uint8 ``rgb`` is not float32)."""
    out = {}
    for k, sp in space.spaces.items():
        dtype = np.dtype(str(spec[k].dtype).removeprefix("torch."))
        if isinstance(sp, gymnasium.spaces.Box) and sp.dtype != dtype and np.issubdtype(dtype, np.integer):
            sp = gymnasium.spaces.Box(sp.low.astype(dtype), sp.high.astype(dtype), sp.shape, dtype)
        out[k] = sp
    return gymnasium.spaces.Dict(out)


_OBS_KEYS: set[str] = set()


def _register() -> None:
    global _OBS_KEYS
    _OBS_KEYS = {keys.RGB, keys.DEPTH, keys.INSTANCE, keys.AFFORDANCE, keys.ACTION_MASK, keys.K, keys.T_WORLD_CAM,
                 keys.T_WORLD_OBJ, keys.HELD_OBJECT, keys.ACTION_SUCCESS, keys.NEW_INTERACTION, keys.NEW_CELL,
                 keys.INTERACTED_OBJECTS, keys.VISITED_CELLS, keys.REACHABLE_CELLS, keys.INTERACTABLE_OBJECTS}
    if GYM_ID not in gymnasium.registry:
        gymnasium.register(GYM_ID, entry_point=_make)


def _make(**kwargs) -> KitchenGymEnv:
    """The registered entry point. A function, not the class: gymnasium.make reads a class's
    ``metadata`` and answers ``render_mode="human"`` by wrapping the env in ``HumanRendering``,
    which fails with an unrelated error (no ``render_fps``); this way the env says what it supports."""
    return KitchenGymEnv(**kwargs)


_register()
