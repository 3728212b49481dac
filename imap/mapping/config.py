"""Configuration of the panoptic mapper (one dataclass, validated on construction)."""

from __future__ import annotations

from dataclasses import asdict, dataclass

from imap.schema import MapperOptions


#: Mapper settings for a consumer that reads only object and part voxels (the ``voxel_gain`` reward in
#: training): no background submaps, free-space grid, change detection or colour. Objects and parts
#: are mapped exactly as with the defaults (same observed voxels, same gain), at about half the cost
#: in a kitchen. Evaluation and recordings keep the defaults (they score and show the background).
REWARD_ONLY = {"background_every": 0, "free_space_voxel_size": 0.0, "change_detection": False,
               "integrate_color": False}


@dataclass
class MappingConfig(MapperOptions):
    """Settings of :class:`~imap.mapping.PanopticMapper` and its stages: the options a config sets
    (:class:`imap.schema.MapperOptions`: ``frame``, ``object_voxel_size``, ``background_voxel_size``,
    ``min_distance_world``, documented and defaulted there) and the internal ones below.

    All lengths are metres. Invalid values raise ``ValueError`` on construction.

    Examples:
        >>> cfg = MappingConfig(object_voxel_size=0.03, frame="world")
        >>> round(cfg.truncation_m("object"), 3)
        0.09
        >>> MappingConfig(block_resolution=5)
        Traceback (most recent call last):
        ...
        ValueError: MappingConfig.block_resolution must be one of (4, 8, 16), got 5
    """

    truncation_voxels: float = 3.0
    """TSDF truncation distance in voxels of the submap (trunc = truncation_voxels * voxel_size)."""

    depth_min_m: float = 0.1
    """Pixels with depth below this (along camera z) are ignored."""

    depth_max_m: float = 5.0
    """Pixels with depth above this (along camera z) are ignored."""

    block_resolution: int = 4
    """Voxels per block edge of object and part grids (Open3D VoxelBlockGrid, block_resolution**3
    voxels per block). Open3D's integration visits every voxel of every touched block, so small
    blocks around thin truncation bands are faster: 4 was measured faster than 8 (see
    ``python -m imap.bench.mapping``). Must exceed ``truncation_voxels``."""

    background_block_resolution: int = 4
    """Voxels per block edge of background grids."""

    object_block_count: int = 1024
    """Initial block capacity of the block store that all object and part submaps share (each
    submap is a slot of one Open3D VoxelBlockGrid, see :mod:`imap.mapping.store`). 21 bytes per
    voxel with colour: 1.4 kB per block at resolution 4, so 1.4 MB; a small object uses 20-80
    blocks. The store grows by doubling when full. (Open3D's own defaults, 10000 blocks of 16**3,
    would preallocate ~800 MB per grid.)"""

    background_block_count: int = 4096
    """Initial block capacity of the block store shared by background submaps (5 cm voxels:
    a 6 x 6 m floor seen from all around needs ~2000 blocks at resolution 4)."""

    min_pixels: int = 4
    """An id needs at least this many valid pixels in a frame to be integrated (tracked)."""

    integrate_color: bool = True
    """Fuse RGB into the submaps (meshes coloured by the fused colour); costs 10-20 % of the frame time."""

    free_space_voxel_size: float = 0.1
    """Voxel edge of the coarse world-frame free-space grid; 0 disables free-space mapping."""

    free_space_rays: int = 400
    """About this many pixel rays (an even pixel stride, e.g. every 4th row and column at 80x80) are
    traced per frame into the free-space grid; the cost grows with it, not with the image size."""

    observed_band_voxels: float = 1.0
    """A voxel counts as *observed surface* once a measurement put it within this many voxels of the
    measured surface (|sdf| < band, weight > 0; exact definition in :mod:`imap.mapping.submap`)."""

    behind_truncation_voxels: float = 1.5
    """Asymmetric truncation: measurements more than this many voxels *behind* the measured surface
    are discarded (Open3D's symmetric truncation leaves false zero crossings just beyond object
    edges; measured: box accuracy 0.87 -> 1.0). ``>= truncation_voxels`` restores Open3D's."""

    background_bookkeeping: bool = True
    """Count observed voxels and apply the asymmetric truncation in background submaps too. Off,
    background submaps are plain Open3D TSDFs with ``observed_voxels`` always 0, and a frame
    costs ~0.6 ms less at 80x80 with a floor in view (the bookkeeping of ~50k voxels)."""

    background_every: int = 1
    """Integrate background submaps (room, furniture) in every this many frames (frame 0, k, 2k, ...
    of an episode); 0: never, only objects and parts are mapped (what ``voxel_gain`` counts), ~half
    the integration cost in a kitchen. Values above 1 change the background's numbers (SC); objects
    and parts are mapped identically for every value."""

    persistent_after: int = 3
    """A submap seen in at least this many frames becomes ``kPersistent`` while not seen."""

    deactivate_after_missed: int = 10
    """A submap not seen for this many consecutive frames becomes inactive."""

    change_detection: bool = True
    """Run change detection (``kAbsent``) on submaps that are not seen in a frame."""

    change_points: int = 256
    """Observed surface points kept per submap for change detection."""

    change_min_points: int = 8
    """Change detection needs at least this many surface points projecting into the view."""

    change_conflict_fraction: float = 0.5
    """A submap is ``kAbsent`` when this fraction of its visible points is contradicted by the frame."""

    mesh_weight_threshold: float = 0.5
    """Marching cubes and iso-surface points use voxels with weight > this (Open3D compares
    strictly: 0.5 = at least one measurement; Open3D's own default 3.0 drops once-seen surfaces)."""

    device: str = "CPU:0"
    """Open3D device of the voxel grids (CPU only for now)."""

    def __post_init__(self) -> None:
        def positive(name: str) -> None:
            value = getattr(self, name)
            if not isinstance(value, (int, float)) or isinstance(value, bool) or not value > 0:
                raise ValueError(f"MappingConfig.{name} must be a positive number, got {value!r}")

        for name in ("object_voxel_size", "background_voxel_size", "depth_max_m", "observed_band_voxels",
                     "behind_truncation_voxels", "mesh_weight_threshold"):
            positive(name)
        for name in ("object_block_count", "background_block_count",
                     "min_pixels", "free_space_rays", "persistent_after",
                     "deactivate_after_missed", "change_points", "change_min_points"):
            value = getattr(self, name)
            if not isinstance(value, int) or isinstance(value, bool) or value < 1:
                raise ValueError(f"MappingConfig.{name} must be an int >= 1, got {value!r}")
        if not (isinstance(self.truncation_voxels, (int, float)) and self.truncation_voxels >= 1.0):
            raise ValueError(f"MappingConfig.truncation_voxels must be >= 1, got {self.truncation_voxels!r}")
        for name in ("block_resolution", "background_block_resolution"):
            if getattr(self, name) not in (4, 8, 16):
                raise ValueError(f"MappingConfig.{name} must be one of (4, 8, 16), got {getattr(self, name)}")
            if self.truncation_voxels >= getattr(self, name):
                raise ValueError(
                    f"MappingConfig.truncation_voxels ({self.truncation_voxels}) must be below {name} "
                    f"({getattr(self, name)}): block allocation assumes the truncation band is thinner than a block"
                )
        if not 0.005 <= self.object_voxel_size <= 0.2:
            raise ValueError(
                f"MappingConfig.object_voxel_size must be in [0.005, 0.2] m (0.02–0.04 intended), "
                f"got {self.object_voxel_size}"
            )
        if self.background_voxel_size < self.object_voxel_size:
            raise ValueError(
                f"MappingConfig.background_voxel_size ({self.background_voxel_size}) must be >= "
                f"object_voxel_size ({self.object_voxel_size})"
            )
        if not self.observed_band_voxels <= self.behind_truncation_voxels:
            raise ValueError(
                f"MappingConfig.behind_truncation_voxels ({self.behind_truncation_voxels}) must be >= "
                f"observed_band_voxels ({self.observed_band_voxels})"
            )
        if self.observed_band_voxels > self.truncation_voxels:
            raise ValueError(
                f"MappingConfig.observed_band_voxels ({self.observed_band_voxels}) must be <= "
                f"truncation_voxels ({self.truncation_voxels})"
            )
        if isinstance(self.background_every, bool) or not isinstance(self.background_every, int) \
                or self.background_every < 0:
            raise ValueError(f"MappingConfig.background_every must be an int >= 0 (0: never), got {self.background_every!r}")
        for name in ("depth_min_m", "min_distance_world", "free_space_voxel_size", "change_conflict_fraction"):
            value = getattr(self, name)
            if not isinstance(value, (int, float)) or isinstance(value, bool):
                raise ValueError(f"MappingConfig.{name} must be a number, got {value!r}")
        if not 0.0 <= self.depth_min_m < self.depth_max_m:
            raise ValueError(
                f"MappingConfig needs 0 <= depth_min_m < depth_max_m, got {self.depth_min_m}, {self.depth_max_m}"
            )
        if self.frame not in ("object", "world"):
            raise ValueError(f"MappingConfig.frame must be 'object' or 'world', got {self.frame!r}")
        if self.min_distance_world < 0:
            raise ValueError(f"MappingConfig.min_distance_world must be >= 0, got {self.min_distance_world}")
        if self.free_space_voxel_size < 0:
            raise ValueError(
                f"MappingConfig.free_space_voxel_size must be >= 0 (0 disables), got {self.free_space_voxel_size}"
            )
        if not 0.0 < self.change_conflict_fraction <= 1.0:
            raise ValueError(
                f"MappingConfig.change_conflict_fraction must be in (0, 1], got {self.change_conflict_fraction}"
            )
        if not isinstance(self.device, str) or not self.device.upper().startswith("CPU"):
            raise ValueError(
                f"MappingConfig.device must be an Open3D CPU device like 'CPU:0', got {self.device!r} "
                "(observed-voxel accounting reads the grid buffers as numpy views)"
            )

    @staticmethod
    def voxel_class(kind: str) -> str:
        """``"background"`` for background submaps, ``"object"`` for objects and parts: the two voxel
        classes (sizes, block resolutions and block stores) of the map. Every per-kind setting below
        goes through this one rule."""
        return "background" if kind == "background" else "object"

    def voxel_size(self, kind: str) -> float:
        """Voxel edge for a submap of ``kind`` (``"object"``, ``"part"`` or ``"background"``)."""
        return self.background_voxel_size if self.voxel_class(kind) == "background" else self.object_voxel_size

    def resolution(self, kind: str) -> int:
        """Block resolution (voxels per block edge) for a submap of ``kind``."""
        return self.background_block_resolution if self.voxel_class(kind) == "background" else self.block_resolution

    def block_count(self, kind: str) -> int:
        """Initial block capacity for a submap of ``kind``."""
        return self.background_block_count if self.voxel_class(kind) == "background" else self.object_block_count

    def truncation_m(self, kind: str) -> float:
        """TSDF truncation distance in metres for a submap of ``kind``."""
        return self.truncation_voxels * self.voxel_size(kind)

    def to_dict(self) -> dict:
        """Plain-dict copy (for logging)."""
        return asdict(self)
