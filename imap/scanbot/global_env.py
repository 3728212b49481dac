"""The global (ROI) level of ScanBot as a TorchRL env.

:class:`GlobalScanEnv` is a "macro" env: one step = one ROI. Its action picks one of
``blocks x blocks`` (8 x 8 = 64) blocks of the egocentric quality-map crop
(:mod:`imap.scanbot.learned_roi`: the goal is the free nav cell in that block nearest to the block's
centre, and blocks without a reachable cell are masked in ``action_mask``). The step then runs the
autoscan agent's NAVIGATE and LOCAL levels (:class:`~imap.scanbot.autoscan.AutoscanPolicy`) in a
one-env :class:`~imap.envs.KitchenEnv`, built by :func:`imap.factory.build_env` like every env of
imap, until the local loop STOPs or ``macro_steps`` low-level steps are spent.

Reward (ScanBot's terms): ``w_e * (newly explored map cells) + w_q * (quality gain, summed over the 8
view bins of every map cell in the room) - w_t * (low-level steps used)``. Observation:
``quality_map`` ``(C, 64, 64)`` (the crop) and ``action_mask`` ``(64,)``. The episode is truncated after
``max_low_steps`` low-level steps, terminated when no block is feasible.
"""

from __future__ import annotations

from typing import Any, Mapping

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Binary, Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

from imap import keys
from imap.factory import build_env
from imap.scanbot.autoscan import AutoscanPolicy
from imap.scanbot.learned_roi import quality_crop, roi_blocks


def scan_progress(st) -> tuple[int, float]:
    """(explored map cells in the room, summed view quality of the room's cells)."""
    g = st.qgrid
    v = g.values.reshape(g.n, g.n, -1)
    return (int(((v[..., g.channel("exploration")] > 0) & st.inside).sum()),
            float(v[..., g.quality_channels][st.inside].sum()))


class GlobalScanEnv(EnvBase):
    """ROI-level env over ``num_envs`` one-env kitchens (see the module docstring).

    Args:
        scenes: scenes of the low-level :class:`~imap.envs.KitchenEnv` (``WorldConfig.scenes``).
        num_envs: batch size.
        blocks: ROI blocks per side of the crop (``blocks**2`` actions).
        macro_steps: low-level step budget of one ROI.
        max_low_steps: low-level steps per episode.
        w_e, w_q, w_t: reward weights (per explored cell, per unit of quality, per low-level step).
        autoscan: :class:`~imap.scanbot.autoscan.AutoscanConfig` fields for the low levels.
        seed: seed of the kitchens' episodes.
        kitchen: config sections of the low-level kitchens (``env``, ``reward``, ``mapping``, as in
            ``conf/base.yaml``; ``None``: the defaults), given to :func:`imap.factory.build_env`;
            ``scenes`` and an unlimited ``max_steps`` (the macro env truncates) replace its own.

    Examples:
        >>> env = GlobalScanEnv("tiny_kitchen", num_envs=1, max_low_steps=60)          # doctest: +SKIP
        >>> env.rollout(2)["next", "reward"].shape                                      # doctest: +SKIP
        torch.Size([1, 2, 1])
    """

    batch_locked = True

    def __init__(self, scenes="train", num_envs: int = 1, blocks: int = 8, macro_steps: int = 80,
                 max_low_steps: int = 400, w_e: float = 0.01, w_q: float = 0.005, w_t: float = 0.01,
                 autoscan: Mapping[str, Any] | None = None, seed: int = 0, kitchen: Mapping[str, Any] | None = None):
        super().__init__(batch_size=torch.Size([num_envs]))
        self.blocks, self.macro_steps, self.max_low_steps = int(blocks), int(macro_steps), int(max_low_steps)
        self.w_e, self.w_q, self.w_t = float(w_e), float(w_q), float(w_t)
        # the autoscan policy picks its own actions: no ActionMask
        self.lows = [build_env(kitchen, num_envs=1, seed=int(seed) + 7919 * i,
                               env={"scenes": scenes, "max_steps": 10 ** 6}, masked_actions=False)
                     for i in range(num_envs)]
        self.policies = [AutoscanPolicy(e, seed=int(seed) + i, config=autoscan) for i, e in enumerate(self.lows)]
        for p in self.policies:
            p.macro = True
        self._tds: list = [None] * num_envs
        self._low_steps = np.zeros(num_envs, np.int64)
        q = self.policies[0].qcfg
        C, S, A, B = len(q.channel_names), q.crop_size, self.blocks ** 2, (num_envs,)
        self.observation_spec = Composite(
            {keys.QUALITY_MAP: Bounded(0.0, 1.0, B + (C, S, S), dtype=torch.float32),
             keys.ACTION_MASK: Binary(n=A, shape=B + (A,), dtype=torch.bool)}, shape=B)
        self.action_spec = Categorical(A, shape=B, dtype=torch.int64)
        self.reward_spec = Unbounded(shape=B + (1,), dtype=torch.float32)
        self.full_done_spec = Composite(
            {k: Categorical(2, shape=B + (1,), dtype=torch.bool) for k in (keys.DONE, keys.TERMINATED, keys.TRUNCATED)},
            shape=B)
        self._goals: list = [[None] * A for _ in range(num_envs)]
        self._masks = np.ones((num_envs, A), bool)

    # ------------------------------------------------------------------ hooks
    def _observe(self, i: int) -> tuple[np.ndarray, np.ndarray]:
        p, w = self.policies[i], self._world(i)
        mask, goals = roi_blocks(p, w, p.state[0], self.blocks)
        self._goals[i], self._masks[i] = goals, mask
        return quality_crop(p, w, p.state[0]), mask

    def _pack(self, obs: list, extra: dict | None = None) -> TensorDict:
        crops = torch.from_numpy(np.stack([o[0] for o in obs]))
        masks = torch.from_numpy(np.stack([o[1] for o in obs]))
        masks = torch.where(masks.any(-1, keepdim=True), masks, torch.ones_like(masks))  # never all-False
        return TensorDict({keys.QUALITY_MAP: crops, keys.ACTION_MASK: masks, **(extra or {})},
                          batch_size=self.batch_size)

    def _world(self, i: int):
        """The :class:`~imap.sim.world.KitchenWorld` of macro env ``i``."""
        return self.lows[i].base_env.worlds[0]

    def _reset(self, tensordict: TensorDictBase | None = None) -> TensorDictBase:
        which = range(self.batch_size[0])
        if tensordict is not None and "_reset" in tensordict.keys():
            which = [int(i) for i in torch.nonzero(tensordict.get("_reset").reshape(-1)).reshape(-1)]
        for i in which:
            self._tds[i] = self.lows[i].reset()
            self.policies[i].reset()
            self.policies[i].observe_td(self._tds[i])
            self._low_steps[i] = 0
        obs = [self._observe(i) for i in range(self.batch_size[0])]
        B = self.batch_size + (1,)
        z = torch.zeros(B, dtype=torch.bool)
        return self._pack(obs, {keys.DONE: z.clone(), keys.TERMINATED: z.clone(), keys.TRUNCATED: z.clone()})

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        actions = tensordict.get(keys.ACTION).reshape(-1).tolist()
        n = self.batch_size[0]
        rewards, term, trunc, obs = np.zeros(n, np.float32), np.zeros(n, bool), np.zeros(n, bool), []
        for i in range(n):
            used, gain_e, gain_q = self._macro_step(i, int(actions[i]))
            rewards[i] = self.w_e * gain_e + self.w_q * gain_q - self.w_t * used
            obs.append(self._observe(i))
            term[i] = not obs[-1][1].any()
            trunc[i] = self._low_steps[i] >= self.max_low_steps
        t, u = torch.from_numpy(term).unsqueeze(-1), torch.from_numpy(trunc).unsqueeze(-1)
        return self._pack(obs, {keys.REWARD: torch.from_numpy(rewards).unsqueeze(-1), keys.DONE: t | u,
                                keys.TERMINATED: t, keys.TRUNCATED: u})

    def _macro_step(self, i: int, action: int) -> tuple[int, int, float]:
        """Go to the ROI of ``action`` and scan it; returns (low-level steps, explored cells, quality gain)."""
        p, env, st = self.policies[i], self.lows[i], self.policies[i].state[0]
        e0, q0 = scan_progress(st)
        goal = self._goals[i][action] if 0 <= action < len(self._goals[i]) else None
        if goal is None:  # an infeasible action: the agent's own cell (a look around)
            goal = p.grid_cell(self._world(i))
        st.forced_goal, st.awaiting_roi, st.mode = goal, False, "global"
        used = 0
        while used < self.macro_steps and self._low_steps[i] < self.max_low_steps:
            act = p.decide(self._tds[i])
            if st.awaiting_roi:  # the local loop stopped: the ROI is done
                break
            td = self._tds[i].clone(False)
            td.set(keys.ACTION, act)
            self._tds[i] = env.step(td).get("next")
            p.observe_td(self._tds[i])
            used += 1
            self._low_steps[i] += 1
        e1, q1 = scan_progress(st)
        return used, e1 - e0, q1 - q0

    def _set_seed(self, seed: int | None) -> None:
        self.rng = torch.Generator().manual_seed(int(seed or 0))

    def reseed(self, seed: int) -> None:
        """Seed every kitchen's episodes and every autoscan policy's generator from ``seed``, so that
        what follows depends only on ``seed`` (the trainer calls it per update: a resume replays
        exactly what an uninterrupted run does)."""
        for i, (low, policy) in enumerate(zip(self.lows, self.policies)):
            low.set_seed(int(seed) + 7919 * i)
            policy.rng = np.random.default_rng(int(seed) + i)

    def close(self, *args, **kwargs) -> None:
        for e in self.lows:
            e.close()
        super().close(*args, **kwargs)


