"""The global (ROI) level of ScanBot as a TorchRL env, and the learned ROI choice of :class:`AutoscanPolicy`.

:class:`GlobalScanEnv` is a "macro" env: one step = one ROI. Its action picks one of
``blocks x blocks`` (8 x 8 = 64) blocks of the egocentric quality-map crop (6 m, heading up, row 0
ahead); the goal is the free nav cell in that block nearest to the block's centre, and blocks without
a reachable cell are masked (``action_mask``). The step then runs the autoscan agent's NAVIGATE and
LOCAL levels (:class:`~imap.scanbot.autoscan.AutoscanPolicy`) in a one-env
:class:`~imap.envs.KitchenEnv` until the local loop STOPs or ``macro_steps`` low-level steps are spent.

Reward (ScanBot's terms): ``w_e * (newly explored map cells) + w_q * (quality gain, summed over the 8
view bins of every map cell in the room) - w_t * (low-level steps used)``. Observation:
``quality_map`` ``(C, 64, 64)`` (the crop) and ``action_mask`` ``(64,)``. The episode is truncated after
``max_low_steps`` low-level steps, terminated when no block is feasible.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any, Mapping

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from torch import nn
from torchrl.data import Binary, Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

from imap.planning.dstar_lite import bfs_distances
from imap.scanbot.autoscan import NAV_CELL, AutoscanPolicy

QUALITY_MAP = "quality_map"
ACTION_MASK = "action_mask"


def roi_blocks(policy: AutoscanPolicy, world, st, blocks: int) -> tuple[np.ndarray, list]:
    """Feasibility mask ``(blocks**2,)`` and goal cell (or ``None``) per block of the egocentric crop."""
    a, q = world.agent, policy.qcfg
    cell = policy.grid_cell(world)
    dist = bfs_distances(st.free, cell)
    cells = np.argwhere(st.free & np.isfinite(dist))
    yaw = a.yaw_steps * 2 * math.pi / policy.n_yaw
    dx, dy = (cells[:, 0] + 0.5) * NAV_CELL - a.x, (cells[:, 1] + 0.5) * NAV_CELL - a.y
    f = dx * math.cos(yaw) + dy * math.sin(yaw)  # ahead
    s = dx * math.sin(yaw) - dy * math.cos(yaw)  # right
    res = q.crop / q.crop_size
    row, col = q.crop_size / 2 - f / res, s / res + q.crop_size / 2  # continuous pixel coordinates
    bs = q.crop_size / blocks
    br, bc = np.floor(row / bs).astype(int), np.floor(col / bs).astype(int)
    inside = (br >= 0) & (br < blocks) & (bc >= 0) & (bc < blocks)
    goals: list = [None] * (blocks * blocks)
    best = np.full(blocks * blocks, np.inf)
    for k in np.flatnonzero(inside):
        b = br[k] * blocks + bc[k]
        d = (row[k] / bs - br[k] - 0.5) ** 2 + (col[k] / bs - bc[k] - 0.5) ** 2
        if d < best[b]:
            best[b], goals[b] = d, (int(cells[k, 0]), int(cells[k, 1]))
    return np.isfinite(best), goals


def quality_crop(policy: AutoscanPolicy, world, st) -> np.ndarray:
    """The egocentric quality-map crop ``(C, S, S)`` at the agent's camera."""
    a = world.agent
    return st.qgrid.crop(a.x, a.y, a.yaw_steps * 2 * math.pi / policy.n_yaw)


def scan_progress(st) -> tuple[int, float]:
    """(explored map cells in the room, summed view quality of the room's cells)."""
    n = st.qgrid.n
    v = st.qgrid.values.reshape(n, n, -1)
    return int(((v[..., 0] > 0) & st.inside).sum()), float(v[..., -st.qgrid.cfg.n_bins:][st.inside].sum())


class GlobalNet(nn.Module):
    """A small CNN: quality-map crop ``(C, 64, 64)`` -> ``blocks**2`` logits and a value."""

    def __init__(self, channels: int, blocks: int = 8, width: int = 32):
        super().__init__()
        self.trunk = nn.Sequential(
            nn.Conv2d(channels, width, 5, stride=2, padding=2), nn.ReLU(),
            nn.Conv2d(width, width, 3, stride=2, padding=1), nn.ReLU(),
            nn.AdaptiveAvgPool2d(blocks), nn.Flatten(), nn.Linear(width * blocks * blocks, 128), nn.ReLU())
        self.logits = nn.Linear(128, blocks * blocks)
        self.value = nn.Linear(128, 1)

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        lead = x.shape[:-3]  # any batch dims (GAE passes [envs, time])
        h = self.trunk(x.reshape(-1, *x.shape[-3:]))
        return self.logits(h).reshape(*lead, -1), self.value(h).reshape(*lead, 1)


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

    Examples:
        >>> env = GlobalScanEnv("tiny_kitchen", num_envs=1, max_low_steps=60)          # doctest: +SKIP
        >>> env.rollout(2)["next", "reward"].shape                                      # doctest: +SKIP
        torch.Size([1, 2, 1])
    """

    batch_locked = True

    def __init__(self, scenes="train", num_envs: int = 1, blocks: int = 8, macro_steps: int = 80,
                 max_low_steps: int = 400, w_e: float = 0.01, w_q: float = 0.005, w_t: float = 0.01,
                 autoscan: Mapping[str, Any] | None = None, seed: int = 0):
        super().__init__(batch_size=torch.Size([num_envs]))
        from imap.envs import KitchenEnv

        self.blocks, self.macro_steps, self.max_low_steps = int(blocks), int(macro_steps), int(max_low_steps)
        self.w_e, self.w_q, self.w_t = float(w_e), float(w_q), float(w_t)
        self.lows = [KitchenEnv({"scenes": scenes, "max_steps": 10 ** 6}, num_envs=1, seed=int(seed) + 7919 * i)
                     for i in range(num_envs)]
        self.policies = [AutoscanPolicy(e, seed=int(seed) + i, config=autoscan) for i, e in enumerate(self.lows)]
        for p in self.policies:
            p.macro = True
        self._tds: list = [None] * num_envs
        self._low_steps = np.zeros(num_envs, np.int64)
        q = self.policies[0].qcfg
        C, S, A, B = len(q.channel_names), q.crop_size, self.blocks ** 2, (num_envs,)
        self.observation_spec = Composite(
            {QUALITY_MAP: Bounded(0.0, 1.0, B + (C, S, S), dtype=torch.float32),
             ACTION_MASK: Binary(n=A, shape=B + (A,), dtype=torch.bool)}, shape=B)
        self.action_spec = Categorical(A, shape=B, dtype=torch.int64)
        self.reward_spec = Unbounded(shape=B + (1,), dtype=torch.float32)
        self.full_done_spec = Composite(
            done=Categorical(2, shape=B + (1,), dtype=torch.bool),
            terminated=Categorical(2, shape=B + (1,), dtype=torch.bool),
            truncated=Categorical(2, shape=B + (1,), dtype=torch.bool), shape=B)
        self._goals: list = [[None] * A for _ in range(num_envs)]
        self._masks = np.ones((num_envs, A), bool)

    # ------------------------------------------------------------------ hooks
    def _observe(self, i: int) -> tuple[np.ndarray, np.ndarray]:
        p, w = self.policies[i], self.lows[i].worlds[0]
        mask, goals = roi_blocks(p, w, p.state[0], self.blocks)
        self._goals[i], self._masks[i] = goals, mask
        return quality_crop(p, w, p.state[0]), mask

    def _pack(self, obs: list, extra: dict | None = None) -> TensorDict:
        crops = torch.from_numpy(np.stack([o[0] for o in obs]))
        masks = torch.from_numpy(np.stack([o[1] for o in obs]))
        masks = torch.where(masks.any(-1, keepdim=True), masks, torch.ones_like(masks))  # never all-False
        return TensorDict({QUALITY_MAP: crops, ACTION_MASK: masks, **(extra or {})}, batch_size=self.batch_size)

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
        return self._pack(obs, {"done": z.clone(), "terminated": z.clone(), "truncated": z.clone()})

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        actions = tensordict.get("action").reshape(-1).tolist()
        n = self.batch_size[0]
        rewards, term, trunc, obs = np.zeros(n, np.float32), np.zeros(n, bool), np.zeros(n, bool), []
        for i in range(n):
            used, gain_e, gain_q = self._macro_step(i, int(actions[i]))
            rewards[i] = self.w_e * gain_e + self.w_q * gain_q - self.w_t * used
            obs.append(self._observe(i))
            term[i] = not obs[-1][1].any()
            trunc[i] = self._low_steps[i] >= self.max_low_steps
        t, u = torch.from_numpy(term).unsqueeze(-1), torch.from_numpy(trunc).unsqueeze(-1)
        return self._pack(obs, {"reward": torch.from_numpy(rewards).unsqueeze(-1), "done": t | u,
                                "terminated": t, "truncated": u})

    def _macro_step(self, i: int, action: int) -> tuple[int, int, float]:
        """Go to the ROI of ``action`` and scan it; returns (low-level steps, explored cells, quality gain)."""
        p, env, st = self.policies[i], self.lows[i], self.policies[i].state[0]
        e0, q0 = scan_progress(st)
        goal = self._goals[i][action] if 0 <= action < len(self._goals[i]) else None
        if goal is None:  # an infeasible action: the agent's own cell (a look around)
            goal = p.grid_cell(env.worlds[0])
        st.forced_goal, st.awaiting_roi, st.mode = goal, False, "global"
        used = 0
        while used < self.macro_steps and self._low_steps[i] < self.max_low_steps:
            act = p.decide(self._tds[i])
            if st.awaiting_roi:  # the local loop stopped: the ROI is done
                break
            td = self._tds[i].clone(False)
            td.set("action", act)
            self._tds[i] = env.step(td).get("next")
            p.observe_td(self._tds[i])
            used += 1
            self._low_steps[i] += 1
        e1, q1 = scan_progress(st)
        return used, e1 - e0, q1 - q0

    def _set_seed(self, seed: int | None) -> None:
        self.rng = torch.Generator().manual_seed(int(seed or 0))

    def close(self, *args, **kwargs) -> None:
        for e in self.lows:
            e.close()
        super().close(*args, **kwargs)


# --------------------------------------------------------------------------- the learned ROI choice
class _LoadedGlobal:
    def __init__(self, net: GlobalNet, blocks: int):
        self.net, self.blocks = net, blocks


def load_global_policy(path: str | Path) -> _LoadedGlobal:
    """The :class:`GlobalNet` of a :mod:`imap.scanbot.train_global` checkpoint."""
    from imap.rl.checkpoint import load_checkpoint

    ckpt = load_checkpoint(Path(path))  # weights_only=True
    if not isinstance(ckpt, dict) or ckpt.get("kind") != "scanbot_global":
        raise ValueError(f"{path} is not a scanbot global-policy checkpoint (train it with imap.scanbot.train_global)")
    net = GlobalNet(int(ckpt["channels"]), int(ckpt["blocks"]), int(ckpt["width"]))
    net.load_state_dict(ckpt["net"])
    net.eval()
    return _LoadedGlobal(net, int(ckpt["blocks"]))


@torch.no_grad()
def choose_roi_learned(policy: AutoscanPolicy, world, st) -> tuple[int, int] | None:
    """The feasible block of the largest logit (``None`` when no block is feasible)."""
    g = policy.global_net
    mask, goals = roi_blocks(policy, world, st, g.blocks)
    if not mask.any():
        return None
    logits, _ = g.net(torch.from_numpy(quality_crop(policy, world, st))[None])
    logits = logits[0].masked_fill(~torch.from_numpy(mask), float("-inf"))
    return goals[int(logits.argmax())]
