"""The panoptic mapper: id tracking -> TSDF integration -> map management, each stage timed.

The result dict's keys are module constants (``OBJECTS``, ``OBSERVED_VOXELS``, ...) so that wrappers
(e.g. a TorchRL transform computing a ``voxel_gain`` reward from ``NEW_VOXELS``) name them once.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import open3d as o3d

from imap.mapping.config import MappingConfig
from imap.mapping.frame import Frame, ObjectState
from imap.mapping.integrator import TsdfIntegrator
from imap.mapping.manager import MapManager
from imap.mapping.submap import Submap, SubmapCollection
from imap.mapping.tracker import IdTracker

# Keys of the per-step result dict (see PanopticMapper.integrate).
OBJECTS = "objects"
OBSERVED_VOXELS = "observed_voxels"
NEW_VOXELS = "new_voxels"
BACKGROUND_OBSERVED_VOXELS = "background_observed_voxels"
BACKGROUND_NEW_VOXELS = "background_new_voxels"
FREE_VOXELS = "free_voxels"
NEW_FREE_VOXELS = "new_free_voxels"
NUM_SUBMAPS = "num_submaps"
FRAME_INDEX = "frame_index"
TIMINGS_MS = "timings_ms"
STAGES = ("tracking", "integration", "management")


class PanopticMapper:
    """Per-object TSDF mapping from frames with ground-truth instance ids.

    One submap per instance id (objects and parts at ``object_voxel_size``, background at
    ``background_voxel_size``) plus a coarse free-space grid, all in one
    :class:`~imap.mapping.submap.SubmapCollection`. :meth:`integrate` runs the stages
    :class:`~imap.mapping.tracker.IdTracker`, :class:`~imap.mapping.integrator.TsdfIntegrator` and
    :class:`~imap.mapping.manager.MapManager` in order and times each.

    Args:
        config: mapper settings (defaults: ``MappingConfig()``).

    Examples:
        >>> import numpy as np
        >>> from imap.mapping import PanopticMapper, MappingConfig, Frame, ObjectState
        >>> K = np.array([[40.0, 0, 40], [0, 40.0, 40], [0, 0, 1]])
        >>> inst = np.zeros((80, 80), np.int32); inst[30:50, 30:50] = 5
        >>> frame = Frame(np.zeros((80, 80, 3), np.uint8), np.ones((80, 80), np.float32), inst, K, np.eye(4))
        >>> mapper = PanopticMapper(MappingConfig(free_space_voxel_size=0))
        >>> out = mapper.integrate(frame, {5: ObjectState(np.eye(4), "object")})
        >>> out["objects"][5]["state"], out["new_voxels"] == mapper.observed_voxels(5) > 0
        ('kNew', True)
    """

    def __init__(self, config: MappingConfig | None = None) -> None:
        self.config = config if config is not None else MappingConfig()
        self.submaps = SubmapCollection()
        self.tracker = IdTracker(self.config)
        self.integrator = TsdfIntegrator(self.config)
        self.manager = MapManager(self.config)
        self.frame_index = 0
        self.stage_ms_total: dict[str, float] = {s: 0.0 for s in STAGES}

    def reset(self) -> None:
        """Drop all submaps, the free-space grid, counters and timings.

        The block stores keep their allocated memory (emptied), so the next episode's first frames
        skip the allocation (~8 ms instead of ~35 ms for the first frame).
        """
        self.submaps.clear()
        self.manager.reset()
        self.frame_index = 0
        self.stage_ms_total = {s: 0.0 for s in STAGES}

    def integrate(self, frame: Frame, objects: dict[int, ObjectState]) -> dict:
        """Integrate one frame.

        Args:
            frame: the camera frame.
            objects: id -> state (pose, kind) of every known instance at this step.

        Returns:
            ``{"objects": {id: {"kind", "state", "pixels", "integrated", "active",
            "observed_voxels", "new_voxels"}}`` for every submap, plus the totals
            ``"observed_voxels"``/``"new_voxels"`` (objects and parts),
            ``"background_observed_voxels"``/``"background_new_voxels"``,
            ``"free_voxels"``/``"new_free_voxels"``, ``"num_submaps"``, ``"frame_index"`` and
            ``"timings_ms"`` (``tracking``, ``integration``, ``management``, ``total``).
        """
        t0 = time.perf_counter()
        data = self.tracker.process(frame, objects, self.submaps, self.frame_index)
        t1 = time.perf_counter()
        new = self.integrator.process(data, self.submaps)
        t2 = time.perf_counter()
        self.manager.process(data, self.submaps)
        t3 = time.perf_counter()

        per_object = {}
        obs = new_obs = bg = new_bg = 0
        for sm in self.submaps:
            n_new = new.get(sm.id, 0)
            per_object[sm.id] = {
                "kind": sm.kind,
                "state": sm.change_state.value,
                "pixels": data.pixel_count(sm.id),
                "integrated": sm.id in new,
                "active": sm.is_active,
                OBSERVED_VOXELS: sm.observed_voxels,
                NEW_VOXELS: n_new,
            }
            if sm.kind == "background":
                bg += sm.observed_voxels
                new_bg += n_new
            else:
                obs += sm.observed_voxels
                new_obs += n_new
        fs = self.submaps.free_space
        timings = {"tracking": (t1 - t0) * 1e3, "integration": (t2 - t1) * 1e3, "management": (t3 - t2) * 1e3}
        for k, v in timings.items():
            self.stage_ms_total[k] += v
        for k, v in self.integrator.last_ms.items():
            key = f"integration.{k}"
            self.stage_ms_total[key] = self.stage_ms_total.get(key, 0.0) + v
        timings["total"] = (t3 - t0) * 1e3
        result = {
            OBJECTS: per_object,
            OBSERVED_VOXELS: obs,
            NEW_VOXELS: new_obs,
            BACKGROUND_OBSERVED_VOXELS: bg,
            BACKGROUND_NEW_VOXELS: new_bg,
            FREE_VOXELS: fs.observed_voxels if fs is not None else 0,
            NEW_FREE_VOXELS: data.new_free_voxels,
            NUM_SUBMAPS: len(self.submaps),
            FRAME_INDEX: self.frame_index,
            TIMINGS_MS: timings,
        }
        self.frame_index += 1
        return result

    # ------------------------------------------------------------------ queries
    def submap(self, id: int) -> Submap:
        """The submap of instance ``id`` (``KeyError`` if never seen)."""
        return self.submaps[id]

    def observed_voxels(self, id: int) -> int:
        """Observed voxels of ``id`` (0 if never seen); definition in :mod:`imap.mapping.submap`."""
        sm = self.submaps.get(id)
        return 0 if sm is None else sm.observed_voxels

    @property
    def free_voxels(self) -> int:
        """Voxels of the coarse free-space grid observed as free (0 when disabled)."""
        fs = self.submaps.free_space
        return 0 if fs is None else fs.observed_voxels

    @property
    def memory_bytes(self) -> int:
        """Bytes preallocated by all grids."""
        return self.submaps.memory_bytes

    def mean_stage_ms(self) -> dict[str, float]:
        """Mean milliseconds per frame of each stage (and ``integration.*`` sub-stage) since the last reset."""
        n = max(self.frame_index, 1)
        return {k: v / n for k, v in self.stage_ms_total.items()}

    def points_world(self, id: int) -> np.ndarray:
        """(N, 3) observed voxel positions of ``id`` in the world frame (current submap pose)."""
        sm = self.submaps[id]
        p = sm.observed_points().astype(np.float64)
        return p @ sm.T_world_submap[:3, :3].T + sm.T_world_submap[:3, 3]

    # ------------------------------------------------------------------ meshes
    def extract_meshes(self, color: str = "fused", in_world: bool = True,
                       kinds: tuple[str, ...] = ("object", "part", "background"), ids=None,
                       ) -> dict[int, o3d.geometry.TriangleMesh]:
        """Marching-cubes mesh per submap (empty submaps skipped).

        Args:
            color: ``"fused"`` (fused RGB) or ``"palette"`` (one colour per id).
            in_world: vertices in the world frame (else each submap's own frame).
            kinds: which submap kinds to mesh.
            ids: only these ids (default: all).
        """
        out = {}
        thr = self.config.mesh_weight_threshold
        wanted = None if ids is None else {int(i) for i in ids}
        for sm in self.submaps:  # one marching-cubes pass per block store and version, split per submap
            if sm.kind not in kinds or sm.num_blocks == 0 or (wanted is not None and sm.id not in wanted):
                continue
            mesh = sm.extract_mesh(thr, color=color, in_world=in_world)
            if len(mesh.triangles):
                out[sm.id] = mesh
        return out

    def export_ply(self, directory: str | Path, color: str = "fused", in_world: bool = True,
                   kinds: tuple[str, ...] = ("object", "part", "background")) -> list[Path]:
        """Write one ``<kind>_<id>.ply`` mesh per non-empty submap into ``directory``; return the paths."""
        directory = Path(directory)
        directory.mkdir(parents=True, exist_ok=True)
        paths = []
        for id, mesh in self.extract_meshes(color=color, in_world=in_world, kinds=kinds).items():
            path = directory / f"{self.submaps[id].kind}_{id:05d}.ply"
            if not o3d.io.write_triangle_mesh(str(path), mesh):
                raise OSError(f"could not write {path}")
            paths.append(path)
        return paths
