"""The learned ROI choice of ScanBot's global level: the ROI blocks of the egocentric quality-map crop,
the :class:`GlobalNet` that scores them, and the ROI an :class:`~imap.scanbot.autoscan.AutoscanPolicy`
with a ``global_checkpoint`` walks to.

The blocks: the action of the macro env (:class:`~imap.scanbot.global_env.GlobalScanEnv`) picks one of
``blocks x blocks`` (8 x 8 = 64) blocks of the crop (6 m, heading up, row 0 ahead); the goal is the free
nav cell in that block nearest to the block's centre, and blocks without a reachable cell are
infeasible (the macro env's ``action_mask``). Both the macro env and the policy use these functions,
which read the policy's per-env state (``st``) and the world's agent pose; this module imports neither
of them.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import torch
from torch import nn

from imap.planning.dstar_lite import bfs_distances
from imap.policy_base import NAV_CELL


def roi_blocks(policy, world, st, blocks: int) -> tuple[np.ndarray, list]:
    """Feasibility mask ``(blocks**2,)`` and goal cell (or ``None``) per block of the egocentric crop of
    ``policy`` (an :class:`~imap.scanbot.autoscan.AutoscanPolicy`) with per-env state ``st`` in ``world``."""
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


def quality_crop(policy, world, st) -> np.ndarray:
    """The egocentric quality-map crop ``(C, S, S)`` at the agent's camera."""
    a = world.agent
    return st.qgrid.crop(a.x, a.y, a.yaw_steps * 2 * math.pi / policy.n_yaw)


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


# --------------------------------------------------------------------------- a trained GlobalNet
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
def choose_roi_learned(policy, world, st) -> tuple[int, int] | None:
    """The feasible block of the largest logit (``None`` when no block is feasible)."""
    g = policy.global_net
    mask, goals = roi_blocks(policy, world, st, g.blocks)
    if not mask.any():
        return None
    logits, _ = g.net(torch.from_numpy(quality_crop(policy, world, st))[None])
    logits = logits[0].masked_fill(~torch.from_numpy(mask), float("-inf"))
    return goals[int(logits.argmax())]
