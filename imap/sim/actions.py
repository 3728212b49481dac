"""What the agent's actions do to the kitchen: taking an object (with everything resting on it),
carrying it in front of the camera, putting it down, and opening or closing a door or drawer.

The targets come from :mod:`imap.sim.targets`; the episode's books (what was interacted with, which
cells were visited) are kept by :class:`~imap.sim.world.KitchenWorld`. Moves and turns of the camera
agent are a line each and stay in the world's step.
"""

from __future__ import annotations

import numpy as np
import sapien

from imap.sim.spec import rot_z, translation


def resting_group(kitchen, oi: int) -> list[int]:
    """Object index ``oi`` and the indices of everything resting in/on it (recursively)."""
    k = kitchen
    group, frontier = [oi], [oi]
    while frontier:
        cur = frontier.pop()
        for s in k.surfaces:
            if s.on_object and s.owner == k.objects[cur].id:
                for child in np.flatnonzero(k.support == s.index):
                    if int(child) not in group:
                        group.append(int(child))
                        frontier.append(int(child))
    return group


class Hand:
    """The carried object: ``held`` (its id, 0 = nothing) and the objects resting on it, which travel
    with it as kinematic bodies held in front of and below the camera."""

    def __init__(self):
        self.held = 0
        self.group: list[tuple[int, np.ndarray]] = []  # (object index, T_held_obj)
        self.T_agent_held = np.eye(4)
        self._ids: list[int] = []

    @property
    def carried_ids(self) -> set[int]:
        """Ids of the held object and of what rests on it."""
        return set(self._ids)

    def take(self, kitchen, oid: int, agent, yaw_step: float, eye_height: float, turn: bool = False) -> None:
        """Pick up object ``oid`` (and what rests on it), upright, keeping its yaw relative to the agent
        (``turn``: turned half round, so that the side that faced away now faces the camera)."""
        k = kitchen
        oi = int(k.object_index[oid])
        group = resting_group(k, oi)
        T_world_held = k.objects[oi].T_world_obj
        self.group = [(g, np.linalg.inv(T_world_held) @ k.objects[g].T_world_obj) for g in group]
        self._ids = [k.objects[g].id for g in group]
        for g in group:
            body = k.objects[g].entity.find_component_by_type(sapien.physx.PhysxRigidDynamicComponent)
            body.set_kinematic(True)
        k.support[oi] = -1
        # keep the object's yaw relative to the agent; hold it in front of and below the camera
        yaw_obj = np.arctan2(T_world_held[1, 0], T_world_held[0, 0])
        rel = yaw_obj - agent.yaw_steps * yaw_step + (np.pi if turn else 0.0)
        m = k.spec.objects[oi]
        self.T_agent_held = translation(0.5 + m.footprint_radius, 0.0, eye_height - 0.3) @ rot_z(rel)
        self.held = oid
        k.moving_ids = list(self._ids)
        self.follow(k, agent, yaw_step)

    def follow(self, kitchen, agent, yaw_step: float) -> None:
        """Move the carried objects with the agent (called before every picture)."""
        if not self.held:
            return
        T_world_agent = translation(agent.x, agent.y, 0.0) @ rot_z(agent.yaw_steps * yaw_step)
        T_world_held = T_world_agent @ self.T_agent_held
        for g, T_held_obj in self.group:
            kitchen.objects[g].entity.set_pose(sapien.Pose(T_world_held @ T_held_obj))

    def put(self, kitchen, surface: int, T_world_obj: np.ndarray, settle_steps: int) -> None:
        """Put the held object (and what rests on it) at ``T_world_obj`` on ``surface``; physics settles it."""
        k = kitchen
        oi = int(k.object_index[self.held])
        for g, T_held_obj in self.group:
            ent = k.objects[g].entity
            ent.set_pose(sapien.Pose(T_world_obj @ T_held_obj))
            body = ent.find_component_by_type(sapien.physx.PhysxRigidDynamicComponent)
            body.set_kinematic(False)
            body.set_linear_velocity([0.0, 0.0, 0.0])
            body.set_angular_velocity([0.0, 0.0, 0.0])
        k.support[oi] = surface
        self.held, self.group, self._ids = 0, [], []
        k.moving_ids = []
        k.settle(settle_steps)


def open_close(kitchen, oid: int, opening: bool, settle_steps: int) -> None:
    """Open (or close) the door or drawer whose id is ``oid``; a few physics steps settle what it moved."""
    part = int(kitchen.part_of_object[oid])
    p = kitchen.parts[part]
    kitchen.set_part(part, p.open_q if opening else p.closed_q)
    kitchen.settle(min(10, settle_steps))
