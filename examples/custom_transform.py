"""Compose your own transform into imap's chain: ``DistanceTravelled``, the camera's path length.

A TorchRL transform that keeps per-env state the way imap's own do: it declares its output in the
observation spec (with the batch dimension), resets only the envs being reset, and works on a
batched env. ``check_env_specs`` verifies the spec against real steps::

    python examples/custom_transform.py --scene kitchen_eval_00 --steps 100
"""

from __future__ import annotations

import argparse

import torch
from tensordict import TensorDictBase
from torchrl.data import Composite, Unbounded
from torchrl.envs.transforms import Transform

from imap import keys

DISTANCE = "distance_travelled"  # float32 (1,), metres the camera moved this episode


class DistanceTravelled(Transform):
    """Metres the camera travelled this episode (from ``T_world_cam``), per env."""

    def __init__(self):
        super().__init__(in_keys=[keys.T_WORLD_CAM], out_keys=[DISTANCE])
        self._last: torch.Tensor | None = None  # (B, 3) last camera positions
        self._total: torch.Tensor | None = None  # (B, 1)

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        pos = tensordict_reset[keys.T_WORLD_CAM][..., :3, 3].reshape(-1, 3)
        if self._last is None or self._last.shape != pos.shape:
            self._last, self._total = pos.clone(), torch.zeros(pos.shape[0], 1)
        reset = tensordict.get("_reset", None) if tensordict is not None else None
        mask = torch.ones(pos.shape[0], dtype=torch.bool) if reset is None else reset.reshape(-1)
        self._last[mask], self._total[mask] = pos[mask], 0.0  # only the envs being reset start again
        tensordict_reset.set(DISTANCE, self._total.clone().reshape(*tensordict_reset.batch_size, 1))
        return tensordict_reset

    def _call(self, next_tensordict: TensorDictBase) -> TensorDictBase:
        pos = next_tensordict[keys.T_WORLD_CAM][..., :3, 3].reshape(-1, 3)
        self._total += (pos - self._last).norm(dim=-1, keepdim=True)
        self._last = pos.clone()
        next_tensordict.set(DISTANCE, self._total.clone().reshape(*next_tensordict.batch_size, 1))
        return next_tensordict

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        observation_spec[DISTANCE] = Unbounded(shape=(*observation_spec.shape, 1), dtype=torch.float32,
                                               device=observation_spec.device)
        return observation_spec


def main(argv: list[str] | None = None) -> torch.Tensor:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--scene", default="kitchen_eval_00")
    p.add_argument("--steps", type=int, default=100)
    p.add_argument("--envs", type=int, default=2)
    a = p.parse_args(argv)

    from torchrl.envs import TransformedEnv
    from torchrl.envs.utils import check_env_specs

    from imap.envs import KitchenEnv
    from imap.transforms import make_transforms

    chain = make_transforms({"alpha": 1.0, "beta": 0.2}, masked_actions=True)  # the paper's reward, OC, PC
    chain.insert(1, DistanceTravelled())  # anywhere after InitTracker
    env = TransformedEnv(KitchenEnv({"scenes": a.scene, "max_steps": a.steps}, num_envs=a.envs, seed=0), chain)
    try:
        check_env_specs(env)  # the declared specs match what the env really gives
        td = env.rollout(a.steps, break_when_any_done=False)  # random feasible actions (ActionMask)
    finally:
        env.close()
    dist = td["next", DISTANCE][..., -1, 0]
    print(f"{a.steps} random steps on {a.scene}: the camera travelled "
          + ", ".join(f"{d:.1f} m" for d in dist.tolist()) + f" in {a.envs} kitchens")
    return td


if __name__ == "__main__":
    main()
