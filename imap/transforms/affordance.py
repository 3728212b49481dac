"""``LearnedAffordance``: the policy's affordance channels from a network instead of the simulator.

``env.affordance: learned`` makes :func:`imap.factory.build_env` load the model file
(:func:`imap.models.affordance.load_affordance_model`) and put this transform first in the chain
(after ``InitTracker``): it runs the network on each step's ``rgb`` and ``depth``, batched over the
envs of the process (each env worker loads the model once), and overwrites the ``take`` and ``put``
channels of ``affordance`` with its thresholded output. Everything after it, the policy's
observation included, sees only what the network says. The action mask is not touched: with
``model.masked_actions`` it still comes from the simulator (the paper setting trains without masks).
"""

from __future__ import annotations

from collections.abc import Mapping

import torch
from tensordict import TensorDictBase
from torch import nn
from torchrl.envs.transforms import Transform

from imap import keys


class LearnedAffordance(Transform):
    """Overwrite the env's affordance channels that ``net`` predicts with its thresholded output.

    Args:
        net: a module with ``channels`` (names) and ``probabilities(rgb, depth_m) -> (N, C, H, W)``
            (:class:`~imap.models.affordance.AffordanceUNet`).
        thresholds: ``{channel: probability}`` at and above which a pixel says yes.
        channels: the env's affordance channels, in order (``WorldConfig.affordances``); those the
            network does not predict (open / close) are left as the simulator gives them.

    Raises:
        ValueError: a network channel the env does not have, or a channel without a threshold.
    """

    def __init__(self, net: nn.Module, thresholds: Mapping[str, float], channels: tuple[str, ...] = ("take", "put")):
        super().__init__(in_keys=[keys.RGB, keys.DEPTH], out_keys=[keys.AFFORDANCE])
        missing = [c for c in net.channels if c not in channels]
        if missing:
            raise ValueError(f"the affordance model predicts {', '.join(net.channels)}; the env has no "
                             f"{', '.join(missing)} channel (env.interaction must be true)")
        unset = [c for c in net.channels if c not in thresholds]
        if unset:
            raise ValueError(f"the affordance model has no threshold for {', '.join(unset)}")
        self.net = net.eval()
        self.index = [list(channels).index(c) for c in net.channels]
        self.register_buffer("thresholds", torch.tensor([float(thresholds[c]) for c in net.channels]).reshape(1, -1, 1, 1))

    @torch.inference_mode()
    def _predict(self, td: TensorDictBase) -> TensorDictBase:
        aff = td.get(keys.AFFORDANCE)
        shape = aff.shape
        yes = (self.net.probabilities(td.get(keys.RGB), td.get(keys.DEPTH)) >= self.thresholds).to(aff.dtype)
        out = aff.reshape(-1, *shape[-3:]).clone()
        out[:, self.index] = yes
        td.set(keys.AFFORDANCE, out.reshape(shape))
        return td

    def _call(self, next_tensordict: TensorDictBase) -> TensorDictBase:
        return self._predict(next_tensordict)

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        return self._predict(tensordict_reset)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        return self._predict(tensordict)
