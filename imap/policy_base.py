"""What every scripted or learned policy over a batched :class:`~imap.envs.KitchenEnv` shares: the
:class:`EvalPolicy` interface, the uniform :class:`RandomPolicy` and the :class:`GridWalkingPolicy`
base of the policies that walk the navigation grid cell by cell.

Both ``imap-eval`` (:mod:`imap.eval.policies`: the frontier explorer, trained checkpoints) and
ScanBot (:mod:`imap.scanbot.autoscan`) build on this module, so it sits below both of them and
imports neither (docs/architecture.md). Policies act from the observation TensorDict and, where
they say so, from privileged state of the env's worlds (the floor plan, the exact grid pose).
"""

from __future__ import annotations

import torch

from imap.sim.grid import NAV_CELL

#: Grid steps ``(di, dj)`` along yaw 0, 90, 180, 270 degrees (index = heading in quarter turns).
HEADINGS = ((1, 0), (0, 1), (-1, 0), (0, -1))

__all__ = ["EvalPolicy", "GridWalkingPolicy", "HEADINGS", "NAV_CELL", "RandomPolicy"]


class EvalPolicy:
    """A policy over a batched :class:`~imap.envs.KitchenEnv` (possibly inside a ``TransformedEnv``).

    Args:
        env: the env it acts in (``env.base_env`` is the KitchenEnv when it is transformed).
        seed: seed of the policy's own generators (it never reads the global RNGs).
    """

    def __init__(self, env, seed: int):
        self.env = env
        self.base = env.base_env if hasattr(env, "base_env") else env
        self.n = self.base.n
        self.actions = tuple(self.base.actions)

    def reset(self) -> None:
        """Called after ``env.reset()``: a new episode in every env."""

    def act(self, td) -> torch.Tensor:
        """Actions ``(n,)`` int64 for the observation TensorDict ``td`` (batch ``[n]``)."""
        raise NotImplementedError


class RandomPolicy(EvalPolicy):
    """Uniform over all actions, from a local generator."""

    def __init__(self, env, seed: int):
        super().__init__(env, seed)
        self.gen = torch.Generator().manual_seed(int(seed))

    def act(self, td) -> torch.Tensor:
        return torch.randint(0, len(self.actions), (self.n,), generator=self.gen, dtype=torch.int64)


class GridWalkingPolicy(EvalPolicy):
    """Base of the scripted policies that walk the navigation grid cell by cell along the four
    headings of :data:`HEADINGS`: checks that the env's moves land on cell centres, and turns.

    Attributes:
        quarter: rotation steps per 90 degrees; ``n_yaw``: rotation steps per turn.
        a: action index by name.
    """

    name = "this policy"

    def __init__(self, env, seed: int):
        super().__init__(env, seed)
        cfg = self.base.cfg
        if abs(90.0 / cfg.rotate_deg - round(90.0 / cfg.rotate_deg)) > 1e-9:
            raise ValueError(f"{self.name} needs rotate_deg to divide 90 degrees, got {cfg.rotate_deg}")
        if abs(cfg.move_step - NAV_CELL) > 1e-9:
            raise ValueError(f"{self.name} moves cell by cell: it needs move_step = {NAV_CELL} (the grid cell), "
                             f"got {cfg.move_step}")
        self.quarter = int(round(90.0 / cfg.rotate_deg))
        self.n_yaw = 4 * self.quarter
        self.a = {name: i for i, name in enumerate(self.actions)}

    def _turn_towards(self, heading: int, target: int) -> int:
        """The rotation that reaches yaw step ``target`` from ``heading`` the short way."""
        diff = (target - heading) % self.n_yaw
        return self.a["rotate_left"] if diff <= self.n_yaw // 2 else self.a["rotate_right"]
