"""The gymnasium envs of ``gymnasium.make("imap/Kitchen-v0", config={...}, alpha=..., beta=...)``.

Importing :mod:`imap.envs.gym` registers the id, with entry points here (an
assembly-layer module: it builds through :mod:`imap.factory`). The gymnasium env is one kitchen
built by :func:`imap.factory.build_env` — the one place an env is built from a config — with the
reward section given as keywords, so its reward is the training reward ``R_tot = alpha * R_int +
beta * R_nav (+ voxel_gain * <voxel_key>)`` with the paper's weights by default (alpha 1, beta 0.2),
and it returns numpy data, so Stable-Baselines3-style code can use it directly
(``examples/sb3_ppo.py``).

Observations (``observation=``):

* ``"full"`` (default): a dict of every observation key of :class:`~imap.envs.KitchenEnv`
  (``rgb``, ``affordance`` — 0/1 —, ``action_mask``, ``depth``, ``instance``, poses, ``K``, ...).
* ``"policy"``: what a policy may see — ``image``, the paper's 5-channel uint8 image (RGB, then the
  take and put channels as 0/255, as the original stacks them: an image box SB3 recognises) and
  ``action_mask`` (``MultiBinary``); the ground truth (depth, instance, poses, ``K``) only in
  ``info["ground_truth"]``.
* ``"image"``: the ``image`` box alone (SB3's ``CnnPolicy``, the paper's setting).

``info`` carries, every step, ``object_coverage`` and ``position_coverage`` (OC/PC so far, for SB3's
``Monitor(info_keywords=...)``), the reward terms ``reward_int``, ``reward_nav`` (and
``reward_voxel``), ``action_success`` and ``action_mask``; ``action_masks()`` answers sb3-contrib's
``MaskablePPO``.

TorchRL's own ``EnvBase.register_gym`` wrapper (0.15) does not seed gymnasium's ``np_random`` and
returns rewards and flags as arrays, so it fails ``gymnasium.utils.env_checker.check_env``; this
thin wrapper keeps TorchRL's spec → space conversion and fixes those two points, and a third: that
conversion declares integer ``Bounded`` specs (``rgb``, ``affordance``: uint8) as float32 boxes, so
the boxes here take the dtype of the spec again.

Actions are integers (Python ``int``, a numpy integer or a 0-d integer array/tensor); ``bool``,
float and string actions raise ``TypeError``. After ``terminated or truncated`` (or ``close()``),
``step`` raises until ``reset()``: there is no auto-reset. ``gymnasium.make_vec("imap/Kitchen-v0",
num_envs=N, ...)`` gives :class:`KitchenVectorEnv`: N kitchens in one batched env, autoreset
``SAME_STEP``.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping

import gymnasium
import numpy as np
import torch
from torchrl.envs.libs.gym import _torchrl_to_gym_spec_transform
from torchrl.envs.utils import step_mdp

from imap import keys
from imap.schema import RewardSection
from imap.sim.world import WorldConfig

GYM_ID = "imap/Kitchen-v0"
OBSERVATIONS = ("full", "policy", "image")
REWARD_DEFAULTS = dataclasses.asdict(RewardSection())  # the schema's (imap/schema.py), the paper's
_GROUND_TRUTH = (keys.DEPTH, keys.INSTANCE, keys.K, keys.T_WORLD_CAM, keys.T_WORLD_OBJ, keys.HELD_OBJECT)


class KitchenGymEnv(gymnasium.Env):
    """A gymnasium view of one kitchen with imap's reward (dict or image observations, discrete actions).

    Args:
        config: env options (a mapping, e.g. ``{"scenes": "tiny_kitchen"}``, or a
            :class:`~imap.sim.world.WorldConfig`).
        render_mode: ``None`` or ``"rgb_array"``.
        alpha, beta, voxel_gain, voxel_key: the reward section (:class:`imap.schema.RewardSection`'s defaults, the
            paper's); ``voxel_gain > 0`` maps in the env (``mapping``: the mapping section).
        observation: ``"full"``, ``"policy"`` or ``"image"`` (module docstring).

    Examples:
        >>> import gymnasium, imap.envs.gym                                            # doctest: +SKIP
        >>> env = gymnasium.make("imap/Kitchen-v0", config={"scenes": "tiny_kitchen"},  # doctest: +SKIP
        ...                      observation="image")
        >>> obs, info = env.reset(seed=0); obs.shape, info["object_coverage"]          # doctest: +SKIP
        ((5, 80, 80), 0.0)
    """

    metadata = {"render_modes": ["rgb_array"]}

    def __init__(self, config=None, render_mode: str | None = None, *, alpha: float = REWARD_DEFAULTS["alpha"],
                 beta: float = REWARD_DEFAULTS["beta"], voxel_gain: float = REWARD_DEFAULTS["voxel_gain"],
                 voxel_key: str = REWARD_DEFAULTS["voxel_key"], observation: str = "full",
                 mapping: Mapping | None = None, **kwargs):
        if config is not None and not isinstance(config, (Mapping, WorldConfig)):
            raise TypeError(f"config must be a mapping of env options (e.g. {{'scenes': {config!r}}}) or a "
                            f"WorldConfig, got {type(config).__name__} {config!r}")
        if render_mode not in (None, *self.metadata["render_modes"]):
            raise ValueError(f"render_mode must be None or one of {self.metadata['render_modes']} (imap renders "
                             f"off-screen; there is no window), got {render_mode!r}")
        if kwargs.get("num_envs", None) is not None:
            raise ValueError(f"imap/Kitchen-v0 is one unbatched env: num_envs={kwargs['num_envs']!r} is not an option; "
                             "use gymnasium.make_vec('imap/Kitchen-v0', num_envs=N, ...) for several")
        kwargs.pop("num_envs", None)
        batch = int(kwargs.pop("_num_envs", 1))  # KitchenVectorEnv: the same env with a batch of kitchens
        for k, v in (("alpha", alpha), ("beta", beta), ("voxel_gain", voxel_gain)):
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ValueError(f"{k} must be a finite number, got {v!r}")
        if observation not in OBSERVATIONS:
            raise ValueError(f"observation must be one of {', '.join(OBSERVATIONS)}, got {observation!r}")
        from imap.factory import build_env

        env = dataclasses.asdict(config) if isinstance(config, WorldConfig) else dict(config or {})
        env.update(kwargs)  # env options as keywords (scenes=..., max_steps=...), as KitchenEnv takes them
        self.reward = {"alpha": float(alpha), "beta": float(beta), "voxel_gain": float(voxel_gain),
                       "voxel_key": voxel_key}
        cfg = {"env": env, "reward": self.reward, "mapping": dict(mapping or {})}
        # one kitchen (a batch of 1, squeezed here); no ActionMask: the mask is an observation
        self.torchrl_env = build_env(cfg, num_envs=batch, seed=0, masked_actions=False)
        self.base = self.torchrl_env.base_env
        self.observation_mode = observation
        from torchrl.data import Composite

        spec = self.torchrl_env.observation_spec[0]
        full = Composite({k: spec[k] for k in spec.keys() if k in _OBS_KEYS}, shape=spec.shape)
        self._full_space = _spaces_with_spec_dtypes(_torchrl_to_gym_spec_transform(full), full)
        self.channels = len(self.base.cfg.affordances)
        H, W = self._full_space[keys.RGB].shape[-2:]
        image = gymnasium.spaces.Box(0, 255, (3 + self.channels, H, W), np.uint8)
        n = len(self.base.actions)
        self.observation_space = {"full": self._full_space, "image": image,
                                  "policy": gymnasium.spaces.Dict({"image": image,
                                                                   keys.ACTION_MASK: gymnasium.spaces.MultiBinary(n)})
                                  }[observation]
        self.action_space = gymnasium.spaces.Discrete(n)
        self.render_mode = render_mode
        self._td = None

    def _action(self, action) -> int:
        """``action`` as an index, or a TypeError/ValueError saying what is accepted."""
        names = self.base.actions
        n = len(names)
        valid = f"an integer in 0..{n - 1} ({', '.join(f'{i}={a}' for i, a in enumerate(names))})"
        a = action
        if isinstance(a, (np.ndarray, torch.Tensor)) and a.ndim == 0:
            a = a.item()
        if isinstance(a, (bool, np.bool_)) or not isinstance(a, (int, np.integer)):
            raise TypeError(f"action must be {valid}, got {type(action).__name__} {action!r}")
        if not 0 <= int(a) < n:
            raise ValueError(f"action must be {valid}, got {int(a)}")
        return int(a)

    def _observe(self, td) -> tuple:
        """(observation, info) of the squeezed tensordict ``td`` in this env's observation mode."""
        return _observe(self, td)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        if seed is not None:
            self.torchrl_env.set_seed(seed)
        self._td = self.torchrl_env.reset()
        return self._observe(self._td[0])

    def step(self, action):
        if self._td is None:
            raise RuntimeError("call reset() before step()")
        td = self._td.set(keys.ACTION, torch.full((1,), self._action(action), dtype=torch.int64))
        td = self.torchrl_env.step(td)
        nxt = td.get("next")[0]
        obs, info = self._observe(nxt)
        reward = float(nxt.get(keys.REWARD).item())
        terminated = bool(nxt.get(keys.TERMINATED).item())
        truncated = bool(nxt.get(keys.TRUNCATED).item())
        self._td = step_mdp(td, keep_other=False)
        return obs, reward, terminated, truncated, info

    def action_masks(self) -> np.ndarray:
        """The feasible actions now (sb3-contrib's ``MaskablePPO`` asks for them)."""
        if self._td is None:
            raise RuntimeError("call reset() before action_masks()")
        return self._td.get(keys.ACTION_MASK)[0].numpy().astype(bool)

    def render(self):
        if self._td is None:
            return None
        return np.ascontiguousarray(self._td.get(keys.RGB)[0].numpy().transpose(1, 2, 0))

    def close(self):
        # not ``is_closed``: TorchRL's EnvBase starts with it True, so the scenes were never closed
        if not getattr(self.base, "_closed", False):
            self.torchrl_env.close(raise_if_closed=False)


def _observe(env, td) -> tuple:
    """(observation, info) of ``td`` (one kitchen, or a batch: every array then has the batch first)
    in ``env``'s observation mode (``env``: a :class:`KitchenGymEnv` or :class:`KitchenVectorEnv`)."""
    full = {k: td.get(k).numpy() for k in env._full_space.spaces}
    num = (lambda k: td.get(k).numpy().astype(np.float64).reshape(td.batch_size)) if td.batch_dims else \
          (lambda k: float(td.get(k)))
    info = {"object_coverage": num(keys.OBJECT_COVERAGE), "position_coverage": num(keys.POSITION_COVERAGE),
            "action_success": td.get(keys.ACTION_SUCCESS).numpy().reshape(td.batch_size).astype(bool)
            if td.batch_dims else bool(td.get(keys.ACTION_SUCCESS)), keys.ACTION_MASK: full[keys.ACTION_MASK]}
    r = env.reward
    info["reward_int"] = r["alpha"] * num(keys.NEW_INTERACTION)
    info["reward_nav"] = r["beta"] * num(keys.NEW_CELL)
    if r["voxel_gain"] > 0 and r["voxel_key"] in td.keys():
        info["reward_voxel"] = r["voxel_gain"] * num(r["voxel_key"])
    if env.observation_mode == "full":
        return full, info
    info["ground_truth"] = {k: full[k] for k in _GROUND_TRUTH}
    image = np.concatenate([full[keys.RGB], full[keys.AFFORDANCE] * np.uint8(255)], axis=-3)
    if env.observation_mode == "image":
        return image, info
    return {"image": image, keys.ACTION_MASK: full[keys.ACTION_MASK].astype(np.int8)}, info


class KitchenVectorEnv(gymnasium.vector.VectorEnv):
    """``gymnasium.make_vec("imap/Kitchen-v0", num_envs=N, ...)``: N kitchens in one batched
    :class:`~imap.envs.KitchenEnv` (one process, one render pass per step; not N envs), with the
    keywords of :class:`KitchenGymEnv`. Autoreset ``SAME_STEP``: a kitchen whose episode ended is
    reset in the same ``step`` (TorchRL's ``step_and_maybe_reset``); its last observation is in
    ``infos["final_obs"]`` (masked by ``infos["_final_obs"]``), ``infos["final_info"]`` holds its OC/PC."""

    metadata = {"autoreset_mode": gymnasium.vector.AutoresetMode.SAME_STEP}

    def __init__(self, num_envs: int = 1, config=None, *, alpha: float = REWARD_DEFAULTS["alpha"],
                 beta: float = REWARD_DEFAULTS["beta"], voxel_gain: float = REWARD_DEFAULTS["voxel_gain"],
                 voxel_key: str = REWARD_DEFAULTS["voxel_key"], observation: str = "full",
                 mapping: Mapping | None = None, **kwargs):
        if isinstance(num_envs, bool) or not isinstance(num_envs, int) or num_envs < 1:
            raise ValueError(f"num_envs must be a positive integer, got {num_envs!r}")
        kwargs.pop("render_mode", None)
        one = KitchenGymEnv.__new__(KitchenGymEnv)  # the checks and spaces of one kitchen, built batched
        KitchenGymEnv.__init__(one, config, alpha=alpha, beta=beta, voxel_gain=voxel_gain, voxel_key=voxel_key,
                               observation=observation, mapping=mapping, _num_envs=num_envs, **kwargs)
        self.one, self.torchrl_env, self.base = one, one.torchrl_env, one.base
        self.reward, self.observation_mode, self._full_space = one.reward, one.observation_mode, one._full_space
        self.num_envs = num_envs
        self.single_observation_space, self.single_action_space = one.observation_space, one.action_space
        self.observation_space = gymnasium.vector.utils.batch_space(one.observation_space, num_envs)
        self.action_space = gymnasium.vector.utils.batch_space(one.action_space, num_envs)
        self._td = None

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        if seed is not None:
            self.torchrl_env.set_seed(seed)
        self._td = self.torchrl_env.reset()
        return _observe(self, self._td)

    def step(self, actions):
        if self._td is None:
            raise RuntimeError("call reset() before step()")
        a = np.asarray(actions)
        if a.shape != (self.num_envs,) or not np.issubdtype(a.dtype, np.integer) or \
                not ((a >= 0) & (a < self.single_action_space.n)).all():
            raise ValueError(f"actions must be {self.num_envs} integers in 0..{self.single_action_space.n - 1}, "
                             f"got {actions!r}")
        self._td.set(keys.ACTION, torch.as_tensor(a, dtype=torch.int64))
        td, self._td = self.torchrl_env.step_and_maybe_reset(self._td)
        nxt = td.get("next")
        done = (nxt.get(keys.TERMINATED) | nxt.get(keys.TRUNCATED)).reshape(-1).numpy()
        obs, infos = _observe(self, self._td)
        final_obs, step_info = _observe(self, nxt)  # the step's own frame and figures, not the reset's
        if done.any():
            infos.update(final_obs=final_obs, _final_obs=done, final_info=step_info, _final_info=done)
        for k in ("reward_int", "reward_nav", "reward_voxel", "action_success"):
            if k in step_info:
                infos[k] = step_info[k]
        reward = nxt.get(keys.REWARD).reshape(-1).numpy().astype(np.float64)
        return (obs, reward, nxt.get(keys.TERMINATED).reshape(-1).numpy().copy(),
                nxt.get(keys.TRUNCATED).reshape(-1).numpy().copy(), infos)

    def close_extras(self, **kwargs):
        self.one.close()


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


_OBS_KEYS = {keys.RGB, keys.DEPTH, keys.INSTANCE, keys.AFFORDANCE, keys.ACTION_MASK, keys.K, keys.T_WORLD_CAM,
             keys.T_WORLD_OBJ, keys.HELD_OBJECT, keys.ACTION_SUCCESS, keys.NEW_INTERACTION, keys.NEW_CELL,
             keys.INTERACTED_OBJECTS, keys.VISITED_CELLS, keys.REACHABLE_CELLS, keys.INTERACTABLE_OBJECTS}


def _make(**kwargs) -> KitchenGymEnv:
    """The registered entry point. A function, not the class: gymnasium.make reads a class's
    ``metadata`` and answers ``render_mode="human"`` by wrapping the env in ``HumanRendering``,
    which fails with an unrelated error (no ``render_fps``); this way the env says what it supports."""
    return KitchenGymEnv(**kwargs)
