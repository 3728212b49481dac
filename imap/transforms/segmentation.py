"""``LearnedSegments``: the frame's object instances from a segmentation network, for the mapper.

``mapping.segmentation: learned`` makes :func:`imap.factory.build_env` load the segmentation model
(:func:`imap.models.segmentation.load_segmentation_model`) and put this transform right before
:class:`~imap.transforms.mapping.PanopticMapping` (which then maps ``segments`` instead of the
simulator's ``instance``). It runs the network on each step's ``rgb`` and ``depth``, batched over the
envs of the process, and writes ``segments`` (int32 (..., 1, H, W): 1..n per frame, anonymous; 0: no
object). Nothing else changes: the policy still sees what it saw.
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from torchrl.data import Composite, Unbounded
from torchrl.envs.transforms import Transform

from imap import keys


class LearnedSegments(Transform):
    """Write ``segments`` from ``segmenter(rgb, depth) -> (N, H, W)`` labels
    (:class:`~imap.models.segmentation.Segmenter`)."""

    def __init__(self, segmenter) -> None:
        super().__init__(in_keys=[keys.RGB, keys.DEPTH], out_keys=[keys.SEGMENTS])
        self.segmenter = segmenter

    def _segment(self, td: TensorDictBase) -> TensorDictBase:
        depth = td.get(keys.DEPTH)
        labels = torch.from_numpy(self.segmenter(td.get(keys.RGB), depth))
        td.set(keys.SEGMENTS, labels.to(torch.int32).reshape(depth.shape))
        return td

    def _call(self, next_tensordict: TensorDictBase) -> TensorDictBase:
        return self._segment(next_tensordict)

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        return self._segment(tensordict_reset)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        return self._segment(tensordict)

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        depth = observation_spec[keys.DEPTH]
        observation_spec[keys.SEGMENTS] = Unbounded(depth.shape, dtype=torch.int32, device=observation_spec.device)
        return observation_spec
