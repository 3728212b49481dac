"""Rerun output sink: one ``.rrd`` recording per episode of camera frames, trajectory, per-object
submap meshes and mapping metrics (rerun-sdk 0.41, one private :class:`rerun.RecordingStream` per
episode: no global Rerun state is touched).

Entities (timeline ``step``, a sequence; the world frame is z up, metres). ``<name>`` is the object's
name (``Plate_1``; ``/`` in part names becomes ``.``: ``cabinet_3.door0``), or its id when no name
was given:

=========================================  ==========================================================
``world``                                  static ``ViewCoordinates`` (right-handed, z up) and the
                                           ``AnnotationContext`` (id -> name, colour) of the instance image
``world/camera``                           ``Transform3D`` (camera -> world) every step; ``Pinhole`` (RDF =
                                           OpenCV, drawn as the camera frustum) when ``K`` changes
``world/camera/rgb``                       ``EncodedImage`` (JPEG) or ``Image``, every ``image_every`` steps
``world/camera/depth``                     depth every ``image_every`` steps: ``EncodedDepthImage`` (16-bit
                                           PNG of centimetres, ``meter=100``, the default: 1.6 kB a frame at
                                           80x80), or ``DepthImage`` uint16 millimetres / float32 metres
``world/camera/instance``                  ``SegmentationImage`` (object ids; uint8 while every id < 256)
``world/camera/affordance``                the policy's affordance channels, with the images when the env
                                           gives them: a ``SegmentationImage`` of bit codes (channel ``a``
                                           sets bit ``a``) and its own ``AnnotationContext`` (take green,
                                           put blue, ...), drawn over the rgb
``world/trajectory``                       ``LineStrips3D``: the agent's positions so far, every
                                           ``trajectory_every`` steps and at the end of the episode
``world/objects/<name>``                   movable objects: ``Transform3D`` (object -> world) when the pose
                                           changes and the submap's ``Mesh3D`` (object frame, vertex
                                           normals, fused colours), logged when it changed
``world/objects/<name>/label``             ``Points3D`` at the mesh's centre labelled with the name
``world/background/<name>``                room, furniture, doors and drawers: the same, dimmed, at the
                                           background cadence
``world/ground_truth/<name>``              optional ground-truth meshes (:meth:`RerunSink.log_ground_truth`)
``world/scene/<name>``                     static, faint ``LineStrips3D``: the outlines of the simulator's
                                           room and furniture (not the map), so that the map has a place
                                           from the first step (:meth:`RerunSink.log_scene`)
``world/held_object``                      ``Points3D`` at the carried object, labelled with its name
``metrics/observed_voxels/objects/<name>`` ``Scalars`` of each movable object's observed voxels
``metrics/observed_voxels/total/<kind>``   ``Scalars``: the sum over ``objects``, ``parts`` and ``background``
``metrics/held_object``                    ``Scalars``: id of the carried object (0 = none)
``metrics/episode/<name>``                 ``Scalars`` of the episode's measures: ``OC``, ``PC``, ``completeness``
                                           (:meth:`RerunSink.log_scalars`, :class:`imap.transforms.MapRecording`)
``metrics/reward/<name>``                  ``Scalars``: the step's ``reward`` and the ``episode`` return so far
``description``                            static ``TextDocument`` (markdown): which policy, scene and
                                           episode, and what each view shows
``events``                                 ``TextLog``: "took Plate_1", "put down Plate_1"
=========================================  ==========================================================

Compactness: scalars are buffered and written as one column chunk per entity with
``rr.send_columns`` at every flush; the recording is flushed every ``flush_every`` steps (so a
recording cut short, e.g. by a killed process, opens up to its last flush) and the chunk batcher is
configured so that chunks hold up to ``flush_every`` rows, as ``rerun rrd optimize`` would merge them.

The file also holds a default blueprint (:func:`default_blueprint`): the 3D map (meshes, trajectory,
camera frustum, the faint scene; not the depth cloud), the camera images and the affordance
channels, the per-object voxel plot, the totals, the episode's measures and reward, the events and
the description.

Read a recording back with :class:`rerun.chunk.RrdReader` (``rerun.dataframe`` is gone in 0.41)::

    from rerun.chunk import RrdReader
    for chunk in RrdReader(path).stream():
        print(chunk.entity_path, chunk.num_rows, chunk.to_record_batch().schema.names)

or with ``imap-replay --check <file.rrd>`` / ``rerun rrd stats <file.rrd>``.

Examples:
    >>> sink = RerunSink("runs/demo/maps", image_every=2, mesh_every=10)            # doctest: +SKIP
    >>> sink.begin_episode(0, names={3: "Mug_1"}, kinds={3: "object"})             # doctest: +SKIP
    >>> sink.log_step(0, rgb, depth_m, instance, K, T_world_cam)                   # doctest: +SKIP
    >>> sink.log_meshes(0, {3: (V, F, None)}, {3: T_world_obj3})                   # doctest: +SKIP
    >>> sink.end_episode()                                                         # doctest: +SKIP
    PosixPath('runs/demo/maps/0000.rrd')
"""

from __future__ import annotations

import colorsys
import datetime
import io
import re
import uuid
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
ENTITY_AFFORDANCE = "world/camera/affordance"
ENTITY_TRAJECTORY = "world/trajectory"
ENTITY_OBJECTS = "world/objects"  # children: world/objects/<name>
ENTITY_BACKGROUND = "world/background"  # children: world/background/<name>
ENTITY_GROUND_TRUTH = "world/ground_truth"  # children: world/ground_truth/<name>
ENTITY_SCENE = "world/scene"  # children: world/scene/<name>
ENTITY_HELD = "world/held_object"
ENTITY_OBSERVED_VOXELS = "metrics/observed_voxels"  # children: objects/<name>, total/<kind>
ENTITY_OBJECT_VOXELS = ENTITY_OBSERVED_VOXELS + "/objects"
ENTITY_TOTAL_VOXELS = ENTITY_OBSERVED_VOXELS + "/total"
ENTITY_HELD_ID = "metrics/held_object"
ENTITY_EPISODE = "metrics/episode"  # children: OC, PC, completeness
ENTITY_REWARD = "metrics/reward"  # children: step, episode
ENTITY_EVENTS = "events"
ENTITY_DESCRIPTION = "description"

#: every entity path the sink may write (``<name>`` stands for an object's name, ``<kind>`` for
#: ``objects``, ``parts`` or ``background``)
ENTITIES = (
    ENTITY_WORLD, ENTITY_CAMERA, ENTITY_RGB, ENTITY_DEPTH, ENTITY_INSTANCE, ENTITY_AFFORDANCE, ENTITY_TRAJECTORY,
    ENTITY_OBJECTS + "/<name>", ENTITY_OBJECTS + "/<name>/label", ENTITY_BACKGROUND + "/<name>",
    ENTITY_GROUND_TRUTH + "/<name>", ENTITY_SCENE + "/<name>", ENTITY_HELD, ENTITY_OBJECT_VOXELS + "/<name>",
    ENTITY_TOTAL_VOXELS + "/<kind>", ENTITY_HELD_ID, ENTITY_EPISODE + "/<name>", ENTITY_REWARD + "/<name>",
    ENTITY_EVENTS, ENTITY_DESCRIPTION,
)

#: submap kinds -> the total series they add to
_TOTALS = {"object": "objects", "part": "parts", "background": "background"}
DEPTH_FORMATS = ("png", "uint16_mm", "float32")


def path_name(name: str) -> str:
    """An object name as one entity-path part: ``cabinet_3/door0`` -> ``cabinet_3.door0``."""
    return re.sub(r"[^A-Za-z0-9_.\-]+", "_", str(name).replace("/", ".")) or "_"


def object_entity(obj_id: int, name: str | None = None, root: str = ENTITY_OBJECTS) -> str:
    """Entity path of an object's submap: ``world/objects/<name>`` (``<id>`` without a name)."""
    return f"{root}/{path_name(name) if name else int(obj_id)}"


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


def unused_path(path: str | Path) -> Path:
    """``path`` if no file is there, else the first free ``<stem>-1.rrd``, ``<stem>-2.rrd``, ..."""
    path = Path(path)
    if not path.exists():
        return path
    k = 1
    while (cand := path.with_name(f"{path.stem}-{k}{path.suffix}")).exists():
        k += 1
    return cand


def policy_rgb(label: str | None) -> tuple[int, int, int]:
    """The colour of policy ``label`` in every imap figure (:func:`imap.viz.policy_color`) as
    uint8 RGB; amber for policies without a fixed colour."""
    from matplotlib.colors import to_rgb

    from imap.viz import policy_color

    c = policy_color(label) if label else None
    return (255, 200, 0) if c is None else tuple(int(round(255 * v)) for v in to_rgb(c))


def png16(image: np.ndarray) -> bytes:
    """A lossless 16-bit grayscale PNG of a (H, W) uint16 image (Pillow)."""
    from PIL import Image

    buf = io.BytesIO()
    Image.fromarray(np.ascontiguousarray(image, dtype=np.uint16)).save(buf, format="PNG", compress_level=6)
    return buf.getvalue()


def vertex_normals(V: np.ndarray, F: np.ndarray) -> np.ndarray:
    """(N, 3) float32 unit, area-weighted vertex normals of the triangle mesh ``(V, F)``."""
    V64 = V.astype(np.float64)
    fn = np.cross(V64[F[:, 1]] - V64[F[:, 0]], V64[F[:, 2]] - V64[F[:, 0]])
    n = np.stack([np.bincount(F.ravel(), weights=np.repeat(fn[:, k], 3), minlength=V.shape[0]) for k in range(3)], 1)
    return (n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)).astype(np.float32)


def cluster_mesh(mesh: Mapping[str, np.ndarray], cell: float) -> dict[str, np.ndarray]:
    """Vertex clustering: merge the vertices of ``mesh`` (``vertices``, ``triangles``, optional
    ``colors``) that fall into one ``cell``-sized grid cell, drop the triangles that collapse, and
    recompute the normals. A 5 cm room meshed at 10 cm keeps its shape with ~4x fewer triangles:
    recordings show the room and furniture as context, not at full resolution."""
    V, F = np.asarray(mesh["vertices"], np.float32), np.asarray(mesh["triangles"], np.int64)
    q = np.floor(V / cell).astype(np.int64)
    q -= q.min(axis=0)
    ext = q.max(axis=0) + 1
    _, first, inv = np.unique((q[:, 0] * ext[1] + q[:, 1]) * ext[2] + q[:, 2], return_index=True, return_inverse=True)
    n = first.shape[0]
    count = np.bincount(inv, minlength=n).astype(np.float64)
    Vc = np.stack([np.bincount(inv, weights=V[:, k], minlength=n) for k in range(3)], 1) / count[:, None]
    Fc = inv[F]
    keep = (Fc[:, 0] != Fc[:, 1]) & (Fc[:, 1] != Fc[:, 2]) & (Fc[:, 0] != Fc[:, 2])
    Fc = Fc[keep]
    if Fc.shape[0]:  # one copy of triangles that became duplicates (any orientation)
        s = np.sort(Fc, axis=1)
        _, idx = np.unique((s[:, 0] * n + s[:, 1]) * n + s[:, 2], return_index=True)
        Fc = Fc[np.sort(idx)]
    out = {"vertices": Vc.astype(np.float32), "triangles": Fc.astype(np.uint32),
           "normals": vertex_normals(Vc, Fc)}
    if mesh.get("colors") is not None:
        C = np.asarray(mesh["colors"], np.float64)
        out["colors"] = (np.stack([np.bincount(inv, weights=C[:, k], minlength=n) for k in range(3)], 1)
                         / count[:, None] + 0.5).astype(np.uint8)
    return out


def feature_edges(V: np.ndarray, F: np.ndarray, cos_max: float = 0.99) -> np.ndarray:
    """(E, 2) vertex indices of a triangle mesh's outline: edges of one triangle only, or between
    triangles whose normals differ (cosine < ``cos_max``); a box gives its 12 edges, not the
    diagonals. Vertices are merged by position first (a box's faces often have their own)."""
    V = np.asarray(V, np.float64)
    F = np.asarray(F, np.int64).reshape(-1, 3)
    if len(F) == 0:
        return np.empty((0, 2), np.int64)
    _, first, inverse = np.unique(np.round(V, 6), axis=0, return_index=True, return_inverse=True)
    Fm = first[inverse.reshape(-1)][F]  # each vertex -> the first vertex at its position
    n = np.cross(V[Fm[:, 1]] - V[Fm[:, 0]], V[Fm[:, 2]] - V[Fm[:, 0]])
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
    e = np.sort(np.concatenate([Fm[:, [0, 1]], Fm[:, [1, 2]], Fm[:, [2, 0]]]), axis=1)
    face = np.tile(np.arange(len(Fm)), 3)
    order = np.lexsort((e[:, 1], e[:, 0]))
    e, face = e[order], face[order]
    keys_, start, count = np.unique(e, axis=0, return_index=True, return_counts=True)
    keep = count != 2  # open (1) or non-manifold (> 2) edges
    two = np.flatnonzero(count == 2)
    a, b = face[start[two]], face[start[two] + 1]
    keep[two] = np.einsum("ij,ij->i", n[a], n[b]) < cos_max
    return keys_[keep]


def default_blueprint(bounds: tuple[np.ndarray, np.ndarray] | None = None) -> rrb.Blueprint:
    """The map on the left (object meshes, the dimmed room and furniture, the faint scene, trajectory,
    camera frustum; the depth and instance images are left out of it); rgb / affordance / depth /
    instance in the middle; the description, the per-object voxel plot, the totals, the episode's
    measures, the reward and the events on the right. ``bounds`` (world min and max
    corners of the scene) places the 3D view's eye above a corner of it."""
    eye = None
    if bounds is not None:
        lo, hi = (np.asarray(b, np.float64) for b in bounds)
        c = (lo + hi) / 2
        size = float(np.max(hi - lo))
        eye = rrb.EyeControls3D(position=[lo[0] - 0.1 * size, lo[1] - 0.3 * size, hi[2] + 0.75 * size],
                                look_target=[c[0], c[1], lo[2]], eye_up=[0.0, 0.0, 1.0])
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Spatial3DView(name="map", origin=ENTITY_WORLD, eye_controls=eye,
                              contents=["+ $origin/**", f"- {ENTITY_DEPTH}", f"- {ENTITY_INSTANCE}",
                                        f"- {ENTITY_GROUND_TRUTH}/**"]),
            rrb.Vertical(
                rrb.Spatial2DView(name="camera rgb", origin=ENTITY_CAMERA, contents=["$origin/rgb"]),
                rrb.Spatial2DView(name="affordance channels (policy input)", origin=ENTITY_CAMERA,
                                  contents=["$origin/rgb", "$origin/affordance"]),
                rrb.Spatial2DView(name="depth", origin=ENTITY_CAMERA, contents=["$origin/depth"]),
                rrb.Spatial2DView(name="instance ids (mapper input)", origin=ENTITY_CAMERA,
                                  contents=["$origin/instance"]),
            ),
            rrb.Vertical(
                rrb.TextDocumentView(name="what this shows", origin=ENTITY_DESCRIPTION),
                rrb.TimeSeriesView(name="observed voxels per object", origin=ENTITY_OBJECT_VOXELS,
                                   plot_legend=rrb.PlotLegend(rrb.components.Corner2D.LeftTop)),
                rrb.TimeSeriesView(name="observed voxels, totals", origin=ENTITY_TOTAL_VOXELS,
                                   plot_legend=rrb.PlotLegend(rrb.components.Corner2D.LeftTop)),
                rrb.TimeSeriesView(name="OC, PC, completeness", origin=ENTITY_EPISODE,
                                   plot_legend=rrb.PlotLegend(rrb.components.Corner2D.LeftTop)),
                rrb.TimeSeriesView(name="reward", origin=ENTITY_REWARD,
                                   plot_legend=rrb.PlotLegend(rrb.components.Corner2D.LeftTop)),
                rrb.TextLogView(name="events", origin=ENTITY_EVENTS),
                row_shares=[1.3, 2.2, 1, 1.2, 1, 0.8],
            ),
            column_shares=[3, 1, 1.6],
        ),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
        rrb.TimePanel(state="expanded", timeline=TIMELINE, play_state="following"),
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
        mesh_colors: ``"vertex"``: the meshes' vertex colours where given (the fused colour), else
            the submap colour; ``"submap"``: one colour per submap (the instance image's colour).
        image_plane_distance: drawn size of the camera frustum (metres).
        blueprint: store :func:`default_blueprint` in each file.
        depth_format: ``"png"`` (16-bit PNG of centimetres, ``EncodedDepthImage``),
            ``"uint16_mm"`` (raw ``DepthImage``, ``meter=1000``) or ``"float32"`` (metres, ``meter=1``).
        log_time: also stamp rows with the wall-clock ``log_time`` timeline (~5 % larger files).
        skip_unchanged_meshes: don't re-log a submap mesh identical to its last logged one.
        flush_every: write everything buffered every this many steps (0: only at the end): a
            recording cut short reads up to its last flush, and chunks hold up to this many rows.
        background_dim: how much the background meshes' colours are pulled towards grey (0..1).
        overwrite: replace an existing file; by default a new episode never overwrites an earlier
            recording but goes to ``<name>-1.rrd``, ``<name>-2.rrd``, ...
        trajectory_color: RGB of the trajectory (:func:`policy_rgb` gives a policy's colour).

    Attributes:
        counts: what the current episode logged so far (``"rgb"``, ``"depth"``, ``"instance"``,
            ``"mesh_logs"`` (throttled :meth:`log_meshes` calls that logged), ``"mesh"`` (meshes written),
            ``"mesh_unchanged"``, ``"pose"``, ``"trajectory"``, ``"held"``, ``"observed_voxels"``,
            ``"flushes"``).
    """

    def __init__(self, path: str | Path, recording_name: str = "imap", image_every: int = 1, mesh_every: int = 10,
                 jpeg_quality: int | None = 70, log_depth: bool = True, log_instance: bool = True,
                 trajectory_every: int = 10, scalar_every: int = 1, mesh_colors: str = "vertex",
                 image_plane_distance: float = 0.3, blueprint: bool = True, depth_format: str = "png",
                 log_time: bool = False, skip_unchanged_meshes: bool = True, flush_every: int = 50,
                 background_dim: float = 0.55, overwrite: bool = False,
                 trajectory_color: tuple[int, int, int] = (255, 200, 0)):
        for name, v in (("image_every", image_every), ("mesh_every", mesh_every),
                        ("trajectory_every", trajectory_every), ("scalar_every", scalar_every),
                        ("flush_every", flush_every)):
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 0:
                raise ValueError(f"{name} must be an integer >= 0, got {v!r}")
        if jpeg_quality is not None and not 1 <= int(jpeg_quality) <= 100:
            raise ValueError(f"jpeg_quality must be in 1..100 or None (raw RGB), got {jpeg_quality!r}")
        if depth_format not in DEPTH_FORMATS:
            raise ValueError(f"depth_format must be one of {', '.join(map(repr, DEPTH_FORMATS))}, got {depth_format!r}")
        if mesh_colors not in ("submap", "vertex"):
            raise ValueError(f"mesh_colors must be 'submap' or 'vertex', got {mesh_colors!r}")
        if not 0.0 <= float(background_dim) <= 1.0:
            raise ValueError(f"background_dim must be in [0, 1], got {background_dim!r}")
        self.path = Path(path)
        self.recording_name = str(recording_name)
        self.image_every, self.mesh_every = int(image_every), int(mesh_every)
        self.trajectory_every, self.scalar_every = int(trajectory_every), int(scalar_every)
        self.flush_every = int(flush_every)
        self.jpeg_quality = None if jpeg_quality is None else int(jpeg_quality)
        self.log_depth, self.log_instance = bool(log_depth), bool(log_instance)
        self.mesh_colors = mesh_colors
        self.image_plane_distance = float(image_plane_distance)
        self.blueprint = bool(blueprint)
        self.depth_format = depth_format
        self.log_time = bool(log_time)
        self.skip_unchanged_meshes = bool(skip_unchanged_meshes)
        self.background_dim = float(background_dim)
        self.overwrite = bool(overwrite)
        self.trajectory_color = tuple(int(c) for c in trajectory_color)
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
        self._kinds: dict[int, str] = {}
        self._annotated: set[int] = set()
        self._entity: dict[int, str] = {}  # id -> entity of its submap (fixed once logged)
        self._obj_pose: dict[str, np.ndarray] = {}  # entity -> last logged pose
        self._mesh_sig: dict[str, tuple] = {}  # entity -> signature of the last logged mesh
        self._series: dict[str, tuple[list[int], list[float]]] = {}  # scalar entity -> buffered (steps, values)
        self._styled: set[str] = set()
        self._held = 0
        self._affordance_names: tuple[str, ...] | None = None
        self._step: int | None = None
        self._last_flush = 0
        self.counts: dict[str, int] = {}  # what was logged this episode: "rgb", "mesh", "trajectory", ...

    @property
    def active(self) -> bool:
        """Whether an episode is being recorded."""
        return self._rec is not None

    @property
    def file(self) -> Path | None:
        """The ``.rrd`` file of the current (or last) episode."""
        return self._file

    def begin_episode(self, episode_id: str | int, path: str | Path | None = None,
                      names: Mapping[int, str] | None = None, kinds: Mapping[int, str] | None = None,
                      bounds: tuple[Any, Any] | None = None, title: str | None = None,
                      description: str | None = None) -> Path:
        """Start a new recording (ending the current one, if any); returns its file path.

        Args:
            episode_id: names the file (``<dir>/<episode_id>.rrd``, see the class doc).
            path: the file instead.
            names: ``{id: name}`` of the scene's objects (entity paths, labels, legends, events).
            kinds: ``{id: "object" | "part" | "background"}``: movable objects go under
                ``world/objects``, the rest under ``world/background``; only objects get a per-object
                voxel series (every kind adds to its total).
            bounds: ``(min, max)`` world corners of the scene (the blueprint's 3D eye).
            title: the recording's name in the viewer (default ``"<recording_name> episode <id>"``),
                e.g. ``"interact_nav on kitchen_eval_00, episode 0"``.
            description: markdown for the ``description`` panel (what is shown and how it was made).
        """
        if self._rec is not None:
            self.end_episode()
        if path is not None:
            file = Path(path)
        elif self.path.suffix == ".rrd":
            file = self.path
        else:
            file = self.path / _episode_filename(episode_id)
        if not self.overwrite:
            file = unused_path(file)
        file.parent.mkdir(parents=True, exist_ok=True)
        self._reset_state()
        self._update_names(names)
        self._kinds = {int(k): str(v) for k, v in (kinds or {}).items()}
        # Chunks grow to flush_every rows (explicit flushes) instead of the default 200 ms ticks: fewer,
        # larger chunks, as `rerun rrd optimize` makes them.
        batcher = rr.ChunkBatcherConfig(flush_tick=datetime.timedelta(seconds=3600), flush_num_bytes=8 << 20,
                                        flush_num_rows=1 << 30)
        rec = rr.RecordingStream(self.recording_name, recording_id=str(uuid.uuid4()), make_default=False,
                                 make_thread_default=False, batcher_config=batcher)
        rec.set_log_time_enabled(self.log_time)
        rec.save(file, default_blueprint=default_blueprint(bounds) if self.blueprint else None)
        rec.send_recording_name(title or f"{self.recording_name} episode {episode_id}")
        rec.log(ENTITY_WORLD, rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        if description:
            rec.log(ENTITY_DESCRIPTION, rr.TextDocument(description, media_type=rr.MediaType.MARKDOWN), static=True)
        self._rec, self._file = rec, file
        self._n_episodes += 1
        self.episode_id = episode_id
        if self._names:
            self._annotate(self._names.keys())
        rec.flush()  # the file opens from the start
        return file

    def flush(self) -> None:
        """Write everything buffered (scalar columns, pending chunks) to the file."""
        if self._rec is None:
            return
        self._flush_series()
        self._rec.flush()
        self._count("flushes")

    def end_episode(self) -> Path | None:
        """Write the final trajectory, flush and close the file; returns its path (None if no episode)."""
        if self._rec is None:
            return None
        rec = self._rec
        if self._step is not None and len(self._traj) > self._traj_logged_len:
            rec.set_time(TIMELINE, sequence=self._step)
            self._log_trajectory()
        self.flush()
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

    def _label(self, obj_id: int) -> str:
        return self._name(obj_id) or str(int(obj_id))

    def _kind(self, obj_id: int) -> str:
        return self._kinds.get(int(obj_id), "object")

    def entity(self, obj_id: int) -> str:
        """Entity path of ``obj_id``'s submap in this episode (by name and kind; fixed once logged)."""
        e = self._entity.get(int(obj_id))
        if e is None:
            root = ENTITY_OBJECTS if self._kind(obj_id) == "object" else ENTITY_BACKGROUND
            e = self._entity[int(obj_id)] = object_entity(obj_id, self._name(obj_id), root)
        return e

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
        classes += [(i, self._label(i), id_color(i)) for i in sorted(self._annotated)]
        self._rec.log(ENTITY_WORLD, rr.AnnotationContext(classes), static=True)

    def _log_trajectory(self) -> None:
        pts = np.asarray(self._traj, dtype=np.float32)
        self._rec.log(ENTITY_TRAJECTORY, rr.LineStrips3D([pts], colors=[self.trajectory_color], radii=[0.015]))
        self._traj_logged_len = len(self._traj)
        self._count("trajectory")

    def _log_pose(self, entity: str, T: np.ndarray, force: bool = False) -> None:
        T = np.asarray(T, dtype=np.float64).reshape(4, 4)
        last = self._obj_pose.get(entity)
        if not force and last is not None and float(np.abs(last - T).max()) <= 1e-5:
            return
        self._obj_pose[entity] = T.copy()
        self._rec.log(entity, rr.Transform3D(translation=T[:3, 3].astype(np.float32), mat3x3=T[:3, :3].astype(np.float32)))
        self._count("pose")

    def _update_poses(self, poses: dict[int, np.ndarray]) -> None:
        """Re-log the poses of submaps that have an entity, where they moved."""
        for i, e in self._entity.items():
            if e in self._obj_pose and i in poses:
                self._log_pose(e, poses[i])

    def _scalar(self, entity: str, step: int, value: float, name: str | None = None,
                color: tuple[int, int, int] | None = None) -> None:
        """Buffer one scalar (written as a column at the next flush); styles the series once."""
        if entity not in self._styled:
            self._styled.add(entity)
            kw = {}
            if name is not None:
                kw["names"] = [name]
            if color is not None:
                kw["colors"] = [color]
            if kw:
                self._rec.log(entity, rr.SeriesLines(**kw), static=True)
        steps, values = self._series.setdefault(entity, ([], []))
        steps.append(int(step))
        values.append(float(value))

    def _flush_series(self) -> None:
        for entity, (steps, values) in self._series.items():
            if steps:
                rr.send_columns(entity, indexes=[rr.TimeColumn(TIMELINE, sequence=np.asarray(steps, np.int64))],
                                columns=rr.Scalars.columns(scalars=np.asarray(values, np.float64)),
                                recording=self._rec)
                steps.clear()
                values.clear()

    # ------------------------------------------------------------------ per step
    def log_step(self, step: int, rgb: Any, depth_m: Any, instance: Any, K: Any, T_world_cam: Any,
                 held_object: int = 0, observed_voxels: Mapping[int, int] | None = None,
                 object_names: Mapping[int, str] | None = None, T_world_obj: Any = None,
                 affordance: Any = None, affordance_names: tuple[str, ...] | None = None) -> None:
        """Log one step (starts episode ``0, 1, ...`` automatically if :meth:`begin_episode` wasn't called).

        Args:
            step: the step index (the ``step`` timeline).
            rgb: (H, W, 3) uint8 (channels-first (3, H, W) and torch tensors are accepted too).
            depth_m: (H, W) float32 metres, 0 = no depth.
            instance: (H, W) integer object ids, 0 = none.
            K: (3, 3) OpenCV intrinsics.
            T_world_cam: (4, 4) camera -> world, OpenCV camera axes (x right, y down, z forward).
            held_object: id of the carried object, 0 = none.
            observed_voxels: ``{id: voxel count}``: movable objects' series and the per-kind totals.
            object_names: ``{id: name}`` for labels (remembered for the rest of the episode).
            T_world_obj: optional object poses (dict id -> (4,4), or the env's (max_ids, 4, 4) array):
                updates the pose of objects that have a logged mesh, and places the held-object marker.
            affordance: optional (A, H, W) 0/1 channels the policy sees, logged over the rgb with the
                images (``affordance_names`` name them, for their colours).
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

        if self._due("image", step, self.image_every):  # images, throttled
            self._log_images(rgb_a, depth_m, instance, affordance, affordance_names)

        # trajectory: positions every step (skipping standstills), strip throttled
        if not self._traj or float(np.abs(self._traj[-1] - pos).max()) > 1e-3:
            self._traj.append(pos)
        if self._due("trajectory", step, self.trajectory_every):
            self._log_trajectory()

        # object poses from the env (only objects that have a submap entity)
        poses = _poses(T_world_obj)
        self._update_poses(poses)

        held = self._log_held(int(held_object), poses, T)
        # scalars: buffered, written as columns at each flush
        if self._due("scalars", step, self.scalar_every):
            self._scalar(ENTITY_HELD_ID, step, float(held), name="held object id")
            if observed_voxels:
                totals = {"objects": 0.0, "parts": 0.0, "background": 0.0}
                for i, n in observed_voxels.items():
                    kind = self._kind(i)
                    totals[_TOTALS.get(kind, "objects")] += float(n)
                    if kind == "object":
                        self._scalar(object_entity(i, self._name(i), ENTITY_OBJECT_VOXELS), step, n,
                                     name=self._label(i), color=id_color(i))
                for k, v in totals.items():
                    self._scalar(f"{ENTITY_TOTAL_VOXELS}/{k}", step, v, name=k)
                self._count("observed_voxels", len(observed_voxels))

        if self.flush_every and step - self._last_flush >= self.flush_every:
            self._last_flush = step
            self.flush()

    def _log_held(self, held: int, poses: dict[int, np.ndarray], T: np.ndarray) -> int:
        """The take / put events and the carried object's marker; returns ``held``."""
        rec = self._rec
        if held != self._held:
            what = f"took {self._label(held)}" if held else f"put down {self._label(self._held)}"
            rec.log(ENTITY_EVENTS, rr.TextLog(what, level="INFO"))
            if held == 0:
                rec.log(ENTITY_HELD, rr.Clear(recursive=False))
        if held:
            if held in poses:
                hp = poses[held][:3, 3]
            elif self.entity(held) in self._obj_pose:
                hp = self._obj_pose[self.entity(held)][:3, 3]
            else:  # unknown: just in front of the camera
                hp = T[:3, 3] + 0.3 * T[:3, 2]
            rec.log(ENTITY_HELD, rr.Points3D([hp], radii=[0.04], colors=[id_color(held)],
                                             labels=[self._label(held)], show_labels=True))
            self._count("held")
        self._held = held
        return held

    def _log_images(self, rgb_a: np.ndarray, depth_m: Any, instance: Any, affordance: Any,
                    affordance_names: tuple[str, ...] | None) -> None:
        """The step's rgb, affordance channels, depth and instance images (at the current step)."""
        rec = self._rec
        if self.jpeg_quality is None:
            rec.log(ENTITY_RGB, rr.Image(rgb_a))
        else:
            rec.log(ENTITY_RGB, rr.Image(rgb_a).compress(jpeg_quality=self.jpeg_quality))
        self._count("rgb")
        if affordance is not None:
            self._log_affordance(_np(affordance), affordance_names)
        if self.log_depth:
            d = _hw(depth_m, "depth_m").astype(np.float32, copy=False)
            if self.depth_format == "float32":
                rec.log(ENTITY_DEPTH, rr.DepthImage(d, meter=1.0))
            else:
                if self.depth_format == "png":
                    cm = np.clip(np.rint(d * 100.0), 0, 65535).astype(np.uint16)
                    rec.log(ENTITY_DEPTH, rr.EncodedDepthImage(png16(cm), media_type="image/png", meter=100.0))
                else:
                    mm = np.clip(np.rint(d * 1000.0), 0, 65535).astype(np.uint16)
                    rec.log(ENTITY_DEPTH, rr.DepthImage(mm, meter=1000.0))
            self._count("depth")
        if self.log_instance:
            inst = _hw(instance, "instance")
            ids = np.unique(inst)
            self._annotate(ids)
            lo, hi = (int(ids.min()), int(ids.max())) if ids.size else (0, 0)
            dtype = np.uint8 if 0 <= lo and hi < 256 else np.uint16 if 0 <= lo and hi < 65536 else np.uint32
            rec.log(ENTITY_INSTANCE, rr.SegmentationImage(inst.astype(dtype, copy=False)))
            self._count("instance")

    def _log_affordance(self, affordance: np.ndarray, names: tuple[str, ...] | None) -> None:
        """The channels as one ``SegmentationImage`` of bit codes (channel ``a`` sets bit ``a``) with
        its own ``AnnotationContext`` (each combination named and coloured, :data:`imap.viz.AFFORDANCE_RGB`),
        drawn over the rgb: ~10x smaller than a JPEG overlay, since the codes are mostly 0."""
        from imap.viz import AFFORDANCE_RGB

        aff = np.asarray(affordance)
        if aff.ndim != 3 or aff.shape[0] > 8:
            raise ValueError(f"log_step: affordance must be (A <= 8, H, W), got {aff.shape}")
        A = aff.shape[0]
        names = tuple(names) if names is not None else tuple(f"channel {a}" for a in range(A))
        if self._affordance_names != names:
            self._affordance_names = names
            classes = [(0, "none", (0, 0, 0, 0))]
            for code in range(1, 1 << A):
                on = [a for a in range(A) if code >> a & 1]
                rgb = np.mean([AFFORDANCE_RGB.get(names[a], (255, 255, 255)) for a in on], axis=0)
                classes.append((code, "+".join(names[a] for a in on), (*np.rint(rgb).astype(int).tolist(), 255)))
            self._rec.log(ENTITY_AFFORDANCE, rr.AnnotationContext(classes), static=True)
        codes = np.zeros(aff.shape[1:], np.uint8)
        for a in range(A):
            codes |= (aff[a] > 0).astype(np.uint8) << a
        self._rec.log(ENTITY_AFFORDANCE, rr.SegmentationImage(codes, opacity=0.7))
        self._count("affordance")

    # ------------------------------------------------------------------ meshes
    def _log_mesh(self, entity: str, obj_id: int, mesh: Any, alpha: int = 255, background: bool = False) -> bool:
        """Log one mesh; returns False if it was skipped (unchanged since its last log).

        ``mesh``: ``(V, F[, C[, N]])`` or a dict with ``vertices``, ``triangles`` and optional ``colors``
        (uint8) and ``normals``.
        """
        if isinstance(mesh, Mapping):
            V, F, C, N = mesh["vertices"], mesh.get("triangles"), mesh.get("colors"), mesh.get("normals")
        else:
            V, F, C, N = (tuple(mesh) + (None, None))[:4]
        V = np.ascontiguousarray(_np(V), dtype=np.float32).reshape(-1, 3)
        F = None if F is None else np.ascontiguousarray(_np(F), dtype=np.uint32).reshape(-1, 3)
        N = None if N is None else np.ascontiguousarray(_np(N), dtype=np.float32).reshape(-1, 3)
        use_colors = self.mesh_colors == "vertex" and C is not None and alpha == 255
        C = np.ascontiguousarray(_np(C), dtype=np.uint8).reshape(len(V), -1)[:, :3] if use_colors else None
        sig = (V.shape, None if F is None else F.shape, hash(V.tobytes()), 0 if F is None else hash(F.tobytes()))
        if self.skip_unchanged_meshes and self._mesh_sig.get(entity) == sig:
            return False
        self._mesh_sig[entity] = sig
        if len(V) == 0 or (F is not None and len(F) == 0):
            self._rec.log(entity, rr.Clear(recursive=False))  # empty submap: nothing to draw
            self._obj_pose.pop(entity, None)  # re-log its pose next time
            return True
        kw: dict[str, Any] = {}
        if N is not None:
            kw["vertex_normals"] = N
        if background:
            grey = np.array([150, 150, 150], np.float32)
            base = C.astype(np.float32) if C is not None else np.array(id_color(obj_id), np.float32)[None]
            dim = (base * (1 - self.background_dim) + grey * self.background_dim).astype(np.uint8)
            if C is not None:
                kw["vertex_colors"] = dim
            else:
                kw["albedo_factor"] = (*dim[0].tolist(), 255)
            # one-sided: surfaces face the free space they were seen from, so from outside the room
            # the walls and ceiling turn away and the view looks in (a dollhouse)
            kw["face_rendering"] = "Front"
        elif C is not None:
            kw["vertex_colors"] = C
        else:
            kw["albedo_factor"] = (*id_color(obj_id), alpha) if alpha == 255 else (200, 200, 200, alpha)
        self._rec.log(entity, rr.Mesh3D(vertex_positions=V, triangle_indices=F, **kw))
        if not background and alpha == 255:  # the name where the object is
            centre = (V.min(axis=0) + V.max(axis=0)) / 2
            self._rec.log(f"{entity}/label", rr.Points3D([centre], radii=[0.003], colors=[id_color(obj_id)],
                                                       labels=[self._label(obj_id)], show_labels=True))
        return True

    def log_meshes(self, step: int, meshes: Mapping[int, Any], T_world_obj: Any,
                   names: Mapping[int, str] | None = None, force: bool = False) -> bool:
        """Log per-object submap meshes (object frame) and their poses.

        Poses are logged on every call (when they changed); meshes only if ``mesh_every`` steps have
        passed since the last mesh log (or ``force``). Returns whether meshes were logged.

        Args:
            step: the step index.
            meshes: ``{id: mesh}`` in the object's frame, each ``(V (N,3) float32, F (M,3) int, colors
                (N,3) uint8 or None[, normals (N,3)])`` or a dict (see :meth:`_log_mesh`).
            T_world_obj: ``{id: (4,4)}`` object -> world (or the env's (max_ids, 4, 4) array).
            names: optional ``{id: name}`` labels.
            force: log now regardless of ``mesh_every``.
        """
        rec = self._ensure(step)
        self._update_names(names)
        poses = _poses(T_world_obj)
        missing = [i for i in meshes if int(i) not in poses and self.entity(int(i)) not in self._obj_pose]
        if missing:
            raise ValueError(f"log_meshes: no pose in T_world_obj for object ids {missing}")
        for i in meshes:
            if int(i) in poses:
                self._log_pose(self.entity(int(i)), poses[int(i)])
        self._update_poses(poses)  # objects logged earlier but absent from this call's meshes
        if not meshes or not (force or self._due("mesh", int(step), self.mesh_every)):
            return False
        if force:
            self._last["mesh"] = int(step)
        self._annotate(meshes.keys())
        n = sum(self._log_mesh(self.entity(int(i)), int(i), mesh, background=self._kind(int(i)) != "object")
                for i, mesh in meshes.items())
        self._count("mesh_logs")
        self._count("mesh", n)
        self._count("mesh_unchanged", len(meshes) - n)
        del rec
        return True

    def log_poses(self, step: int, T_world_obj: Any) -> None:
        """Update the poses of objects that have a logged submap (cheap; for steps between mesh logs)."""
        self._ensure(step)
        self._update_poses(_poses(T_world_obj))

    def log_ground_truth(self, step: int, meshes: Mapping[int, Any], T_world_obj: Any,
                         names: Mapping[int, str] | None = None, alpha: int = 90) -> None:
        """Ground-truth object meshes (same format as :meth:`log_meshes`) under ``world/ground_truth/<name>``,
        translucent grey; not throttled (log them once, or when objects moved)."""
        self._ensure(step)
        self._update_names(names)
        poses = _poses(T_world_obj)
        for i, mesh in meshes.items():
            if int(i) not in poses:
                raise ValueError(f"log_ground_truth: no pose in T_world_obj for object id {i}")
            entity = object_entity(int(i), self._name(int(i)), ENTITY_GROUND_TRUTH)
            self._log_pose(entity, poses[int(i)])
            self._log_mesh(entity, int(i), mesh, alpha=alpha)
        self._count("ground_truth", len(meshes))

    def log_scene(self, meshes: Mapping[int, Any], T_world_obj: Any) -> None:
        """The simulator's room and furniture as static, faint outlines under ``world/scene/<name>``
        (their meshes' feature edges, :func:`feature_edges`; not the map: they show where the map's
        pieces are from the first step on; hide them in the viewer's blueprint panel). ``meshes`` as in
        :meth:`log_meshes`, in each id's frame."""
        if self._rec is None:
            raise RuntimeError("log_scene: begin_episode first")
        poses = _poses(T_world_obj)
        for i, mesh in meshes.items():
            if int(i) not in poses:
                raise ValueError(f"log_scene: no pose in T_world_obj for id {i}")
            V, F = (np.asarray(m) for m in tuple(mesh)[:2])
            T = poses[int(i)]
            Vw = (V.astype(np.float64) @ T[:3, :3].T + T[:3, 3]).astype(np.float32)
            segments = Vw[feature_edges(Vw, F)]
            entity = object_entity(int(i), self._name(int(i)), ENTITY_SCENE)
            self._rec.log(entity, rr.LineStrips3D(segments, radii=[0.004], colors=[(120, 120, 130)]), static=True)
        self._count("scene", len(meshes))

    def log_scalars(self, step: int, values: Mapping[str, float], root: str = ENTITY_EPISODE) -> None:
        """Scalars of this step under ``<root>/<name>`` (buffered like the voxel series; NaN is skipped)."""
        self._ensure(step)
        for name, v in values.items():
            if v is not None and np.isfinite(float(v)):
                self._scalar(f"{root}/{path_name(str(name))}", int(step), float(v), name=str(name))

    @property
    def step(self) -> int | None:
        """The last logged step of the current episode (``None`` before its first)."""
        return self._step


class MapRecorder:
    """What one env's mapping episodes write to a :class:`RerunSink`: every frame, the meshes of the
    submaps that changed and the voxel counts, with the scene's names and kinds.

    Meshes are logged at a bounded rate: movable objects' submaps every ``mesh_every`` steps, doors,
    drawers, furniture and the room every ``background_mesh_every`` steps, and each only when its
    observed voxels grew by ``mesh_growth`` (a fraction) since its last log; at the end of the
    episode every submap integrated since its last log, so the final map is complete. Marching cubes
    runs once per block store and version. Background meshes are simplified by vertex clustering
    (:func:`cluster_mesh`, ``background_mesh_cell`` x their voxel size).

    Args:
        directory: where the episodes' ``.rrd`` files go.
        mesh_every: steps between object mesh logs (0: only at the end).
        background_mesh_every: steps between background mesh logs (0: only at the end).
        mesh_growth: re-log a mesh during the episode only after its observed voxels grew by this
            fraction (0: whenever it was integrated).
        background_mesh_cell: clustering cell of background meshes in voxels (<= 1: full resolution).
        **sink_options: :class:`RerunSink` options.
    """

    def __init__(self, directory: str | Path, mesh_every: int = 10, background_mesh_every: int = 200,
                 mesh_growth: float = 0.25, background_mesh_cell: float = 4.0, **sink_options) -> None:
        for name, v in (("mesh_every", mesh_every), ("background_mesh_every", background_mesh_every)):
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 0:
                raise ValueError(f"{name} must be an integer >= 0, got {v!r}")
        if not float(mesh_growth) >= 0:
            raise ValueError(f"mesh_growth must be >= 0, got {mesh_growth!r}")
        self.mesh_every, self.background_mesh_every = int(mesh_every), int(background_mesh_every)
        self.mesh_growth, self.background_mesh_cell = float(mesh_growth), float(background_mesh_cell)
        self.sink = RerunSink(directory, mesh_every=0, **sink_options)
        self._logged: dict[int, tuple] = {}  # id -> (submap, updates, observed voxels) at its last mesh log
        self.affordance_names: tuple[str, ...] | None = None

    def begin(self, episode: str, names: Mapping[int, str], kinds: Mapping[int, str],
              bounds: tuple[Any, Any] | None = None, title: str | None = None, description: str | None = None,
              scene: tuple[Mapping[int, Any], Any] | None = None, affordance_names: tuple[str, ...] | None = None) -> Path:
        """Start recording an episode of a scene with these ``{id: name}`` and ``{id: kind}``;
        ``scene``: ``(meshes, T_world_obj)`` of the simulator's room and furniture for
        :meth:`RerunSink.log_scene`; ``affordance_names`` name the channels :meth:`step` is given."""
        self._logged.clear()
        self.affordance_names = affordance_names
        path = self.sink.begin_episode(episode, names=names, kinds=kinds, bounds=bounds, title=title,
                                       description=description)
        if scene is not None:
            self.sink.log_scene(*scene)
        return path

    def _changed(self, mapper, kinds: tuple[str, ...], final: bool = False) -> list:
        out = []
        for sm in mapper.submaps:
            if sm.kind not in kinds or sm.updates == 0:
                continue
            last = self._logged.get(sm.id)
            if last is None or last[0] is not sm:
                out.append(sm)
            elif last[1] != sm.updates and (final or sm.observed_voxels >= (1 + self.mesh_growth) * last[2]
                                            or (sm.observed_voxels == last[2] == 0)):
                out.append(sm)
        return out

    def _log_meshes(self, step: int, mapper, submaps: list, T_world_obj: np.ndarray) -> None:
        thr = mapper.config.mesh_weight_threshold
        meshes = {}
        for sm in submaps:
            m = sm.mesh_arrays(thr)
            if m is not None and sm.kind != "object" and self.background_mesh_cell > 1:
                m = cluster_mesh(m, self.background_mesh_cell * sm.voxel_size)
            self._logged[sm.id] = (sm, sm.updates, sm.observed_voxels)
            meshes[sm.id] = m if m is not None else (np.empty((0, 3), np.float32), np.empty((0, 3), np.uint32))
        if meshes:
            poses = {i: (T_world_obj[i] if i < len(T_world_obj) else mapper.submaps[i].T_world_submap) for i in meshes}
            self.sink.log_meshes(step, meshes, poses, force=True)

    def step(self, step: int, mapper, rgb, depth_m, instance, K, T_world_cam, held_object: int,
             observed_voxels: Mapping[int, int], T_world_obj: np.ndarray, affordance: Any = None) -> None:
        """Log one step of the episode (after ``mapper`` integrated its frame)."""
        self.sink.log_step(step, rgb, depth_m, instance, K, T_world_cam, held_object=held_object,
                           observed_voxels=observed_voxels, T_world_obj=T_world_obj, affordance=affordance,
                           affordance_names=self.affordance_names)
        kinds: tuple[str, ...] = ()
        if self.mesh_every and step % self.mesh_every == 0:
            kinds += ("object",)
        if self.background_mesh_every and step % self.background_mesh_every == 0:
            kinds += ("part", "background")
        if kinds:
            self._log_meshes(step, mapper, self._changed(mapper, kinds), T_world_obj)

    def end(self, mapper=None, T_world_obj: np.ndarray | None = None) -> Path | None:
        """Log the final meshes of every changed submap (with ``mapper``) and close the episode's file."""
        if mapper is not None and self.sink.active and self.sink._step is not None and T_world_obj is not None:
            self._log_meshes(self.sink._step, mapper,
                             self._changed(mapper, ("object", "part", "background"), final=True), T_world_obj)
        return self.sink.end_episode()


# ---------------------------------------------------------------------------- reading
#: Rerun-internal columns that are not logged components
_CONTROL_PREFIX = "rerun."
_RRD_MAGIC = b"RRF2"
_HEADER = 12  # magic, version, options
_FOOTER_KIND = 0  # message kind of the footer (the manifest written at a clean end)


def readable_prefix(path: str | Path) -> tuple[int, int, bool]:
    """How much of an ``.rrd`` file is whole messages: ``(readable_bytes, file_bytes, complete)``.

    The file is a 12-byte header followed by messages ``[kind u64][length u64][payload]``; a cleanly
    closed file ends with a footer message. A recording cut short (the process was killed) ends
    inside a message or without a footer; its first ``readable_bytes`` still read.

    Raises:
        ValueError: not a Rerun recording (no ``RRF2`` header).
    """
    import struct

    size = Path(path).stat().st_size
    with open(path, "rb") as f:
        if f.read(4) != _RRD_MAGIC:
            raise ValueError(f"{path} is not a readable Rerun recording (no RRF2 header)")
        off = _HEADER
        while off + 16 <= size:
            f.seek(off)
            kind, length = struct.unpack("<QQ", f.read(16))
            if off + 16 + length > size:
                break
            off += 16 + length
            if kind == _FOOTER_KIND:
                return off, size, True
    return off, size, False


def repaired_copy(path: str | Path, directory: str | Path) -> Path:
    """The readable part of a cut recording, written to ``directory`` (the original is not touched)."""
    good, _, _ = readable_prefix(path)
    out = Path(directory) / Path(path).name
    with open(path, "rb") as src, open(out, "wb") as dst:
        dst.write(src.read(good))
    return out


def summarize_rrd(path: str | Path) -> dict:
    """Load a recording and count what it holds; a recording cut short is read as far as it goes.

    Returns:
        ``{"path", "recordings": [(application_id, recording_id)], "entities": {entity_path:
        {"rows": rows (static rows included), "static": bool, "components": {component: non-null rows}}},
        "timelines": sorted names, "steps": (first, last) of the ``step`` timeline or None,
        "complete": whether the file was closed cleanly, "readable_bytes", "file_bytes"}``.

    Raises:
        FileNotFoundError: no such file.
        ValueError: the file is not a readable Rerun recording.
    """
    import tempfile
    import warnings

    from rerun.chunk import RrdReader

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no such recording: {path.resolve()}")
    good, size, complete = readable_prefix(path)
    if good <= _HEADER:
        raise ValueError(f"{path} is not a readable Rerun recording: it holds no complete message "
                         f"({size} bytes; cut before anything was flushed?)")
    tmp = None
    caught = warnings.catch_warnings()
    caught.__enter__()
    try:
        src = path
        if not complete and good < size:
            tmp = tempfile.TemporaryDirectory()
            src = repaired_copy(path, tmp.name)
        warnings.filterwarnings("ignore", message=".*no footer.*")  # a cut file: Rerun's legacy read path
        reader = RrdReader(src)
        stores = reader.recordings()
        if not stores:
            raise ValueError(f"{path} is not a readable Rerun recording: it holds no recording store ({good} "
                             "readable bytes; cut before its first data was flushed?)")
        entities: dict[str, dict] = {}
        timelines: set[str] = set()
        steps: list[int] = []
        for store in stores:
            for chunk in reader.stream(store=store):
                rb = chunk.to_record_batch()
                tl = set(chunk.timeline_names)
                timelines |= tl
                e = entities.setdefault(chunk.entity_path, {"rows": 0, "static": False, "components": {}})
                e["rows"] += chunk.num_rows
                e["static"] = e["static"] or chunk.is_static
                for name in rb.schema.names:
                    if name.startswith(_CONTROL_PREFIX) or name in tl:
                        continue
                    col = rb.column(name)
                    e["components"][name] = e["components"].get(name, 0) + len(col) - col.null_count
                if "step" in tl and chunk.num_rows:
                    col = rb.column("step")
                    vals = [v for v in col.to_pylist() if v is not None]
                    if vals:
                        steps += [min(vals), max(vals)]
    except (FileNotFoundError, ValueError):
        raise
    except Exception as err:  # rerun raises its own error types for corrupt / foreign files
        raise ValueError(f"{path} is not a readable Rerun recording: {err}") from err
    finally:
        caught.__exit__(None, None, None)
        if tmp is not None:
            tmp.cleanup()
    return {
        "path": path,
        "recordings": [(s.application_id, s.recording_id) for s in stores],
        "entities": dict(sorted(entities.items())),
        "timelines": sorted(timelines),
        "steps": (min(steps), max(steps)) if steps else None,
        "complete": complete,
        "readable_bytes": good,
        "file_bytes": size,
    }


def format_summary(summary: dict) -> str:
    """Human-readable listing of :func:`summarize_rrd`'s result (one line per entity)."""
    size = summary["path"].stat().st_size
    lines = [f"{summary['path']}  ({size / 1024:.1f} KiB)"]
    for app, rec in summary["recordings"]:
        lines.append(f"  recording {app} / {rec}")
    st = summary["steps"]
    lines.append(f"  timelines: {', '.join(summary['timelines']) or '-'}"
                 + (f"; steps {st[0]}..{st[1]}" if st else ""))
    if not summary.get("complete", True):
        lines.append(f"  CUT SHORT: not closed cleanly; reads to byte {summary['readable_bytes']} of "
                     f"{summary['file_bytes']}" + (f", step {st[1]}" if st else "")
                     + " (the viewer is given this readable part)")
    lines.append(f"  {len(summary['entities'])} entities:")
    w = max((len(p) for p in summary["entities"]), default=0)
    for p, e in summary["entities"].items():
        comps = ", ".join(f"{c}={n}" for c, n in sorted(e["components"].items()))
        lines.append(f"    {p:<{w}}  rows={e['rows']:<5d}{' static' if e['static'] else ''}  {comps}")
    return "\n".join(lines)
