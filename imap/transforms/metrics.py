"""``CoverageMetrics``: the paper's object coverage (OC) and position coverage (PC), every step."""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from torchrl.data import Bounded, Composite, TensorSpec

from imap import keys
from imap.transforms._base import StepTransform


def _ratio(num: torch.Tensor, den: torch.Tensor) -> torch.Tensor:
    num, den = num.to(torch.float32), den.to(torch.float32)
    return torch.where(den > 0, num / den.clamp_min(1.0), torch.zeros_like(num))


class CoverageMetrics(StepTransform):
    """Add ``object_coverage`` (OC) and ``position_coverage`` (PC), float32 ``(..., 1)``, at reset and every step.

    * OC = ``interacted_objects / interactable_objects``: objects the agent successfully took (or
      opened, with ``open_close``) at least once this episode over the objects that can be; 0 when
      the scene has none.
    * PC = ``visited_cells / reachable_cells``: grid cells visited this episode over reachable cells.

    Both are recomputed from the env's episode counters, so they are cumulative over the episode:
    the value in the ``("next", ...)`` entry of the step whose ``done`` is set is the episode's final
    coverage (read it there, e.g. ``td["next", "object_coverage"][td["next", "done"]]``). After a
    (partial) reset the reset envs start again from their reset counters (OC = 0, PC = 1 / reachable).

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> td = TensorDict({"interacted_objects": torch.tensor([1]), "interactable_objects": torch.tensor([4]),
        ...                  "visited_cells": torch.tensor([8]), "reachable_cells": torch.tensor([64])}, [])
        >>> out = CoverageMetrics()(td)
        >>> out["object_coverage"].item(), out["position_coverage"].item()
        (0.25, 0.125)
    """

    def __init__(self):
        super().__init__(
            in_keys=[keys.INTERACTED_OBJECTS, keys.INTERACTABLE_OBJECTS, keys.VISITED_CELLS, keys.REACHABLE_CELLS],
            out_keys=[keys.OBJECT_COVERAGE, keys.POSITION_COVERAGE],
        )

    def _transform_td(self, td: TensorDictBase, strict: bool) -> TensorDictBase:
        values = [td.get(k, None) for k in self.in_keys]
        if any(v is None for v in values):
            if strict and not self.missing_tolerance:
                missing = [k for k, v in zip(self.in_keys, values) if v is None]
                raise KeyError(f"{type(self).__name__}: missing {missing} in {td}")
            return td
        interacted, interactable, visited, reachable = values
        td.set(keys.OBJECT_COVERAGE, _ratio(interacted, interactable))
        td.set(keys.POSITION_COVERAGE, _ratio(visited, reachable))
        return td

    @property
    def probe_key(self):
        return keys.VISITED_CELLS

    def transform_observation_spec(self, observation_spec: TensorSpec) -> TensorSpec:
        if not isinstance(observation_spec, Composite) or keys.VISITED_CELLS not in observation_spec.keys():
            raise KeyError(f"{type(self).__name__}: {keys.VISITED_CELLS!r} not in the observation spec")
        ref = observation_spec[keys.VISITED_CELLS]
        for k in self.out_keys:
            observation_spec[k] = Bounded(0.0, 1.0, shape=ref.shape, dtype=torch.float32, device=ref.device)
        return observation_spec

    def __repr__(self) -> str:
        return f"{type(self).__name__}(out_keys={self.out_keys})"
