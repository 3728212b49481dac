"""``EpisodeVideo``: episodes as videos — the camera's rgb beside the affordance channels the policy
acts on, with a banner of the step, OC, PC and the return.

A sink at the end of the chain (it changes no key and no spec), for ``imap-eval --video`` and the
trainer's periodic evaluation (``train.eval_video``). One file per filmed episode:
``<directory>/<label>_env<i>_ep<k>.webm``.

Written with OpenCV's FFmpeg backend (OpenCV comes with SAPIEN) as VP9 in WebM, which browsers,
W&B and MLflow's artifact view play. H.264 in MP4 would need a GPL FFmpeg build (imageio-ffmpeg
ships one, 165 MB); TorchRL's ``VideoRecorder`` writes through torchvision and PyAV, which imap
does not otherwise need.
"""

from __future__ import annotations

import contextlib
import os
from pathlib import Path

import numpy as np
from tensordict import TensorDictBase
from torchrl.envs.transforms import Transform

from imap import keys
from imap.transforms._base import reset_envs

VIDEO_SUFFIX = ".webm"


@contextlib.contextmanager
def _quiet_stderr():
    """OpenCV's FFmpeg backend prints a tag warning to the C stderr when it opens a WebM file (the file
    is right); keep it off the user's terminal."""
    try:
        fd = os.dup(2)
    except OSError:
        yield
        return
    try:
        with open(os.devnull, "w") as null:
            os.dup2(null.fileno(), 2)
            yield
    finally:
        os.dup2(fd, 2)
        os.close(fd)


class VideoFile:
    """One VP9/WebM file of RGB frames (all of one size)."""

    def __init__(self, path: str | Path, size_wh: tuple[int, int], fps: float = 10.0):
        import cv2

        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        with _quiet_stderr():
            self._w = cv2.VideoWriter(str(self.path), cv2.VideoWriter_fourcc(*"VP90"), float(fps), tuple(size_wh))
        if not self._w.isOpened():
            raise RuntimeError(f"cannot write a video to {self.path} (OpenCV's FFmpeg backend has no VP9 encoder?)")
        self.size_wh, self.frames = tuple(size_wh), 0

    def write(self, rgb: np.ndarray) -> None:
        if rgb.shape[1::-1] != self.size_wh:
            raise ValueError(f"video frame of {rgb.shape[1]}x{rgb.shape[0]} for a video of {self.size_wh}")
        self._w.write(np.ascontiguousarray(rgb[..., ::-1]))  # OpenCV takes BGR
        self.frames += 1

    def close(self) -> Path:
        if self._w is not None:
            self._w.release()
            self._w = None
        return self.path


def video_frame(rgb_chw: np.ndarray, affordance: np.ndarray, names, banner: str, scale: int = 4) -> np.ndarray:
    """(H', W', 3) uint8: the rgb and its affordance overlay side by side, each pixel ``scale`` x
    ``scale``, under a banner line of text."""
    import cv2

    from imap.viz import affordance_overlay

    rgb = np.ascontiguousarray(np.asarray(rgb_chw).transpose(1, 2, 0))
    both = np.concatenate([rgb, affordance_overlay(rgb, affordance, names)], axis=1)
    both = both.repeat(scale, axis=0).repeat(scale, axis=1)
    bar_h = 8 + 4 * scale
    bar = np.zeros((bar_h, both.shape[1], 3), np.uint8)
    cv2.putText(bar, banner, (4, bar_h - 6), cv2.FONT_HERSHEY_SIMPLEX, 0.11 * scale, (235, 235, 235), 1, cv2.LINE_AA)
    return np.concatenate([bar, both], axis=0)


class EpisodeVideo(Transform):
    """Film the episodes of the first ``envs`` envs of the batch (see the module docstring).

    Args:
        directory: where the videos go (made when the first one starts).
        label: the policy's name (file names and banner).
        envs: how many of the batch's envs are filmed (the first ones).
        episodes: how many episodes of each filmed env (``None``: every one).
        fps: frames per second of the videos.
        scale: pixels per camera pixel.

    Attributes:
        files: the finished videos, in the order they were closed.
    """

    def __init__(self, directory: str | Path, label: str | None = None, envs: int = 1, episodes: int | None = None,
                 fps: float = 10.0, scale: int = 4):
        for name, v in (("envs", envs), ("scale", scale)):
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ValueError(f"EpisodeVideo: {name} must be a positive integer, got {v!r}")
        if episodes is not None and (isinstance(episodes, bool) or not isinstance(episodes, int) or episodes < 1):
            raise ValueError(f"EpisodeVideo: episodes must be a positive integer or None, got {episodes!r}")
        super().__init__(in_keys=[], out_keys=[])
        self.directory, self.label = Path(directory), str(label or "policy")
        self.envs, self.episodes, self.fps, self.scale = int(envs), episodes, float(fps), int(scale)
        self.files: list[Path] = []
        self._open: dict[int, VideoFile] = {}
        self._count: dict[int, int] = {}
        self._steps: dict[int, int] = {}

    def _names(self):
        base = self.parent.base_env if self.parent is not None else None
        return tuple(base.cfg.affordances) if base is not None else None

    def _scene(self, i: int) -> str:
        base = self.parent.base_env if self.parent is not None else None
        try:
            return base.kitchens[i].spec.name
        except (AttributeError, IndexError):
            return ""

    def _finish(self, i: int) -> None:
        f = self._open.pop(i, None)
        if f is not None:
            self.files.append(f.close())

    def _start(self, i: int) -> None:
        self._finish(i)
        k = self._count.get(i, 0)
        self._count[i] = k + 1
        self._steps[i] = 0
        if self.episodes is not None and k >= self.episodes:
            return
        self._open[i] = None  # opened at its first frame (the frame size is known then)

    def _write(self, td: TensorDictBase, i: int, n: int) -> None:
        if i not in self._open:
            return
        rgb = td.get(keys.RGB).reshape(n, *td.get(keys.RGB).shape[-3:])[i].numpy()
        aff = td.get(keys.AFFORDANCE).reshape(n, *td.get(keys.AFFORDANCE).shape[-3:])[i].numpy()

        def value(key):
            v = td.get(key, None)
            return float(v.reshape(n, -1)[i, 0]) if v is not None else float("nan")

        t = self._steps[i]
        banner = (f"{self.label}  {self._scene(i)}  step {t}  OC {value(keys.OBJECT_COVERAGE):.2f}  "
                  f"PC {value(keys.POSITION_COVERAGE):.2f}  return {value(keys.EPISODE_REWARD):.2f}")
        frame = video_frame(rgb, aff, self._names(), banner, self.scale)
        if self._open[i] is None:
            k = self._count[i] - 1
            self._open[i] = VideoFile(self.directory / f"{self.label}_env{i}_ep{k:04d}{VIDEO_SUFFIX}",
                                      frame.shape[1::-1], self.fps)
        self._open[i].write(frame)
        self._steps[i] = t + 1

    def _call(self, next_tensordict: TensorDictBase) -> TensorDictBase:
        td = next_tensordict
        n = max(1, int(np.prod(td.batch_size)))
        done = td.get(keys.DONE, None)
        for i in range(min(self.envs, n)):
            self._write(td, i, n)
            if done is not None and bool(done.reshape(n, -1)[i, 0]):
                self._finish(i)
        return next_tensordict

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        n, _, starting = reset_envs(tensordict, tensordict_reset)
        for i in starting:
            if i < self.envs:
                self._start(i)
                self._write(tensordict_reset, i, n)
        return tensordict_reset

    def close_videos(self) -> list[Path]:
        """Finish the videos still open; returns every finished video."""
        for i in list(self._open):
            self._finish(i)
        return list(self.files)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        return tensordict  # offline data is not filmed
