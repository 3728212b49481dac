"""Render the docs gallery: RGB, depth, instance and affordance views of several kitchens and of
``occlusion_shelf``. Usage: ``python scripts/gallery.py [out.png]``; ``python scripts/gallery.py --clutter
[out.png]`` renders the cluttered world (``conf/clutter/world.yaml``) of the evaluation kitchens instead:
RGB at 240 x 240 from the pose that sees the most objects, looking down at the counters and up at the
shelves."""

from __future__ import annotations

import sys

import numpy as np

from imap.sim.world import KitchenWorld, WorldConfig
from imap.viz import observation_panels, save_grid

VIEWS = [  # scene, episode seed, pitch steps (15 deg each, positive = down), yaw search
    ("kitchen_train_00", 0, 2), ("kitchen_train_07", 1, 2), ("kitchen_train_19", 2, 1),
    ("kitchen_eval_02", 3, 2), ("occlusion_shelf", 0, 1), ("tiny_kitchen", 5, 2),
]


CLUTTER_VIEWS = [("kitchen_eval_00", 0), ("kitchen_eval_01", 0), ("kitchen_eval_02", 1), ("kitchen_eval_03", 0)]
CLUTTER_WORLD = dict(placement="clutter", lying_fraction=0.7, put_yaw="turned", interaction=True)


def best_view(world: KitchenWorld, pitch: int):
    """The pose (over a few reachable cells and all headings) that sees the most objects."""
    k, best, best_n = world.kitchen, None, -1
    cells = k.grid.reachable_cells
    rng = np.random.default_rng(0)
    for idx in rng.choice(len(cells), size=min(12, len(cells)), replace=False):
        x, y = k.grid.cell_center(*map(int, cells[idx]))
        for yaw in range(12):
            world.agent.x, world.agent.y, world.agent.yaw_steps, world.agent.pitch_steps = x, y, yaw, pitch
            obs = world._observe(True, 0.0, 0.0)
            n = len(set(np.unique(obs["instance"])) & {o.id for o in k.objects}) + obs["affordance"].sum() / 2000
            if n > best_n:
                best, best_n = obs, n
    return best


def object_pixel_view(world: KitchenWorld, pitch: int, rng_seed: int = 0):
    """The pose (over the reachable cells nearest the surfaces with the most objects, all headings)
    whose picture has the most pixels of movable objects: a close look at the clutter."""
    k = world.kitchen
    ids = np.array([o.id for o in k.objects])
    counts = np.bincount(k.support[k.support >= 0], minlength=len(k.surfaces))
    centres = [k.surfaces[int(si)].T_world_surface[:2, 3] for si in np.argsort(-counts)[:3]]
    cells = k.grid.reachable_cells
    xy = np.array([k.grid.cell_center(int(i), int(j)) for i, j in cells])
    near = sorted({int(c) for p in centres for c in np.argsort(np.linalg.norm(xy - p, axis=1))[:4]})
    best, best_n = None, -1
    for idx in near:
        for yaw in range(12):
            world.agent.x, world.agent.y = map(float, xy[idx])
            world.agent.yaw_steps, world.agent.pitch_steps = yaw, pitch
            obs = world._observe(True, 0.0, 0.0)
            n = int(np.isin(obs["instance"], ids).sum())
            if n > best_n:
                best, best_n = obs, n
    return best


def clutter(out: str = "docs/images/gallery_clutter.png") -> None:
    from imap.sim.agent import CameraConfig

    rows = []
    for scene, seed in CLUTTER_VIEWS:
        world = KitchenWorld(WorldConfig(scenes=scene, camera=CameraConfig(width=240, height=240), **CLUTTER_WORLD))
        world.reset(seed)
        panels = []
        for pitch, title in ((2, "clusters (looking down)"), (0, "clusters (level)"), (-1, "shelves (looking up)")):
            obs = object_pixel_view(world, pitch)
            panels.append((title, np.asarray(obs["rgb"]).transpose(1, 2, 0)))
        rows.append((f"{scene} (episode seed {seed})", panels))
        world.close()
    print(save_grid(rows, out, scale=2.4))


def main(out: str = "docs/images/gallery.png") -> None:
    rows = []
    for scene, seed, pitch in VIEWS:
        world = KitchenWorld(WorldConfig(scenes=scene, open_close=True))
        world.reset(seed)
        obs = best_view(world, pitch)
        rows.append((scene, observation_panels(obs, world.cfg.affordances)))
    print(save_grid(rows, out))


if __name__ == "__main__":
    if sys.argv[1:2] == ["--clutter"]:
        clutter(*sys.argv[2:])
    else:
        main(*sys.argv[1:])
