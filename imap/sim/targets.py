"""What ``take`` / ``put`` / ``open`` / ``close`` would act on now, from the rendered images.

The target rule mirrors ``ThorEnv.get_target_obj`` of the original code (cmakcay/interaction-mapping,
``envs/thor.py``, itself borrowed from Facebook's interaction-exploration): a candidate is an id under
the centre cell of a 5 x 5 grid over the image that covers more than a threshold of that cell, or has
more than the threshold of its own pixels inside it (0.3 for ``take``, 0.1 for ``put``, as there);
of several, the nearest to the centre wins. Two differences, kept from before this module existed:
"nearest" is the centroid of the id's centre-cell pixels closest to the image centre (the original:
the smallest mean Manhattan distance of its pixels to the cell's centre pixel), and a candidate
needs a centre-cell pixel within ``reach`` (AI2-THOR's objects are ``visible`` within its
``visibilityDistance``). ``put`` aims at a receptacle surface the same way, then plans where on it
the held object fits.

Pure numpy over the images and the kitchen's lookup tables; :class:`~imap.sim.world.KitchenWorld`
calls it once per observation.
"""

from __future__ import annotations

import numpy as np

from imap.geometry import back_project
from imap.sim.spec import rot_z, translation


class CentreCell:
    """The centre cell of a 5 x 5 grid over an ``height x width`` image, and the target rule on it."""

    def __init__(self, height: int, width: int):
        H, W = height, width
        self.box = (slice(2 * H // 5, 3 * H // 5), slice(2 * W // 5, 3 * W // 5))
        self.area = (H // 5) * (W // 5)
        rr, cc = np.mgrid[self.box[0], self.box[1]]
        self.rows = rr.astype(np.float64).ravel()
        self.cols = cc.astype(np.float64).ravel()
        self.center = ((H - 1) / 2.0, (W - 1) / 2.0)

    def pick(self, ids: np.ndarray, allowed: np.ndarray, reach_ids: np.ndarray, threshold: float) -> int:
        """The id of ``ids`` (an id image) under the centre cell, or 0.

        Args:
            ids: (H, W) integer ids (0 = nothing).
            allowed: bool per id, which ids may be picked.
            reach_ids: ``ids`` where the pixel is within reach, 0 elsewhere.
            threshold: the fraction of the cell, or of the id's own pixels, it must cover.
        """
        n = len(allowed)
        box = ids[self.box].ravel()
        box_counts = np.bincount(box, minlength=n)
        cand = np.flatnonzero((box_counts > 0) & allowed)
        cand = cand[cand > 0]
        if len(cand) == 0:
            return 0
        total = np.bincount(ids.ravel(), minlength=n)
        frac_box = box_counts[cand] / self.area
        frac_own = box_counts[cand] / np.maximum(total[cand], 1)
        in_reach = np.bincount(reach_ids[self.box].ravel(), minlength=n)[cand] > 0
        ok = ((frac_box > threshold) | (frac_own > threshold)) & in_reach
        cand = cand[ok]
        if len(cand) == 0:
            return 0
        if len(cand) == 1:
            return int(cand[0])
        r = np.bincount(box, weights=self.rows, minlength=n)[cand] / box_counts[cand]
        c = np.bincount(box, weights=self.cols, minlength=n)[cand] / box_counts[cand]
        return int(cand[np.argmin((r - self.center[0]) ** 2 + (c - self.center[1]) ** 2)])

    def spots(self, img: np.ndarray, value: int, count: int = 12) -> tuple[np.ndarray, np.ndarray]:
        """Up to ``count`` pixels (rows, cols) of the centre cell where ``img == value``, nearest to the
        centre first, evenly thinned."""
        sel = img[self.box].ravel() == value
        rows, cols = self.rows[sel], self.cols[sel]
        order = np.argsort((rows - self.center[0]) ** 2 + (cols - self.center[1]) ** 2)
        order = order[:: max(1, len(order) // count)][:count]
        return rows[order], cols[order]


def plan_put(cell: CentreCell, kitchen, held: int, carried_ids: set[int], surface_open: np.ndarray,
             surf_img: np.ndarray, reach_img: np.ndarray, depth: np.ndarray, K: np.ndarray,
             T_world_cam: np.ndarray, threshold: float) -> tuple[int, np.ndarray] | None:
    """Where ``put`` would place the held object: ``(surface index, T_world_obj)``, or ``None``.

    Args:
        cell: the centre cell.
        kitchen: the :class:`~imap.sim.kitchen.Kitchen`.
        held: id of the held object.
        carried_ids: ids of the held object and of what rests on it (their own surfaces are excluded).
        surface_open: bool per surface, reachable now (not inside a closed part).
        surf_img: (H, W) surface index + 1 per pixel (0 = none).
        reach_img: (H, W) bool, the pixel is within reach (and not the held object).
        depth: (H, W) metres along the camera z axis.
        K, T_world_cam: the camera's intrinsics and pose.
        threshold: the centre-cell threshold of ``put``.
    """
    k = kitchen
    n = len(k.surfaces) + 1
    allowed = np.zeros(n, dtype=bool)
    allowed[1:] = surface_open
    info = k.info(held)
    oi = int(k.object_index[held])
    model = k.spec.objects[oi]
    for s in k.surfaces:
        if s.owner in carried_ids:
            allowed[s.index + 1] = False
    sid = cell.pick(surf_img, allowed, np.where(reach_img, surf_img, 0), threshold) - 1
    if sid < 0:
        return None
    s = k.surfaces[sid]
    yaw = np.arctan2(info.T_world_obj[1, 0], info.T_world_obj[0, 0])
    if s.on_object:
        recept = k.info(s.owner)
        rm = k.spec.objects[recept.index]
        if model.footprint_radius > 0.85 * rm.footprint_radius or np.any(k.support == s.index):
            return None
        # drop it 1 cm above the inner floor / plate top; it settles physically
        p = s.T_world_surface @ np.array([0.0, 0.0, 0.01, 1.0])
        return sid, translation(*p[:3]) @ rot_z(yaw)
    if model.height > s.clearance or min(s.half_extent) < model.footprint_radius:
        return None
    # candidate spots: the surface's pixels in the centre cell, nearest to the centre first
    rows, cols = cell.spots(surf_img, sid + 1)
    z = depth[rows.astype(int), cols.astype(int)]
    P_cam = np.vstack([back_project(K, rows, cols, z), np.ones_like(z)[None]])
    T_surface_world = np.linalg.inv(s.T_world_surface)
    P_s = T_surface_world @ T_world_cam @ P_cam
    r = model.footprint_radius
    others = [o for o in np.flatnonzero(k.support == s.index)]
    other_xy = [(T_surface_world @ k.objects[o].T_world_obj)[:2, 3] for o in others]
    other_r = [k.spec.objects[o].footprint_radius for o in others]
    for u, v in P_s[:2].T:
        u = float(np.clip(u, -s.half_extent[0] + r, s.half_extent[0] - r))
        v = float(np.clip(v, -s.half_extent[1] + r, s.half_extent[1] - r))
        if all(np.hypot(u - xy[0], v - xy[1]) >= r + ro + 0.01 for xy, ro in zip(other_xy, other_r)):
            p = s.T_world_surface @ np.array([u, v, 0.003, 1.0])
            return sid, translation(*p[:3]) @ rot_z(yaw)
    return None
