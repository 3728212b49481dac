"""``RosbagRecorder``: write every episode of an env as ROS bags and panoptic_mapping's flat dataset.

A side-effect transform, like TorchRL's ``VideoRecorder`` and the Rerun recording of
:class:`~imap.transforms.mapping.PanopticMapping`: it reads the camera keys of each step and leaves
the TensorDict unchanged. The writing is done by :class:`imap.io.ros.EpisodeExporter` (formats,
topics, frames and units are documented there and in ``docs/ros.md``):

==================  ==========================  ===============================================
key                 dtype, shape                written as
==================  ==========================  ===============================================
``rgb``             uint8 (3, H, W)             ``rgb8`` image, ``<id>_color.png``
``depth``           float32 (1, H, W), metres   ``32FC1`` image, ``<id>_depth.tiff``
``instance``        int32 (1, H, W)             ``mono16`` image, ``<id>_segmentation.png``
``K``               float32 (3, 3)              ``CameraInfo`` (principal point - 0.5 px)
``T_world_cam``     float32 (4, 4)              tf ``world -> camera_optical_frame``, ``<id>_pose.txt``
``done``            bool (1,)                   ends (and finishes) the env's episode
==================  ==========================  ===============================================

Per env ``i``, episode ``k`` goes to ``<path>/env<i>_ep<kkkk>/`` (or to ``path`` itself with
``single_episode=True``). Frame 0 is the reset frame. An episode is finished — its directory
renamed into place, complete — when it is ``done``, when the env is reset, or on :meth:`dump`;
:meth:`close` (also called by ``env.close()``) drops unfinished episodes, so an interrupted run
leaves no half-written output. The id -> class table comes from the kitchen's ground truth
(``KitchenEnv.kitchens[i].infos``) at each reset.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Mapping

import numpy as np
from tensordict import TensorDictBase
from torchrl.envs.transforms import Transform

from imap import keys
from imap.transforms._base import reset_envs
from imap.io.ros import EpisodeExporter, Label, RosExportConfig, check_output_path


def kitchen_labels(kitchen) -> list[Label]:
    """The :class:`~imap.io.ros.Label` table of a :class:`~imap.sim.kitchen.Kitchen` (ids, names,
    categories, kinds from its ground truth; colours as in the Rerun recordings)."""
    from imap.io.rerun import id_color

    return [Label(int(info.id), info.name, info.category, info.kind, id_color(info.id))
            for info in kitchen.infos[1:] if info is not None]


class RosbagRecorder(Transform):
    """Record each env's episodes as ROS 1 / ROS 2 bags and a flat dataset (see the module docstring).

    Args:
        path: output directory (episodes in ``env<i>_ep<kkkk>/`` below it), or the episode directory
            itself with ``single_episode``.
        config: :class:`~imap.io.ros.RosExportConfig` or its fields (formats, rate_hz, frames, ...).
        overwrite: replace earlier exports at the same paths.
        single_episode: write the one episode of a one-env rollout to ``path`` (a second episode raises).

    Raises:
        ValueError: bad config or path (one line, before anything is recorded).

    Examples:
        >>> from torchrl.envs import TransformedEnv                                              # doctest: +SKIP
        >>> env = TransformedEnv(KitchenEnv({"scenes": "tiny_kitchen", "max_steps": 10}),
        ...                      RosbagRecorder("runs/bags", {"formats": ["ros2"]}))            # doctest: +SKIP
        >>> env.rollout(10, break_when_any_done=True); env.transform.paths                      # doctest: +SKIP
        [PosixPath('runs/bags/env0_ep0000')]
    """

    def __init__(self, path: str | Path, config: RosExportConfig | Mapping[str, Any] | None = None,
                 overwrite: bool = False, single_episode: bool = False):
        super().__init__(in_keys=[keys.RGB, keys.DEPTH, keys.INSTANCE, keys.K, keys.T_WORLD_CAM], out_keys=[])
        self.config = config if isinstance(config, RosExportConfig) else RosExportConfig(**dict(config or {}))
        self.overwrite = bool(overwrite)
        self.single_episode = bool(single_episode)
        self.path = check_output_path(path, overwrite) if single_episode else Path(path).expanduser().absolute()
        if not single_episode and self.path.exists() and not self.path.is_dir():
            raise ValueError(f"{self.path} exists and is not a directory")
        self._writers: list[EpisodeExporter | None] = []
        self._steps: list[int] = []
        self._episodes: list[int] = []
        self.paths: list[Path] = []  # finished episodes, in order

    # ------------------------------------------------------------------ helpers
    def _base(self):
        env = self.parent
        if env is None or not hasattr(env.base_env, "kitchens"):
            raise RuntimeError("RosbagRecorder needs to be attached to a KitchenEnv (it reads the ground-truth labels)")
        return env.base_env

    def _ensure(self, n: int) -> None:
        while len(self._writers) < n:
            self._writers.append(None)
            self._steps.append(0)
            self._episodes.append(-1)

    def _episode_path(self, i: int) -> Path:
        if self.single_episode:
            if self._episodes[i] > 0 or i > 0:
                raise ValueError(f"RosbagRecorder(single_episode=True) records one episode of one env to "
                                 f"{self.path}; use single_episode=False for more")
            return self.path
        return self.path / f"env{i}_ep{self._episodes[i]:04d}"

    def _finish(self, i: int) -> None:
        w = self._writers[i]
        self._writers[i] = None
        if w is not None and w.state == "open" and w.frames:
            self.paths.append(w.close())
        elif w is not None:
            w.abort()

    def _start(self, i: int) -> None:
        self._finish(i)
        self._episodes[i] += 1
        self._steps[i] = 0
        from imap.mapping import MappingConfig

        m = MappingConfig()
        self._writers[i] = EpisodeExporter(self._episode_path(i), kitchen_labels(self._base().kitchens[i]),
                                           self.config, overwrite=self.overwrite,
                                           depth_range_m=(m.depth_min_m, m.depth_max_m))

    def _record(self, td: TensorDictBase, only: list[bool] | None = None, finish_done: bool = False) -> None:
        flat = td.reshape(-1) if td.batch_dims else td.unsqueeze(0)
        n = flat.shape[0]
        self._ensure(n)
        rgb = flat.get(keys.RGB).numpy()
        depth = flat.get(keys.DEPTH).numpy()
        inst = flat.get(keys.INSTANCE).numpy()
        K = flat.get(keys.K).numpy()
        T = flat.get(keys.T_WORLD_CAM).numpy()
        done = flat.get(keys.DONE).reshape(n, -1).any(-1).tolist() if finish_done and keys.DONE in flat.keys() else [False] * n
        for i in range(n):
            if (only is not None and not only[i]) or self._writers[i] is None:
                continue
            try:
                self._writers[i].write(self._steps[i], np.ascontiguousarray(rgb[i].transpose(1, 2, 0)), depth[i, 0],
                                       inst[i, 0], K[i], T[i])
            except BaseException:
                self._writers[i].abort()  # bad frame or interrupt: drop the episode, leave nothing half-written
                self._writers[i] = None
                raise
            self._steps[i] += 1
            if done[i]:
                self._finish(i)

    # ------------------------------------------------------------------ Transform hooks
    def _call(self, next_tensordict: TensorDictBase) -> TensorDictBase:
        self._record(next_tensordict, finish_done=True)
        return next_tensordict

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        n, mask, starting = reset_envs(tensordict, tensordict_reset)
        self._ensure(n)
        for i in starting:
            self._start(i)
        self._record(tensordict_reset, only=mask)
        return tensordict_reset

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        raise RuntimeError("RosbagRecorder records live episodes: use it inside a TransformedEnv, not on stored data")

    # ------------------------------------------------------------------ outputs
    def dump(self, **kwargs) -> list[Path]:
        """Finish every episode still being recorded; returns the paths of all finished episodes."""
        for i in range(len(self._writers)):
            self._finish(i)
        return list(self.paths)

    def close(self) -> None:
        """Drop the episodes still being recorded (finished ones stay); called by ``env.close()``."""
        for i, w in enumerate(self._writers):
            if w is not None:
                w.abort()
            self._writers[i] = None
