"""The policy network of a training config: the one place that turns ``cfg`` into modules, shared
by the trainer and the checkpoint loader (which must not import the trainer)."""

from __future__ import annotations

from imap.config import to_container
from imap.factory import world_options
from imap.models.policy import PolicyModules, make_policy


def obs_shape(cfg) -> tuple[int, tuple[int, int], int]:
    """(channels, (H, W), n_actions) of the training observation for ``cfg``."""
    from imap.envs.kitchen_env import world_config

    wc = world_config(world_options(cfg.env))
    return 3 + len(wc.affordances), (wc.camera.height, wc.camera.width), len(wc.actions)


def build_modules(cfg) -> PolicyModules:
    """The paper's CNN actor-critic for ``cfg`` (its env decides inputs and actions, ``model`` the rest)."""
    c, hw, n = obs_shape(cfg)
    return make_policy(c, hw, n, to_container(cfg.model), obs_key=None)


def actor_copy(modules: PolicyModules, cfg, device, separate: bool | None = None) -> PolicyModules:
    """The policy the collectors and the evaluation run: ``modules`` themselves with a CPU learner,
    else (or with ``separate``) a CPU copy with the same weights (TorchRL's collectors step CPU envs;
    the trainer pushes the learner's weights to it after every update,
    :meth:`imap.rl.trainer.Trainer.push_weights`). Building the copy leaves the global RNG as it was,
    so a run samples the same actions whichever device learns."""
    import torch

    if not (device.type != "cpu" if separate is None else separate):
        return modules
    with torch.random.fork_rng():
        actor = build_modules(cfg)
    actor.load_state_dict(modules.state_dict())
    return actor
