"""The agent's observation of one world: the camera's pictures, the affordance channels and the
action mask — both built by action name, so no slot depends on the order of the action tuples — and
the observation dict that :class:`~imap.envs.KitchenEnv` stacks (its keys are :mod:`imap.keys`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Mapping, Sequence

import numpy as np

from imap import keys


@dataclass
class Picture:
    """One rendered frame of the agent's camera (OpenCV camera axes)."""

    T_world_cam: np.ndarray  # (4, 4) float64, camera -> world
    rgb: np.ndarray  # (3, H, W) uint8
    depth_m: np.ndarray  # (H, W) float32, metres along the camera z axis; 0 = nothing
    instance: np.ndarray  # (H, W) object id per pixel; 0 = nothing
    shape_ids: np.ndarray  # (H, W) SAPIEN render-shape id per pixel (for the surface lookup)


def render(camera, kitchen, x: float, y: float, yaw: float, pitch: float) -> Picture:
    """Place the :class:`~imap.sim.agent.AgentCamera` ``camera`` at the agent's pose in ``kitchen``
    (a :class:`~imap.sim.kitchen.Kitchen`: its ``shape_to_object`` maps render shapes to ids) and render."""
    T_world_cam = camera.set_pose(x, y, yaw, pitch)
    kitchen.scene.update_render()
    cam = camera.camera
    cam.take_picture()
    color = cam.get_picture("Color")
    position = cam.get_picture("Position")
    shape_ids = cam.get_picture("Segmentation")[..., 0]
    # both shader packs clamp colours to [0, 1]
    rgb = (color[..., :3] * 255.0 + 0.5).astype(np.uint8).transpose(2, 0, 1)
    return Picture(T_world_cam, rgb, np.maximum(-position[..., 2], 0.0), kitchen.shape_to_object[shape_ids], shape_ids)


def by_name(names: Sequence[str], values: Mapping[str, object], what: str) -> list:
    """``[values[n] for n in names]``: every name must have a value (a slot is never filled by position)."""
    missing = [n for n in names if n not in values]
    if missing:
        raise KeyError(f"no {what} for {missing} (have {sorted(values)})")
    return [values[n] for n in names]


def affordance_channels(names: Sequence[str], channels: Mapping[str, np.ndarray], shape: tuple[int, int]) -> np.ndarray:
    """The ``(len(names), H, W)`` uint8 0/1 affordance image, channel ``i`` = ``channels[names[i]]``."""
    out = np.zeros((len(names), *shape), dtype=np.uint8)
    for i, ch in enumerate(by_name(names, channels, "affordance channel")):
        out[i] = ch
    return out


def action_mask(names: Sequence[str], feasible: Mapping[str, bool]) -> np.ndarray:
    """The ``(len(names),)`` bool action mask, entry ``i`` = ``feasible[names[i]]``."""
    return np.array([bool(v) for v in by_name(names, feasible, "feasibility")], dtype=bool)


def observation(pic: Picture, K: np.ndarray, affordance: np.ndarray, mask: np.ndarray, T_world_obj: np.ndarray,
                held: int, success: bool, new_interaction: float, new_cell: float, interacted: int, visited: int,
                reachable: int, interactable: int, truncated: bool) -> dict:
    """The observation dict of one world (numpy; :class:`~imap.envs.KitchenEnv` stacks them)."""
    return {
        keys.RGB: pic.rgb,
        keys.DEPTH: pic.depth_m[None].astype(np.float32, copy=False),
        keys.INSTANCE: pic.instance[None],
        keys.AFFORDANCE: affordance,
        keys.ACTION_MASK: mask,
        keys.K: K.astype(np.float32),
        keys.T_WORLD_CAM: pic.T_world_cam.astype(np.float32),
        keys.T_WORLD_OBJ: T_world_obj,
        keys.HELD_OBJECT: held,
        keys.ACTION_SUCCESS: bool(success),
        keys.NEW_INTERACTION: float(new_interaction),
        keys.NEW_CELL: float(new_cell),
        keys.INTERACTED_OBJECTS: int(interacted),
        keys.VISITED_CELLS: int(visited),
        keys.REACHABLE_CELLS: int(reachable),
        keys.INTERACTABLE_OBJECTS: int(interactable),
        keys.TRUNCATED: bool(truncated),
    }
