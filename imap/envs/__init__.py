"""TorchRL environments."""

from imap.envs.kitchen_env import KitchenEnv, make_env

__all__ = ["KitchenEnv", "make_env"]
