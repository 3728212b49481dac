"""Benchmark of the per-object mapper against one global Open3D TSDF volume.

Run ``python -m imap.bench.mapping``. Builds a SAPIEN scene with 9 primitives on a floor, renders
60 frames of a camera orbiting them at 80x80 and 160x160 (rendering is not timed), and measures
the steady-state wall time per frame (10 warm-up frames first) of :meth:`PanopticMapper.integrate`
for all visible ids (9 objects + the floor), for the default config and a few variants, and of a
single global ``VoxelBlockGrid`` fed the same frames at the object voxel size:

* ``single open3d``: the standard Open3D pipeline (``compute_unique_block_coordinates`` on
  the depth image, which subsamples pixels and touches ~half the truncation band's blocks);
* ``single full-alloc``: every pixel's band allocated, as the mapper does.

Also the mapper without ground-truth instances (:class:`~imap.mapping.segmented.SegmentingMapper`
on the same frames with their object ids renumbered at random in each frame, against the
world-frame mapper: ``segmented_over_world_frame``) and the shipped segmentation network per frame.

Variants are interleaved and the best of ``--repeats`` passes is kept, because other processes on
a 2-core machine move single passes by 2x. Prints a table (with the integration sub-stages) and,
as the last line, a JSON summary.

The scene helper :class:`PrimitiveScene` is also used by the mapping tests.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from imap.geometry import look_at, rot_y, rot_z, translation
from imap.mapping import Frame, MappingConfig, ObjectState, PanopticMapper, primitive_mesh


class PrimitiveScene:
    """A SAPIEN scene of kinematic primitives on a floor, with ground-truth meshes and poses.

    Args:
        floor_half: half extent of the square floor (a "background" id); 0 for no floor.

    Examples:
        >>> s = PrimitiveScene()                                     # doctest: +SKIP
        >>> box = s.add_box([0.1, 0.06, 0.08], [0, 0, 0.08])         # doctest: +SKIP
        >>> frame = s.render(eye=[0.8, 0, 0.6], target=[0, 0, 0.1])  # doctest: +SKIP
    """

    def __init__(self, floor_half: float = 3.0) -> None:
        import sapien

        from imap.sim.render import new_scene

        self._sapien = sapien
        self.scene = new_scene()
        self.scene.set_ambient_light([0.45, 0.45, 0.45])
        self.scene.add_directional_light([0.3, 0.2, -1.0], [0.7, 0.7, 0.7])
        self.entities: dict[int, object] = {}
        self.kinds: dict[int, str] = {}
        self.meshes: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        self._cameras: dict[tuple[int, int, float], object] = {}
        self.floor_id = None
        if floor_half > 0:
            b = self.scene.create_actor_builder()
            hs = [floor_half, floor_half, 0.01]
            b.add_box_visual(half_size=hs, material=self._material([0.55, 0.5, 0.45]))
            self.floor_id = self._register(b.build_static(name="floor"), "background",
                                           primitive_mesh("box", half_size=hs), np.eye(4) @ translation(0, 0, -0.01))

    @staticmethod
    def _material(rgb):
        import sapien

        return sapien.render.RenderMaterial(base_color=[*rgb, 1.0])

    def _register(self, entity, kind: str, mesh, T_world_obj: np.ndarray) -> int:
        entity.set_pose(self._sapien.Pose(T_world_obj))
        id = int(entity.per_scene_id)
        self.entities[id] = entity
        self.kinds[id] = kind
        self.meshes[id] = mesh
        return id

    def add_box(self, half_size, position, yaw: float = 0.0, color=(0.8, 0.2, 0.2), kind: str = "object") -> int:
        """A kinematic box centred at ``position``; returns its instance id."""
        b = self.scene.create_actor_builder()
        b.add_box_visual(half_size=list(half_size), material=self._material(color))
        T = translation(*position) @ rot_z(yaw)
        return self._register(b.build_kinematic(name=f"box{len(self.entities)}"), kind,
                              primitive_mesh("box", half_size=half_size), T)

    def add_sphere(self, radius: float, position, color=(0.2, 0.6, 0.3), kind: str = "object") -> int:
        """A kinematic sphere centred at ``position``."""
        b = self.scene.create_actor_builder()
        b.add_sphere_visual(radius=radius, material=self._material(color))
        return self._register(b.build_kinematic(name=f"sphere{len(self.entities)}"), kind,
                              primitive_mesh("sphere", radius=radius), translation(*position))

    def add_cylinder(self, radius: float, half_length: float, position, upright: bool = True,
                     color=(0.2, 0.3, 0.8), kind: str = "object") -> int:
        """A kinematic cylinder (axis = local x, stood up along world z when ``upright``)."""
        b = self.scene.create_actor_builder()
        b.add_cylinder_visual(radius=radius, half_length=half_length, material=self._material(color))
        T = translation(*position) @ (rot_y(-np.pi / 2) if upright else np.eye(4))
        return self._register(b.build_kinematic(name=f"cyl{len(self.entities)}"), kind,
                              primitive_mesh("cylinder", radius=radius, half_length=half_length), T)

    def set_pose(self, id: int, T_world_obj: np.ndarray) -> None:
        """Move object ``id`` (e.g. while it is carried)."""
        self.entities[id].set_pose(self._sapien.Pose(np.asarray(T_world_obj, np.float64)))

    def pose(self, id: int) -> np.ndarray:
        return self.entities[id].pose.to_transformation_matrix().astype(np.float64)

    def objects(self) -> dict[int, ObjectState]:
        """Ground-truth states of all instances."""
        return {id: ObjectState(self.pose(id), self.kinds[id]) for id in self.entities}

    def camera(self, width: int = 80, height: int = 80, fovy_deg: float = 70.0):
        key = (width, height, fovy_deg)
        if key not in self._cameras:
            self._cameras[key] = self.scene.add_camera(
                f"cam{len(self._cameras)}", width, height, np.deg2rad(fovy_deg), 0.05, 10.0
            )
        return self._cameras[key]

    def render(self, eye, target, width: int = 80, height: int = 80, fovy_deg: float = 70.0,
               up=(0.0, 0.0, 1.0)) -> Frame:
        """Render one :class:`Frame` from ``eye`` looking at ``target``."""
        cam = self.camera(width, height, fovy_deg)
        cam.set_entity_pose(self._sapien.Pose(look_at(eye, target, up)))
        self.scene.update_render()
        return Frame.from_sapien_camera(cam)


def build_bench_scene() -> PrimitiveScene:
    """Nine primitives of various sizes on a floor, within ~0.7 m of the origin."""
    s = PrimitiveScene()
    s.add_box([0.10, 0.06, 0.08], [0.0, 0.0, 0.08], yaw=0.3, color=(0.8, 0.2, 0.2))
    s.add_box([0.05, 0.05, 0.05], [0.45, 0.2, 0.05], yaw=0.8, color=(0.9, 0.6, 0.1))
    s.add_box([0.15, 0.10, 0.04], [-0.45, 0.3, 0.04], yaw=-0.4, color=(0.5, 0.2, 0.7))
    s.add_box([0.04, 0.04, 0.15], [0.2, -0.5, 0.15], color=(0.1, 0.7, 0.7))
    s.add_cylinder(0.05, 0.10, [-0.3, -0.35, 0.10], color=(0.2, 0.3, 0.8))
    s.add_cylinder(0.08, 0.04, [0.55, -0.2, 0.04], color=(0.7, 0.7, 0.2))
    s.add_cylinder(0.03, 0.12, [-0.6, -0.05, 0.03], upright=False, color=(0.9, 0.4, 0.6))
    s.add_sphere(0.07, [0.25, 0.5, 0.07], color=(0.2, 0.6, 0.3))
    s.add_sphere(0.04, [-0.15, 0.55, 0.04], color=(0.6, 0.3, 0.1))
    return s


def orbit_frames(scene: PrimitiveScene, n: int, size: int, radius: float = 1.6, height: float = 1.1):
    """``n`` frames from a camera orbiting the origin (one full turn), with object states."""
    out = []
    for i in range(n):
        a = 2 * np.pi * i / n
        eye = [radius * np.cos(a), radius * np.sin(a), height + 0.15 * np.sin(3 * a)]
        out.append((scene.render(eye, [0.0, 0.0, 0.05], size, size), scene.objects()))
    return out


class SingleVolume:
    """Baseline: one global Open3D TSDF volume fed with the whole frame.

    Args:
        config: voxel size (``object_voxel_size``), truncation, depth range.
        alloc: ``"open3d"``, the standard pipeline (``compute_unique_block_coordinates`` on the depth
            image: it subsamples pixels, so it touches ~half the blocks of the truncation band), or
            ``"full"``: every pixel's band (:func:`~imap.mapping.store.blocks_near_surface`, what the
            mapper does).
        block_resolution: default: the mapper's (``config.block_resolution``), the fastest for both.
    """

    def __init__(self, config: MappingConfig, alloc: str = "open3d", block_resolution: int | None = None,
                 block_count: int = 16384) -> None:
        import open3d as o3d
        import open3d.core as o3c

        self._o3d, self._o3c = o3d, o3c
        self.config, self.alloc = config, alloc
        self.res = config.block_resolution if block_resolution is None else block_resolution
        self.grid = o3d.t.geometry.VoxelBlockGrid(
            ("tsdf", "weight", "color"), (o3c.float32, o3c.float32, o3c.float32), ((1), (1), (3)),
            config.object_voxel_size, self.res, block_count, o3c.Device(config.device),
        )

    def integrate(self, frame: Frame) -> None:
        o3d, o3c, c = self._o3d, self._o3c, self.config
        valid = (frame.depth_m > c.depth_min_m) & (frame.depth_m < c.depth_max_m)
        depth = np.where(valid, frame.depth_m, 0)
        d = o3d.t.geometry.Image(o3c.Tensor.from_numpy(np.ascontiguousarray(depth[..., None], np.float32)))
        col = o3d.t.geometry.Image(o3c.Tensor.from_numpy(frame.rgb.astype(np.float32) / 255.0))
        K = o3c.Tensor(frame.K)
        E = o3c.Tensor(np.linalg.inv(frame.T_world_cam))
        if self.alloc == "open3d":
            keys = self.grid.compute_unique_block_coordinates(d, K, E, 1.0, c.depth_max_m, c.truncation_voxels)
        else:
            from imap.mapping.store import blocks_near_surface

            v, u = np.nonzero(valid)
            z = frame.depth_m[v, u]
            Kn = frame.K
            pc = np.stack([(u + 0.5 - Kn[0, 2]) / Kn[0, 0] * z, (v + 0.5 - Kn[1, 2]) / Kn[1, 1] * z, z])
            T = frame.T_world_cam
            pw = (T[:3, :3] @ pc + T[:3, 3:]).astype(np.float32)
            vs = c.object_voxel_size
            keys = o3c.Tensor.from_numpy(blocks_near_surface(pw, T[:3, 3], c.truncation_voxels * vs, self.res * vs))
        self.grid.integrate(keys, d, col, K, E, 1.0, c.depth_max_m, c.truncation_voxels)


def time_mapper(frames, config: MappingConfig, warmup: int = 10) -> tuple[float, PanopticMapper, dict]:
    """Steady-state mean wall ms per frame of ``PanopticMapper.integrate``.

    The mapper first integrates ``warmup`` frames (untimed: submap creation, first allocations),
    then the whole sequence is timed.
    """
    mapper = PanopticMapper(config)
    for f, o in frames[:warmup]:
        mapper.integrate(f, o)
    start = dict(mapper.stage_ms_total)
    times = []
    for f, o in frames:
        t = time.perf_counter()
        mapper.integrate(f, o)
        times.append(time.perf_counter() - t)
    stages = {k: (v - start.get(k, 0.0)) / len(frames) for k, v in mapper.stage_ms_total.items()}
    return float(np.mean(times) * 1e3), mapper, stages


def time_single(frames, config: MappingConfig, alloc: str = "open3d", block_resolution: int | None = None,
                warmup: int = 10) -> float:
    """Steady-state mean wall ms per frame of :class:`SingleVolume` (same protocol as :func:`time_mapper`)."""
    vol = SingleVolume(config, alloc, block_resolution)
    for f, _ in frames[:warmup]:
        vol.integrate(f)
    times = []
    for f, _ in frames:
        t = time.perf_counter()
        vol.integrate(f)
        times.append(time.perf_counter() - t)
    return float(np.mean(times) * 1e3)


def _anonymous(frames):
    """Each frame's object ids renumbered 1..n at random (a segmentation's labels: new in every
    frame), for :class:`~imap.mapping.segmented.SegmentingMapper`."""
    rng = np.random.default_rng(0)
    out = []
    for f, objects in frames:
        ids = np.array(sorted(i for i, o in objects.items() if o.kind == "object"))
        lut = np.zeros(max(int(f.instance.max()), int(ids.max(initial=0))) + 1, np.int32)
        lut[ids] = rng.permutation(len(ids)) + 1
        out.append(lut[f.instance])
    return out


def time_segmented(frames, config: MappingConfig, warmup: int = 10) -> tuple[float, float]:
    """Steady-state ms per frame of :class:`~imap.mapping.segmented.SegmentingMapper` (world frame)
    on anonymous labels of the same frames, as :func:`time_mapper`; and of its tracker alone."""
    from imap.mapping.segmented import SegmentingMapper

    segs = _anonymous(frames)
    mapper = SegmentingMapper(config, first_id=1024)
    for (f, o), seg in list(zip(frames, segs))[:warmup]:
        mapper.integrate(f, o, seg)
    times, tracking = [], []
    tracker = mapper.segment_tracker
    track = tracker.track

    def timed_track(*a, **k):
        t = time.perf_counter()
        out = track(*a, **k)
        tracking.append(time.perf_counter() - t)
        return out

    tracker.track = timed_track
    for (f, o), seg in zip(frames, segs):
        t = time.perf_counter()
        mapper.integrate(f, o, seg)
        times.append(time.perf_counter() - t)
    return float(np.mean(times) * 1e3), float(np.mean(tracking) * 1e3)


def time_segmenter(frames, repeats: int = 3) -> float | None:
    """ms per frame of the shipped segmentation network and instance split on one 80x80 frame at a
    time (``None`` without the model file)."""
    import torch

    from imap.models.segmentation import SHIPPED_MODEL, Segmenter, load_segmentation_model

    if not SHIPPED_MODEL.is_file():
        print(f"  (no segmentation model at {SHIPPED_MODEL}: the segmenter is not timed)")
        return None
    net, thr, _ = load_segmentation_model(SHIPPED_MODEL)
    seg = Segmenter(net, thr)
    best = float("inf")
    for _ in range(repeats):
        t = time.perf_counter()
        for f, _ in frames:
            seg(torch.from_numpy(f.rgb.transpose(2, 0, 1)[None].copy()), torch.from_numpy(f.depth_m[None, None].copy()))
        best = min(best, (time.perf_counter() - t) / len(frames))
    return best * 1e3


def _segmented_figures(segmented: list, world_ms: float, frames) -> dict:
    """Print and return the segmenting mapper's figures (best of its passes) against the world-frame
    mapper's ``world_ms``, and the segmentation network's."""
    seg_ms, track_ms = min(segmented)
    print(f"{'mapper segmented':<24}{80:>5}{seg_ms:10.2f}   (world frame, anonymous labels; tracker {track_ms:.2f} ms)")
    out = {"segmented_ms_per_frame_80": round(seg_ms, 3), "segmented_over_world_frame": round(seg_ms / world_ms, 3),
           "tracker_ms": round(track_ms, 3)}
    segmenter_ms = time_segmenter(frames)
    if segmenter_ms is not None:
        print(f"{'segmentation network':<24}{80:>5}{segmenter_ms:10.2f}   (U-Net + instance split, one frame)")
        out["segmenter_ms"] = round(segmenter_ms, 3)
    return out


def main(argv: list[str] | None = None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--frames", type=int, default=60, help="frames per orbit")
    p.add_argument("--repeats", type=int, default=3, help="timed passes (interleaved); the best is reported")
    args = p.parse_args(argv)

    scene = build_bench_scene()
    frames = {size: orbit_frames(scene, args.frames, size) for size in (80, 160)}
    config = MappingConfig()
    variants = {
        "default": config,
        "no colour": MappingConfig(integrate_color=False),
        "no free space": MappingConfig(free_space_voxel_size=0.0),
        "world frame": MappingConfig(frame="world"),
        "block res 8": MappingConfig(block_resolution=8, background_block_resolution=8),
        "symmetric trunc": MappingConfig(behind_truncation_voxels=3.0),
        "no bg bookkeeping": MappingConfig(background_bookkeeping=False),
    }
    jobs = [(size, name) for size in (80, 160) for name in variants if size == 80 or name == "default"]
    runs: dict = {job: [] for job in jobs}
    baselines = {"open3d": ("open3d", None), "open3d_res8": ("open3d", 8), "full": ("full", None)}
    singles: dict = {(size, b): [] for size in (80, 160) for b in baselines}
    segmented: list = []
    for _ in range(args.repeats):  # interleaved, best of repeats: robust to other load on the machine
        for size, name in jobs:
            runs[(size, name)].append(time_mapper(frames[size], variants[name]))
        segmented.append(time_segmented(frames[80], variants["world frame"]))
        for size, b in singles:
            singles[(size, b)].append(time_single(frames[size], config, *baselines[b]))
    rows = []
    best: dict = {}
    for size in (80, 160):
        for name in variants:
            if (size, name) not in runs:
                continue
            ms, mapper, stages = min(runs[(size, name)], key=lambda r: r[0])
            rows.append((f"mapper {name}", size, ms, stages, mapper))
            if name == "default":
                best[size] = (ms, mapper)
        res = config.block_resolution
        for b, label in (("open3d", f"single open3d res {res}"), ("open3d_res8", "single open3d res 8"),
                         ("full", f"single full-alloc res {res}")):
            best[f"single_{b}_{size}"] = min(singles[(size, b)])
            rows.append((label, size, best[f"single_{b}_{size}"], None, None))

    cols = ("tracking", "integration", "management")
    sub = ("prepare", "blocks", "open3d", "bookkeeping", "free_space")
    print(f"{'variant':<24}{'px':>5}{'ms/frame':>10}" + "".join(f"{c[:8]:>9}" for c in cols)
          + "   integration = " + " + ".join(sub))
    for name, size, ms, stages, _ in rows:
        if stages:
            st = "".join(f"{stages[k]:9.2f}" for k in cols)
            st += "   " + " + ".join(f"{stages.get('integration.' + k, 0.0):.2f}" for k in sub)
        else:
            st = ""
        print(f"{name:<24}{size:>5}{ms:10.2f}{st}")
    segmented_out = _segmented_figures(segmented, min(r[0] for r in runs[(80, "world frame")]), frames[80])
    print(f"ids per frame (80x80): {np.mean([len(np.unique(f.instance)) - 1 for f, _ in frames[80]]):.1f}")
    mapper = best[80][1]
    obj = [s for s in mapper.submaps if s.kind != "background"]
    per_obj = int(np.mean([s.memory_bytes for s in obj]))
    print(f"submaps: {len(mapper.submaps)} ({len(obj)} objects), bytes per object submap {per_obj}, "
          f"all grids {mapper.memory_bytes}, blocks per object {np.mean([s.num_blocks for s in obj]):.0f}, "
          f"observed voxels {sum(s.observed_voxels for s in obj)}, free voxels {mapper.free_voxels}")
    out = {
        "bench": "mapping",
        "ms_per_frame_80": round(best[80][0], 3),
        "ms_per_frame_160": round(best[160][0], 3),
        "single_volume_ms_80": round(best["single_open3d_80"], 3),
        "ratio": round(best[80][0] / best["single_open3d_80"], 3),
        "submap_bytes": per_obj,
        "single_volume_ms_160": round(best["single_open3d_160"], 3),
        "single_volume_res8_ms_80": round(best["single_open3d_res8_80"], 3),
        "single_volume_full_alloc_ms_80": round(best["single_full_80"], 3),
        "ratio_vs_full_alloc": round(best[80][0] / best["single_full_80"], 3),
        "total_map_bytes": int(mapper.memory_bytes),
        **segmented_out,
    }
    print(json.dumps(out))
    return out


if __name__ == "__main__":
    main()
