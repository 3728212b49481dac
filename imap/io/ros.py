"""An episode's frames as a ROS 1 bag, a ROS 2 bag and panoptic_mapping's flat dataset.

The bridge from imap to external mappers (panoptic_mapping, voxblox, any ROS stack): a pure library
(numpy, Pillow and the pure-Python ``rosbags`` package; no ROS installation, nothing from imap's
sim/env layers), fed one frame at a time by :class:`EpisodeExporter` and, inside an env, by
:class:`imap.transforms.rosbag.RosbagRecorder`. ``docs/ros.md`` says how to play the results.

Layout of one exported episode (a directory, written into ``.<name>.partial-*`` beside it and renamed
into place when complete, so an interrupted export leaves nothing half-written)::

    <path>/
      episode.bag              ROS 1 bag (rosbag format 2.0; LZ4 chunks with compress) format "ros1"
      episode_ros2/            ROS 2 bag (rosbag2 metadata version 8; MCAP storage by
                               default, or SQLite 3: RosExportConfig.ros2_storage)    format "ros2"
      flat/                    panoptic_mapping's flat dataset                         format "flat"
        000000_color.png  000000_depth.tiff  000000_segmentation.png  000000_pose.txt  ...
        timestamps.csv
      labels.csv               id -> class table in panoptic_mapping's CSV label format (always)
      panoptic_mapping.yaml    mapper parameters to merge over its flat_groundtruth.yaml (always)
      export.json              what was written: formats, topics, message counts, frames, K

Conventions (REP 103 / REP 105):
    * World frame ``world`` (configurable, e.g. to REP 105's ``map``): imap's world, z up, metres.
      It is the default ``global_frame_name`` of panoptic_mapping and ``world_frame`` of voxblox.
    * Camera frame ``camera_optical_frame``: the ``*_optical_frame`` convention of REP 103
      (x right, y down, z forward), the axes of imap's ``T_world_cam``. Its pose is one dynamic
      transform ``world -> camera_optical_frame`` per frame on ``/tf`` (no ``base_link``: imap's
      agent is a floating camera).
    * Time: frame ``i`` of the episode is stamped ``start_time_s + i / rate_hz`` (defaults 1 s and
      10 Hz). The start is not 0 because a ROS 1 stamp of 0 means "latest" to a tf lookup.
    * Intrinsics: ROS (``CameraInfo``, image_geometry) and panoptic_mapping (``camera.cpp``, lines
      206-213: ``x = (u - vx) * z / fx`` with integer ``u``) put pixel ``u``'s centre at ``u``; imap's
      ``K`` is SAPIEN's, whose pixel ``u`` covers ``[u, u + 1)`` (centre ``u + 0.5``, see
      :mod:`imap.mapping.frame`). The exported principal point is therefore ``cx - 0.5, cy - 0.5``
      (:func:`ros_intrinsics`), so that ROS back-projection gives exactly the points imap fuses.

Bag topics (``namespace`` ``/camera`` by default), all images stamped alike and in the camera frame:

    ======================================  ==========================  ============================
    topic                                   type                        content
    ======================================  ==========================  ============================
    ``/tf``                                 ``tf2_msgs/TFMessage``      ``world -> camera_optical_frame``
    ``/camera/color/image_raw``             ``sensor_msgs/Image``       ``rgb8``
    ``/camera/color/camera_info``           ``sensor_msgs/CameraInfo``  ``plumb_bob``, no distortion
    ``/camera/depth/image_raw``             ``sensor_msgs/Image``       ``32FC1``, metres along z, 0 = none
    ``/camera/depth/camera_info``           ``sensor_msgs/CameraInfo``  the same camera
    ``/camera/instance/image_raw``          ``sensor_msgs/Image``       ``mono16`` object ids, 0 = none
    ``/camera/depth/points`` (optional)     ``sensor_msgs/PointCloud2`` x y z rgb (float32), valid depth only
    ``/imap/labels``                        ``std_msgs/String``         ``labels.csv``'s text, once,
                                                                        latched (ROS 1) / transient
                                                                        local (ROS 2)
    ======================================  ==========================  ============================

The flat dataset follows the reader, ``panoptic_mapping_utils/src/flat_dataset/flat_data_player.py``
of ethz-asl/panoptic_mapping (commit 3926396d92f6e3255748ced61f5519c9b102570f):

    * ``timestamps.csv``: header ``ImageID,TimeStamp``, then ``<id>,<stamp in ns>`` (lines 48-60:
      ``float(row[1]) / 1e9``); ids are ``%06d`` as its ``extract_data_from_bag.py`` writes them.
    * ``<id>_color.png``: 8-bit RGB PNG (read with ``cv2.imread``, published ``bgr8``: lines 118-119).
    * ``<id>_depth.tiff``: float32 TIFF in metres (read with PIL, published ``32FC1``: lines 152-153;
      the mapper's ``camera.max_range`` is in metres).
    * ``<id>_segmentation.png``: 8-bit single-channel PNG of ids, 0 = none (``cv2.imread`` then
      channel 0, published ``8UC1``: lines 125-126), so ids must be below 256 for this format.
    * ``<id>_pose.txt``: 16 whitespace-separated numbers, the row-major 4x4 pose of the sensor in the
      global frame (lines 159-168: sent as tf ``global_frame_name -> sensor_frame_name``) — imap's
      ``T_world_cam`` in optical axes, which panoptic_mapping's camera model expects (z forward).

``labels.csv`` has the columns panoptic_mapping's ``CsvLabelHandler`` requires
(``panoptic_mapping/src/labels/csv_label_handler.cpp`` lines 43-45: ``InstanceID, ClassID,
PanopticID, R, G, B, Name, Size``; extra columns are ignored there, ``io::ignore_extra_column``) and
adds ``Category, Kind``. ``InstanceID`` is imap's instance id; ``ClassID`` the index of the category
among this episode's sorted categories; ``PanopticID`` 1 for movable objects and doors/drawers
(things), 0 for the room and furniture (background); ``Size`` ``S``/``M``/``L`` (objects, parts,
background), which picks the instance voxel size in its semantic submap allocator.
"""

from __future__ import annotations

import csv
import functools
import io
import json
import math
import os
import shutil
import tempfile
import weakref
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterable, Sequence

import numpy as np

FORMATS: tuple[str, ...] = ("ros1", "ros2", "flat")
ROS2_STORAGES: tuple[str, ...] = ("mcap", "sqlite3")
#: rosbag2 metadata version written (rosbags 0.11 writes 8 or 9; 8 is the older of the two, read by
#: ROS 2 Iron and later; see docs/ros.md for Humble).
ROS2_BAG_VERSION = 8

ROS1_BAG = "episode.bag"
ROS2_BAG = "episode_ros2"
FLAT_DIR = "flat"
LABELS_FILE = "labels.csv"
PANOPTIC_CONFIG_FILE = "panoptic_mapping.yaml"
MANIFEST_FILE = "export.json"

LABEL_COLUMNS: tuple[str, ...] = ("InstanceID", "ClassID", "PanopticID", "R", "G", "B", "Name", "Size",
                                  "Category", "Kind")
#: panoptic_mapping's PanopticID column: 1 = instance ("thing"), 0 = background ("stuff")
PANOPTIC_ID = {"object": 1, "part": 1, "fixture": 0, "structure": 0}
#: its Size column: S / M / L pick small/medium/large_instance_voxel_size (background ignores it)
LABEL_SIZE = {"object": "S", "part": "M", "fixture": "L", "structure": "L"}

_FLOAT32 = 7  # sensor_msgs/PointField.FLOAT32


# ---------------------------------------------------------------------------------- configuration
@dataclass(frozen=True)
class RosExportConfig:
    """What to write and how to name it.

    Attributes:
        formats: any of ``"ros1"``, ``"ros2"``, ``"flat"``.
        rate_hz: frames per second of the timestamps (frame ``i`` at ``start_time_s + i / rate_hz``).
        start_time_s: stamp of frame 0 (> 0: a ROS 1 stamp of 0 means "latest" to tf).
        world_frame: the fixed frame (REP 105 ``map``-like; ``world`` matches panoptic_mapping's and
            voxblox's defaults).
        camera_frame: the camera's optical frame (REP 103 ``*_optical_frame``: x right, y down, z forward).
        namespace: prefix of the camera topics.
        ros2_storage: ``"mcap"`` (one self-describing file, ROS 2's default storage since Iron) or
            ``"sqlite3"`` (the default of Humble, which needs ``ros-humble-rosbag2-storage-mcap`` for MCAP).
        pointcloud: also write ``<namespace>/depth/points`` (``sensor_msgs/PointCloud2``, x y z rgb in
            the camera frame), the input voxblox subscribes to.
        compress: compress the bags: LZ4 chunks (ROS 1), zstd MCAP chunks or, with SQLite 3, zstd
            per message (ROS 2) — formats ``rosbag play`` / ``ros2 bag play`` read as they are.
    """

    formats: tuple[str, ...] = FORMATS
    rate_hz: float = 10.0
    start_time_s: float = 1.0
    world_frame: str = "world"
    camera_frame: str = "camera_optical_frame"
    namespace: str = "/camera"
    ros2_storage: str = "mcap"
    pointcloud: bool = False
    compress: bool = False

    def __post_init__(self) -> None:
        formats = (self.formats,) if isinstance(self.formats, str) else tuple(self.formats)
        object.__setattr__(self, "formats", formats)
        bad = [f for f in formats if f not in FORMATS]
        if bad or not formats or len(set(formats)) != len(formats):
            raise ValueError(f"formats must be distinct names out of {', '.join(FORMATS)}, got {list(formats)}")
        for name in ("rate_hz", "start_time_s"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v <= 0:
                raise ValueError(f"{name} must be a number > 0, got {v!r}")
        for name in ("world_frame", "camera_frame"):
            v = getattr(self, name)
            if not isinstance(v, str) or not v or v.startswith("/") or any(c.isspace() for c in v):
                raise ValueError(f"{name} must be a tf2 frame name (non-empty, no leading '/', no spaces), got {v!r}")
        if self.world_frame == self.camera_frame:
            raise ValueError(f"world_frame and camera_frame must differ, both are {self.world_frame!r}")
        ns = self.namespace
        if not isinstance(ns, str) or not ns.startswith("/") or ns.endswith("/") or any(c.isspace() for c in ns):
            raise ValueError(f"namespace must look like '/camera' (leading '/', no trailing '/'), got {ns!r}")
        for name in ("pointcloud", "compress"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"{name} must be True or False, got {getattr(self, name)!r}")
        if self.ros2_storage not in ROS2_STORAGES:
            raise ValueError(f"ros2_storage must be one of {', '.join(ROS2_STORAGES)}, got {self.ros2_storage!r}")

    def topics(self) -> dict[str, str]:
        """``{role: topic}`` of the bag topics (roles: tf, color, color_info, depth, depth_info,
        instance, labels and, with ``pointcloud``, points)."""
        ns = self.namespace
        out = {"tf": "/tf", "color": f"{ns}/color/image_raw", "color_info": f"{ns}/color/camera_info",
               "depth": f"{ns}/depth/image_raw", "depth_info": f"{ns}/depth/camera_info",
               "instance": f"{ns}/instance/image_raw", "labels": "/imap/labels"}
        if self.pointcloud:
            out["points"] = f"{ns}/depth/points"
        return out

    def stamp_ns(self, step: int) -> int:
        """The stamp of frame ``step`` in nanoseconds."""
        return int(round(self.start_time_s * 1e9)) + int(round(step * 1e9 / self.rate_hz))


@dataclass(frozen=True)
class Label:
    """One row of the id -> class table.

    Attributes:
        id: the instance id in the segmentation images (> 0).
        name: unique name (``"Apple_2"``, ``"cabinet_3/door0"``).
        category: class name (``"Apple"``, ``"CabinetDoor"``).
        kind: ``"object"``, ``"part"``, ``"fixture"`` or ``"structure"`` (imap's ground-truth kinds).
        color: display colour (R, G, B), 0..255.
    """

    id: int
    name: str
    category: str
    kind: str
    color: tuple[int, int, int] = (80, 80, 80)


def labels_csv(labels: Iterable[Label]) -> str:
    """The label table as panoptic_mapping's CSV (see the module docstring), sorted by id.

    Raises:
        ValueError: a bad id, a duplicate id, an unknown kind, or a text field its CSV reader cannot
            hold (it splits on ``,`` and has no quoting).
    """
    labels = sorted(labels, key=lambda lb: lb.id)
    classes = {c: i for i, c in enumerate(sorted({lb.category for lb in labels}))}
    seen: set[int] = set()
    out = io.StringIO()
    w = csv.writer(out, lineterminator="\n")
    w.writerow(LABEL_COLUMNS)
    for lb in labels:
        if isinstance(lb.id, bool) or not isinstance(lb.id, (int, np.integer)) or lb.id <= 0 or lb.id in seen:
            raise ValueError(f"label ids must be distinct integers > 0, got {lb.id!r}")
        seen.add(int(lb.id))
        if lb.kind not in PANOPTIC_ID:
            raise ValueError(f"label {lb.id}: kind must be one of {', '.join(PANOPTIC_ID)}, got {lb.kind!r}")
        for field in (lb.name, lb.category):
            if not field or any(c in field for c in ',"\n\r') or field != field.strip():
                raise ValueError(f"label {lb.id}: {field!r} cannot go into panoptic_mapping's CSV "
                                 f"(non-empty, no commas, quotes, newlines or outer spaces)")
        r, g, b = (int(c) for c in lb.color)
        w.writerow([int(lb.id), classes[lb.category], PANOPTIC_ID[lb.kind], r, g, b, lb.name,
                    LABEL_SIZE[lb.kind], lb.category, lb.kind])
    return out.getvalue()


# ---------------------------------------------------------------------------------- geometry
def ros_intrinsics(K: Any) -> np.ndarray:
    """imap/SAPIEN ``K`` (pixel centres at ``u + 0.5``) -> the ROS ``K`` (centres at ``u``), float64."""
    from imap.geometry import PIXEL_CENTRE

    K = np.array(K, dtype=np.float64).reshape(3, 3)
    K[0, 2] -= PIXEL_CENTRE
    K[1, 2] -= PIXEL_CENTRE
    return K


def quaternion_xyzw(R: Any) -> np.ndarray:
    """Unit quaternion ``(x, y, z, w)`` of a 3x3 rotation matrix (``w >= 0``).

    Shepperd's method on the largest diagonal term; written here because it is the only rotation
    conversion this module needs (no SciPy dependency for it).
    """
    R = np.asarray(R, dtype=np.float64).reshape(3, 3)
    t = np.trace(R)
    if t > 0:
        s = 2.0 * math.sqrt(1.0 + t)
        q = [(R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s, 0.25 * s]
    elif R[0, 0] >= R[1, 1] and R[0, 0] >= R[2, 2]:
        s = 2.0 * math.sqrt(max(1.0 + R[0, 0] - R[1, 1] - R[2, 2], 1e-300))
        q = [0.25 * s, (R[0, 1] + R[1, 0]) / s, (R[0, 2] + R[2, 0]) / s, (R[2, 1] - R[1, 2]) / s]
    elif R[1, 1] >= R[2, 2]:
        s = 2.0 * math.sqrt(max(1.0 + R[1, 1] - R[0, 0] - R[2, 2], 1e-300))
        q = [(R[0, 1] + R[1, 0]) / s, 0.25 * s, (R[1, 2] + R[2, 1]) / s, (R[0, 2] - R[2, 0]) / s]
    else:
        s = 2.0 * math.sqrt(max(1.0 + R[2, 2] - R[0, 0] - R[1, 1], 1e-300))
        q = [(R[0, 2] + R[2, 0]) / s, (R[1, 2] + R[2, 1]) / s, 0.25 * s, (R[1, 0] - R[0, 1]) / s]
    q = np.asarray(q)
    q /= np.linalg.norm(q)
    return -q if q[3] < 0 else q


def rotation_from_quaternion(xyzw: Any) -> np.ndarray:
    """3x3 rotation matrix of a quaternion ``(x, y, z, w)`` (normalised first)."""
    x, y, z, w = np.asarray(xyzw, dtype=np.float64) / np.linalg.norm(xyzw)
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def back_project(depth_m: np.ndarray, K_ros: np.ndarray, T_world_cam: np.ndarray,
                 pixels: np.ndarray | None = None) -> np.ndarray:
    """World points of pixels (ROS convention: centre of pixel ``(u, v)`` at ``(u, v)``).

    Args:
        depth_m: (H, W) metres along z.
        K_ros: (3, 3) ROS intrinsics (:func:`ros_intrinsics`).
        T_world_cam: (4, 4) camera (optical) -> world.
        pixels: (N, 2) integer ``(u, v)``; all pixels with depth > 0 if ``None``.

    Returns:
        (N, 3) float64 world points.
    """
    if pixels is None:
        v, u = np.nonzero(depth_m > 0)
    else:
        u, v = np.asarray(pixels)[:, 0], np.asarray(pixels)[:, 1]
    z = depth_m[v, u].astype(np.float64)
    p = np.stack([(u - K_ros[0, 2]) / K_ros[0, 0] * z, (v - K_ros[1, 2]) / K_ros[1, 1] * z, z])
    T = np.asarray(T_world_cam, dtype=np.float64)
    return (T[:3, :3] @ p + T[:3, 3:]).T


# ---------------------------------------------------------------------------------- output paths
def check_output_path(path: str | Path, overwrite: bool = False) -> Path:
    """Check that an export can go to ``path``; returns it absolute. Nothing is created.

    Raises:
        ValueError: (one line) ``path`` exists and ``overwrite`` is False; it exists and is not a
            previous export (no ``export.json``: never deleted); or its parent cannot be created or
            written.
    """
    if path is None or str(path).strip() == "":
        raise ValueError("the export path is empty")
    p = Path(path).expanduser().absolute()
    if p.exists() or p.is_symlink():
        if not overwrite:
            raise ValueError(f"{p} already exists (pass --overwrite / overwrite=True to replace it)")
        if not p.is_dir() or p.is_symlink() or not (p / MANIFEST_FILE).is_file():
            raise ValueError(f"{p} exists and is not an imap ROS export (no {MANIFEST_FILE} in it); "
                             f"refusing to replace it, choose another path")
    anc = p.parent
    while not anc.exists():
        anc = anc.parent
    if not anc.is_dir():
        raise ValueError(f"cannot create {p}: {anc} is not a directory")
    if not os.access(anc, os.W_OK | os.X_OK):
        raise ValueError(f"cannot create {p}: {anc} is not writable")
    return p


def _replace_dir(src: Path, dst: Path) -> None:
    """Move the finished directory ``src`` to ``dst``, replacing a previous export there."""
    if dst.exists():
        old = Path(tempfile.mkdtemp(dir=dst.parent, prefix=f".{dst.name}.old-"))
        os.replace(dst, old / dst.name)
        os.replace(src, dst)
        shutil.rmtree(old, ignore_errors=True)
    else:
        os.replace(src, dst)


def dir_size_mb(path: str | Path) -> float:
    """Total size of the files under ``path`` (or of the file) in MB (10^6 bytes)."""
    p = Path(path)
    if p.is_file():
        return p.stat().st_size / 1e6
    return sum(f.stat().st_size for f in p.rglob("*") if f.is_file()) / 1e6


# ---------------------------------------------------------------------------------- bag writers
@functools.lru_cache(maxsize=2)
def _typestore(ros1: bool):
    """rosbags' Noetic or Humble type store (one per process: it caches its generated serialisers).

    Humble's definitions of these messages are identical (same RIHS01 hashes) in later distros.
    """
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    store = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_HUMBLE)
    if "tf2_msgs/msg/TFMessage" not in store.types:
        # rosbags' Noetic store lacks tf2_msgs; this is the one line of tf2_msgs/msg/TFMessage.msg
        store.register(get_types_from_msg("geometry_msgs/TransformStamped[] transforms", "tf2_msgs/msg/TFMessage"))
    return store


class _BagSink:
    """ROS 1 or ROS 2 bag of the frames, messages built from rosbags' own type store."""

    def __init__(self, path: Path, ros1: bool, cfg: RosExportConfig, labels_text: str) -> None:
        self.ros1, self.cfg, self.labels_text = ros1, cfg, labels_text
        self.store = _typestore(ros1)
        self.T = self.store.types
        self.serialize = self.store.serialize_ros1 if ros1 else self.store.serialize_cdr
        if ros1:
            from rosbags.rosbag1 import Writer

            self.writer = Writer(path)
            if cfg.compress:
                self.writer.set_compression(Writer.CompressionFormat.LZ4)
        else:
            from rosbags.rosbag2 import CompressionFormat, CompressionMode, StoragePlugin, Writer

            mcap = cfg.ros2_storage == "mcap"
            self.writer = Writer(path, version=ROS2_BAG_VERSION,
                                 storage_plugin=StoragePlugin.MCAP if mcap else StoragePlugin.SQLITE3)
            if cfg.compress:  # rosbag2 refuses per-message compression with MCAP: compress its chunks instead
                self.writer.set_compression(CompressionMode.STORAGE if mcap else CompressionMode.MESSAGE,
                                            CompressionFormat.ZSTD)
        self.writer.open()
        self.path = path
        self.conns: dict[str, Any] = {}
        self.counts: dict[str, int] = {}
        types = {"tf": "tf2_msgs/msg/TFMessage", "color": "sensor_msgs/msg/Image",
                 "color_info": "sensor_msgs/msg/CameraInfo", "depth": "sensor_msgs/msg/Image",
                 "depth_info": "sensor_msgs/msg/CameraInfo", "instance": "sensor_msgs/msg/Image",
                 "labels": "std_msgs/msg/String", "points": "sensor_msgs/msg/PointCloud2"}
        for role, topic in cfg.topics().items():
            kw: dict[str, Any] = {"typestore": self.store}
            if role == "labels":  # one message: let late subscribers get it
                if ros1:
                    kw["latching"] = 1
                else:
                    kw["offered_qos_profiles"] = [_transient_local_qos()]
            self.conns[role] = self.writer.add_connection(topic, types[role], **kw)
            self.counts[topic] = 0
        self._labels_written = False

    def _put(self, role: str, stamp: int, msg: Any) -> None:
        conn = self.conns[role]
        self.writer.write(conn, stamp, self.serialize(msg, conn.msgtype))
        self.counts[conn.topic] += 1

    def _header(self, stamp: int, frame: str, seq: int) -> Any:
        t = self.T["builtin_interfaces/msg/Time"](sec=stamp // 1_000_000_000, nanosec=stamp % 1_000_000_000)
        if self.ros1:
            return self.T["std_msgs/msg/Header"](seq=seq, stamp=t, frame_id=frame)
        return self.T["std_msgs/msg/Header"](stamp=t, frame_id=frame)

    def _image(self, header: Any, arr: np.ndarray, encoding: str) -> Any:
        H, W = arr.shape[:2]
        data = np.ascontiguousarray(arr).reshape(-1).view(np.uint8)
        return self.T["sensor_msgs/msg/Image"](header=header, height=H, width=W, encoding=encoding,
                                               is_bigendian=0, step=data.size // H, data=data)

    def _camera_info(self, header: Any, K_ros: np.ndarray, H: int, W: int) -> Any:
        P = np.zeros((3, 4))
        P[:, :3] = K_ros
        roi = self.T["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0, do_rectify=False)
        mats = {"D": np.zeros(5), "K": K_ros.reshape(-1).copy(), "R": np.eye(3).reshape(-1), "P": P.reshape(-1)}
        if not self.ros1:  # ROS 2 spells the matrices in lower case
            mats = {k.lower(): v for k, v in mats.items()}
        return self.T["sensor_msgs/msg/CameraInfo"](header=header, height=H, width=W, distortion_model="plumb_bob",
                                                    binning_x=0, binning_y=0, roi=roi, **mats)

    def _tf(self, header: Any, T_world_cam: np.ndarray) -> Any:
        T = self.T
        t, q = T_world_cam[:3, 3], quaternion_xyzw(T_world_cam[:3, :3])
        tr = T["geometry_msgs/msg/Transform"](
            translation=T["geometry_msgs/msg/Vector3"](x=float(t[0]), y=float(t[1]), z=float(t[2])),
            rotation=T["geometry_msgs/msg/Quaternion"](x=float(q[0]), y=float(q[1]), z=float(q[2]), w=float(q[3])))
        ts = T["geometry_msgs/msg/TransformStamped"](header=header, child_frame_id=self.cfg.camera_frame, transform=tr)
        return T["tf2_msgs/msg/TFMessage"](transforms=[ts])

    def _points(self, header: Any, rgb: np.ndarray, depth_m: np.ndarray, K_ros: np.ndarray) -> Any:
        v, u = np.nonzero(depth_m > 0)
        z = depth_m[v, u].astype(np.float32)
        rec = np.empty(len(z), dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("rgb", "<u4")])
        rec["x"] = (u - K_ros[0, 2]) / K_ros[0, 0] * z
        rec["y"] = (v - K_ros[1, 2]) / K_ros[1, 1] * z
        rec["z"] = z
        c = rgb[v, u].astype(np.uint32)
        rec["rgb"] = (c[:, 0] << 16) | (c[:, 1] << 8) | c[:, 2]  # PCL's packed float "rgb"
        PF = self.T["sensor_msgs/msg/PointField"]
        fields = [PF(name=n, offset=4 * i, datatype=_FLOAT32, count=1) for i, n in enumerate(("x", "y", "z", "rgb"))]
        data = rec.view(np.uint8).reshape(-1)
        return self.T["sensor_msgs/msg/PointCloud2"](header=header, height=1, width=len(z), fields=fields,
                                                     is_bigendian=False, point_step=16, row_step=16 * len(z),
                                                     data=data, is_dense=True)

    def write(self, seq: int, stamp: int, rgb: np.ndarray, depth_m: np.ndarray, instance16: np.ndarray,
              K_ros: np.ndarray, T_world_cam: np.ndarray) -> None:
        cam, H, W = self.cfg.camera_frame, depth_m.shape[0], depth_m.shape[1]
        if not self._labels_written:  # once, at the first frame's stamp
            self._put("labels", stamp, self.T["std_msgs/msg/String"](data=self.labels_text))
            self._labels_written = True
        self._put("tf", stamp, self._tf(self._header(stamp, self.cfg.world_frame, seq), T_world_cam))
        h = self._header(stamp, cam, seq)
        info = self._camera_info(h, K_ros, H, W)
        self._put("color_info", stamp, info)
        self._put("color", stamp, self._image(h, rgb, "rgb8"))
        self._put("depth_info", stamp, info)
        self._put("depth", stamp, self._image(h, depth_m.astype("<f4", copy=False), "32FC1"))
        self._put("instance", stamp, self._image(h, instance16, "mono16"))
        if self.cfg.pointcloud:
            self._put("points", stamp, self._points(h, rgb, depth_m, K_ros))

    def close(self) -> None:
        self.writer.close()

    def abort(self) -> None:
        try:
            self.writer.abort()
        except Exception:  # the directory is removed anyway
            pass


def _transient_local_qos():
    from rosbags.interfaces import (Qos, QosDurability, QosHistory, QosLiveliness, QosReliability,
                                    QosTime)

    zero = QosTime(0, 0)
    return Qos(QosHistory.KEEP_LAST, 1, QosReliability.RELIABLE, QosDurability.TRANSIENT_LOCAL, zero, zero,
               QosLiveliness.AUTOMATIC, zero, False)


class _FlatSink:
    """panoptic_mapping's flat dataset (see the module docstring for names, encodings and units)."""

    def __init__(self, path: Path) -> None:
        path.mkdir()
        self.path = path
        self.stamps: list[tuple[str, int]] = []

    def write(self, seq: int, stamp: int, rgb: np.ndarray, depth_m: np.ndarray, instance8: np.ndarray,
              T_world_cam: np.ndarray) -> None:
        from PIL import Image

        image_id = f"{seq:06d}"
        base = self.path / image_id
        Image.fromarray(np.ascontiguousarray(rgb), "RGB").save(f"{base}_color.png", compress_level=1)
        Image.fromarray(np.ascontiguousarray(depth_m, dtype=np.float32), "F").save(f"{base}_depth.tiff")
        Image.fromarray(np.ascontiguousarray(instance8), "L").save(f"{base}_segmentation.png", compress_level=1)
        # %.9g: exact for imap's float32 poses
        rows = "\n".join(" ".join(f"{x:.9g}" for x in row) for row in np.asarray(T_world_cam, np.float64))
        Path(f"{base}_pose.txt").write_text(rows + "\n")
        self.stamps.append((image_id, stamp))

    def close(self) -> None:
        with open(self.path / "timestamps.csv", "w", newline="") as f:
            w = csv.writer(f, lineterminator="\n")
            w.writerow(["ImageID", "TimeStamp"])
            w.writerows(self.stamps)


# ---------------------------------------------------------------------------------- the exporter
class EpisodeExporter:
    """Write one episode, frame by frame, in the configured formats (see the module docstring).

    Everything goes into a temporary directory beside ``path``; :meth:`close` finishes the files
    and renames it to ``path``, :meth:`abort` (or an exception inside ``with``, or garbage
    collection of an unfinished exporter) removes it.

    Args:
        path: the episode's output directory (must not exist unless ``overwrite``; an existing one is
            replaced only if it is a previous export).
        labels: the id -> class table (:class:`Label`), e.g. from the kitchen's ground truth.
        config: formats, rate, frame names, topics (:class:`RosExportConfig` or its fields as a dict).
        overwrite: replace a previous export at ``path``.
        depth_range_m: ``(min, max)`` integration range written to ``panoptic_mapping.yaml``.

    Raises:
        ValueError: bad config, bad path (see :func:`check_output_path`), or labels that the chosen
            formats cannot hold (ids >= 256 with ``"flat"``), before anything is written.

    Examples:
        >>> import numpy as np, tempfile, pathlib
        >>> out = pathlib.Path(tempfile.mkdtemp()) / "ep"
        >>> K = np.array([[40.0, 0, 40], [0, 40.0, 40], [0, 0, 1]])
        >>> with EpisodeExporter(out, [Label(1, "box_0", "Box", "object")], {"formats": ["flat"]}) as ex:
        ...     ex.write(0, np.zeros((80, 80, 3), np.uint8), np.ones((80, 80), np.float32),
        ...              np.ones((80, 80), np.int32), K, np.eye(4))
        >>> sorted(p.name for p in (out / "flat").iterdir())[:2]
        ['000000_color.png', '000000_depth.tiff']
    """

    def __init__(self, path: str | Path, labels: Sequence[Label], config: RosExportConfig | dict | None = None,
                 overwrite: bool = False, depth_range_m: tuple[float, float] = (0.1, 5.0)) -> None:
        self.config = config if isinstance(config, RosExportConfig) else RosExportConfig(**dict(config or {}))
        self.path = check_output_path(path, overwrite)
        self.overwrite = bool(overwrite)
        self.labels = list(labels)
        self.labels_text = labels_csv(self.labels)
        self._max_id = 255 if "flat" in self.config.formats else 65535
        big = [lb.id for lb in self.labels if lb.id > self._max_id]
        if big:
            raise ValueError(f"label ids {big[:5]} exceed {self._max_id}, the largest id the "
                             f"{'flat dataset (8-bit PNG)' if self._max_id == 255 else 'mono16 images'} can hold")
        lo, hi = (float(x) for x in depth_range_m)
        if not 0 <= lo < hi:
            raise ValueError(f"depth_range_m must be (min, max) with 0 <= min < max, got {depth_range_m!r}")
        self.depth_range_m = (lo, hi)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.tmp = Path(tempfile.mkdtemp(dir=self.path.parent, prefix=f".{self.path.name}.partial-"))
        self._cleanup = weakref.finalize(self, shutil.rmtree, str(self.tmp), True)
        self._sinks: dict[str, Any] = {}
        self._last_step = -1
        self._shape: tuple[int, int] | None = None
        self._K: np.ndarray | None = None
        self.frames = 0
        self.state = "open"  # -> "done" | "aborted"

    # ------------------------------------------------------------------ writing
    def _open(self) -> None:
        try:
            for fmt in self.config.formats:
                if fmt == "ros1":
                    self._sinks[fmt] = _BagSink(self.tmp / ROS1_BAG, True, self.config, self.labels_text)
                elif fmt == "ros2":
                    self._sinks[fmt] = _BagSink(self.tmp / ROS2_BAG, False, self.config, self.labels_text)
                else:
                    self._sinks[fmt] = _FlatSink(self.tmp / FLAT_DIR)
        except BaseException:
            self.abort()
            raise

    def write(self, step: int, rgb: Any, depth_m: Any, instance: Any, K: Any, T_world_cam: Any) -> None:
        """Add frame ``step`` (stamped ``config.stamp_ns(step)``).

        Args:
            step: frame index in the episode (0 = the reset frame), increasing from call to call.
            rgb: (H, W, 3) uint8.
            depth_m: (H, W) float32 metres along the camera z axis; 0 = no depth.
            instance: (H, W) integer ids, 0 = none (below 65536; below 256 with ``"flat"``).
            K: (3, 3) imap/SAPIEN intrinsics (pixel centres at ``u + 0.5``).
            T_world_cam: (4, 4) camera -> world, OpenCV optical axes.

        Raises:
            ValueError: wrong shapes or dtypes, a step not above the last one, ids out of range,
                intrinsics or image size that changed within the episode.
        """
        if self.state != "open":
            raise RuntimeError(f"this export is {self.state}; start a new EpisodeExporter")
        if isinstance(step, bool) or not isinstance(step, (int, np.integer)) or step <= self._last_step:
            raise ValueError(f"step must be an integer above the last one ({self._last_step}), got {step!r}")
        rgb, depth_m, instance = np.asarray(rgb), np.asarray(depth_m), np.asarray(instance)
        K, T = np.asarray(K, np.float64), np.asarray(T_world_cam, np.float64)
        if depth_m.ndim != 2 or depth_m.dtype != np.float32:
            raise ValueError(f"depth_m must be (H, W) float32, got {depth_m.shape} {depth_m.dtype}")
        H, W = depth_m.shape
        if rgb.shape != (H, W, 3) or rgb.dtype != np.uint8:
            raise ValueError(f"rgb must be ({H}, {W}, 3) uint8, got {rgb.shape} {rgb.dtype}")
        if instance.shape != (H, W) or instance.dtype.kind not in "iu":
            raise ValueError(f"instance must be ({H}, {W}) integers, got {instance.shape} {instance.dtype}")
        if K.shape != (3, 3) or T.shape != (4, 4):
            raise ValueError(f"K must be (3, 3) and T_world_cam (4, 4), got {K.shape}, {T.shape}")
        lo, hi = (int(instance.min()), int(instance.max())) if instance.size else (0, 0)
        if lo < 0 or hi > self._max_id:
            raise ValueError(f"instance ids must be in 0..{self._max_id} for formats {list(self.config.formats)}, "
                             f"frame {step} has {lo}..{hi}")
        if self._shape is None:
            self._shape, self._K = (H, W), K.copy()
            self._open()
        elif (H, W) != self._shape or not np.array_equal(K, self._K):
            raise ValueError(f"frame {step}: the image size or K changed within the episode "
                             f"(the flat dataset and panoptic_mapping.yaml hold one camera)")
        stamp = self.config.stamp_ns(int(step))
        K_ros = ros_intrinsics(K)
        inst16 = instance.astype("<u2", copy=False)
        try:
            for fmt, sink in self._sinks.items():
                if fmt == "flat":
                    sink.write(int(step), stamp, rgb, depth_m, instance.astype(np.uint8, copy=False), T)
                else:
                    sink.write(int(step), stamp, rgb, depth_m, inst16, K_ros, T)
        except BaseException:  # an error or an interrupt mid-frame: the files are incomplete
            self.abort()
            raise
        self._last_step = int(step)
        self.frames += 1

    # ------------------------------------------------------------------ finishing
    def _panoptic_yaml(self) -> str:
        H, W = self._shape
        K = ros_intrinsics(self._K)
        lo, hi = self.depth_range_m
        return (
            "# Written by imap (imap/io/ros.py) for this episode. Load it after panoptic_mapping's\n"
            "# config/mapper/flat_groundtruth.yaml (a second <rosparam> overrides these keys); see docs/ros.md.\n"
            f"global_frame_name: {self.config.world_frame}\n"
            "labels:\n"
            "  type: csv\n"
            f"  file_name: {json.dumps(str(self.path / LABELS_FILE))}\n"
            "camera:  # ROS convention: pixel centres at integer u, v (imap's cx, cy minus 0.5)\n"
            f"  width: {W}\n  height: {H}\n"
            f"  vx: {float(K[0, 2])!r}\n  vy: {float(K[1, 2])!r}\n  fx: {float(K[0, 0])!r}\n  fy: {float(K[1, 1])!r}\n"
            f"  max_range: {hi!r}  # m\n  min_range: {lo!r}\n"
            "id_tracker:\n"
            "  type: ground_truth  # imap's instance ids are persistent ground-truth ids (labels.csv)\n"
        )

    def _manifest(self) -> dict:
        out: dict[str, Any] = {
            "format_version": 1,
            "formats": list(self.config.formats),
            "frames": self.frames,
            "rate_hz": self.config.rate_hz,
            "start_time_s": self.config.start_time_s,
            "world_frame": self.config.world_frame,
            "camera_frame": self.config.camera_frame,
            "image_size": list(self._shape) if self._shape else None,
            "K_ros": ros_intrinsics(self._K).tolist() if self._K is not None else None,
            "labels": len(self.labels),
            "files": {"labels": LABELS_FILE, "panoptic_mapping": PANOPTIC_CONFIG_FILE},
        }
        if "ros1" in self._sinks or "ros2" in self._sinks:
            out["topics"] = self.config.topics()
            out["compressed"] = self.config.compress
        if "ros1" in self._sinks:
            out["files"]["ros1"] = ROS1_BAG
            out["ros1_message_counts"] = self._sinks["ros1"].counts
        if "ros2" in self._sinks:
            out["files"]["ros2"] = ROS2_BAG
            out["ros2_storage"] = self.config.ros2_storage
            out["ros2_bag_version"] = ROS2_BAG_VERSION
            out["ros2_message_counts"] = self._sinks["ros2"].counts
        if "flat" in self._sinks:
            out["files"]["flat"] = FLAT_DIR
        return out

    def close(self) -> Path:
        """Finish every file and move the episode to ``path``; returns ``path``.

        Raises:
            ValueError: no frame was written (nothing is left behind), or ``path`` appeared meanwhile
                and ``overwrite`` is False.
        """
        if self.state == "done":
            return self.path
        if self.state == "aborted":
            raise RuntimeError("this export was aborted")
        try:
            if not self.frames:
                raise ValueError(f"no frame was written for {self.path}; nothing exported")
            for sink in self._sinks.values():
                sink.close()
            (self.tmp / LABELS_FILE).write_text(self.labels_text)
            (self.tmp / PANOPTIC_CONFIG_FILE).write_text(self._panoptic_yaml())
            (self.tmp / MANIFEST_FILE).write_text(json.dumps(self._manifest(), indent=1) + "\n")
            check_output_path(self.path, self.overwrite)
            umask = os.umask(0)
            os.umask(umask)
            os.chmod(self.tmp, 0o777 & ~umask)  # mkdtemp made it private; give it a normal directory's mode
            _replace_dir(self.tmp, self.path)
        except BaseException:
            self.abort()
            raise
        self._cleanup.detach()
        self.state = "done"
        return self.path

    def abort(self) -> None:
        """Drop the unfinished episode (its temporary directory); nothing is left at ``path``."""
        if self.state != "open":
            return
        self.state = "aborted"
        for sink in self._sinks.values():
            if isinstance(sink, _BagSink):
                sink.abort()
        self._sinks = {}
        self._cleanup()

    def __enter__(self) -> EpisodeExporter:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()
