"""Tests of the per-object mapper (imap.mapping) on real rendered SAPIEN frames."""

from __future__ import annotations

import numpy as np
import pytest

from imap.geometry import rot_y, translation
from imap.mapping import (
    NEW_VOXELS,
    OBJECTS,
    OBSERVED_VOXELS,
    ChangeState,
    Frame,
    MappingConfig,
    ObjectState,
    PanopticMapper,
    evaluate_object,
    mesh_area,
    sample_mesh_points,
)
from imap.mapping.metrics import distance_to_mesh

VOXEL = 0.02
BOX_HALF = (0.10, 0.06, 0.08)  # a 20 x 12 x 16 cm box


def orbit(target, radius: float, elevation_deg: float, n: int, phase: float = 0.0):
    """Camera eyes on a circle around ``target`` at the given elevation."""
    e = np.deg2rad(elevation_deg)
    t = np.asarray(target, float)
    return [t + radius * np.array([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)])
            for a in phase + 2 * np.pi * np.arange(n) / n]


def box_faces_without_bottom(V, F):
    """The GT box mesh without its bottom face (which rests on the floor and cannot be seen)."""
    keep = ~(np.abs(V[F][:, :, 2] + BOX_HALF[2]) < 1e-9).all(axis=1)
    return V, F[keep]


@pytest.fixture(scope="module")
def box_scene():
    """One box on a floor. Tests must not move it (the carry test builds its own scene)."""
    from imap.bench.mapping import PrimitiveScene

    scene = PrimitiveScene(floor_half=2.0)
    box = scene.add_box(BOX_HALF, [0.0, 0.0, BOX_HALF[2]], yaw=0.4)
    return scene, box


@pytest.fixture(scope="module")
def box_views(box_scene):
    """Rendered 80x80 frames: an orbit at 35 deg, an orbit at 65 deg and a top view."""
    scene, box = box_scene
    target = [0.0, 0.0, BOX_HALF[2]]
    eyes = orbit(target, 0.7, 35, 8) + orbit(target, 0.6, 65, 6, phase=0.3)
    frames = [scene.render(eye, target) for eye in eyes]
    frames.append(scene.render(np.add(target, [0.0, 0.0, 0.6]), target))
    return frames, scene.objects()


def test_frame_from_sapien_matches_contract(box_scene, box_views):
    scene, box = box_scene
    frames, objects = box_views
    f = frames[0]
    assert f.rgb.dtype == np.uint8 and f.depth_m.dtype == np.float32 and f.instance.dtype == np.int32
    assert set(np.unique(f.instance)) <= {0, box, scene.floor_id}
    # Back-projected box pixels lie on the box surface (checks K, T_world_cam and depth conventions).
    v, u = np.nonzero(f.instance == box)
    z = f.depth_m[v, u]
    pc = np.stack([(u + 0.5 - f.K[0, 2]) / f.K[0, 0] * z, (v + 0.5 - f.K[1, 2]) / f.K[1, 1] * z, z], 1)
    pw = pc @ f.T_world_cam[:3, :3].T + f.T_world_cam[:3, 3]
    T_obj_world = np.linalg.inv(objects[box].T_world_obj)
    po = pw @ T_obj_world[:3, :3].T + T_obj_world[:3, 3]
    V, F = scene.meshes[box]
    assert np.percentile(distance_to_mesh(po, V, F), 95) < 0.003


def test_more_views_monotone_observed_and_growing_completeness(box_scene, box_views):
    scene, box = box_scene
    frames, objects = box_views
    V, F = box_faces_without_bottom(*scene.meshes[box])
    mapper = PanopticMapper(MappingConfig(object_voxel_size=VOXEL))
    counts, comp = [], {}
    for i, f in enumerate(frames[:8]):  # the first orbit
        out = mapper.integrate(f, objects)
        counts.append(mapper.observed_voxels(box))
        assert out[OBJECTS][box][OBSERVED_VOXELS] == counts[-1]
        assert out[OBJECTS][box][NEW_VOXELS] == counts[-1] - (counts[-2] if i else 0)
        if i in (0, 2, 7):
            comp[i] = evaluate_object(mapper, box, V, F, objects[box].T_world_obj)["completeness"]
    assert all(b >= a for a, b in zip(counts, counts[1:])), counts
    assert counts[-1] > 1.5 * counts[0]
    assert comp[0] < comp[2] < comp[7], comp
    assert mapper.submap(box).change_state == ChangeState.MATCHED


def test_box_from_all_sides_complete_and_voxel_count_near_analytic(box_scene, box_views):
    scene, box = box_scene
    frames, objects = box_views
    V, F = box_faces_without_bottom(*scene.meshes[box])
    mapper = PanopticMapper(MappingConfig(object_voxel_size=VOXEL))
    for f in frames:
        mapper.integrate(f, objects)
    m = evaluate_object(mapper, box, V, F, objects[box].T_world_obj)
    assert m["completeness"] > 0.9, m
    assert m["accuracy"] > 0.9, m
    # Observed: a measurement put the voxel within one voxel of the measured surface (|sdf| < 1 voxel).
    # The box's faces lie on lattice planes of its object-frame grid (half sizes are multiples of the
    # voxel), and the sdf is projective (>= the Euclidean distance), so noise-free measurements
    # flag exactly the lattice points on the five visible faces: ~ area / voxel**2 (the exact lattice
    # count is 1.05x that). Tolerance -10 % / +35 %: a few percent of faces seen only obliquely, and
    # the neighbouring lattice layers (1 voxel off the face) that enter when a pixel's depth comes
    # from a point up to half a pixel footprint away on an oblique face (~1.1x is measured).
    # (For a face between lattice planes up to two layers qualify.)
    ratio = mapper.observed_voxels(box) / (mesh_area(V, F) / VOXEL**2)
    assert 0.9 < ratio < 1.35, ratio
    # Observed voxels are near the surface (allocated blocks and free space are not counted).
    sm = mapper.submap(box)
    T = np.linalg.inv(objects[box].T_world_obj) @ sm.T_world_submap
    pts = sm.observed_points() @ T[:3, :3].T + T[:3, 3]
    assert np.percentile(distance_to_mesh(pts, *scene.meshes[box]), 95) < 1.5 * VOXEL
    assert sm.num_blocks * sm.block_resolution**3 > 3 * mapper.observed_voxels(box)


def carry_sequence(scene, box, start, goal):
    """Frames of: look at the box at ``start``; lift it in front of the camera and turn it (its
    underside faces the camera); put it at ``goal`` and look at it there. Yields (phase, frame, objects)."""
    out = []
    z0 = BOX_HALF[2]
    for eye in orbit([*start[:2], z0], 0.7, 40, 5):
        out.append(("before", scene.render(eye, [*start[:2], z0]), scene.objects()))
    eye = np.array([start[0] - 0.55, start[1], 0.9])
    hold = eye + np.array([0.3, 0.0, -0.05])  # 0.3 m in front of the camera
    for angle in np.deg2rad([0, 45, 90, 135, 180, 225, 270]):  # turned about y: the bottom faces the camera
        scene.set_pose(box, translation(*hold) @ rot_y(angle))
        out.append(("carried", scene.render(eye, hold), scene.objects()))
    scene.set_pose(box, translation(goal[0], goal[1], z0))
    for eye in orbit([*goal[:2], z0], 0.7, 40, 5, phase=0.5):
        out.append(("after", scene.render(eye, [*goal[:2], z0]), scene.objects()))
    return out


@pytest.fixture(scope="module")
def carried():
    from imap.bench.mapping import PrimitiveScene

    scene = PrimitiveScene(floor_half=2.0)
    start, goal = np.array([0.0, 0.0]), np.array([0.6, 0.4])
    box = scene.add_box(BOX_HALF, [*start, BOX_HALF[2]])
    return scene, box, carry_sequence(scene, box, start, goal)


def run(seq, config):
    mapper = PanopticMapper(config)
    outs = [(phase, mapper.integrate(f, o)) for phase, f, o in seq]
    return mapper, outs


@pytest.mark.slow
def test_carried_object_object_frame_one_submap_in_place(carried):
    scene, box, seq = carried
    V, F = scene.meshes[box]
    mapper, outs = run(seq, MappingConfig(object_voxel_size=VOXEL, frame="object"))
    assert mapper.submaps.ids("object") == [box]
    assert all(o[OBJECTS][box]["integrated"] for _, o in outs)
    assert sum(o[OBJECTS][box][NEW_VOXELS] for p, o in outs if p == "carried") > 0
    T_final = seq[-1][2][box].T_world_obj
    m = evaluate_object(mapper, box, V, F, T_final)
    assert m["accuracy"] > 0.9, m
    # No trail: observed voxels stay on the object in the object's frame (a few percent bleed by up
    # to two voxels at edges, where a pixel straddles two faces).
    pts = mapper.submap(box).observed_points()
    assert (distance_to_mesh(pts, V, F) > 1.5 * VOXEL).mean() < 0.05
    # The underside, seen only while carried, is reconstructed in place.
    bottom = sample_mesh_points(V, F, 20000)
    bottom = bottom[np.abs(bottom[:, 2] + BOX_HALF[2]) < 1e-6]
    from imap.mapping.metrics import completeness

    assert completeness(bottom, pts, VOXEL) > 0.5


@pytest.mark.slow
def test_carried_object_world_frame_trail_and_exclusion(carried):
    scene, box, seq = carried
    V, F = scene.meshes[box]
    T_final = seq[-1][2][box].T_world_obj
    obj_mapper, _ = run(seq, MappingConfig(object_voxel_size=VOXEL, frame="object"))
    excl, outs = run(seq, MappingConfig(object_voxel_size=VOXEL, frame="world", min_distance_world=0.5))
    trail, _ = run(seq, MappingConfig(object_voxel_size=VOXEL, frame="world", min_distance_world=0.0))
    # Exclusion: while carried (0.3 m from the camera) nothing is integrated in world mode ...
    assert all(o[OBJECTS][box][NEW_VOXELS] == 0 for p, o in outs if p == "carried")
    # ... unless the exclusion distance is 0: then the carried views add voxels along the way.
    assert trail.observed_voxels(box) > excl.observed_voxels(box)
    acc = {name: evaluate_object(m, box, V, F, T_final)["accuracy"]
           for name, m in (("object", obj_mapper), ("excl", excl), ("trail", trail))}
    # World mode keeps the surface at the start position (a trail): much of its reconstruction is
    # not on the object where it is now.
    assert acc["object"] > 0.9 and acc["excl"] < 0.75 and acc["trail"] < 0.75, acc
    far = {}
    T_obj_world = np.linalg.inv(T_final)
    for name, m in (("excl", excl), ("trail", trail)):
        pts = m.points_world(box) @ T_obj_world[:3, :3].T + T_obj_world[:3, 3]
        far[name] = float((distance_to_mesh(pts, V, F) > 2 * VOXEL).mean())
    assert far["excl"] > 0.25 and far["trail"] > far["excl"], far


@pytest.mark.slow
def test_change_detection_absent_when_object_is_not_where_the_map_says(carried):
    scene, box, seq = carried
    mapper = PanopticMapper(MappingConfig(object_voxel_size=VOXEL))
    for phase, f, o in seq:
        if phase == "before":
            mapper.integrate(f, o)
    stale = seq[0][2]  # poses from before the carry: the box is gone from the start position
    start_view = seq[1][1]  # a "before" view of the start position, re-rendered below without the box
    eye = orbit([0.0, 0.0, BOX_HALF[2]], 0.7, 40, 5)[1]
    frame = scene.render(eye, [0.0, 0.0, BOX_HALF[2]])  # the box now sits at the goal, out of view
    assert box not in np.unique(frame.instance) and box in np.unique(start_view.instance)
    out = mapper.integrate(frame, stale)
    assert out[OBJECTS][box]["state"] == ChangeState.ABSENT.value
    # Seen again (matching pose): matched.
    out = mapper.integrate(seq[-1][1], seq[-1][2])
    assert out[OBJECTS][box]["state"] == ChangeState.MATCHED.value
    # Not in view, no contradiction, seen in >= persistent_after frames: persistent.
    away = scene.render([0.0, -1.5, 0.5], [0.0, -3.0, 0.0])
    assert box not in np.unique(away.instance)
    assert mapper.integrate(away, seq[-1][2])[OBJECTS][box]["state"] == ChangeState.PERSISTENT.value


@pytest.mark.slow
def test_nine_objects_share_one_store_without_crosstalk():
    from imap.bench.mapping import build_bench_scene, orbit_frames

    scene = build_bench_scene()
    frames = orbit_frames(scene, 8, 80)
    mapper = PanopticMapper()
    for f, o in frames:
        mapper.integrate(f, o)
    objs = [i for i, k in scene.kinds.items() if k == "object"]
    assert sorted(mapper.submaps.ids("object")) == sorted(objs)
    assert len({mapper.submap(i).store for i in objs}) == 1  # slots of one shared VoxelBlockGrid
    for i in objs:  # boxes, cylinders and spheres; each reconstructed on its own mesh only
        V, F = scene.meshes[i]
        m = evaluate_object(mapper, i, V, F, frames[-1][1][i].T_world_obj)
        assert m["accuracy"] > 0.9 and m["completeness"] > 0.7, (i, m)


def test_results_meshes_export_memory_and_reset(box_scene, box_views, tmp_path):
    scene, box = box_scene
    frames, objects = box_views
    mapper = PanopticMapper(MappingConfig())
    out = {}
    for f in frames[:4]:
        out = mapper.integrate(f, objects)
    assert set(out) >= {"objects", "observed_voxels", "new_voxels", "background_observed_voxels",
                        "background_new_voxels", "free_voxels", "new_free_voxels", "num_submaps",
                        "frame_index", "timings_ms"}
    assert set(out["timings_ms"]) == {"tracking", "integration", "management", "total"}
    assert out["objects"][box]["kind"] == "object" and out["objects"][scene.floor_id]["kind"] == "background"
    assert mapper.submap(scene.floor_id).voxel_size == MappingConfig().background_voxel_size
    assert out["observed_voxels"] == mapper.observed_voxels(box) > 0
    assert out["free_voxels"] == mapper.free_voxels > 0
    assert 0 < mapper.submap(box).memory_bytes < 2_000_000
    meshes = mapper.extract_meshes(color="palette")
    assert box in meshes and len(meshes[box].triangles) > 50
    paths = mapper.export_ply(tmp_path)
    assert sorted(p.name for p in paths) == sorted([f"object_{box:05d}.ply", f"background_{scene.floor_id:05d}.ply"])
    import open3d as o3d

    mesh = o3d.io.read_triangle_mesh(str(paths[0]))
    assert mesh.has_vertex_colors() and len(mesh.triangles) > 0

    plain = PanopticMapper(MappingConfig(background_bookkeeping=False))
    for f in frames[:4]:
        plain_out = plain.integrate(f, objects)
    assert plain_out["background_observed_voxels"] == 0 and plain_out["observed_voxels"] == out["observed_voxels"]
    assert plain.submap(scene.floor_id).num_blocks == mapper.submap(scene.floor_id).num_blocks > 0

    mapper.reset()
    assert len(mapper.submaps) == 0 and mapper.free_voxels == 0 and mapper.observed_voxels(box) == 0
    assert mapper.frame_index == 0
    again = mapper.integrate(frames[0], objects)
    assert again["frame_index"] == 0 and again["objects"][box]["state"] == ChangeState.NEW.value


def test_empty_and_tiny_masks():
    K = np.array([[40.0, 0, 40], [0, 40.0, 40], [0, 0, 1]])
    inst = np.zeros((80, 80), np.int32)
    inst[10, 10] = 3  # one pixel: below min_pixels, not integrated, no error
    frame = Frame(np.zeros((80, 80, 3), np.uint8), np.full((80, 80), 1.0, np.float32), inst, K, np.eye(4))
    mapper = PanopticMapper()
    out = mapper.integrate(frame, {3: ObjectState(np.eye(4))})
    assert out["objects"] == {} and out["observed_voxels"] == 0
    empty = Frame(np.zeros((80, 80, 3), np.uint8), np.zeros((80, 80), np.float32), np.zeros((80, 80), np.int32),
                  K, np.eye(4))
    assert mapper.integrate(empty, {})["new_free_voxels"] == 0


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(object_voxel_size=0.0), "object_voxel_size"),
        (dict(object_voxel_size=0.5), "object_voxel_size"),
        (dict(background_voxel_size=0.01), "background_voxel_size"),
        (dict(truncation_voxels=0.5), "truncation_voxels"),
        (dict(truncation_voxels=5.0), "truncation_voxels"),
        (dict(depth_min_m=3.0, depth_max_m=2.0), "depth_min_m"),
        (dict(block_resolution=6), "block_resolution"),
        (dict(object_block_count=0), "object_block_count"),
        (dict(frame="camera"), "frame"),
        (dict(min_distance_world=-1.0), "min_distance_world"),
        (dict(device="CUDA:0"), "device"),
        (dict(min_pixels=1.5), "min_pixels"),
        (dict(change_conflict_fraction=0.0), "change_conflict_fraction"),
    ],
)
def test_config_validation(kwargs, match):
    with pytest.raises(ValueError, match=match):
        MappingConfig(**kwargs)


def test_objectstate_and_frame_validation():
    with pytest.raises(ValueError, match="kind"):
        ObjectState(np.eye(4), "furniture")
    with pytest.raises(ValueError, match="rgb"):
        Frame(np.zeros((4, 4, 4), np.uint8), np.zeros((4, 4), np.float32), np.zeros((4, 4), np.int32),
              np.eye(3), np.eye(4))


# ---------------------------------------------------------------------- speed paths (issue 11)
def _two_boxes_mapper():
    from imap.bench.mapping import PrimitiveScene

    scene = PrimitiveScene(floor_half=1.0)
    a = scene.add_box([0.08, 0.06, 0.05], [0.0, 0.0, 0.05])
    b = scene.add_box([0.05, 0.05, 0.1], [0.3, 0.2, 0.1])
    mapper = PanopticMapper(MappingConfig())
    for k in range(6):
        ang = k * 0.5
        frame = scene.render(eye=[0.9 * np.cos(ang), 0.9 * np.sin(ang), 0.6], target=[0.1, 0.1, 0.05])
        mapper.integrate(frame, scene.objects())
    return scene, mapper, (a, b)


def test_store_caches_match_a_fresh_scan():
    """The per-slot block index (kept up to date by the integration), the iso-surface points and the
    mesh split per slot give what scanning the store from scratch gives."""
    scene, mapper, ids = _two_boxes_mapper()
    for sm in mapper.submaps:
        store = sm.store
        buf, keys = store.slot_blocks(sm.slot)
        all_buf = store.active()
        all_keys = store.hashmap.key_tensor().numpy()[all_buf].astype(np.int64)
        mine = store.slot_of(all_keys) == sm.slot
        assert sorted(buf.tolist()) == sorted(all_buf[mine].tolist()) and len(buf) == sm.num_blocks
        pcd = store.grid.extract_point_cloud(0.5).point.positions.numpy()
        ref = pcd[sm._in_slot(pcd)] - sm.offset_m
        got = sm.surface_points(0.5)
        assert np.array_equal(np.sort(got, axis=0), np.sort(ref.astype(np.float32), axis=0))
        legacy = sm.extract_mesh(in_world=False)
        m = sm.mesh_arrays()
        if m is None:
            assert len(legacy.triangles) == 0
            continue
        assert len(m["triangles"]) == len(legacy.triangles) and m["vertices"].dtype == np.float32
        np.testing.assert_allclose(np.asarray(legacy.vertices), m["vertices"], atol=1e-5)
        np.testing.assert_allclose(np.linalg.norm(m["normals"], axis=1), 1.0, atol=1e-4)
        assert np.abs(np.einsum("ij,ij->i", np.asarray(legacy.vertex_normals), m["normals"]) - 1).max() < 1e-3
    # a store version bump invalidates the caches
    store = mapper.submaps[ids[0]].store
    v = store.version
    frame = scene.render(eye=[0.0, -0.9, 0.5], target=[0.0, 0.0, 0.05])
    mapper.integrate(frame, scene.objects())
    assert store.version > v


def test_completeness_monitor_equals_evaluating_every_time():
    from imap.mapping.metrics import CompletenessMonitor, GroundTruthCache, evaluate_object

    scene, mapper, ids = _two_boxes_mapper()
    mon = CompletenessMonitor(n_samples=500)
    for i in ids:
        V, F = scene.meshes[i]
        T = scene.objects()[i].T_world_obj
        want = evaluate_object(mapper, i, V, F, T, n_samples=500)["completeness"]
        assert mon.update(mapper, i, V, F, T) == want > 0
        assert mon.update(mapper, i, V, F, T) == want  # reused
    assert mon.evaluated == 2
    cached = GroundTruthCache()
    V, F = scene.meshes[ids[0]]
    T = scene.objects()[ids[0]].T_world_obj
    assert evaluate_object(mapper, ids[0], V, F, T, cache=cached) == evaluate_object(mapper, ids[0], V, F, T)
    # a changed relative pose is evaluated again (world mode: the object moved)
    T2 = T.copy()
    T2[0, 3] += 0.05
    assert mon.update(mapper, ids[0], V, F, T2) == evaluate_object(mapper, ids[0], V, F, T2, n_samples=500)["completeness"]
    assert mon.evaluated == 3


def test_object_states_and_background_every():
    from imap.mapping import ObjectStates

    states = ObjectStates({2: "object", 4: "background"})
    T = np.tile(np.eye(4), (5, 1, 1))
    T[2, :3, 3] = (1, 2, 3)
    assert states.update(T)[2].T_world_obj[:3, 3].tolist() == [1, 2, 3] and states.get(9) is None
    with pytest.raises(ValueError, match="ObjectStates.update"):
        states.update(np.zeros((3, 4, 4)))
    with pytest.raises(ValueError, match="background_every"):
        MappingConfig(background_every=-1)
