"""Named scenes: the FloorPlan-like splits and the hand-made scenes.

* ``kitchen_train_00`` … ``kitchen_train_29``: training kitchens (procedural, from the name's seed).
* ``kitchen_eval_00`` … ``kitchen_eval_04``: evaluation kitchens (disjoint layouts).
* ``occlusion_shelf``: the paper's Figure 7 — a shelf whose front row of big boxes hides a back row
  of small objects from every reachable pose until a front object is taken away.
* ``tiny_kitchen``: a 3 m x 3 m kitchen with few objects, for tests and quick training runs.

Split names ``"train"`` and ``"eval"`` stand for their lists.
"""

from __future__ import annotations

import difflib
from functools import lru_cache

import numpy as np

from imap.sim import fixtures as fx
from imap.sim.layout import FixedPlacement, KitchenSpec, generate_kitchen, stable_seed
from imap.sim.objects import make_object
from imap.sim.spec import ObjectModel, box, rot_z, translation

TRAIN_SCENES = tuple(f"kitchen_train_{i:02d}" for i in range(30))
EVAL_SCENES = tuple(f"kitchen_eval_{i:02d}" for i in range(5))
# Kitchens no training or model selection ever sees (trainings use "train", their evaluations and
# the protocols' defaults "eval"): for reporting how a policy generalises to new layouts.
TEST_SCENES = tuple(f"kitchen_test_{i:02d}" for i in range(5))
SPLITS = {"train": TRAIN_SCENES, "eval": EVAL_SCENES, "test": TEST_SCENES}


def _cereal_box(width: float, depth: float, height: float, color) -> ObjectModel:
    shapes = [box((depth / 2, width / 2, height / 2), translation(0, 0, height / 2), color),
              box((depth / 2 + 0.001, width / 2 - 0.02, 0.03), translation(0, 0, height * 0.65),
                  (0.95, 0.9, 0.2, 1.0), collide=False)]  # a printed band, for texture
    return ObjectModel("Box", shapes, height=height, footprint_radius=float(np.hypot(width, depth) / 2),
                       density=150.0)


def occlusion_shelf() -> KitchenSpec:
    """The Figure-7 scene (see module docstring)."""
    rng = np.random.default_rng(stable_seed("occlusion_shelf"))
    sx, sy = 4.0, 4.0
    width, depth = 1.0, 0.45
    board, upper = 1.0, 1.3
    shelf = fx.bookcase(width, depth, [0.3, board, upper], 1.65, (0.45, 0.32, 0.22, 1.0))
    shelf.placed(translation(sx / 2, sy - depth / 2, 0) @ rot_z(-np.pi / 2), "bookcase_1")
    style = fx.CounterStyle()
    counter = fx.base_cabinet(style, 0.8, n_doors=2).placed(
        translation(0.3, 1.0, 0) @ rot_z(0.0), "cabinet_2")
    tab = fx.table(1.0, 0.7, 0.75, (0.6, 0.45, 0.3, 1.0), (0.4, 0.3, 0.2, 1.0)).placed(
        translation(2.6, 1.3, 0), "table_3")
    fixtures = [fx.room(sx, sy, 2.6, (0.55, 0.5, 0.45, 1.0), (0.92, 0.9, 0.85, 1.0)), shelf, counter, tab]
    inner = width - 2 * fx.PANEL
    occ_w = (inner - 0.004) / 3
    occ_colors = [(0.8, 0.2, 0.15, 1.0), (0.2, 0.45, 0.8, 1.0), (0.25, 0.65, 0.3, 1.0)]
    occ_h = upper - fx.PANEL - board - 0.025  # leaves a 2.5 cm slit under the upper board
    objects, names, placements = [], [], []
    # surface frame: u along the fixture's x (towards the front), v along its width
    front_u = (depth / 2 - fx.PANEL / 2 - 0.01) - 0.06
    for k in range(3):
        objects.append(_cereal_box(occ_w, 0.12, occ_h, occ_colors[k]))
        names.append(f"CerealBox_{k + 1}")
        placements.append(FixedPlacement(len(objects) - 1, "bookcase_1", "board1", front_u,
                                         -inner / 2 + 0.001 + occ_w * (k + 0.5) + 0.001 * k))
    hidden_cats = ["SaltShaker", "CreditCard", "Potato", "SoapBottle"]
    back_u = -(depth / 2) + fx.PANEL + 0.07
    hidden = []
    for k, cat in enumerate(hidden_cats):
        m = make_object(cat, rng)
        objects.append(m)
        names.append(f"{cat}_1")
        hidden.append(len(objects) - 1)
        placements.append(FixedPlacement(len(objects) - 1, "bookcase_1", "board1", back_u,
                                         -inner / 2 + inner * (k + 0.5) / 4, yaw=float(rng.uniform(0, np.pi))))
    # a few visible objects elsewhere
    extra = [("Bread", "table_3", "top", 0.0, 0.2), ("Bowl", "table_3", "top", 0.1, -0.25),
             ("Mug", "cabinet_2", "top", 0.0, 0.2), ("Apple", "bookcase_1", "board2", 0.0, 0.0)]
    for cat, fix, surf, u, v in extra:
        objects.append(make_object(cat, rng))
        names.append(f"{cat}_1")
        placements.append(FixedPlacement(len(objects) - 1, fix, surf, u, v))
    return KitchenSpec("occlusion_shelf", stable_seed("occlusion_shelf"), (sx, sy), 2.6, fixtures, objects, names,
                       fixed_placements=placements, enclosed_fraction=0.0,
                       groups={"occluders": [0, 1, 2], "hidden": hidden, "shelf": []})


def tiny_kitchen() -> KitchenSpec:
    """A small 3 m x 3 m kitchen: one counter run, a table, eight objects."""
    rng = np.random.default_rng(stable_seed("tiny_kitchen"))
    sx, sy = 3.0, 3.0
    style = fx.CounterStyle()
    fixtures = [fx.room(sx, sy, 2.6, (0.6, 0.55, 0.5, 1.0), (0.9, 0.88, 0.85, 1.0))]
    s, k = 0.0, 0
    for f in (fx.base_cabinet(style, 0.8, 2), fx.drawer_cabinet(style, 0.6, 3), fx.sink_cabinet(style, 0.8),
              fx.stove(style, 0.7, rng)):
        w = f.footprint[1] * 2
        k += 1
        fixtures.append(f.placed(translation(s + w / 2, sy - style.depth / 2, 0) @ rot_z(-np.pi / 2), f"{f.name}_{k}"))
        s += w
    fixtures.append(fx.table(0.8, 0.6, 0.75, (0.6, 0.45, 0.3, 1.0), (0.4, 0.3, 0.2, 1.0)).placed(
        translation(1.2, 1.0, 0), "table_9"))
    cats = ["Apple", "Bowl", "Mug", "Plate", "Tomato", "Bread", "Spatula", "Pan"]
    objects = [make_object(c, rng) for c in cats]
    return KitchenSpec("tiny_kitchen", stable_seed("tiny_kitchen"), (sx, sy), 2.6, fixtures, objects,
                       [f"{c}_1" for c in cats], enclosed_fraction=0.25)


_SPECIAL = {"occlusion_shelf": occlusion_shelf, "tiny_kitchen": tiny_kitchen}


def scene_names() -> list[str]:
    """Every scene name that :func:`get_scene` accepts."""
    return [*TRAIN_SCENES, *EVAL_SCENES, *TEST_SCENES, *_SPECIAL]


def resolve_scenes(scenes: str | list[str] | tuple[str, ...]) -> list[str]:
    """Expand split names (``"train"``, ``"eval"``) and check every name.

    Raises:
        ValueError: for an unknown scene, naming the closest valid names and the splits.
    """
    items = [scenes] if isinstance(scenes, str) else list(scenes)
    if not items:
        raise ValueError("no scene given: pass a scene name or a split ('train', 'eval')")
    out: list[str] = []
    valid = set(scene_names())
    for item in items:
        if item in SPLITS:
            out.extend(SPLITS[item])
        elif item in valid:
            out.append(item)
        else:
            close = difflib.get_close_matches(str(item), list(valid) + list(SPLITS), n=3)
            hint = f" Did you mean {', '.join(close)}?" if close else ""
            raise ValueError(
                f"unknown scene {item!r}.{hint} Valid: the splits 'train' ({len(TRAIN_SCENES)} scenes "
                f"kitchen_train_00..{len(TRAIN_SCENES) - 1:02d}), 'eval' (kitchen_eval_00..{len(EVAL_SCENES) - 1:02d}), "
                f"'test' (kitchen_test_00..{len(TEST_SCENES) - 1:02d}), and {', '.join(_SPECIAL)}.")
    return out


@lru_cache(maxsize=64)
def get_scene(name: str) -> KitchenSpec:
    """The :class:`KitchenSpec` of a named scene (same name → same spec, in any process)."""
    (name,) = resolve_scenes(name)
    if name in _SPECIAL:
        return _SPECIAL[name]()
    return generate_kitchen(name)
