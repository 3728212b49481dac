"""TorchRL transforms over :class:`~imap.envs.KitchenEnv`: policy image, reward weighting, coverage metrics.

Each transform does one job and edits its specs; :func:`make_transforms` chains the usual ones.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any, Mapping

from torchrl.data import Unbounded
from torchrl.envs.transforms import (ActionMask, Compose, ExcludeTransform, InitTracker, RewardSum, StepCounter,
                                     TensorDictPrimer)

from imap import keys, lazy_getattr
from imap.transforms.metrics import CoverageMetrics
from imap.transforms.observation import AffordanceObservation
from imap.transforms.reward import InteractionNavigationReward

if TYPE_CHECKING:
    from imap.transforms.mapping import PanopticMapping

# the mapping side (Open3D) imported on first use (PEP 562), as in imap.mapping: an env without a
# mapper does not load it
_WHERE = {"MapCompleteness": "imap.transforms.mapping", "PanopticMapping": "imap.transforms.mapping",
          "QualityMapConfig": "imap.mapping.quality_grid", "QualityMap": "imap.transforms.quality_map",
          "MapRecording": "imap.transforms.recording"}


__getattr__ = lazy_getattr(__name__, _WHERE)


__all__ = ["AffordanceObservation", "CoverageMetrics", "InteractionNavigationReward", "MapCompleteness", "PanopticMapping",
           "QualityMap", "QualityMapConfig", "MapRecording", "make_transforms", "memory_primer"]

_REWARD_KEYS = ("alpha", "beta", "voxel_gain", "voxel_key")


def memory_primer(memory_size: int) -> TensorDictPrimer:
    """The ``TensorDictPrimer`` of a recurrent policy's state: ``recurrent_state`` float32
    ``(1, memory_size)`` per env, zeros at every reset; the same spec as TorchRL's
    ``GRUModule.make_tensordict_primer()`` for a one-layer GRU (tested), built here so that an env
    can be made from a config without building the network."""
    if isinstance(memory_size, bool) or not isinstance(memory_size, int) or memory_size < 1:
        raise ValueError(f"memory_size must be a positive integer, got {memory_size!r}")
    return TensorDictPrimer({keys.RECURRENT_STATE: Unbounded(shape=(1, memory_size))}, expand_specs=True)


def make_transforms(cfg_reward: Mapping[str, Any] | None = None, size: int | tuple[int, int] | None = None,
                    max_steps: int | None = None, masked_actions: bool = False,
                    mapping: PanopticMapping | None = None, observation: bool = True,
                    exclude: tuple[str, ...] = (), memory_size: int | None = None) -> Compose:
    """The standard chain for a :class:`~imap.envs.KitchenEnv` (or a batched env of them).

    In order: ``InitTracker`` (``is_init``), ``StepCounter(max_steps)`` only when ``max_steps`` is
    given (the env already truncates at its own ``max_steps``), :class:`AffordanceObservation`,
    :class:`InteractionNavigationReward` from ``cfg_reward``, :class:`CoverageMetrics`,
    ``RewardSum`` (``episode_reward``), with ``memory_size`` the recurrent state's primer
    (:func:`memory_primer`) and, with ``masked_actions``, ``ActionMask`` (random actions then respect
    ``action_mask``).

    Args:
        cfg_reward: the ``reward`` config section (``alpha``, ``beta``, ``voxel_gain``,
            ``voxel_key``); ``None`` uses the defaults (1.0, 0.2, 0.0).
        size: output ``(h, w)`` of the observation image (``None`` keeps the camera size).
        max_steps: add a ``StepCounter`` that truncates after this many steps.
        observation: add :class:`AffordanceObservation` (the trainer builds the observation inside
            its model instead, see :class:`imap.models.policy.PixelTrunk`).
        exclude: keys to drop at the end of the chain (``ExcludeTransform``), e.g. the large
            ``depth``/``instance``/``T_world_obj`` arrays a training rollout does not need.
        mapping: a :class:`PanopticMapping` to run before the reward (it writes ``voxel_gain``,
            which ``cfg_reward["voxel_gain"]`` weights), or the mapping stage as a sequence
            (``[PanopticMapping, MapCompleteness]``).
        memory_size: add :func:`memory_primer` for a recurrent policy with a state of this size.
        masked_actions: add ``ActionMask``. It must sit on the outermost env (it masks that env's
            action spec), and it raises in ``forward``: do not use this Compose as a replay-buffer
            transform.

    Raises:
        ValueError: for an unknown reward key or an invalid value.

    Examples:
        >>> from torchrl.envs import TransformedEnv
        >>> from imap.envs import KitchenEnv
        >>> env = TransformedEnv(KitchenEnv({"scenes": "tiny_kitchen"}, num_envs=2),  # doctest: +SKIP
        ...                      make_transforms({"alpha": 1.0, "beta": 0.2}, masked_actions=True))
        >>> env.rollout(5)["next", "episode_reward"].shape  # doctest: +SKIP
        torch.Size([2, 5, 1])
    """
    reward = dict(cfg_reward or {})
    bad = set(reward) - set(_REWARD_KEYS)
    if bad:
        raise ValueError(f"unknown reward option(s) {sorted(bad)}; valid: {', '.join(_REWARD_KEYS)}")
    if max_steps is not None and (isinstance(max_steps, bool) or not isinstance(max_steps, int) or max_steps < 1):
        raise ValueError(f"max_steps must be a positive integer or None, got {max_steps!r}")
    transforms = [InitTracker()]
    if max_steps is not None:
        transforms.append(StepCounter(max_steps))
    if observation:
        transforms.append(AffordanceObservation(size=size))
    if mapping is not None:
        transforms += list(mapping) if isinstance(mapping, (list, tuple)) else [mapping]
    transforms += [InteractionNavigationReward(**reward), CoverageMetrics(),
                   RewardSum(in_keys=[keys.REWARD], out_keys=[keys.EPISODE_REWARD])]
    if exclude:
        transforms.append(ExcludeTransform(*exclude))
    if memory_size is not None:
        transforms.append(memory_primer(memory_size))
    if masked_actions:
        transforms.append(ActionMask())
    return Compose(*transforms)
