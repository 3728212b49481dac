"""``RecordingSeries``: the episode's measures (OC, PC, completeness, reward) into its Rerun recording.

A sink at the end of the chain: :class:`~imap.transforms.PanopticMapping` records what the mapper
sees and fuses, but it runs before the reward and the coverage metrics; this transform comes after
them and logs their values at each step into the same recording (the mapping transform's
:meth:`~imap.transforms.PanopticMapping.recording`). It changes no key and no spec.
"""

from __future__ import annotations

import numpy as np
from tensordict import TensorDictBase
from torchrl.envs.transforms import Transform

from imap import keys
from imap.transforms.mapping import PanopticMapping

_EPISODE = {"OC": keys.OBJECT_COVERAGE, "PC": keys.POSITION_COVERAGE}
_REWARD = {"reward": keys.REWARD, "episode": keys.EPISODE_REWARD}


class RecordingSeries(Transform):
    """Log OC, PC, the objects' mean completeness, the reward and the episode's return of every
    recorded env at every step (see the module docstring).

    Args:
        mapping: the chain's :class:`~imap.transforms.PanopticMapping` (its recordings and scores).
    """

    def __init__(self, mapping: PanopticMapping):
        if not isinstance(mapping, PanopticMapping):
            raise TypeError(f"RecordingSeries needs the chain's PanopticMapping, got {type(mapping).__name__}")
        super().__init__(in_keys=[], out_keys=[])
        self.mapping = mapping

    @staticmethod
    def _column(td: TensorDictBase, key: str, n: int) -> np.ndarray | None:
        v = td.get(key, None)
        return None if v is None else v.reshape(n, -1)[:, 0].detach().cpu().numpy().astype(np.float64)

    def _call(self, next_tensordict: TensorDictBase) -> TensorDictBase:
        # imported here: rerun loads only where something is recorded (not in every env worker)
        from imap.mapping.rerun_sink import ENTITY_EPISODE, ENTITY_REWARD

        td = next_tensordict
        n = max(1, int(np.prod(td.batch_size)))
        episode = {name: self._column(td, k, n) for name, k in _EPISODE.items()}
        reward = {name: self._column(td, k, n) for name, k in _REWARD.items()}
        for i in range(n):
            sink = self.mapping.recording(i)
            if sink is None or sink.step is None:
                continue
            step = sink.step
            values = {name: col[i] for name, col in episode.items() if col is not None}
            values["completeness"] = self.mapping.completeness_of_objects(i)
            sink.log_scalars(step, values, root=ENTITY_EPISODE)
            sink.log_scalars(step, {name: col[i] for name, col in reward.items() if col is not None}, root=ENTITY_REWARD)
        return next_tensordict

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        return tensordict_reset

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        return tensordict  # offline data has no recording
