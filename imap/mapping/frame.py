"""The mapper's input contract: one RGB-D-instance frame and the poses of the objects in it.

Conventions:
    * ``K`` is the OpenCV pinhole matrix exactly as SAPIEN's ``camera.get_intrinsic_matrix()`` gives
      it (``cx = W / 2``: pixel ``u`` covers ``[u, u + 1)``, its centre is ``u + 0.5``).
    * ``T_world_cam`` maps camera points to world points; camera axes are OpenCV's
      (x right, y down, z forward).
    * ``depth_m`` is metres along the camera z axis; ``0`` means "no measurement".
    * ``instance`` holds one object id per pixel; ``0`` means "nothing".
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Iterator, Literal

import numpy as np

ObjectKind = Literal["object", "part", "background"]
OBJECT_KINDS: tuple[str, ...] = ("object", "part", "background")


@dataclass
class ObjectState:
    """Ground-truth state of one instance id at the current step.

    Attributes:
        T_world_obj: (4, 4) float64 pose of the object's frame in the world.
        kind: ``"object"`` (movable, may be carried), ``"part"`` (articulated link such as a door or
            drawer) or ``"background"`` (room and furniture; mapped with coarser voxels).

    Examples:
        >>> import numpy as np
        >>> ObjectState(np.eye(4), "object").kind
        'object'
    """

    T_world_obj: np.ndarray
    kind: ObjectKind = "object"

    def __post_init__(self) -> None:
        if self.kind not in OBJECT_KINDS:
            raise ValueError(f"ObjectState.kind must be one of {OBJECT_KINDS}, got {self.kind!r}")
        T = np.asarray(self.T_world_obj, dtype=np.float64)
        if T.shape != (4, 4):
            raise ValueError(f"ObjectState.T_world_obj must be (4, 4), got {T.shape}")
        self.T_world_obj = T


class ObjectStates(Mapping):
    """``id -> ObjectState`` for a fixed set of ids and kinds whose poses come from one array per step.

    A kitchen's ids and kinds never change during an episode; :meth:`update` sets every state's pose
    from the env's ``(max_ids, 4, 4)`` ``T_world_obj`` array (float64, row = id) without building
    (and validating) one ``ObjectState`` per id per step.

    Examples:
        >>> import numpy as np
        >>> states = ObjectStates({3: "object", 5: "background"})
        >>> T = np.tile(np.eye(4), (8, 1, 1)); T[3, 0, 3] = 1.0
        >>> float(states.update(T)[3].T_world_obj[0, 3]), states[5].kind, len(states)
        (1.0, 'background', 2)
    """

    def __init__(self, kinds: Mapping[int, str]) -> None:
        self._states = {int(i): ObjectState(np.eye(4), k) for i, k in kinds.items()}

    def update(self, T_world_obj: np.ndarray) -> "ObjectStates":
        """Take the poses of this step (rows of ``T_world_obj``, float64, views are kept); returns self."""
        T = np.asarray(T_world_obj, np.float64)
        if T.ndim != 3 or T.shape[1:] != (4, 4) or (self._states and T.shape[0] <= max(self._states)):
            raise ValueError(f"ObjectStates.update needs a (max_ids > {max(self._states, default=0)}, 4, 4) "
                             f"array, got shape {T.shape}")
        for i, s in self._states.items():
            s.T_world_obj = T[i]
        return self

    def __getitem__(self, id: int) -> ObjectState:
        return self._states[id]

    def get(self, id, default=None):
        return self._states.get(id, default)

    def __iter__(self) -> Iterator[int]:
        return iter(self._states)

    def __len__(self) -> int:
        return len(self._states)


@dataclass
class Frame:
    """One camera frame: colour, metric depth, instance ids, intrinsics and camera pose.

    Attributes:
        rgb: (H, W, 3) uint8 colour image.
        depth_m: (H, W) float32 depth in metres along the camera z axis; 0 = no measurement.
        instance: (H, W) int32 object id per pixel; 0 = nothing.
        K: (3, 3) float64 OpenCV intrinsics (SAPIEN's ``get_intrinsic_matrix()``).
        T_world_cam: (4, 4) float64 camera-to-world pose, OpenCV camera axes.

    Examples:
        >>> import numpy as np
        >>> K = np.array([[40.0, 0, 40], [0, 40.0, 40], [0, 0, 1]])
        >>> f = Frame(np.zeros((80, 80, 3), np.uint8), np.ones((80, 80), np.float32),
        ...           np.zeros((80, 80), np.int32), K, np.eye(4))
        >>> f.shape
        (80, 80)
    """

    rgb: np.ndarray
    depth_m: np.ndarray
    instance: np.ndarray
    K: np.ndarray
    T_world_cam: np.ndarray

    def __post_init__(self) -> None:
        H, W = self.depth_m.shape[:2]
        if self.depth_m.shape != (H, W):
            raise ValueError(f"Frame.depth_m must be (H, W), got {self.depth_m.shape}")
        if self.rgb.shape != (H, W, 3):
            raise ValueError(f"Frame.rgb must be ({H}, {W}, 3), got {self.rgb.shape}")
        if self.instance.shape != (H, W):
            raise ValueError(f"Frame.instance must be ({H}, {W}), got {self.instance.shape}")
        if self.K.shape != (3, 3) or self.T_world_cam.shape != (4, 4):
            raise ValueError(
                f"Frame.K must be (3, 3) and T_world_cam (4, 4), got {self.K.shape}, {self.T_world_cam.shape}"
            )
        # Cheap normalisation: no copy when the dtypes are already right.
        self.depth_m = np.ascontiguousarray(self.depth_m, dtype=np.float32)
        self.instance = np.ascontiguousarray(self.instance, dtype=np.int32)
        self.rgb = np.ascontiguousarray(self.rgb, dtype=np.uint8)
        self.K = np.asarray(self.K, dtype=np.float64)
        self.T_world_cam = np.asarray(self.T_world_cam, dtype=np.float64)

    @property
    def shape(self) -> tuple[int, int]:
        """``(H, W)`` of the images."""
        return self.depth_m.shape  # type: ignore[return-value]

    @classmethod
    def from_sapien_camera(cls, camera, take_picture: bool = True) -> "Frame":
        """Read one frame from a SAPIEN 3 ``RenderCameraComponent``.

        The scene must have been ``update_render()``-ed. Needs the default shader's ``Color``,
        ``Position`` and ``Segmentation`` pictures; the instance id is the entity ``per_scene_id``
        (segmentation channel 1).

        Args:
            camera: a ``sapien.render.RenderCameraComponent``.
            take_picture: call ``camera.take_picture()`` first.
        """
        if take_picture:
            camera.take_picture()
        position = camera.get_picture("Position")  # OpenGL camera frame: -z forward
        depth_m = np.ascontiguousarray(-position[..., 2], dtype=np.float32)
        seg = camera.get_picture("Segmentation")
        instance = seg[..., 1].astype(np.int32)
        rgb = (np.clip(camera.get_picture("Color")[..., :3], 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)
        E = np.eye(4)
        E[:3, :] = camera.get_extrinsic_matrix()  # world -> camera (OpenCV)
        return cls(
            rgb=rgb,
            depth_m=depth_m,
            instance=instance,
            K=np.asarray(camera.get_intrinsic_matrix(), dtype=np.float64),
            T_world_cam=np.linalg.inv(E),
        )
