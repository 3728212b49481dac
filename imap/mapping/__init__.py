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

from imap import lazy_getattr

# name -> module, imported on first use (PEP 562): `import imap.mapping` (or one light module of it,
# e.g. `imap.mapping.config`) does not load Open3D (~1 s with the dash and plotly it imports) — a
# process that builds no mapper (a collector worker of a run without mapping, a CLI refusing an
# argument) never pays for it
_WHERE = {
    **dict.fromkeys(["REWARD_ONLY", "MappingConfig"], "imap.mapping.config"),
    **dict.fromkeys(["OBJECT_KINDS", "Frame", "ObjectKind", "ObjectState", "ObjectStates"], "imap.mapping.frame"),
    "TsdfIntegrator": "imap.mapping.integrator",
    "MapManager": "imap.mapping.manager",
    **dict.fromkeys(["BACKGROUND_NEW_VOXELS", "BACKGROUND_OBSERVED_VOXELS", "FREE_VOXELS", "NEW_FREE_VOXELS",
                     "NEW_VOXELS", "OBJECTS", "OBSERVED_VOXELS", "PanopticMapper"], "imap.mapping.mapper"),
    **dict.fromkeys(["accuracy", "completeness", "distance_to_mesh", "evaluate_object", "mesh_area",
                     "primitive_mesh", "sample_mesh_points"], "imap.mapping.metrics"),
    "FreeSpaceGrid": "imap.mapping.freespace",
    **dict.fromkeys(["QualityGrid", "QualityMapConfig"], "imap.mapping.quality_grid"),
    "BlockStore": "imap.mapping.store",
    **dict.fromkeys(["ChangeState", "Submap", "SubmapCollection", "palette_color"], "imap.mapping.submap"),
    **dict.fromkeys(["FrameData", "IdTracker"], "imap.mapping.tracker"),
}


__getattr__ = lazy_getattr(__name__, _WHERE)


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
