"""MotionData validation (every error names the object and the problem) and edges_of (DESIGN.md §2-3)."""
import numpy as np
import pytest

from motion_effects.tao.motion import MotionData, MotionDataError, edges_of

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
