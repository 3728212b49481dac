"""Gymnasium registration: ``gymnasium.make("imap/Kitchen-v0", config={...})``.

Importing :mod:`imap.envs` (or this module) registers the id. The gymnasium env wraps an
unbatched :class:`~imap.envs.KitchenEnv` and returns numpy dictionaries, so Stable-Baselines3-style
code can use it directly.

TorchRL's own ``EnvBase.register_gym`` wrapper (0.15) does not seed gymnasium's ``np_random`` and
returns rewards and flags as arrays, so it fails ``gymnasium.utils.env_checker.check_env``; this
thin wrapper keeps TorchRL's spec → space conversion and fixes those two points.
"""

from __future__ import annotations

import gymnasium
import numpy as np
import torch
from torchrl.envs.libs.gym import _torchrl_to_gym_spec_transform
from torchrl.envs.utils import step_mdp

from imap import keys
from imap.envs.kitchen_env import KitchenEnv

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
        kwargs["num_envs"] = None
        self.torchrl_env = KitchenEnv(config, **kwargs)
        self.observation_space = _torchrl_to_gym_spec_transform(self.torchrl_env.observation_spec)
        self.action_space = gymnasium.spaces.Discrete(len(self.torchrl_env.actions))
        self.render_mode = render_mode
        self._td = None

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
        td = self._td.set(keys.ACTION, torch.as_tensor(int(action), dtype=torch.int64))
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
        if not self.torchrl_env.is_closed:
            self.torchrl_env.close()


_OBS_KEYS: set[str] = set()


def _register() -> None:
    global _OBS_KEYS
    _OBS_KEYS = {keys.RGB, keys.DEPTH, keys.INSTANCE, keys.AFFORDANCE, keys.ACTION_MASK, keys.K, keys.T_WORLD_CAM,
                 keys.T_WORLD_OBJ, keys.HELD_OBJECT, keys.ACTION_SUCCESS, keys.NEW_INTERACTION, keys.NEW_CELL,
                 keys.INTERACTED_OBJECTS, keys.VISITED_CELLS, keys.REACHABLE_CELLS, keys.INTERACTABLE_OBJECTS}
    if GYM_ID not in gymnasium.registry:
        gymnasium.register(GYM_ID, entry_point=KitchenGymEnv)


_register()
