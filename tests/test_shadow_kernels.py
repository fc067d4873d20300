"""effects/shadowrays.py's surface_points, hard_rays, surface_hard_rays, snap_indices and group_rows
against the numpy chains of effects/shadows.py they replace, bit for bit, on random input with edge
values, and ShadowScene's boxed occluder meshes against the numeric ones."""
from __future__ import annotations

import numpy as np
import pytest

from motion_effects.effects import shadows
from motion_effects.effects.shadowrays import (group_rows, hard_rays, snap_indices, surface_hard_rays,
                                               surface_points)


def _unit(v):
    n = np.sqrt(np.einsum("...i,...i->...", v, v))
    with np.errstate(divide="ignore", invalid="ignore"):
        return v * np.where(n > 0, 1.0 / np.where(n > 0, n, 1.0), 0.0)[..., None]


def _surface_numpy(rel, faces, face, bary, err_scale, min_offset):
    """The start of ShadowScene._rays before the compiled pass."""
    v = rel[faces[face]]
    p = np.einsum("ij,ijk->ik", bary, v)
    ng = _unit(np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0]))
    err = err_scale * np.einsum("ij,ijk->ik", bary, np.abs(v))
    off = np.maximum(np.einsum("ij,ij->i", np.abs(ng), err), min_offset)
    return p, ng, off


def _hard_numpy(p, ng, off, light, sun):
    """_light_rays (u None) then _float32_rays, as ShadowScene._rays cast a light without size."""
    n = p.shape[0]
    if sun:
        axis = _unit(-np.broadcast_to(np.asarray(light, dtype=np.float64), (n, 3)))
        dirs, dist = axis[:, None, :], np.full((n, 1), np.inf)
    else:
        to_c = np.asarray(light, dtype=np.float64)[None, :] - p
        d_c = np.sqrt(np.einsum("ij,ij->i", to_c, to_c))
        dirs, dist = _unit(to_c)[:, None, :], d_c[:, None]
    with np.errstate(invalid="ignore", over="ignore"):
        return shadows._float32_rays(p, ng, off, dirs, dist)


def _mesh(rng, n_vert, n_face, scale):
    rel = rng.standard_normal((n_vert, 3)) * scale
    rel[rng.random((n_vert, 3)) < 0.05] = 0.0
    rel[rng.random((n_vert, 3)) < 0.02] *= -0.0
    faces = rng.integers(0, n_vert, (n_face, 3))
    faces[0] = (0, 0, 1)                            # degenerate: a zero normal
    rel[1] = rel[0]
    faces[1] = (2, 3, 3)
    return rel, faces


@pytest.mark.parametrize("n", [1, 2, 3, 5, 7, 64, 1000, 32768])
@pytest.mark.parametrize("scale", [1.0, 1e-6, 1e5])
def test_surface_points_are_the_numpy_chain_bit_for_bit(n, scale):
    rng = np.random.default_rng(n + int(scale * 7) % 97)
    rel, faces = _mesh(rng, 50, 80, scale)
    face = rng.integers(0, 80, n)
    face[: min(n, 2)] = [0, 1][: min(n, 2)]
    bary = rng.random((n, 3))
    bary /= bary.sum(axis=1, keepdims=True)
    bary[rng.random((n, 3)) < 0.1] = 0.0
    if n > 3:
        bary[3] = (1.0, 0.0, 0.0)
        bary[2] = (-0.0, 0.5, 0.5)
    err_scale = shadows.SELF_ERROR * shadows._EPS32
    got = surface_points(rel, faces.astype(np.int32), face.astype(np.int32), bary, err_scale, 1e-7 * scale)
    want = _surface_numpy(rel, faces, face, bary, err_scale, 1e-7 * scale)
    for g, w in zip(got, want):
        np.testing.assert_array_equal(g, w)
        assert np.array_equal(np.signbit(g), np.signbit(w))


def test_surface_points_keep_nan_as_numpy_does():
    rel = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, np.nan, 0.0], [np.inf, 0.0, 1.0]])
    faces = np.array([[0, 1, 2], [0, 1, 3]])
    face = np.array([0, 1, 1])
    bary = np.array([[0.2, 0.3, 0.5], [0.5, 0.5, 0.0], [0.1, 0.1, 0.8]])
    with np.errstate(invalid="ignore"):
        want = _surface_numpy(rel, faces, face, bary, 1e-6, 1e-9)
    got = surface_points(rel, faces, face, bary, 1e-6, 1e-9)
    for g, w in zip(got, want):
        np.testing.assert_array_equal(g, w)


@pytest.mark.parametrize("n", [1, 3, 6, 100, 5000])
@pytest.mark.parametrize("sun", [True, False])
def test_hard_rays_are_the_numpy_chain_bit_for_bit(n, sun):
    rng = np.random.default_rng(3 * n + sun)
    p = rng.standard_normal((n, 3)) * 10.0 ** rng.integers(-4, 4, (n, 1))
    ng = _unit(rng.standard_normal((n, 3)))
    ng[rng.random(n) < 0.05] = 0.0
    off = rng.random(n) * 1e-4
    light = np.array([0.3, 0.5, -0.8]) if sun else np.array([1.5, -2.0, 3.0])
    if not sun and n > 2:
        p[1] = light                     # at the light: a zero-length ray, not cast
        p[2] = (1e39, 0.0, 0.0)          # beyond float32: not cast
    got = hard_rays(p, ng, off, light, sun)
    want = _hard_numpy(p, ng, off, light, sun)
    for g, w in zip(got, want):
        assert g.dtype == w.dtype
        np.testing.assert_array_equal(g, w)
    if not sun and n > 2:
        assert not got[3][1] and not got[3][2]


@pytest.mark.parametrize("sun", [True, False])
def test_hard_rays_of_a_zero_or_nan_light_vector(sun):
    p = np.array([[0.0, 0.0, 0.0], [1.0, 2.0, 3.0]])
    ng = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0]])
    off = np.array([1e-6, 1e-6])
    for light in (np.zeros(3), np.array([np.nan, 0.0, 1.0])):
        got = hard_rays(p, ng, off, light, sun)
        want = _hard_numpy(p, ng, off, light, sun)
        for g, w in zip(got, want):
            np.testing.assert_array_equal(g, w)


def _snap_numpy(times, t):
    j = np.clip(np.searchsorted(times, t), 1, max(1, times.size - 1))
    return np.where(t - times[j - 1] <= times[j] - t, j - 1, j).astype(np.int64)


@pytest.mark.parametrize("m", [2, 3, 61])
def test_snap_indices_are_searchsorted_and_nearest(m):
    rng = np.random.default_rng(m)
    times = np.unique(np.concatenate([rng.random(m - 1) * 10.0, [5.0]]))
    t = np.concatenate([rng.random(500) * 12.0 - 1.0, times, 0.5 * (times[1:] + times[:-1]),
                        [np.nan, np.inf, -np.inf, -0.0]])
    np.testing.assert_array_equal(snap_indices(times, t), _snap_numpy(times, t))
    assert snap_indices(times, np.zeros(0)).shape == (0,)


@pytest.mark.parametrize("spans", [(1, 1, 1), (61, 1, 1), (161, 2, 16), (300, 300, 16), (1 << 20, 1 << 20, 1 << 21)])
def test_lex3_is_lexsort(spans):
    rng = np.random.default_rng(sum(spans) % 1000)
    n = 5000
    a = rng.integers(0, spans[0], n) + 3
    b = (rng.integers(0, spans[1], n) - 7).astype(np.int32)
    c = rng.integers(1, spans[2] + 1, n)
    for x, s in zip((a, b, c), spans):        # the whole span present (its min and max)
        x[:2] = (x.min(), x.max()) if s > 1 else x[:2]
    np.testing.assert_array_equal(shadows._lex3(a, b, c), np.lexsort((c, b, a)))


def _assert_same_occlusion(rng, verts, faces, first, second, m=200_000):
    """Both Embree scenes of the mesh answer the same to m occlusion rays from points just off its
    surface in random directions (some blocked, some not)."""
    f = rng.integers(0, faces.shape[0], m)
    w = rng.random((m, 3))
    w /= w.sum(axis=1, keepdims=True)
    o = np.einsum("ij,ijk->ik", w, verts[faces[f]]) + rng.standard_normal((m, 3)) * 1e-4
    d = rng.standard_normal((m, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    o, d, far = o.astype(np.float32), d.astype(np.float32), np.full(m, 3e38, np.float32)
    a = np.asarray(first.run(o, d, dists=far, query="OCCLUDED")) >= 0
    b = np.asarray(second.run(o, d, dists=far, query="OCCLUDED")) >= 0
    assert 0.2 < a.mean() < 0.8
    np.testing.assert_array_equal(a, b)


def test_an_indexed_occluder_mesh_blocks_exactly_the_rays_its_triangle_soup_does():
    """ShadowScene._scene gives Embree a finite mesh as vertices and indices: the same float32
    triangles as the soup of p[faces], so every ray (grazing ones included) gives the same answer."""
    from embreex import rtcore_scene
    from embreex.mesh_construction import TriangleMesh
    rng = np.random.default_rng(5)
    n = 24
    g = np.linspace(-1.0, 1.0, n)
    x, y = np.meshgrid(g, g, indexing="ij")
    verts = np.stack([x.ravel(), y.ravel(), 0.2 * np.sin(3.0 * x.ravel()) * np.cos(2.0 * y.ravel())], axis=1)
    q = np.arange(n * n).reshape(n, n)
    faces = np.concatenate([np.stack([q[:-1, :-1].ravel(), q[1:, :-1].ravel(), q[1:, 1:].ravel()], 1),
                            np.stack([q[:-1, :-1].ravel(), q[1:, 1:].ravel(), q[:-1, 1:].ravel()], 1)]).astype(np.int32)
    soup = rtcore_scene.EmbreeScene(robust=True)
    TriangleMesh(soup, verts[faces].astype(np.float32))
    indexed = rtcore_scene.EmbreeScene(robust=True)
    TriangleMesh(indexed, verts.astype(np.float32), faces)
    _assert_same_occlusion(rng, verts, faces, soup, indexed)


@pytest.mark.parametrize("n", [1, 2, 5, 64, 5000])
@pytest.mark.parametrize("sun", [True, False])
@pytest.mark.parametrize("scale", [1.0, 1e-6, 1e5])
def test_surface_hard_rays_are_surface_points_then_hard_rays_bit_for_bit(n, sun, scale):
    """The fused pass of ShadowScene._hard reads the rows of the band's face and bary itself: the
    same bits as gathering them and running surface_points then hard_rays (hence the numpy chain)."""
    rng = np.random.default_rng(11 * n + 2 * sun + int(scale > 1))
    rel, faces = _mesh(rng, 50, 80, scale)
    big = n + 37
    face = rng.integers(0, 80, big).astype(np.int32)
    face[:2] = (0, 1)
    bary = rng.random((big, 3))
    bary /= bary.sum(axis=1, keepdims=True)
    bary[rng.random((big, 3)) < 0.1] = 0.0
    bary[2] = (1.0, 0.0, 0.0)
    bary[3] = (-0.0, 0.5, 0.5)
    bary[4] = (np.nan, 0.5, 0.5)
    rows = np.sort(rng.choice(big, n, replace=False))
    rows[: min(n, 5)] = np.arange(min(n, 5))        # the edge rows always
    rows = np.unique(rows)
    err_scale = shadows.SELF_ERROR * shadows._EPS32
    light = np.array([0.3, 0.5, -0.8]) if sun else rel[faces[face[7], 0]] * 0.999 + 1.0 * scale
    if not sun:
        rel = rel.copy()
        rel[faces[0, 0]] = light                   # a point at the light: a zero-length ray
    with np.errstate(invalid="ignore", over="ignore"):
        p, ng, off = surface_points(rel, faces, face[rows], bary[rows], err_scale, 1e-7 * scale)
        want = hard_rays(p, ng, off, light, sun)
        got = surface_hard_rays(rel, faces.astype(np.int32), face, bary, rows, err_scale, 1e-7 * scale, light, sun)
        m = rows.size + 3
        buf = (np.empty((m, 3), np.float32), np.empty((m, 3), np.float32), np.empty(m, np.float32),
               np.empty(m, np.bool_))
        into = surface_hard_rays(rel, faces, face, bary, rows, err_scale, 1e-7 * scale, light, sun, buf)
    for g, b, w in zip(got, into, want):
        assert g.dtype == w.dtype and g.shape == w.shape and b.shape == w.shape
        np.testing.assert_array_equal(g, w)
        np.testing.assert_array_equal(b, w)
        assert np.array_equal(np.signbit(g), np.signbit(w))
    if n >= 5:
        assert not want[3][4]                         # the NaN barycentric: not cast


@pytest.mark.parametrize("spans", [(1, 1), (61, 1), (61, 3), (7, 5000), (3000, 3000)])
def test_group_rows_is_a_stable_sort_by_the_pair(spans):
    rng = np.random.default_rng(spans[0] * 31 + spans[1])
    n = 4000
    a = rng.integers(0, spans[0], n)
    b = (rng.integers(0, spans[1], n) - 2).astype(np.int32)
    idx = np.sort(rng.choice(10 * n, n, replace=False))
    order = np.lexsort((b, a))
    rows, groups = group_rows(a, b, idx)
    np.testing.assert_array_equal(rows, idx[order])
    pairs = sorted(set(zip(a.tolist(), b.tolist())))
    assert [(ga, gb) for ga, gb, _, _ in groups] == pairs
    assert groups[0][2] == 0 and groups[-1][3] == n
    for ga, gb, s0, s1 in groups:
        sel = np.flatnonzero((a == ga) & (b == gb))
        assert s1 - s0 == sel.size
        np.testing.assert_array_equal(rows[s0:s1], idx[sel])
    face = rng.integers(0, 1 << 30, 10 * n).astype(np.int32)
    bary = rng.standard_normal((10 * n, 3))
    bary[::7] = (-0.0, np.nan, np.inf)
    r2, g2, f2, b2 = group_rows(a, b, idx, face, bary)
    np.testing.assert_array_equal(r2, rows)
    assert g2 == groups
    assert f2.dtype == np.int32
    np.testing.assert_array_equal(f2, face[rows])
    np.testing.assert_array_equal(b2.view(np.uint64), bary[rows].view(np.uint64))
    r0, g0 = group_rows(a[:0], b[:0], idx[:0])
    assert r0.shape == (0,) and g0 == []
    r0, g0, f0, b0 = group_rows(a[:0], b[:0], idx[:0], face, bary)
    assert r0.shape == (0,) and g0 == [] and f0.shape == (0,) and b0.shape == (0, 3)


def test_a_boxed_occluder_mesh_blocks_exactly_the_rays_the_numeric_one_does():
    """ShadowScene._scene hands embreex's TriangleMesh the vertices as Python floats and the faces as
    tuples (_boxed_faces): the same float32 triangles as the numeric arrays, so the same answers."""
    from embreex import rtcore_scene
    from embreex.mesh_construction import TriangleMesh
    rng = np.random.default_rng(9)
    n = 30
    g = np.linspace(-1.0, 1.0, n)
    x, y = np.meshgrid(g, g, indexing="ij")
    verts = np.stack([x.ravel(), y.ravel(), 0.3 * np.sin(4.0 * x.ravel()) * np.cos(3.0 * y.ravel())], axis=1)
    verts[0] = (np.float32(1e30), -0.0, np.float32(1.4e-45))     # huge, negative zero, subnormal
    q = np.arange(n * n).reshape(n, n)
    faces = np.concatenate([np.stack([q[:-1, :-1].ravel(), q[1:, :-1].ravel(), q[1:, 1:].ravel()], 1),
                            np.stack([q[:-1, :-1].ravel(), q[1:, 1:].ravel(), q[:-1, 1:].ravel()], 1)]).astype(np.int32)
    sc = shadows.ShadowScene([], np.zeros(3), 0.0)
    boxed = sc._boxed_faces(faces)
    assert boxed is sc._boxed_faces(faces)                     # made once per mesh
    assert [tuple(t) for t in boxed] == [tuple(r) for r in faces.tolist()]
    v32 = verts.astype(np.float32)
    vo = v32.astype(object)
    np.testing.assert_array_equal(np.array(vo.tolist(), dtype=np.float32).view(np.uint32), v32.view(np.uint32))
    plain = rtcore_scene.EmbreeScene(robust=True)
    TriangleMesh(plain, v32, faces)
    box = rtcore_scene.EmbreeScene(robust=True)
    TriangleMesh(box, vo, boxed)
    _assert_same_occlusion(rng, verts, faces, plain, box)


def test_boxed_faces_are_bounded_and_skip_what_they_cannot_hold(monkeypatch):
    monkeypatch.setattr(shadows, "BOXED_TRIANGLES", 10)
    sc = shadows.ShadowScene([], np.zeros(3), 0.0)
    small = np.array([[0, 1, 2], [2, 1, 3]], np.int32)
    assert sc._boxed_faces(small) is not None
    assert sc._boxed_faces(np.zeros((9, 3), np.int32)) is None           # past the bound: numeric
    assert sc._boxed_faces(np.array([[0, -1, 2]], np.int32)) is None     # a bad index: numeric
    assert sc._boxed_faces(np.zeros((3, 3))) is None                      # not integers
