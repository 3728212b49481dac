"""The simulated kitchens and the agent, on real SAPIEN scenes."""

from __future__ import annotations

import resource

import numpy as np
import pytest

from imap.sim.world import KitchenWorld, WorldConfig

A = {name: i for i, name in enumerate(("move_ahead", "rotate_left", "rotate_right", "look_up", "look_down",
                                       "take", "put", "open", "close"))}


def _aim_at(world: KitchenWorld, target_id: int, mask_key: str = "take", pitches=range(-2, 5)) -> bool:
    """Teleport the agent to a reachable pose from which ``target_id`` is the take/open target."""
    k = world.kitchen
    T = k.info(target_id).T_world_obj
    target = T[:3, 3]
    cells = k.grid.reachable_cells
    centers = np.array([k.grid.cell_center(int(i), int(j)) for i, j in cells])
    order = np.argsort(np.hypot(centers[:, 0] - target[0], centers[:, 1] - target[1]))
    for idx in order[:12]:
        x, y = centers[idx]
        for yaw_steps in range(12):
            for p in pitches:
                world.agent.x, world.agent.y = float(x), float(y)
                world.agent.yaw_steps, world.agent.pitch_steps = yaw_steps, p
                world.observe()
                if world.targets[mask_key] == target_id:
                    return True
    return False


def test_reset_is_deterministic(tiny_world):
    a = tiny_world.reset(123)
    poses_a = tiny_world.kitchen.object_poses().copy()
    traj_a = [tiny_world.step(i % 5)["rgb"].copy() for i in range(6)]
    b = tiny_world.reset(123)
    poses_b = tiny_world.kitchen.object_poses()
    traj_b = [tiny_world.step(i % 5)["rgb"] for i in range(6)]
    np.testing.assert_array_equal(a["rgb"], b["rgb"])
    np.testing.assert_allclose(poses_a, poses_b, atol=1e-6)
    for x, y in zip(traj_a, traj_b):
        np.testing.assert_array_equal(x, y)
    c = tiny_world.reset(124)
    assert not np.allclose(tiny_world.kitchen.object_poses(), poses_a, atol=1e-3)
    del c


def test_observation_contents(tiny_world):
    obs = tiny_world.reset(0)
    H = W = 80
    assert obs["rgb"].shape == (3, H, W) and obs["rgb"].dtype == np.uint8
    assert obs["depth"].shape == (1, H, W) and obs["depth"].dtype == np.float32
    assert (obs["depth"] > 0).all() and (obs["depth"] < 8).all()  # closed room: every pixel hits something
    assert obs["instance"].shape == (1, H, W) and obs["instance"].min() >= 1
    assert obs["affordance"].shape == (4, H, W)
    assert obs["action_mask"].shape == (9,) and obs["action_mask"][1:3].all()
    # depth agrees with the camera pose and intrinsics: back-projected room pixels lie on the
    # floor, ceiling or wall planes
    k = tiny_world.kitchen
    floor_id = k.info("room").id
    tiny_world.agent.pitch_steps = 4  # look 60 degrees down
    obs = tiny_world.observe()
    v, u = np.nonzero(obs["instance"][0] == floor_id)
    assert len(u) > 50
    z = obs["depth"][0, v, u]
    K = obs["K"].astype(np.float64)
    P = np.stack([(u + 0.5 - K[0, 2]) / K[0, 0] * z, (v + 0.5 - K[1, 2]) / K[1, 1] * z, z, np.ones_like(z)])
    P_world = obs["T_world_cam"].astype(np.float64) @ P
    sx, sy = k.spec.size
    planes = np.stack([np.abs(P_world[2]), np.abs(P_world[2] - k.spec.wall_height), np.abs(P_world[0]),
                       np.abs(P_world[0] - sx), np.abs(P_world[1]), np.abs(P_world[1] - sy)])
    assert planes.min(axis=0).max() < 0.02
    assert (np.abs(P_world[2]) < 0.02).sum() > 50  # looking down: much of it is floor
    # T_world_cam matches SAPIEN's own extrinsic (world -> camera, OpenCV)
    ext = tiny_world.built.camera.camera.get_extrinsic_matrix()
    np.testing.assert_allclose(np.linalg.inv(obs["T_world_cam"])[:3], ext, atol=1e-4)


def test_navigation_moves_fail_when_blocked(tiny_world):
    tiny_world.reset(1)
    k = tiny_world.kitchen
    # walk straight until blocked; the agent never leaves the free space
    for _ in range(20):
        before = (tiny_world.agent.x, tiny_world.agent.y)
        obs = tiny_world.step(A["move_ahead"])
        assert k.grid.is_free(tiny_world.agent.x, tiny_world.agent.y)
        if not obs["action_success"]:
            assert (tiny_world.agent.x, tiny_world.agent.y) == before
            assert not obs["action_mask"][A["move_ahead"]]
            break
    else:
        pytest.fail("the agent never hit a wall in a 3 m room")
    # look up/down clamp at the range ends
    for _ in range(3):
        obs = tiny_world.step(A["look_up"])
    assert tiny_world.agent.pitch_steps == -2 and not obs["action_success"] and not obs["action_mask"][A["look_up"]]
    yaw = tiny_world.agent.yaw_steps
    tiny_world.step(A["rotate_left"])
    assert tiny_world.agent.yaw_steps == yaw + 1


def test_visited_cells_and_new_cell_reward(tiny_world):
    obs = tiny_world.reset(2)
    assert obs["visited_cells"] == 1 and obs["reachable_cells"] == tiny_world.kitchen.grid.num_reachable
    total = 0.0
    for i in range(60):
        a = A["move_ahead"] if obs["action_mask"][A["move_ahead"]] else A["rotate_left"]
        obs = tiny_world.step(a)
        total += obs["new_cell"]
    assert obs["visited_cells"] == 1 + total and total >= 2


def test_take_and_put_succeed_and_fail_where_they_should(tiny_world):
    tiny_world.reset(3)
    k = tiny_world.kitchen
    # nothing held: put fails, reported as a normal step
    obs = tiny_world.step(A["put"])
    assert not obs["action_success"] and not obs["action_mask"][A["put"]]
    visible = [o for o in k.objects if k.surfaces[k.support[o.index]].enclosed_by == ()]
    apple = next(o for o in visible if o.category in ("Apple", "Tomato", "Mug", "Bread"))
    assert _aim_at(tiny_world, apple.id)
    obs = tiny_world.observe()
    assert obs["action_mask"][A["take"]]
    obs = tiny_world.step(A["take"])
    assert obs["action_success"] and obs["held_object"] == apple.id and obs["new_interaction"] == 1.0
    assert obs["interacted_objects"] == 1
    # the held object moves with the agent
    p0 = apple.T_world_obj[:3, 3].copy()
    tiny_world.step(A["rotate_left"])
    assert np.linalg.norm(apple.T_world_obj[:3, 3] - p0) > 0.1
    # a second take fails while holding
    obs = tiny_world.step(A["take"])
    assert not obs["action_success"]
    # put it on the table: search the poses next to it for one where put can succeed
    table = k.info("table_9")
    table_surfaces = {s.index for s in k.surfaces if s.owner == table.id}

    def put_on_table():
        tx, ty = table.T_world_obj[0, 3], table.T_world_obj[1, 3]
        for i, j in k.grid.reachable_cells:
            x, y = k.grid.cell_center(int(i), int(j))
            if np.hypot(x - tx, y - ty) > 0.9:
                continue
            tiny_world.agent.x, tiny_world.agent.y = x, y
            for yaw in range(12):
                for pitch in range(1, 5):
                    tiny_world.agent.yaw_steps, tiny_world.agent.pitch_steps = yaw, pitch
                    obs = tiny_world.observe()
                    if obs["action_mask"][A["put"]] and tiny_world.targets["put"][0] in table_surfaces:
                        return tiny_world.step(A["put"])
        return None

    obs = put_on_table()
    assert obs is not None and obs["action_success"] and obs["held_object"] == 0
    # the first put onto a receptacle is a new interaction (the original's R_int), but object
    # coverage counts takes only
    assert obs["new_interaction"] == 1.0 and obs["interacted_objects"] == 1
    # it settled on the targeted surface: at rest, on its top, not floating or fallen
    surf = k.surfaces[k.support[apple.index]]
    z = apple.T_world_obj[2, 3]
    assert z > 0.3 and abs(z - surf.T_world_surface[2, 3]) < 0.03
    body = apple.entity.find_component_by_type(__import__("sapien").physx.PhysxRigidDynamicComponent)
    assert np.linalg.norm(body.linear_velocity) < 0.05
    # taking it again is not a *new* interaction, nor is a second put onto the same surface
    assert _aim_at(tiny_world, apple.id)
    obs = tiny_world.step(A["take"])
    assert obs["action_success"] and obs["new_interaction"] == 0.0
    obs = put_on_table()
    assert obs is not None and obs["action_success"] and obs["new_interaction"] == 0.0
    # without reward_puts (imap before 2026-12-15) a put is never a new interaction
    tiny_world.cfg.reward_puts = False
    try:
        tiny_world.put_onto[:] = False
        assert _aim_at(tiny_world, apple.id) and tiny_world.step(A["take"])["action_success"]
        obs = put_on_table()
        assert obs is not None and obs["action_success"] and obs["new_interaction"] == 0.0
    finally:
        tiny_world.cfg.reward_puts = True


def test_affordance_channels_cover_the_whole_view_or_only_reach(train_world):
    """The paper's setting marks every pickupable object and open receptacle in view; the
    reach-limited option only those within ``reach`` (the targets are in reach either way)."""
    w = train_world
    k = None
    for seed in range(20):
        w.reset(seed)
        k = w.kitchen
        obs = w.observe()
        far = (obs["depth"][0] * w.built.camera.ray_scale > w.cfg.reach) & k.pickupable[obs["instance"][0]]
        if far.sum() > 5:
            break
    else:
        pytest.fail("no start view shows a pickupable object beyond reach")
    take = obs["affordance"][0].astype(bool)
    assert (take == k.pickupable[obs["instance"][0]]).all() and take[far].all()
    w.cfg.affordance_in_reach = True
    try:
        limited = w.observe()["affordance"]
    finally:
        w.cfg.affordance_in_reach = False
    assert not limited[0].astype(bool)[far].any() and limited[0].sum() < take.sum()
    assert not (limited.astype(bool) & ~obs["affordance"].astype(bool)).any()


def test_affordance_novel_hides_objects_already_taken(tiny_world):
    """With ``affordance_novel`` the take channel drops an object once it was taken; the put channel
    and the action mask do not change."""
    w = tiny_world
    w.reset(5)
    k = w.kitchen
    obj = next(i for i in k.infos[1:] if i.kind == "object" and i.pickupable)
    assert _aim_at(w, obj.id)
    w.cfg.affordance_novel = True
    try:
        obs = w.observe()
        inst = obs["instance"][0]
        assert obs["affordance"][0][inst == obj.id].all()  # not taken yet: shown
        w.interacted[obj.id] = True  # as after its first take
        novel = w.observe()
        assert not novel["affordance"][0][inst == obj.id].any()
        assert (novel["action_mask"] == obs["action_mask"]).all()  # still takable: only the channel changed
        w.put_onto[:] = True  # the put channel still shows every surface a held object could go onto
        assert (w.observe()["affordance"][1] == obs["affordance"][1]).all()
    finally:
        w.cfg.affordance_novel = False
        w.interacted[obj.id] = False
        w.put_onto[:] = False
    plain = w.observe()
    assert plain["affordance"][0][plain["instance"][0] == obj.id].all()


def test_enclosed_fraction_zero_places_nothing_inside_closed_furniture(train_world):
    w = train_world
    w.cfg.enclosed_fraction = 0.0
    try:
        for seed in range(3):
            w.reset(seed)
            k = w.kitchen
            assert not any(k.surfaces[s].enclosed_by for s in k.support)
    finally:
        w.cfg.enclosed_fraction = None


def test_open_and_close_reveal_objects(tiny_world):
    tiny_world.reset(4)
    k = tiny_world.kitchen
    drawer = next(i for i in k.infos[1:] if i.kind == "part" and i.category == "Drawer")
    part = int(k.part_of_object[drawer.id])
    assert not k.part_is_open(part)
    obs = tiny_world.step(A["close"])
    assert not obs["action_success"] or tiny_world.targets["close"] == 0
    assert _aim_at(tiny_world, drawer.id, mask_key="open")
    # something inside the drawer moves with it
    k.support[0] = next(s.index for s in k.surfaces if s.owner == drawer.id)
    k._set_object_pose(0, k.surfaces[k.support[0]].T_world_surface @ np.diag([1.0, 1, 1, 1]))
    p0 = k.objects[0].T_world_obj[:3, 3].copy()
    obs = tiny_world.step(A["open"])
    assert obs["action_success"] and k.part_is_open(part)
    moved = k.objects[0].T_world_obj[:3, 3] - p0
    assert np.linalg.norm(moved[:2]) > 0.15 and abs(moved[2]) < 0.02
    assert obs["action_mask"][A["close"]] or _aim_at(tiny_world, drawer.id, mask_key="close")
    obs = tiny_world.step(A["close"])
    assert obs["action_success"] and not k.part_is_open(part)


@pytest.mark.slow
def test_occlusion_shelf_hides_the_back_row_until_a_front_object_is_taken(shelf_world):
    shelf_world.reset(0)
    k = shelf_world.kitchen
    hidden = {k.objects[i].id for i in k.spec.groups["hidden"]}
    occluders = [k.objects[i] for i in k.spec.groups["occluders"]]
    for i, j in k.grid.reachable_cells:
        x, y = k.grid.cell_center(int(i), int(j))
        for yaw in range(12):
            for pitch in (-2, 0, 1, 2, 3, 4):
                shelf_world.agent.x, shelf_world.agent.y = x, y
                shelf_world.agent.yaw_steps, shelf_world.agent.pitch_steps = yaw, pitch
                obs = shelf_world.observe()
                seen = set(np.unique(obs["instance"])) & hidden
                assert not seen, f"hidden object visible from cell {(i, j)}, yaw {yaw}, pitch {pitch}"
    middle = occluders[1]
    assert _aim_at(shelf_world, middle.id)
    obs = shelf_world.step(A["take"])
    assert obs["action_success"]
    shelf_world.step(A["rotate_left"]), shelf_world.step(A["rotate_left"]), shelf_world.step(A["rotate_left"])
    shelf_world.step(A["rotate_right"]), shelf_world.step(A["rotate_right"]), shelf_world.step(A["rotate_right"])
    # drop it away from the shelf by teleporting (the held object moves with the agent) and look again,
    # until one pose shows a hidden object
    def sees_hidden(i, j, yaw, pitch) -> bool:
        shelf_world.agent.x, shelf_world.agent.y = k.grid.cell_center(int(i), int(j))
        shelf_world.agent.yaw_steps, shelf_world.agent.pitch_steps = yaw, pitch
        return bool(set(np.unique(shelf_world.observe()["instance"])) & hidden)

    assert any(sees_hidden(i, j, yaw, pitch) for i, j in k.grid.reachable_cells for yaw in range(12)
               for pitch in (0, 1, 2))


@pytest.mark.slow
def test_thousands_of_resets_do_not_leak(tiny_world):
    for s in range(50):
        tiny_world.reset(s)
    rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    for s in range(2000):
        tiny_world.kitchen.initialize(np.random.default_rng(s))
    rss1 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    assert (rss1 - rss0) / 1024 < 40, f"RSS grew by {(rss1 - rss0) / 1024:.1f} MiB over 2000 resets"


def test_scene_switching_uses_a_bounded_cache():
    w = KitchenWorld(WorldConfig(scenes=["tiny_kitchen", "occlusion_shelf", "kitchen_eval_00"], scene_cache=2))
    names = set()
    for s in range(8):
        w.reset(s)
        names.add(w.kitchen.spec.name)
        assert len(w.cached_scenes) <= 2
    assert len(names) >= 2


def test_ground_truth_tables(train_world):
    train_world.reset(0)
    k = train_world.kitchen
    assert k.interactable_count == len(k.objects) >= 20
    kinds = {i.kind for i in k.infos[1:]}
    assert kinds == {"structure", "fixture", "part", "object"}
    for info in k.infos[1:]:
        assert info.shape_ids and info.entity_ids
        assert info.mesh_vertices.shape[1] == 3 and info.mesh_triangles.max() < len(info.mesh_vertices)
    # segmentation ids map back to the right object
    obs = train_world.observe()
    ids = np.unique(obs["instance"])
    assert all(0 < i < k.num_ids for i in ids)
    # objects are on surfaces; some start inside closed cabinets, drawers or the fridge
    enclosed = sum(bool(k.surfaces[s].enclosed_by) for s in k.support)
    assert 1 <= enclosed < len(k.objects)
    assert k.grid.num_reachable >= 40


def test_missing_vulkan_device_gives_one_clear_message():
    import os
    import subprocess
    import sys

    env = {**os.environ, "VK_ICD_FILENAMES": "/nonexistent.json", "VK_DRIVER_FILES": "/nonexistent.json"}
    out = subprocess.run([sys.executable, "-c", "from imap.sim.render import ensure_renderer; ensure_renderer()"],
                         capture_output=True, text=True, env=env)
    assert out.returncode != 0
    last = out.stderr.strip().splitlines()[-1]
    assert last.startswith("imap.sim.render.RenderDeviceError") and "lavapipe" in last and "24.3" in last
    assert "bookworm-backports" in last
