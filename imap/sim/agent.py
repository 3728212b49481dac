"""The agent: a kinematic mobile camera like AI2-THOR's (no body in the physics).

Conventions: the agent stands at (x, y) on the floor with heading ``yaw`` (rad, about +z, 0 = +x)
and camera ``pitch`` (rad, positive looks *down*). The SAPIEN camera entity's frame is x forward,
y left, z up; ``T_world_cam`` is returned in the OpenCV convention (x right, y down, z forward),
which is what Open3D and the mapper expect.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import sapien

from imap.geometry import pixel_rays
from imap.schema import CameraOptions
from imap.sim.render import add_camera
from imap.sim.spec import rot_y, rot_z, translation

# OpenCV camera axes expressed in the SAPIEN camera-entity frame (columns: x right, y down, z forward)
T_ENTITY_CV = np.array([[0.0, 0.0, 1.0, 0.0], [-1.0, 0.0, 0.0, 0.0], [0.0, -1.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0]])


@dataclass
class CameraConfig(CameraOptions):
    """The agent's camera: :class:`imap.schema.CameraOptions` (what a config sets) and its internal
    clipping planes and shader.

    Attributes:
        width / height: image size in pixels (80 x 80 like the paper).
        fovy_deg: vertical field of view (degrees).
        eye_height: camera height above the floor (m).
        near / far: clipping planes (m).
        shader: ``"imap"`` (one-pass Lambert shading, fast on CPU renderers) or ``"default"``
            (SAPIEN's physically based three-pass shading). Depth and segmentation are identical.
    """

    near: float = 0.05
    far: float = 20.0
    shader: str = "imap"

    def validate(self) -> None:
        if not (isinstance(self.width, int) and isinstance(self.height, int)) or self.width < 16 or self.height < 16:
            raise ValueError(f"camera width/height must be integers >= 16, got {self.width}x{self.height}")
        if self.width % 5 or self.height % 5:
            raise ValueError(f"camera width/height must be multiples of 5 (the 5x5 interaction grid), "
                             f"got {self.width}x{self.height}")
        if not 10.0 <= self.fovy_deg <= 150.0:
            raise ValueError(f"camera fovy_deg must be in [10, 150], got {self.fovy_deg}")
        if not 0.2 <= self.eye_height <= 2.5:
            raise ValueError(f"camera eye_height must be in [0.2, 2.5] m, got {self.eye_height}")
        if self.shader not in ("imap", "default"):
            raise ValueError(f"camera shader must be 'imap' or 'default', got {self.shader!r}")
        if not 0 < self.near < self.far:
            raise ValueError(f"camera needs 0 < near < far, got near={self.near}, far={self.far}")


@dataclass
class AgentState:
    """Where the agent is: position, heading and pitch as integer multiples of the step angles."""

    x: float = 0.0
    y: float = 0.0
    yaw_steps: int = 0
    pitch_steps: int = 0


class AgentCamera:
    """The agent's camera in one SAPIEN scene."""

    def __init__(self, scene: sapien.Scene, cfg: CameraConfig):
        cfg.validate()
        self.cfg = cfg
        self.camera = add_camera(scene, "agent", cfg.width, cfg.height, cfg.fovy_deg, cfg.near, cfg.far, cfg.shader)
        self.K = np.asarray(self.camera.get_intrinsic_matrix(), dtype=np.float64)
        u, v = pixel_rays(self.K, np.arange(cfg.height), np.arange(cfg.width))  # x / z per column, y / z per row
        # metres along the ray per metre of depth, per pixel: distance = depth * ray_scale
        self.ray_scale = np.sqrt(1.0 + u[None, :] ** 2 + v[:, None] ** 2).astype(np.float32)

    @staticmethod
    def T_world_entity(x: float, y: float, yaw: float, pitch: float, eye_height: float) -> np.ndarray:
        return translation(x, y, eye_height) @ rot_z(yaw) @ rot_y(pitch)

    def set_pose(self, x: float, y: float, yaw: float, pitch: float) -> np.ndarray:
        """Place the camera; returns ``T_world_cam`` (OpenCV convention, 4x4)."""
        T = self.T_world_entity(x, y, yaw, pitch, self.cfg.eye_height)
        self.camera.entity.set_pose(sapien.Pose(T))
        return T @ T_ENTITY_CV
