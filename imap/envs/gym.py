"""Gymnasium registration: ``gymnasium.make("imap/Kitchen-v0", config={...})``.

Importing this module registers the id through TorchRL's ``EnvBase.register_gym``; the gymnasium
env is unbatched and returns numpy arrays, so Stable-Baselines3-style code can use it directly.
"""

from __future__ import annotations

import gymnasium

from imap.envs.kitchen_env import KitchenEnv

GYM_ID = "imap/Kitchen-v0"


def _make_unbatched(config=None, **kwargs) -> KitchenEnv:
    kwargs.setdefault("num_envs", None)
    return KitchenEnv(config, **kwargs)


if GYM_ID not in gymnasium.registry:
    KitchenEnv.register_gym(GYM_ID, entry_point=_make_unbatched, backend="gymnasium", to_numpy=True,
                            info_keys=[])
