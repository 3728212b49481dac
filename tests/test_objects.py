"""Tests of the procedural object catalog, its mesh generators and the ground-truth geometry (numpy only)."""

from __future__ import annotations

import numpy as np
import pytest

from imap.sim import geometry as G
from imap.sim import meshgen as M
from imap.sim import objects as O
from imap.sim.spec import axis_z, box, cylinder, sphere, translation

SEEDS = range(8)


def _models(category, seeds=SEEDS):
    return [O.make_object(category, np.random.default_rng(s)) for s in seeds]


def _weld(V, F):
    """Merge coincident vertices (split_creases unwelds sharp edges)."""
    _, inv = np.unique(np.round(V, 7), axis=0, return_inverse=True)
    return inv.reshape(-1)[F]


def _is_closed(V, F) -> bool:
    """Every edge shared by exactly two faces with opposite directions (watertight, consistently wound)."""
    W = _weld(V, F)
    e = np.concatenate([W[:, [0, 1]], W[:, [1, 2]], W[:, [2, 0]]])
    fwd = {tuple(x) for x in e}
    return len(fwd) == len(e) and all((b, a) in fwd for a, b in e)


def _inside_box(s, P):
    """Which points lie strictly inside box shape ``s`` (body-frame points)."""
    local = G.transform_points(np.linalg.inv(s.T_body_shape), P)
    return np.all(np.abs(local) < np.asarray(s.half_size) - 1e-6, axis=1)


# --- catalog ------------------------------------------------------------------------------------

def test_catalog_tables_are_consistent():
    assert len(O.CATEGORIES) >= 22 and len(set(O.CATEGORIES)) == len(O.CATEGORIES)
    for must in ("Bowl", "Pan", "Pot", "Mug", "Cup", "Plate", "Apple", "Potato", "Tomato", "Bread", "Egg",
                 "Knife", "Spoon", "Fork", "Spatula", "SaltShaker", "PepperShaker", "SoapBottle", "DishSponge",
                 "CreditCard", "Kettle", "Book", "Lettuce", "WineBottle", "Box", "ButterKnife"):
        assert must in O.CATEGORIES
    assert set(O.SIZE_CLASS) == set(O.CATEGORIES) == set(O.SIZE_RANGES)
    assert set(O.SIZE_CLASS.values()) <= {"small", "medium", "large"}
    assert O.RECEPTACLES == {"Bowl", "Pan", "Pot", "Plate"} and O.HOLLOW <= set(O.CATEGORIES)
    for c in ("Bread", "Box"):
        assert O.SIZE_CLASS[c] == "large"
    for c in ("SaltShaker", "CreditCard", "Potato", "SoapBottle"):
        assert O.SIZE_CLASS[c] == "small"


@pytest.mark.parametrize("category", O.CATEGORIES)
def test_every_category_builds_with_sane_flags(category):
    for m in _models(category, range(3)):
        assert m.category == category and m.pickupable
        assert m.receptacle == (category in O.RECEPTACLES)
        assert 20.0 <= m.density <= 3000.0
        assert any(s.visual for s in m.shapes) and any(s.collide for s in m.shapes)
        surfaces = [s for s in m.shapes if s.surface is not None]
        if m.receptacle:
            assert len(surfaces) == 1 and surfaces[0].visual
            assert surfaces[0].surface == ("top" if category == "Plate" else "inside")
        else:
            assert not surfaces


def test_unknown_category_lists_the_valid_ones():
    with pytest.raises(ValueError, match="valid categories") as err:
        O.make_object("Toaster", np.random.default_rng(0))
    assert "Apple" in str(err.value) and "WineBottle" in str(err.value)


def _signature(m):
    parts = [m.height, m.footprint_radius, m.density]
    for s in m.shapes:
        parts += [*s.T_body_shape.ravel(), *s.half_size, *s.color]
        if s.vertices is not None:
            parts += list(s.vertices.ravel()[:50])
    return np.array(parts, dtype=float)


@pytest.mark.parametrize("category", O.CATEGORIES)
def test_deterministic_per_seed_and_varied_across_seeds(category):
    a = O.make_object(category, np.random.default_rng(11))
    b = O.make_object(category, np.random.default_rng(11))
    c = O.make_object(category, np.random.default_rng(12))
    assert len(a.shapes) == len(b.shapes)
    assert np.array_equal(_signature(a), _signature(b))
    for sa, sb in zip(a.shapes, b.shapes):
        if sa.kind == "mesh":
            assert np.array_equal(sa.vertices, sb.vertices) and np.array_equal(sa.triangles, sb.triangles)
    sig_c = _signature(c)
    assert len(sig_c) != len(_signature(a)) or not np.allclose(sig_c, _signature(a))


@pytest.mark.parametrize("category", O.CATEGORIES)
def test_sizes_within_declared_ranges(category):
    (h0, h1), (f0, f1) = O.SIZE_RANGES[category]
    for m in _models(category, range(20)):
        assert h0 <= m.height <= h1, (m.height, h0, h1)
        assert f0 <= m.footprint_radius <= f1, (m.footprint_radius, f0, f1)


def test_realistic_key_sizes():
    for m in _models("Bowl"):
        d = 2 * np.linalg.norm(G.body_mesh(m.shapes)[0][:, :2], axis=1).max()
        assert 0.12 <= d <= 0.205
    for m in _models("Plate"):
        d = 2 * np.linalg.norm(G.body_mesh(m.shapes)[0][:, :2], axis=1).max()
        assert 0.20 <= d <= 0.275
    for m in _models("Bread"):
        V = G.body_mesh(m.shapes)[0]
        ext = V.max(0) - V.min(0)
        assert 0.245 <= ext[0] <= 0.33 and 0.105 <= ext[1] <= 0.135 and 0.095 <= ext[2] <= 0.145
    for m in _models("CreditCard"):
        V = G.body_mesh([s for s in m.shapes if s.collide], visual_only=False)[0]
        assert np.allclose(V.max(0) - V.min(0), (0.0856, 0.054, 0.008), atol=1e-4)
    for m in _models("Box"):
        ext = np.ptp(G.body_mesh(m.shapes)[0], axis=0)
        assert np.all(ext[:2] >= 0.2) and np.all(ext[:2] <= 0.352)
    for m in _models("Mug"):
        assert 0.08 <= m.height <= 0.105
    for c in [c for c, k in O.SIZE_CLASS.items() if k == "large"]:
        assert O.SIZE_RANGES[c][0][0] >= 0.09


@pytest.mark.parametrize("category", O.CATEGORIES)
def test_height_and_footprint_match_geometry(category):
    for m in _models(category, range(4)):
        V, _ = G.body_mesh(m.shapes, visual_only=False)
        assert V[:, 2].min() == pytest.approx(0.0, abs=1e-6)
        assert V[:, 2].max() == pytest.approx(m.height, abs=1e-6)
        assert np.linalg.norm(V[:, :2], axis=1).max() == pytest.approx(m.footprint_radius, abs=1e-6)
        # the origin is the centre of the bounding box's base
        assert np.allclose((V[:, :2].min(0) + V[:, :2].max(0)) / 2, 0.0, atol=1e-6)
        # visuals and colliders both rest on z = 0 (thin visual parts may float a few mm inside colliders)
        Vv, _ = G.body_mesh(m.shapes)
        Vc, _ = G.body_mesh([s for s in m.shapes if s.collide], visual_only=False)
        assert Vc[:, 2].min() == pytest.approx(0.0, abs=1e-6)
        assert -1e-6 <= Vv[:, 2].min() <= 0.003
        # colliders stay close to the visual envelope
        assert np.linalg.norm(Vc[:, :2], axis=1).max() <= np.linalg.norm(Vv[:, :2], axis=1).max() + 0.005


@pytest.mark.parametrize("category", O.CATEGORIES)
def test_meshes_are_valid_and_outward(category):
    for m in _models(category, range(3)):
        for s in m.shapes:
            if s.kind != "mesh":
                continue
            V, F = s.vertices, s.triangles
            assert V.dtype == np.float32 and F.dtype == np.uint32 and V.ndim == 2 and F.shape[1] == 3
            assert np.all(np.isfinite(V)) and F.max() < len(V)
            assert G.face_areas(V, F).min() > 1e-12  # no degenerate slivers (e.g. at lathe poles)
            if _is_closed(V, F):
                assert G.signed_volume(V, F) > 0  # counter-clockwise seen from outside
            else:  # the only open meshes are bands drawn over a closed body (a bottle's label)
                assert category == "WineBottle" and len(F) <= 64
        assert len(G.body_mesh(m.shapes)[1]) <= 600  # CPU rendering budget


def test_thin_objects_have_thick_colliders():
    for c in ("CreditCard", "Knife", "ButterKnife", "Fork", "Spoon", "Spatula"):
        for m in _models(c, range(3)):
            for s in m.shapes:
                if s.collide and s.kind == "box":
                    assert 2 * s.half_size[2] >= 0.008 - 1e-9, c


# --- hollow vessels -----------------------------------------------------------------------------

def _vessel_mesh(m):
    s = m.shapes[0]  # the catalog lists a vessel's wall first
    assert s.kind == "mesh" and s.visual and not s.collide
    return s, *G.shape_mesh(s)


@pytest.mark.parametrize("category", sorted(O.HOLLOW))
def test_hollow_vessels_have_an_inside_and_an_underside(category):
    for m in _models(category, range(4)):
        s, V, F = _vessel_mesh(m)
        ax = s.T_body_shape[:3, 3] + (1e-4, 2e-4, 0)  # near the vessel's axis
        rim = V[:, 2].max()
        # from above, a ray meets the inner floor (front side), clearly above 0 and below the rim
        t, facing = G.ray_mesh(ax + (0, 0, 1.0), (0, 0, -1), V, F)
        z_floor = 1.0 + ax[2] - t[0]
        assert facing[0] < 0 and 0.004 < z_floor < 0.5 * rim
        assert z_floor == pytest.approx(O.surface_point(m)[2], abs=1e-6)
        # from below, it meets the underside at z = 0, then the floor's top from behind
        t, facing = G.ray_mesh(ax - (0, 0, 1.0), (0, 0, 1), V, F)
        assert facing[0] < 0 and t[0] - 1.0 == pytest.approx(0.0, abs=1e-6)
        assert len(t) == 2 and t[1] - 1.0 == pytest.approx(z_floor, abs=1e-6)
        # a horizontal ray at mid-height crosses two walls, each with an outside and an inside
        t, facing = G.ray_mesh(ax + (-1.0, 0, 0.6 * rim - ax[2]), (1, 0, 0), V, F)
        assert len(t) == 4 and np.array_equal(np.sign(facing), [-1, 1, -1, 1])
        assert 0.002 < t[1] - t[0] < 0.01  # wall thickness
        # the visual is not a collider; invisible boxes are: a slab under the floor and a ring of walls
        assert not s.collide and s.visual
        boxes = [b for b in m.shapes if b.kind == "box" and b.collide and not b.visual]
        assert len(boxes) >= 10
        Vc, Fc = G.body_mesh(boxes, visual_only=False)
        t, _ = G.ray_mesh(ax + (0, 0, 1.0), (0, 0, -1), Vc, Fc)
        assert 1.0 + ax[2] - t[0] == pytest.approx(z_floor, abs=1e-6)  # things rest on the visual floor


@pytest.mark.parametrize("category", sorted(O.HOLLOW))
def test_vessel_colliders_leave_the_cavity_free(category):
    rng = np.random.default_rng(0)
    for m in _models(category, range(3)):
        s, V, F = _vessel_mesh(m)
        ax = s.T_body_shape[:3, 3]
        z_floor = O.surface_point(m)[2]
        rim = V[:, 2].max()
        boxes = [b for b in m.shapes if b.kind == "box" and b.collide]
        pts = []
        for z in np.linspace(z_floor + 0.001, rim - 0.003, 6):
            r_in = G.ray_mesh(ax + (1e-4, 2e-4, z), (1, 0, 0), V, F)[0][0]  # inner wall from the axis
            a = rng.uniform(0, 2 * np.pi, 64)
            r = 0.96 * r_in * np.sqrt(rng.random(64))
            pts.append(np.stack([ax[0] + r * np.cos(a), ax[1] + r * np.sin(a), np.full(64, z)], 1))
        pts = np.concatenate(pts)
        for b in boxes:
            assert not _inside_box(b, pts).any()


def test_receptacle_surface_points():
    for c in sorted(O.RECEPTACLES):
        for m in _models(c, range(3)):
            p = O.surface_point(m)
            assert 0.004 < p[2] < 0.5 * m.height + 0.01
            assert np.linalg.norm(p[:2]) < m.footprint_radius
    with pytest.raises(ValueError):
        O.surface_point(O.make_object("Apple", np.random.default_rng(0)))


def test_scale_option():
    for c in ("Mug", "Apple", "Knife"):
        a = O.make_object(c, np.random.default_rng(5))
        b = O.make_object(c, np.random.default_rng(5), scale=2.0)
        assert b.height == pytest.approx(2 * a.height)
        assert b.footprint_radius == pytest.approx(2 * a.footprint_radius)
    with pytest.raises(ValueError):
        O.make_object("Mug", np.random.default_rng(0), scale=0.0)


# --- mesh generators ----------------------------------------------------------------------------

def test_lathe_hollow_profile_has_inner_and_outer_walls():
    R, t, H, b = 0.05, 0.004, 0.1, 0.008
    V, F = M.lathe([(0, 0), (R, 0), (R, H), (R - t, H), (R - t, b), (0, b)], 16)
    assert _is_closed(V, F) and G.signed_volume(V, F) > 0
    expected = np.pi * (R ** 2 * H - (R - t) ** 2 * (H - b)) * (16 / (2 * np.pi)) * np.sin(2 * np.pi / 16)
    assert G.signed_volume(V, F) == pytest.approx(expected, rel=1e-5)  # a 16-gon prism shell
    r = np.linalg.norm(V[:, :2], axis=1)
    assert np.isclose(r, R).any() and np.isclose(r, R - t).any()
    assert (np.isclose(r, 0)).sum() == 2  # one pole vertex per axis crossing, no slivers
    assert G.face_areas(V, F).min() > 0
    assert len(F) == 2 * 16 * 5 - 2 * 16


def test_lathe_rejects_bad_profiles():
    with pytest.raises(ValueError):
        M.lathe([(0, 0), (0, 0), (1, 1)], 8)
    with pytest.raises(ValueError):
        M.lathe([(-1, 0), (1, 1)], 8)
    with pytest.raises(ValueError):
        M.lathe([(0, 0), (0, 1)], 8)  # two poles, no surface


def test_primitive_meshes():
    V, F = M.box_mesh((0.1, 0.2, 0.3))
    assert _is_closed(V, F) and G.signed_volume(V, F) == pytest.approx(0.048, rel=1e-6)
    V, F = M.cylinder_mesh(0.1, 0.2, 64)  # axis x, like SAPIEN
    assert np.allclose(V.min(0), (-0.2, -0.1, -0.1), atol=1e-6) and np.allclose(V.max(0), (0.2, 0.1, 0.1), atol=1e-6)
    assert G.signed_volume(V, F) == pytest.approx(np.pi * 0.01 * 0.4, rel=0.01)
    V, F = M.sphere_mesh(0.1, 16, 32)
    assert G.signed_volume(V, F) == pytest.approx(4 / 3 * np.pi * 1e-3, rel=0.03)
    assert np.allclose(np.linalg.norm(V, axis=1), 0.1, atol=1e-6)
    V, F = M.ellipsoid((0.1, 0.05, 0.02), 8, 12)
    assert np.allclose(V.max(0), (0.1, 0.05, 0.02), atol=1e-6)
    for VF in (M.tube([(0, 0, 0), (0.1, 0, 0.05), (0.2, 0, 0)], [0.01, 0.02, 0.01], 6),
               M.extrude([(1, 0), (0, 1), (-1, 0), (0, -1)], 0.0, 0.5),
               M.superellipsoid((0.1, 0.05, 0.05), 0.5, 0.5)):
        assert _is_closed(*VF) and G.signed_volume(*VF) > 0
    with pytest.raises(ValueError):
        M.extrude([(0, 1), (0, -1), (-1, 0)], 0.0, 1.0)  # clockwise


def test_split_creases_keeps_geometry():
    V, F = M.lathe([(0, 0), (1, 0), (1, 1), (0, 1)], 32)
    V2, F2 = M.split_creases(V, F, 50)
    assert np.allclose(V[F], V2[F2]) and len(V2) > len(V)  # the two rims are unwelded
    V, F = M.sphere_mesh(1.0)
    V2, F2 = M.split_creases(V, F, 50)
    assert len(V2) == len(V)  # a smooth surface stays welded


def test_perturb_radial_is_seeded_and_crack_free():
    V, F = M.ellipsoid((1, 1, 1), 8, 12)
    a = M.perturb_radial(V, np.random.default_rng(1), 0.1)
    b = M.perturb_radial(V, np.random.default_rng(1), 0.1)
    assert np.array_equal(a, b) and not np.allclose(a, V)
    assert _is_closed(a, F) and G.signed_volume(a, F) > 0


# --- geometry -----------------------------------------------------------------------------------

def test_shape_mesh_applies_pose_and_matches_primitives():
    s = cylinder(0.05, 0.1, axis_z(translation(1, 2, 0.1)))
    V, _ = G.shape_mesh(s)
    assert np.allclose(V.min(0), (0.95, 1.95, 0.0), atol=1e-6) and np.allclose(V.max(0), (1.05, 2.05, 0.2), atol=1e-6)
    V, _ = G.shape_mesh(box((0.1, 0.2, 0.3), translation(0, 0, 0.3)))
    assert np.allclose(V.min(0), (-0.1, -0.2, 0.0), atol=1e-6) and np.allclose(V.max(0), (0.1, 0.2, 0.6), atol=1e-6)
    V, F = G.shape_mesh(sphere(0.2, translation(0, 0, 1)))
    assert np.allclose(np.linalg.norm(V - (0, 0, 1), axis=1), 0.2)
    V, F = G.body_mesh([box((1, 1, 1)), box((1, 1, 1), visual=False)])
    assert len(F) == 12
    V, F = G.body_mesh([box((1, 1, 1)), box((1, 1, 1), visual=False)], visual_only=False)
    assert len(F) == 24 and F.max() == len(V) - 1


def test_transform_points():
    T = translation(1, 2, 3) @ axis_z()
    P = np.array([[1.0, 0, 0]])
    assert np.allclose(G.transform_points(T, P), [[1, 2, 4]])


def test_sample_surface_on_surface_and_area_weighted():
    h = np.array([0.1, 0.2, 0.4])
    V, F = M.box_mesh(h)
    P = G.sample_surface(V, F, 6000, np.random.default_rng(0))
    assert P.shape == (6000, 3)
    assert G.point_mesh_distance(P[:200], V, F).max() < 1e-9
    # each point lies on one face; faces get points in proportion to their area
    face_axis = np.argmax(np.abs(P) / h, axis=1)
    counts = np.bincount(face_axis, minlength=3)
    areas = np.array([h[1] * h[2], h[0] * h[2], h[0] * h[1]])
    expected = 6000 * areas / areas.sum()
    assert np.all(np.abs(counts - expected) < 5 * np.sqrt(expected))
    # on a real object too
    m = O.make_object("Mug", np.random.default_rng(0))
    Vm, Fm = G.body_mesh(m.shapes)
    Pm = G.sample_surface(Vm, Fm, 300, np.random.default_rng(1))
    assert G.point_mesh_distance(Pm, Vm, Fm).max() < 1e-7


def test_point_mesh_distance_matches_a_box():
    h = np.array([0.1, 0.2, 0.3])
    V, F = M.box_mesh(h)
    P = np.random.default_rng(0).uniform(-1, 1, (300, 3))
    outside = np.linalg.norm(np.maximum(np.abs(P) - h, 0), axis=1)
    inside = np.min(h - np.abs(P), axis=1)
    expected = np.where(outside > 0, outside, inside)
    assert np.allclose(G.point_mesh_distance(P, V, F), expected, atol=1e-9)


def test_ray_mesh_on_a_sphere():
    V, F = M.sphere_mesh(1.0, 24, 48)
    t, facing = G.ray_mesh((0.1, 0.2, -5), (0, 0, 1), V, F)
    assert len(t) == 2 and facing[0] < 0 < facing[1]
    zs = -5 + t
    assert zs[0] == pytest.approx(-np.sqrt(1 - 0.05), abs=0.01) and zs[1] == pytest.approx(np.sqrt(1 - 0.05), abs=0.01)
