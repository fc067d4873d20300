"""MotionData validation (every error names the object and the problem) and edges_of (DESIGN.md §2-3)."""
import numpy as np
import pytest

from motion_effects.tao.motion import MotionData, MotionDataError, edges_of, rigid_positions

TRI = [[0, 1, 2]]
P3 = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])


def pos(n=2):
    return np.stack([P3 + (i, 0, 0) for i in range(n)])


def good(**kw):
    args = dict(name="Cube", faces=TRI, times=[1.0, 2.0], positions=pos(2))
    args.update(kw)
    return MotionData(**args)


def test_valid_motion_and_properties():
    m = good(uvs=np.zeros((1, 3, 2)), normals=np.ones((2, 3, 3)), attributes={"w": np.ones((3, 1))},
             matrices=np.tile(np.eye(4), (2, 1, 1)))
    assert (m.n_samples, m.n_vertices, m.n_faces, m.is_static) == (2, 3, 1, False)
    assert m.faces.dtype == np.int32 and m.times.dtype == np.float64 and m.matrices.dtype == np.float64
    assert m.nbytes() == 12 + 16 + 144 + 48 + 144 + 256 + 24
    assert MotionData("S", TRI, 3.0, pos(1)).is_static


@pytest.mark.parametrize("kw, msg", [
    (dict(positions=pos(3)), "3 position samples for 2 sample times"),
    (dict(times=[1.0, 1.0]), "strictly increasing"),
    (dict(times=[2.0, 1.0]), "strictly increasing"),
    (dict(times=[1.0, np.nan]), "sample times contain NaN or inf"),
    (dict(times=[1.0, np.inf]), "sample times contain NaN or inf"),
    (dict(times=[[1.0, 2.0]]), "1-D array"),
    (dict(times=[], positions=np.zeros((0, 3, 3))), "at least one sample time"),
    (dict(faces=np.zeros((0, 3))), "has no faces"),
    (dict(faces=[]), "has no faces"),
    (dict(faces=[[0, 1]]), r"faces must be an \(F, 3\)"),
    (dict(faces=[[0, 1, 3]]), r"face indices must be in \[0, 3\), found 0..3"),
    (dict(faces=[[-1, 1, 2]]), r"face indices must be in \[0, 3\)"),
    (dict(faces=[[0, 1, 1.5]]), "whole numbers"),
    (dict(faces=[[0, 1, 2 ** 33]]), "does not fit in int32"),
    (dict(faces=[["a", "b", "c"]]), "must be integers"),
    (dict(positions=np.zeros((2, 3, 2))), r"positions must be \(N_t, V, 3\)"),
    (dict(positions=np.zeros((2, 0, 3))), "no vertices"),
    (dict(uvs=np.zeros((2, 3, 2))), r"uvs must be \(F, 3, 2\)"),
    (dict(uvs=np.full((1, 3, 2), np.nan)), "uvs contain NaN"),
    (dict(normals=np.zeros((1, 3, 3))), "normals must have the shape of positions"),
    (dict(normals=np.full((2, 3, 3), np.inf)), "normals contain NaN or inf"),
    (dict(matrices=np.zeros((3, 4, 4))), r"matrices must be \(N_t, 4, 4\)"),
    (dict(matrices=np.full((2, 4, 4), np.nan)), "matrices contain NaN or inf"),
    (dict(attributes={"w": np.ones((4, 1))}), "attribute 'w' must be"),
    (dict(attributes={"w": np.full((2, 3, 1), np.nan)}), "attribute 'w' contains NaN"),
])
def test_bad_motion_names_object_and_problem(kw, msg):
    with pytest.raises(MotionDataError, match=r"object 'Cube': .*" + msg):
        good(**kw)


def test_nan_position_names_vertex_sample_and_time():
    p = pos(2)
    p[1, 2, 0] = np.nan
    with pytest.raises(MotionDataError, match=r"object 'Cube': position of vertex 2 at sample 1 \(t=2\)"):
        good(positions=p)
    p[1, 2, 0] = -np.inf
    with pytest.raises(MotionDataError, match="vertex 2 at sample 1"):
        good(positions=p)


def test_motion_data_error_is_a_value_error():
    assert issubclass(MotionDataError, ValueError)


def test_edges_of_canonical_order_shared_edges_and_signs():
    faces = np.array([[0, 1, 2], [2, 1, 3]])        # shared edge 1-2, opposite orientations
    edges, fe, sign = edges_of(faces)
    assert edges.dtype == np.int32 and fe.dtype == np.int32 and sign.dtype == np.int8
    assert np.all(edges[:, 0] < edges[:, 1])
    assert sorted(map(tuple, edges.tolist())) == [(0, 1), (0, 2), (1, 2), (1, 3), (2, 3)]
    for f in range(2):
        for c in range(3):
            a, b = faces[f, (c + 1) % 3], faces[f, (c + 2) % 3]
            j, k = edges[fe[f, c]]
            assert (min(a, b), max(a, b)) == (j, k)
            assert sign[f, c] == (1 if a < b else -1)
    # the shared edge is one edge, read with opposite signs by the two faces
    assert fe[0, 0] == fe[1, 2]
    assert sign[0, 0] == 1 and sign[1, 2] == -1


def test_edges_of_signed_edge_functions_reproduce_each_face_orientation():
    """sign * D.(H_j x H_k) equals the face's own directed D.(H_a x H_b) for every corner."""
    rng = np.random.default_rng(0)
    h = rng.normal(size=(6, 3))
    faces = np.array([[0, 1, 2], [3, 2, 1], [4, 0, 5], [5, 3, 4]])
    edges, fe, sign = edges_of(faces)
    d = np.array([0.1, -0.2, -1.0])
    for f in range(len(faces)):
        for c in range(3):
            a, b = faces[f, (c + 1) % 3], faces[f, (c + 2) % 3]
            j, k = edges[fe[f, c]]
            own = d @ np.cross(h[a], h[b])
            assert abs(sign[f, c] * (d @ np.cross(h[j], h[k])) - own) < 1e-14


# -- the rigid form: local mesh + one matrix per sample (DESIGN.md §2) -------------------------------

def _affine_matrices(n, seed=0):
    """n affine (4, 4) matrices with rotation, non-uniform scale, shear and translation."""
    rng = np.random.default_rng(seed)
    m = np.tile(np.eye(4), (n, 1, 1))
    m[:, :3, :3] = rng.normal(size=(n, 3, 3)) + 2.0 * np.eye(3)
    m[:, :3, 3] = rng.normal(scale=5.0, size=(n, 3))
    return m


def _rigid_case(n_t=4, seed=0):
    rng = np.random.default_rng(seed)
    local = rng.normal(size=(5, 3))
    ln = rng.normal(size=(5, 3))
    ln /= np.linalg.norm(ln, axis=1, keepdims=True)
    faces = [[0, 1, 2], [0, 2, 3], [1, 3, 4]]
    times = np.linspace(2.0, 5.0, n_t)
    return faces, times, local, ln, _affine_matrices(n_t, seed)


def _engine_per_vertex_form(local, ln, mats):
    """What engine/depsgraph.py stored for a rigid object before the rigid form: the einsum for the
    positions and, per sample, inverse transpose, matmul, renormalise for the normals, on a stack
    of column-major matrices (np.array(ob.matrix_world) is column-major; np.stack keeps that)."""
    mats = np.stack([np.asfortranarray(m) for m in mats])
    assert not mats.flags.c_contiguous
    positions = np.einsum("tij,vj->tvi", mats[:, :3, :3], local) + mats[:, None, :3, 3]
    normals = []
    for m in mats:
        w = ln @ np.linalg.inv(m[:3, :3]).T.T
        length = np.linalg.norm(w, axis=-1, keepdims=True)
        normals.append(np.divide(w, length, out=np.zeros_like(w), where=length > 0))
    return positions, np.stack(normals)


def test_rigid_form_gives_the_engine_per_vertex_bits_and_the_affine_transform():
    faces, times, local, ln, mats = _rigid_case()
    r = MotionData.rigid("Cube", faces, times, local, mats, local_normals=ln)
    pos, nrm = _engine_per_vertex_form(local, ln, mats)
    explicit = MotionData("Cube", faces, times, pos, normals=nrm, matrices=mats)
    # bit-identical to the per-vertex form the engine built (same arithmetic)
    np.testing.assert_array_equal(r.positions, explicit.positions)
    np.testing.assert_array_equal(r.normals, explicit.normals)
    assert r.positions.shape == (4, 5, 3) and r.normals.shape == (4, 5, 3)
    assert r.positions.dtype == np.float64 and r.positions.flags.c_contiguous and r.normals.flags.c_contiguous
    # independently: (M @ [x, 1])[:3] and the normalised inverse transpose, vertex by vertex
    for s in range(4):
        inv_t = np.linalg.inv(mats[s, :3, :3]).T
        for v in range(5):
            want = (mats[s] @ np.append(local[v], 1.0))[:3]
            np.testing.assert_allclose(r.positions[s, v], want, rtol=1e-15, atol=1e-15 * np.abs(want).max())
            w = inv_t @ ln[v]
            np.testing.assert_allclose(r.normals[s, v], w / np.linalg.norm(w), rtol=0, atol=4e-16)
    assert (r.n_samples, r.n_vertices, r.n_faces, r.is_rigid, explicit.is_rigid) == (4, 5, 3, True, False)
    # the same bits whatever the matrices' memory layout (np.einsum's summation order depends on it)
    mats_f = np.stack([np.asfortranarray(m) for m in mats])
    np.testing.assert_array_equal(rigid_positions(local, mats_f), r.positions)
    np.testing.assert_array_equal(rigid_positions(np.asfortranarray(local), mats), r.positions)
    np.testing.assert_array_equal(MotionData.rigid("Cube", faces, times, local, mats_f, local_normals=ln).normals,
                                  r.normals)
    assert r.local_positions.shape == (5, 3) and explicit.local_positions is None


def test_rigid_form_computes_positions_on_access_same_bits_every_time_and_stores_only_matrices():
    faces, times, local, ln, mats = _rigid_case()
    r = MotionData.rigid("Cube", faces, times, local, mats, local_normals=ln)
    p1, p2 = r.positions, r.positions
    assert p1 is not p2                                     # computed afresh, not kept
    np.testing.assert_array_equal(p1, p2)
    p1[:] = 0.0                                             # a caller's scratch copy does not reach the TAO
    np.testing.assert_array_equal(r.positions, p2)
    n1, n2 = r.normals, r.normals
    assert n1 is not n2
    np.testing.assert_array_equal(n1, n2)
    # stored: faces 3x3 int32, times 4 float64, local positions and normals 5x3 float64, matrices 4x4x4
    assert r.nbytes() == 36 + 32 + 120 + 120 + 512
    pos, nrm = _engine_per_vertex_form(local, ln, mats)
    explicit = MotionData("Cube", faces, times, pos, normals=nrm, matrices=mats)
    assert explicit.nbytes() == 36 + 32 + 480 + 480 + 512
    assert r.per_vertex_nbytes() == explicit.per_vertex_nbytes() == 960
    assert MotionData.rigid("Cube", faces, times, local, mats).per_vertex_nbytes() == 480
    assert MotionData.rigid("Cube", faces, times, local, mats).normals is None


def test_rigid_form_keeps_uvs_and_attributes():
    faces, times, local, ln, mats = _rigid_case()
    uvs = np.arange(18, dtype=float).reshape(3, 3, 2) / 18
    r = MotionData.rigid("Cube", faces, times, local, mats, uvs=uvs, attributes={"w": np.ones((5, 1))})
    np.testing.assert_array_equal(r.uvs, uvs)
    assert r.attributes["w"].shape == (5, 1)
    assert r.nbytes() == 36 + 32 + 120 + 512 + 144 + 40


def test_rigid_form_with_a_singular_sample_gives_zero_normals_there():
    faces, times, local, ln, mats = _rigid_case()
    mats[1, :3, :3] = np.diag([1.0, 1.0, 0.0])              # scaled flat at sample 1
    r = MotionData.rigid("Cube", faces, times, local, mats, local_normals=ln)
    np.testing.assert_array_equal(r.normals[1], np.zeros((5, 3)))
    _, nrm = _engine_per_vertex_form(local, ln, mats[[0, 2, 3]])
    np.testing.assert_array_equal(r.normals[[0, 2, 3]], nrm)


def _rigid(**kw):
    faces, times, local, ln, mats = _rigid_case()
    args = dict(name="Cube", faces=faces, times=times, local_positions=local, matrices=mats, local_normals=ln)
    args.update(kw)
    return MotionData.rigid(**args)


def _nan_at(a, index, value=np.nan):
    a = np.array(a, dtype=float)
    a[index] = value
    return a


@pytest.mark.parametrize("kw, msg", [
    (dict(matrices=None), r"a rigid object needs its \(N_t, 4, 4\) world matrices"),
    (dict(matrices=_affine_matrices(3)), r"matrices must be \(N_t, 4, 4\), got \(3, 4, 4\)"),
    (dict(matrices=np.tile(np.eye(3), (4, 1, 1))), r"matrices must be \(N_t, 4, 4\)"),
    (dict(matrices=_nan_at(_affine_matrices(4), (2, 0, 3))), r"matrices contain NaN or inf \(sample 2, t=4\)"),
    (dict(matrices=_nan_at(_affine_matrices(4), (1, 1, 1), np.inf)), r"matrices contain NaN or inf \(sample 1, t=3\)"),
    (dict(matrices=_nan_at(_affine_matrices(4), (3, 3, 0), 0.5)),
     r"matrix at sample 3 \(t=5\) is not affine \(bottom row \[0.5, 0.0, 0.0, 1.0\]"),
    (dict(local_positions=np.zeros((5, 2))), r"local positions must be \(V, 3\), got shape \(5, 2\)"),
    (dict(local_positions=np.zeros(3)), r"local positions must be \(V, 3\)"),
    (dict(local_positions=np.zeros((0, 3)), local_normals=None), "local positions hold no vertices"),
    (dict(local_positions=_nan_at(np.zeros((5, 3)), (4, 1))), "local position of vertex 4 is NaN or inf"),
    (dict(local_positions=np.zeros((4, 3)), local_normals=None), r"face indices must be in \[0, 4\), found 0..4"),
    (dict(local_normals=np.zeros((4, 3))), r"local normals must have the shape of local positions \(5, 3\), got \(4, 3\)"),
    (dict(local_normals=_nan_at(np.zeros((5, 3)), (3, 2), -np.inf)), "local normal of vertex 3 is NaN or inf"),
    (dict(local_positions=_nan_at(np.zeros((5, 3)), (2, 0), 1e308)),
     r"position of vertex 2 at sample 0 \(t=2\) is NaN or inf \(its local position times the world matrix overflows\)"),
    # inverse entries 1.5e308 in one column: 0.6 * 1.5e308 + 0.8 * 1.5e308 overflows, inf / inf is NaN
    (dict(matrices=_nan_at(np.tile(np.eye(4), (4, 1, 1)), (2, slice(0, 2), slice(0, 2)), [[1 / 1.5e308, 0], [-1, 1]]),
          local_normals=np.tile([0.6, 0.8, 0.0], (5, 1))),
     r"world normals at sample 2 \(t=4\) are NaN or inf: the matrix's linear part is too close to singular"),
    (dict(uvs=np.zeros((2, 3, 2))), r"uvs must be \(F, 3, 2\) = \(3, 3, 2\)"),
    (dict(attributes={"w": np.ones((4, 1))}), "attribute 'w' must be"),
    (dict(times=[1.0, 3.0, 2.0, 4.0]), "strictly increasing"),
])
def test_bad_rigid_motion_names_object_and_problem(kw, msg):
    with pytest.raises(MotionDataError, match=r"object 'Cube': .*" + msg):
        _rigid(**kw)


def test_rigid_trace_equals_the_per_vertex_trace():
    """trace_object reads the same positions from both forms, so every segment field is identical."""
    from dataclasses import fields

    from motion_effects.tao.camera import Camera
    from motion_effects.tao.kernel import trace_object

    sq = np.array([[-1.0, -1.0, 0.0], [1.0, -1.0, 0.0], [1.0, 1.0, 0.0], [-1.0, 1.0, 0.0]])
    faces = [[0, 1, 2], [0, 2, 3]]
    times = np.linspace(0.0, 2.0, 5)
    mats = np.tile(np.eye(4), (5, 1, 1))
    for k, t in enumerate(times):
        a = 0.4 * t
        mats[k, :3, :3] = [[np.cos(a), -np.sin(a), 0.0], [np.sin(a), np.cos(a), 0.0], [0.0, 0.0, 1.0]]
        mats[k, :3, 3] = (0.3 * t - 0.3, 0.1 * t, -5.0 - 0.2 * t)
    r = MotionData.rigid("Spin", faces, times, sq, mats)
    pos, _ = _engine_per_vertex_form(sq, sq, mats)
    explicit = MotionData("Spin", faces, times, pos, matrices=mats)
    cam = Camera(np.eye(4), 12, 10, (-0.3, -0.25, 0.3, 0.25), samples=2)
    a, b = trace_object(r, cam, windows=[(0.25, 1.9)]), trace_object(explicit, cam, windows=[(0.25, 1.9)])
    assert len(a) == len(b) > 100
    for f in fields(a):
        np.testing.assert_array_equal(getattr(a, f.name), getattr(b, f.name), err_msg=f.name)
