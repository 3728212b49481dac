"""Per-object panoptic mapping (in-process, no ROS).

Data flow per frame: :class:`Frame` + ``{id: ObjectState}`` ->
:class:`IdTracker` (ids -> submaps, change states) -> :class:`TsdfIntegrator` (masked depth and
colour into each visible object's Open3D ``VoxelBlockGrid``, plus a coarse :class:`FreeSpaceGrid`) ->
:class:`MapManager` (activity, change detection), run and timed by :class:`PanopticMapper`.

Examples:
    >>> from imap.mapping import PanopticMapper, MappingConfig
    >>> mapper = PanopticMapper(MappingConfig(object_voxel_size=0.02, frame="object"))
    >>> mapper.observed_voxels(1)
    0
"""

from imap.mapping.config import REWARD_ONLY, MappingConfig
from imap.mapping.frame import OBJECT_KINDS, Frame, ObjectKind, ObjectState, ObjectStates
from imap.mapping.integrator import TsdfIntegrator
from imap.mapping.manager import MapManager
from imap.mapping.mapper import (
    BACKGROUND_NEW_VOXELS,
    BACKGROUND_OBSERVED_VOXELS,
    FREE_VOXELS,
    NEW_FREE_VOXELS,
    NEW_VOXELS,
    OBJECTS,
    OBSERVED_VOXELS,
    PanopticMapper,
)
from imap.mapping.metrics import (
    accuracy,
    completeness,
    distance_to_mesh,
    evaluate_object,
    mesh_area,
    primitive_mesh,
    sample_mesh_points,
)
from imap.mapping.freespace import FreeSpaceGrid
from imap.mapping.quality_grid import QualityGrid, QualityMapConfig
from imap.mapping.store import BlockStore
from imap.mapping.submap import ChangeState, Submap, SubmapCollection, palette_color
from imap.mapping.tracker import FrameData, IdTracker

__all__ = [
    "BACKGROUND_NEW_VOXELS",
    "BACKGROUND_OBSERVED_VOXELS",
    "FREE_VOXELS",
    "NEW_FREE_VOXELS",
    "NEW_VOXELS",
    "OBJECTS",
    "OBJECT_KINDS",
    "OBSERVED_VOXELS",
    "REWARD_ONLY",
    "BlockStore",
    "ChangeState",
    "Frame",
    "FrameData",
    "FreeSpaceGrid",
    "IdTracker",
    "MapManager",
    "MappingConfig",
    "ObjectKind",
    "ObjectState",
    "ObjectStates",
    "PanopticMapper",
    "QualityGrid",
    "QualityMapConfig",
    "Submap",
    "SubmapCollection",
    "TsdfIntegrator",
    "accuracy",
    "completeness",
    "distance_to_mesh",
    "evaluate_object",
    "mesh_area",
    "palette_color",
    "primitive_mesh",
    "sample_mesh_points",
]
