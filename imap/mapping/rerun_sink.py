"""Rerun output sink: one ``.rrd`` recording per episode of camera frames, trajectory, per-object
submap meshes and mapping metrics (rerun-sdk 0.41, one private :class:`rerun.RecordingStream` per
episode: no global Rerun state is touched).

Entities (timeline ``step``, a sequence; the world frame is z up, metres):

==================================  =================================================================
``world``                           static ``ViewCoordinates`` (right-handed, z up) and the
                                    ``AnnotationContext`` (id -> name, colour) used by the instance image
``world/camera``                    ``Transform3D`` (camera -> world) every step; ``Pinhole`` (RDF =
                                    OpenCV) whenever ``K`` or the resolution changes
``world/camera/rgb``                ``EncodedImage`` (JPEG) or ``Image``, every ``image_every`` steps
``world/camera/depth``              ``DepthImage``, every ``image_every`` steps: uint16 millimetres
                                    (``meter=1000``, default, 2.6x smaller files) or float32 metres
                                    (``meter=1``, ``depth_format="float32"``)
``world/camera/instance``           ``SegmentationImage`` (object ids), every ``image_every`` steps
``world/trajectory``                ``LineStrips3D``: the agent's positions so far (one strip), every
                                    ``trajectory_every`` steps and at the end of the episode
``world/objects/<id>``              ``Transform3D`` (object -> world) whenever the pose changes, and a
                                    ``Mesh3D`` of the submap (in the object's frame, so a carried
                                    object's mesh moves with it), at most every ``mesh_every`` steps
``world/ground_truth/<id>``         optional ground-truth meshes (:meth:`RerunSink.log_ground_truth`)
``world/held_object``               ``Points3D`` at the carried object (label ``"<id> <name>"``);
                                    cleared when nothing is held
``metrics/observed_voxels/<id>``    ``Scalars``: observed voxels of each submap, every ``scalar_every`` steps
``metrics/held_object``             ``Scalars``: id of the carried object (0 = none), every ``scalar_every`` steps
``events``                          ``TextLog``: take / put-down events
==================================  =================================================================

The file also holds a default blueprint (3D map | camera images | metrics plots).

Read a recording back with :class:`rerun.chunk.RrdReader` (``rerun.dataframe`` is gone in 0.41)::

    from rerun.chunk import RrdReader
    for chunk in RrdReader(path).stream():
        print(chunk.entity_path, chunk.num_rows, chunk.to_record_batch().schema.names)

or with ``imap-replay --check <file.rrd>`` / ``rerun rrd stats <file.rrd>``.

Examples:
    >>> sink = RerunSink("runs/demo/maps", image_every=2, mesh_every=10)     # doctest: +SKIP
    >>> sink.begin_episode(0)                                               # doctest: +SKIP
    >>> sink.log_step(0, rgb, depth_m, instance, K, T_world_cam)            # doctest: +SKIP
    >>> sink.log_meshes(0, {3: (V, F, None)}, {3: T_world_obj3})            # doctest: +SKIP
    >>> sink.end_episode()                                                  # doctest: +SKIP
    PosixPath('runs/demo/maps/0000.rrd')
"""

from __future__ import annotations

import colorsys
import re
import uuid
import zlib
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

TIMELINE = "step"

ENTITY_WORLD = "world"
ENTITY_CAMERA = "world/camera"
ENTITY_RGB = "world/camera/rgb"
ENTITY_DEPTH = "world/camera/depth"
ENTITY_INSTANCE = "world/camera/instance"
ENTITY_TRAJECTORY = "world/trajectory"
ENTITY_OBJECTS = "world/objects"  # children: world/objects/<id>
ENTITY_GROUND_TRUTH = "world/ground_truth"  # children: world/ground_truth/<id>
ENTITY_HELD = "world/held_object"
ENTITY_OBSERVED_VOXELS = "metrics/observed_voxels"  # children: metrics/observed_voxels/<id>
ENTITY_HELD_ID = "metrics/held_object"
ENTITY_EVENTS = "events"

#: every entity path the sink may write (``<id>`` stands for an object id)
ENTITIES = (
    ENTITY_WORLD, ENTITY_CAMERA, ENTITY_RGB, ENTITY_DEPTH, ENTITY_INSTANCE, ENTITY_TRAJECTORY,
    ENTITY_OBJECTS + "/<id>", ENTITY_GROUND_TRUTH + "/<id>", ENTITY_HELD, ENTITY_OBSERVED_VOXELS + "/<id>",
    ENTITY_HELD_ID, ENTITY_EVENTS,
)


def object_entity(obj_id: int) -> str:
    """Entity path of object ``obj_id``'s submap: ``world/objects/<id>``."""
    return f"{ENTITY_OBJECTS}/{int(obj_id)}"


def id_color(obj_id: int) -> tuple[int, int, int]:
    """A stable, well-separated RGB colour (uint8) for an object id (golden-ratio hues); 0 is black."""
    i = int(obj_id)
    if i == 0:
        return (0, 0, 0)
    h = (i * 0.618033988749895) % 1.0
    s = 0.55 + 0.35 * ((i * 7) % 3) / 2.0
    v = 0.95 - 0.25 * ((i * 5) % 2)
    r, g, b = colorsys.hsv_to_rgb(h, s, v)
    return (int(r * 255), int(g * 255), int(b * 255))


def _np(x: Any) -> np.ndarray:
    """numpy view of an array-like (torch tensors included, detached to CPU)."""
    if hasattr(x, "detach"):
        x = x.detach().cpu().numpy()
    return np.asarray(x)


def _hwc(rgb: Any) -> np.ndarray:
    a = _np(rgb)
    if a.ndim == 3 and a.shape[0] in (3, 4) and a.shape[-1] not in (3, 4):  # channels-first from the env
        a = a.transpose(1, 2, 0)
    if a.ndim != 3 or a.shape[-1] not in (3, 4):
        raise ValueError(f"rgb must be (H, W, 3) (or channels-first (3, H, W)), got shape {a.shape}")
    if a.dtype != np.uint8:
        raise ValueError(f"rgb must be uint8, got {a.dtype}")
    return np.ascontiguousarray(a[..., :3])


def _hw(img: Any, name: str) -> np.ndarray:
    a = _np(img)
    if a.ndim == 3 and 1 in (a.shape[0], a.shape[-1]):
        a = a.reshape(a.shape[:2] if a.shape[-1] == 1 else a.shape[1:])
    if a.ndim != 2:
        raise ValueError(f"{name} must be (H, W) (or (1, H, W)), got shape {a.shape}")
    return a


def _poses(T_world_obj: Any) -> dict[int, np.ndarray]:
    """``{id: (4,4)}`` from a dict or from the env's ``(max_ids, 4, 4)`` array (row = id; id 0 skipped)."""
    if T_world_obj is None:
        return {}
    if isinstance(T_world_obj, Mapping):
        return {int(k): _np(v).reshape(4, 4) for k, v in T_world_obj.items()}
    a = _np(T_world_obj)
    if a.ndim != 3 or a.shape[1:] != (4, 4):
        raise ValueError(f"T_world_obj must be a dict id -> (4, 4) or an array (max_ids, 4, 4), got shape {a.shape}")
    return {i: a[i] for i in range(1, a.shape[0])}


def _episode_filename(episode_id: str | int) -> str:
    name = f"{episode_id:04d}" if isinstance(episode_id, (int, np.integer)) else str(episode_id)
    name = re.sub(r"[^A-Za-z0-9._-]+", "_", name).strip("._") or "episode"
    return name + ".rrd"


def default_blueprint() -> rrb.Blueprint:
    """3D map on the left; rgb / depth / instance in the middle; metrics plots on the right."""
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Spatial3DView(name="map", origin=ENTITY_WORLD),
            rrb.Vertical(
                rrb.Spatial2DView(name="rgb", origin=ENTITY_CAMERA, contents=["$origin/rgb"]),
                rrb.Spatial2DView(name="depth", origin=ENTITY_CAMERA, contents=["$origin/depth"]),
                rrb.Spatial2DView(name="instance", origin=ENTITY_CAMERA, contents=["$origin/instance"]),
            ),
            rrb.Vertical(
                rrb.TimeSeriesView(name="observed voxels", origin=ENTITY_OBSERVED_VOXELS),
                rrb.TimeSeriesView(name="held object", origin=ENTITY_HELD_ID),
                rrb.TextLogView(name="events", origin=ENTITY_EVENTS),
            ),
            column_shares=[3, 1, 1.5],
        ),
        collapse_panels=True,
    )


class RerunSink:
    """Writes mapping episodes to Rerun ``.rrd`` files (see the module docstring for the entities).

    Args:
        path: a directory: episode ``e`` goes to ``<path>/<e>.rrd`` (ints are zero-padded to 4 digits,
            e.g. ``runs/<run>/maps/0003.rrd``). A path ending in ``.rrd`` is used as the file of every
            episode that :meth:`begin_episode` is not given a ``path`` for (one-episode recordings).
        recording_name: the Rerun application id.
        image_every: log rgb / depth / instance every this many steps (0 = never). The camera pose is
            logged every step regardless (it is tiny).
        mesh_every: log submap meshes at most every this many steps (:meth:`log_meshes` calls in between
            only update poses); 0 = never log meshes.
        jpeg_quality: JPEG quality of the rgb image (1..100); ``None`` logs raw RGB (~6x larger).
        log_depth / log_instance: log the depth / instance images (with the rgb ones).
        trajectory_every: re-log the trajectory strip every this many steps (and at the episode end).
        scalar_every: log the metric scalars every this many steps.
        mesh_colors: ``"submap"``: one colour per submap (the instance image's colour, smallest files);
            ``"vertex"``: the meshes' vertex colours where given (else the submap colour).
        image_plane_distance: drawn size of the camera frustum (metres).
        blueprint: store :func:`default_blueprint` in each file.
        depth_format: ``"uint16_mm"`` (millimetres, ``meter=1000``) or ``"float32"`` (metres, ``meter=1``).
        log_time: also stamp rows with the wall-clock ``log_time`` timeline (~5 % larger files).
        skip_unchanged_meshes: don't re-log a submap mesh identical to its last logged one (CRC check).

    Attributes:
        counts: what the current episode logged so far (``"rgb"``, ``"depth"``, ``"instance"``,
            ``"mesh_logs"`` (throttled :meth:`log_meshes` calls that logged), ``"mesh"`` (meshes written),
            ``"mesh_unchanged"``, ``"pose"``, ``"trajectory"``, ``"held"``, ``"observed_voxels"``).
    """

    def __init__(self, path: str | Path, recording_name: str = "imap", image_every: int = 1, mesh_every: int = 10,
                 jpeg_quality: int | None = 75, log_depth: bool = True, log_instance: bool = True,
                 trajectory_every: int = 10, scalar_every: int = 1, mesh_colors: str = "submap",
                 image_plane_distance: float = 0.3, blueprint: bool = True, depth_format: str = "uint16_mm",
                 log_time: bool = False, skip_unchanged_meshes: bool = True):
        for name, v in (("image_every", image_every), ("mesh_every", mesh_every),
                        ("trajectory_every", trajectory_every), ("scalar_every", scalar_every)):
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 0:
                raise ValueError(f"{name} must be an integer >= 0, got {v!r}")
        if jpeg_quality is not None and not 1 <= int(jpeg_quality) <= 100:
            raise ValueError(f"jpeg_quality must be in 1..100 or None (raw RGB), got {jpeg_quality!r}")
        if depth_format not in ("float32", "uint16_mm"):
            raise ValueError(f"depth_format must be 'float32' or 'uint16_mm', got {depth_format!r}")
        if mesh_colors not in ("submap", "vertex"):
            raise ValueError(f"mesh_colors must be 'submap' or 'vertex', got {mesh_colors!r}")
        self.path = Path(path)
        self.recording_name = str(recording_name)
        self.image_every, self.mesh_every = int(image_every), int(mesh_every)
        self.trajectory_every, self.scalar_every = int(trajectory_every), int(scalar_every)
        self.jpeg_quality = None if jpeg_quality is None else int(jpeg_quality)
        self.log_depth, self.log_instance = bool(log_depth), bool(log_instance)
        self.mesh_colors = mesh_colors
        self.image_plane_distance = float(image_plane_distance)
        self.blueprint = bool(blueprint)
        self.depth_format = depth_format
        self.log_time = bool(log_time)
        self.skip_unchanged_meshes = bool(skip_unchanged_meshes)
        self._rec: rr.RecordingStream | None = None
        self._file: Path | None = None
        self._n_episodes = 0
        self.episode_id: str | int | None = None
        self._reset_state()

    # ------------------------------------------------------------------ episodes
    def _reset_state(self) -> None:
        self._last: dict[str, int] = {}  # throttle key -> last logged step
        self._pinhole: tuple | None = None
        self._traj: list[np.ndarray] = []
        self._traj_logged_len = 0
        self._names: dict[int, str] = {}
        self._annotated: set[int] = set()
        self._obj_pose: dict[tuple[str, int], np.ndarray] = {}  # last logged pose per (root, id)
        self._mesh_sig: dict[str, tuple] = {}  # entity -> signature of the last logged mesh
        self._held = 0
        self._step: int | None = None
        self.counts: dict[str, int] = {}  # what was logged this episode: "rgb", "mesh", "trajectory", ...

    @property
    def active(self) -> bool:
        """Whether an episode is being recorded."""
        return self._rec is not None

    @property
    def file(self) -> Path | None:
        """The ``.rrd`` file of the current (or last) episode."""
        return self._file

    def begin_episode(self, episode_id: str | int, path: str | Path | None = None) -> Path:
        """Start a new recording (ending the current one, if any); returns its file path.

        ``path`` overrides the file; by default it is ``<dir>/<episode_id>.rrd`` (see the class doc).
        """
        if self._rec is not None:
            self.end_episode()
        if path is not None:
            file = Path(path)
        elif self.path.suffix == ".rrd":
            file = self.path
        else:
            file = self.path / _episode_filename(episode_id)
        file.parent.mkdir(parents=True, exist_ok=True)
        self._reset_state()
        rec = rr.RecordingStream(self.recording_name, recording_id=str(uuid.uuid4()), make_default=False,
                                 make_thread_default=False)
        rec.set_log_time_enabled(self.log_time)
        rec.save(file, default_blueprint=default_blueprint() if self.blueprint else None)
        rec.send_recording_name(f"{self.recording_name} episode {episode_id}")
        rec.log(ENTITY_WORLD, rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        self._rec, self._file = rec, file
        self._n_episodes += 1
        self.episode_id = episode_id
        return file

    def end_episode(self) -> Path | None:
        """Write the final trajectory, flush and close the file; returns its path (None if no episode)."""
        if self._rec is None:
            return None
        rec = self._rec
        if self._step is not None and len(self._traj) > self._traj_logged_len:
            rec.set_time(TIMELINE, sequence=self._step)
            self._log_trajectory()
        rec.flush()
        rec.disconnect()
        self._rec = None
        del rec
        return self._file

    def close(self) -> Path | None:
        """End the current episode, if any (returns its path)."""
        return self.end_episode()

    def __enter__(self) -> RerunSink:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __del__(self) -> None:
        try:
            self.close()
        except Exception:  # interpreter shutdown
            pass

    # ------------------------------------------------------------------ helpers
    def _due(self, key: str, step: int, every: int) -> bool:
        """Throttle: True (and remember ``step``) if ``key`` was never logged or ``every`` steps ago."""
        if every <= 0:
            return False
        last = self._last.get(key)
        if last is None or step - last >= every or step < last:
            self._last[key] = step
            return True
        return False

    def _count(self, key: str, n: int = 1) -> None:
        self.counts[key] = self.counts.get(key, 0) + n

    def _ensure(self, step: int) -> rr.RecordingStream:
        if self._rec is None:
            self.begin_episode(self._n_episodes)
        self._step = int(step)
        self._rec.set_time(TIMELINE, sequence=int(step))
        return self._rec

    def _name(self, obj_id: int) -> str:
        return self._names.get(int(obj_id), "")

    def _update_names(self, names: Mapping[int, str] | None) -> None:
        if names:
            for k, v in names.items():
                if self._names.get(int(k)) != str(v):
                    self._names[int(k)] = str(v)
                    self._annotated.discard(int(k))  # re-log the annotation with the new label

    def _annotate(self, ids) -> None:
        """(Re-)log the static AnnotationContext when ids (or names) appear that it lacks."""
        new = {int(i) for i in ids if int(i) != 0} - self._annotated
        if not new:
            return
        self._annotated |= new
        classes = [(0, "none", (0, 0, 0))]
        classes += [(i, f"{i} {self._name(i)}".strip(), id_color(i)) for i in sorted(self._annotated)]
        self._rec.log(ENTITY_WORLD, rr.AnnotationContext(classes), static=True)

    def _log_trajectory(self) -> None:
        pts = np.asarray(self._traj, dtype=np.float32)
        self._rec.log(ENTITY_TRAJECTORY, rr.LineStrips3D([pts], colors=[(255, 200, 0)], radii=[0.01]))
        self._traj_logged_len = len(self._traj)
        self._count("trajectory")

    def _log_pose(self, obj_id: int, T: np.ndarray, root: str = ENTITY_OBJECTS, force: bool = False) -> None:
        T = np.asarray(T, dtype=np.float64).reshape(4, 4)
        key = (root, int(obj_id))
        last = self._obj_pose.get(key)
        if not force and last is not None and np.allclose(last, T, atol=1e-5):
            return
        self._obj_pose[key] = T.copy()
        self._rec.log(f"{root}/{int(obj_id)}",
                      rr.Transform3D(translation=T[:3, 3].astype(np.float32), mat3x3=T[:3, :3].astype(np.float32)))
        self._count("pose")

    # ------------------------------------------------------------------ per step
    def log_step(self, step: int, rgb: Any, depth_m: Any, instance: Any, K: Any, T_world_cam: Any,
                 held_object: int = 0, observed_voxels: Mapping[int, int] | None = None,
                 object_names: Mapping[int, str] | None = None, T_world_obj: Any = None) -> None:
        """Log one step (starts episode ``0, 1, ...`` automatically if :meth:`begin_episode` wasn't called).

        Args:
            step: the step index (the ``step`` timeline).
            rgb: (H, W, 3) uint8 (channels-first (3, H, W) and torch tensors are accepted too).
            depth_m: (H, W) float32 metres, 0 = no depth.
            instance: (H, W) integer object ids, 0 = none.
            K: (3, 3) OpenCV intrinsics.
            T_world_cam: (4, 4) camera -> world, OpenCV camera axes (x right, y down, z forward).
            held_object: id of the carried object, 0 = none.
            observed_voxels: ``{id: voxel count}`` -> ``metrics/observed_voxels/<id>``.
            object_names: ``{id: name}`` for labels (remembered for the rest of the episode).
            T_world_obj: optional object poses (dict id -> (4,4), or the env's (max_ids, 4, 4) array):
                updates the pose of objects that have a logged mesh, and places the held-object marker.
        """
        step = int(step)
        rec = self._ensure(step)
        self._update_names(object_names)
        T = _np(T_world_cam).astype(np.float64).reshape(4, 4)
        pos = T[:3, 3].astype(np.float32)
        rgb_a = _hwc(rgb)
        H, W = rgb_a.shape[:2]

        # camera pose every step, intrinsics when they change
        rec.log(ENTITY_CAMERA, rr.Transform3D(translation=pos, mat3x3=T[:3, :3].astype(np.float32)))
        Kf = _np(K).astype(np.float32).reshape(3, 3)
        pin = (tuple(Kf.ravel().tolist()), W, H)
        if pin != self._pinhole:
            self._pinhole = pin
            rec.log(ENTITY_CAMERA, rr.Pinhole(image_from_camera=Kf, resolution=[W, H], camera_xyz=rr.ViewCoordinates.RDF,
                                              image_plane_distance=self.image_plane_distance))

        # images, throttled
        if self._due("image", step, self.image_every):
            if self.jpeg_quality is None:
                rec.log(ENTITY_RGB, rr.Image(rgb_a))
            else:
                rec.log(ENTITY_RGB, rr.Image(rgb_a).compress(jpeg_quality=self.jpeg_quality))
            self._count("rgb")
            if self.log_depth:
                d = _hw(depth_m, "depth_m").astype(np.float32, copy=False)
                if self.depth_format == "uint16_mm":
                    mm = np.clip(np.rint(d * 1000.0), 0, 65535).astype(np.uint16)
                    rec.log(ENTITY_DEPTH, rr.DepthImage(mm, meter=1000.0))
                else:
                    rec.log(ENTITY_DEPTH, rr.DepthImage(d, meter=1.0))
                self._count("depth")
            if self.log_instance:
                inst = _hw(instance, "instance")
                ids = np.unique(inst)
                self._annotate(ids)
                dtype = np.uint16 if ids.size and ids.max() < 65536 and ids.min() >= 0 else np.uint32
                rec.log(ENTITY_INSTANCE, rr.SegmentationImage(inst.astype(dtype, copy=False)))
                self._count("instance")

        # trajectory: positions every step (skipping standstills), strip throttled
        if not self._traj or float(np.abs(self._traj[-1] - pos).max()) > 1e-3:
            self._traj.append(pos)
        if self._due("trajectory", step, self.trajectory_every):
            self._log_trajectory()

        # object poses from the env (only objects that have a submap entity)
        poses = _poses(T_world_obj)
        for i, Ti in poses.items():
            if (ENTITY_OBJECTS, i) in self._obj_pose:
                self._log_pose(i, Ti)

        # held object
        held = int(held_object)
        if held != self._held:
            what = (f"took {held} {self._name(held)}".rstrip() if held else
                    f"put down {self._held} {self._name(self._held)}".rstrip())
            rec.log(ENTITY_EVENTS, rr.TextLog(what, level="INFO"))
            if held == 0:
                rec.log(ENTITY_HELD, rr.Clear(recursive=False))
        if held:
            if held in poses:
                hp = poses[held][:3, 3]
            elif (ENTITY_OBJECTS, held) in self._obj_pose:
                hp = self._obj_pose[(ENTITY_OBJECTS, held)][:3, 3]
            else:  # unknown: just in front of the camera
                hp = T[:3, 3] + 0.3 * T[:3, 2]
            rec.log(ENTITY_HELD, rr.Points3D([hp], radii=[0.04], colors=[id_color(held)],
                                             labels=[f"{held} {self._name(held)}".strip()], show_labels=True))
            self._count("held")
        self._held = held

        # scalars
        if self._due("scalars", step, self.scalar_every):
            rec.log(ENTITY_HELD_ID, rr.Scalars(float(held)))
            if observed_voxels:
                for i, n in observed_voxels.items():
                    rec.log(f"{ENTITY_OBSERVED_VOXELS}/{int(i)}", rr.Scalars(float(n)))
                self._count("observed_voxels", len(observed_voxels))

    # ------------------------------------------------------------------ meshes
    def _log_mesh(self, entity: str, obj_id: int, mesh: Any, alpha: int = 255) -> bool:
        """Log one mesh; returns False if it was skipped (unchanged since its last log)."""
        V, F, C = (tuple(mesh) + (None,))[:3]
        V = np.ascontiguousarray(_np(V), dtype=np.float32).reshape(-1, 3)
        F = None if F is None else np.ascontiguousarray(_np(F), dtype=np.uint32).reshape(-1, 3)
        use_colors = self.mesh_colors == "vertex" and C is not None and alpha == 255
        C = np.ascontiguousarray(_np(C), dtype=np.uint8) if use_colors else None
        sig = (V.shape, None if F is None else F.shape, zlib.crc32(V), 0 if F is None else zlib.crc32(F),
               0 if C is None else zlib.crc32(C))
        if self.skip_unchanged_meshes and self._mesh_sig.get(entity) == sig:
            return False
        self._mesh_sig[entity] = sig
        if len(V) == 0 or (F is not None and len(F) == 0):
            self._rec.log(entity, rr.Clear(recursive=False))  # empty submap: nothing to draw
            self._obj_pose.pop((entity.rsplit("/", 1)[0], int(obj_id)), None)  # re-log its pose next time
            return True
        kw: dict[str, Any] = {}
        if C is not None:
            kw["vertex_colors"] = C.reshape(len(V), -1)
        else:
            kw["albedo_factor"] = (*id_color(obj_id), alpha) if alpha == 255 else (200, 200, 200, alpha)
        self._rec.log(entity, rr.Mesh3D(vertex_positions=V, triangle_indices=F, **kw))
        return True

    def log_meshes(self, step: int, meshes: Mapping[int, Any], T_world_obj: Any,
                   names: Mapping[int, str] | None = None, force: bool = False) -> bool:
        """Log per-object submap meshes (object frame) and their poses.

        Poses are logged on every call (when they changed); meshes only if ``mesh_every`` steps have
        passed since the last mesh log (or ``force``). Returns whether meshes were logged.

        Args:
            step: the step index.
            meshes: ``{id: (V (N,3) float32, F (M,3) int, colors (N,3) uint8 or None)}`` in the object's frame.
            T_world_obj: ``{id: (4,4)}`` object -> world (or the env's (max_ids, 4, 4) array).
            names: optional ``{id: name}`` labels.
        """
        rec = self._ensure(step)
        self._update_names(names)
        poses = _poses(T_world_obj)
        missing = [i for i in meshes if int(i) not in poses and (ENTITY_OBJECTS, int(i)) not in self._obj_pose]
        if missing:
            raise ValueError(f"log_meshes: no pose in T_world_obj for object ids {missing}")
        for i in meshes:
            if int(i) in poses:
                self._log_pose(int(i), poses[int(i)])
        for i, Ti in poses.items():  # poses of objects logged earlier but absent from this call's meshes
            if int(i) not in meshes and (ENTITY_OBJECTS, int(i)) in self._obj_pose:
                self._log_pose(int(i), Ti)
        if not meshes or not (force or self._due("mesh", int(step), self.mesh_every)):
            return False
        if force:
            self._last["mesh"] = int(step)
        self._annotate(meshes.keys())
        n = sum(self._log_mesh(object_entity(int(i)), int(i), mesh) for i, mesh in meshes.items())
        self._count("mesh_logs")
        self._count("mesh", n)
        self._count("mesh_unchanged", len(meshes) - n)
        return True

    def log_poses(self, step: int, T_world_obj: Any) -> None:
        """Update the poses of objects that have a logged submap (cheap; for steps between mesh logs)."""
        self._ensure(step)
        for i, Ti in _poses(T_world_obj).items():
            if (ENTITY_OBJECTS, i) in self._obj_pose:
                self._log_pose(i, Ti)

    def log_ground_truth(self, step: int, meshes: Mapping[int, Any], T_world_obj: Any,
                         names: Mapping[int, str] | None = None, alpha: int = 90) -> None:
        """Ground-truth object meshes (same format as :meth:`log_meshes`) under ``world/ground_truth/<id>``,
        translucent grey; not throttled (log them once, or when objects moved)."""
        self._ensure(step)
        self._update_names(names)
        poses = _poses(T_world_obj)
        for i, mesh in meshes.items():
            if int(i) not in poses:
                raise ValueError(f"log_ground_truth: no pose in T_world_obj for object id {i}")
            self._log_pose(int(i), poses[int(i)], root=ENTITY_GROUND_TRUTH)
            self._log_mesh(f"{ENTITY_GROUND_TRUTH}/{int(i)}", int(i), mesh, alpha=alpha)
        self._count("ground_truth", len(meshes))
