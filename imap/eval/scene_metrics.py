"""Scene completeness (SC) and object quality (OQ): ScanBot's two headline metrics, defined here
against imap's ground-truth meshes (docs/evaluation.md gives the same definitions).

* **SC** — scene completeness: the area-weighted mean, over every fixture, door/drawer and movable
  object of the kitchen (not the room shell: floor, walls, ceiling), of its completeness: the
  fraction of points sampled uniformly on its ground-truth mesh that lie within one voxel of an
  observed voxel of its own submap (5 cm for furniture, 2 cm for objects and parts). Ground-truth
  meshes include faces no camera can see (a cabinet's back against the wall, its underside), so
  SC < 1 even for a perfect scan; it is for comparing policies on the same scenes.
* **OQ** — object quality: the mean, over the kitchen's movable objects, of the F-score at one voxel
  (2 cm) between the object's reconstruction and its ground-truth mesh, F = 2·C·A / (C + A) with
  C its completeness and A its accuracy (the fraction of its reconstructed iso-surface points
  within 2 cm of the mesh). An object never observed scores 0.

Both are measured in each object's current frame, so objects that were carried are scored where
they are now (see :func:`imap.mapping.metrics.evaluate_object`).
"""

from __future__ import annotations

import numpy as np

from imap.mapping.metrics import evaluate_object, mesh_area


def scene_metrics(kitchen, mapper, samples_per_m2: float = 2500.0, min_samples: int = 200,
                  max_samples: int = 4000, seed: int = 0) -> dict:
    """``{"SC", "OQ", "objects": {name: F-score}}`` of ``mapper``'s map of ``kitchen`` now."""
    areas, comps, f_scores = [], [], {}
    for info in kitchen.infos[1:]:
        if info.kind == "structure":
            continue
        V, F = info.mesh_vertices, info.mesh_triangles
        area = mesh_area(V, F)
        if area <= 0:
            continue
        n = int(np.clip(area * samples_per_m2, min_samples, max_samples))
        ev = evaluate_object(mapper, info.id, V, F, info.T_world_obj, n_samples=n, seed=seed)
        areas.append(area)
        comps.append(ev["completeness"])
        if info.kind == "object":
            c, a = ev["completeness"], ev["accuracy"]
            f_scores[info.name] = 2 * c * a / (c + a) if c + a > 0 else 0.0
    areas = np.asarray(areas)
    sc = float((areas * np.asarray(comps)).sum() / areas.sum()) if len(areas) else 0.0
    oq = float(np.mean(list(f_scores.values()))) if f_scores else 0.0
    return {"SC": sc, "OQ": oq, "objects": f_scores}
