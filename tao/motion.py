"""Motion data: what the TAO is built from (DESIGN.md §2).

An object with static topology is sampled at times t_0 < ... < t_n.  We keep only per-sample vertex
data plus the face list; TVEs (face f over interval i) and bilinear patches (edge e over interval i)
are implicit.  Memory is N_t * V * 3 float64 per attribute.

A rigid object (one local mesh moved by its world matrix) is stored by its matrices only
(`MotionData.rigid`): the local positions and normals once, one 4x4 matrix per sample.  Its
`positions` and `normals` are computed from them on every access, always by the same arithmetic
(bit-identical each time), and never kept: nbytes() counts what is stored.
"""
from __future__ import annotations

from typing import Optional

import numpy as np


class MotionDataError(ValueError):
    """Raised for motion data that cannot form a TAO; the message names the object and the fix."""


def rigid_positions(local: np.ndarray, matrices: np.ndarray) -> np.ndarray:
    """(N_t, V, 3) world positions M_t @ local (affine part of each (4, 4) matrix), C-contiguous.

    Spelled out as ((x m_i0 + y m_i1) + z m_i2) + m_i3 with element-wise ufuncs: every output is
    those four products and three sums in that order, whatever the memory layout of the inputs
    (np.einsum's summation order depends on the layout, so it can differ in the last bit between a
    C-ordered copy and Blender's column-major matrices).  This is the order the engine's einsum
    took on Blender's matrices, so engine renders keep their bits."""
    r = matrices[:, None, :3, :3]                  # (N_t, 1, 3, 3): r[..., j] is column j
    x = local[None, :, None, :]                    # (1, V, 1, 3)
    out = np.empty((matrices.shape[0], local.shape[0], 3))
    with np.errstate(over="ignore", invalid="ignore"):    # an overflow is MotionData.validate's to report
        np.multiply(x[..., 0], r[..., 0], out=out)
        out += x[..., 1] * r[..., 1]
        out += x[..., 2] * r[..., 2]
        out += matrices[:, None, :3, 3]
    return out


def normals_to_world(n: np.ndarray, matrix: np.ndarray) -> Optional[np.ndarray]:
    """(V, 3) unit world normals of local normals n under one (4, 4) matrix, or None when its linear
    part is singular.  Normals transform by the inverse transpose of the linear part (non-uniform
    scale); zero-length results stay zero."""
    lin = matrix[:3, :3]
    try:
        nt = np.linalg.inv(lin).T
    except np.linalg.LinAlgError:
        return None
    w = n @ nt.T
    length = np.linalg.norm(w, axis=-1, keepdims=True)
    return np.divide(w, length, out=np.zeros_like(w), where=length > 0)


def rigid_normals(local_normals: np.ndarray, matrices: np.ndarray) -> np.ndarray:
    """(N_t, V, 3) world normals, one normals_to_world per sample (the engine's per-sample arithmetic,
    so the bits match).  A sample whose matrix has a singular linear part (scale 0: the object is
    flattened and its faces are degenerate) gets zero normals."""
    out = np.zeros((matrices.shape[0],) + local_normals.shape)
    with np.errstate(over="ignore", invalid="ignore"):    # a NaN result is MotionData.validate's to report
        for s in range(matrices.shape[0]):
            w = normals_to_world(local_normals, matrices[s])
            if w is not None:
                out[s] = w
    return out


def camera_relative_matrices(current: np.ndarray, camera_at: np.ndarray) -> np.ndarray:
    """(m, 4, 4) C(f) C(t)^-1 for the current camera matrix C(f) and the camera's (m, 4, 4) matrices
    C(t) at m times: what takes a world point at time t to where the current camera sees it as the
    camera at t did (np.linalg.LinAlgError for a singular C(t))."""
    return np.asarray(current, dtype=np.float64) @ np.linalg.inv(np.asarray(camera_at, dtype=np.float64))


def camera_relative_positions(rel: np.ndarray, positions: np.ndarray) -> np.ndarray:
    """(m, V, 3) positions (m samples) moved by the (m, 4, 4) camera_relative_matrices."""
    return np.einsum("sij,svj->svi", rel[:, :3, :3], positions) + rel[:, None, :3, 3]


class MotionData:
    """One object's sampled motion.

    name        object name (used in every error message)
    faces       (F, 3) int32 triangle vertex indices (triangulated, e.g. Blender loop triangles)
    times       (N_t,) float64 strictly increasing sample times, in frames
    positions   (N_t, V, 3) float64 world-space vertex positions at each sample time
    uvs         optional (F, 3, 2) float64 per-corner UVs (static over time)
    normals     optional (N_t, V, 3) float64 per-vertex shading normals at each sample time;
                None means flat shading from the geometric normal
    attributes  optional per-vertex attributes: name -> (V, k) (static) or (N_t, V, k) float64
    matrices    optional (N_t, 4, 4) world matrices when the object is rigid

    The rigid form (`MotionData.rigid`) stores instead
    local_positions  (V, 3) float64 object-space positions
    local_normals    optional (V, 3) float64 object-space normals
    matrices         (N_t, 4, 4) float64 affine world matrices (bottom row 0 0 0 1)
    and computes `positions` (rigid_positions) and `normals` (rigid_normals) on each access.  In the
    per-vertex form local_positions and local_normals are None.
    """

    def __init__(self, name: str, faces, times, positions, uvs=None, normals=None, attributes=None,
                 matrices=None):
        self.name = name
        self.faces = _face_indices(name, faces)
        self.times = np.ascontiguousarray(np.atleast_1d(times), dtype=np.float64)
        self._positions = np.ascontiguousarray(positions, dtype=np.float64)
        self._normals = None if normals is None else np.ascontiguousarray(normals, dtype=np.float64)
        self.local_positions = None
        self.local_normals = None
        self._finish(uvs, attributes, matrices)

    @classmethod
    def rigid(cls, name: str, faces, times, local_positions, matrices, uvs=None, local_normals=None,
              attributes=None) -> "MotionData":
        """A rigid object stored by matrices only: world positions at sample s are matrices[s] @
        local_positions, world normals the inverse transpose of its linear part applied to
        local_normals, renormalised (rigid_normals)."""
        self = cls.__new__(cls)
        self.name = name
        self.faces = _face_indices(name, faces)
        self.times = np.ascontiguousarray(np.atleast_1d(times), dtype=np.float64)
        self._positions = None
        self._normals = None
        self.local_positions = np.ascontiguousarray(local_positions, dtype=np.float64)
        self.local_normals = None if local_normals is None else np.ascontiguousarray(local_normals, dtype=np.float64)
        if matrices is None:
            raise MotionDataError(f"object '{name}': a rigid object needs its (N_t, 4, 4) world matrices")
        self._finish(uvs, attributes, matrices)
        return self

    def _finish(self, uvs, attributes, matrices):
        self.uvs = None if uvs is None else np.ascontiguousarray(uvs, dtype=np.float64)
        self.attributes = {} if attributes is None else attributes
        self.matrices = None if matrices is None else np.ascontiguousarray(matrices, dtype=np.float64)
        self.validate()

    def per_vertex(self) -> "MotionData":
        """This motion with positions and normals held per vertex (computed once here for the rigid
        form, the same bits its properties give; matrices kept), for code that reads them many times
        (a render); the per-vertex form itself is returned as it is."""
        if not self.is_rigid:
            return self
        return MotionData(self.name, self.faces, self.times, self.positions, uvs=self.uvs, normals=self.normals,
                          attributes=self.attributes, matrices=self.matrices)

    def __repr__(self) -> str:
        form = "rigid" if self.is_rigid else "per-vertex"
        return (f"MotionData({self.name!r}, {self.n_faces} faces, {self.n_vertices} vertices, "
                f"{self.n_samples} samples, {form})")

    @property
    def is_rigid(self) -> bool:
        """True for the compact rigid form (local data and matrices; positions computed on access)."""
        return self.local_positions is not None

    @property
    def positions(self) -> np.ndarray:
        """(N_t, V, 3) world positions; computed afresh (same bits) on each access in the rigid form."""
        if self._positions is not None:
            return self._positions
        return rigid_positions(self.local_positions, self.matrices)

    @property
    def normals(self) -> Optional[np.ndarray]:
        """(N_t, V, 3) world normals or None; computed afresh (same bits) on each access in the rigid form."""
        if self._normals is not None or self.local_normals is None:
            return self._normals
        return rigid_normals(self.local_normals, self.matrices)

    @property
    def n_samples(self) -> int:
        return int(self.times.shape[0])

    @property
    def n_vertices(self) -> int:
        if self.is_rigid:
            return int(self.local_positions.shape[0])
        return int(self._positions.shape[1])

    @property
    def n_faces(self) -> int:
        return int(self.faces.shape[0])

    @property
    def is_static(self) -> bool:
        return self.n_samples == 1

    def nbytes(self) -> int:
        """Memory held by the TAO's per-sample data (what Table 1 of the paper calls TAO memory): what
        is stored, so a rigid object counts its local mesh and matrices, not the positions they give."""
        total = self.faces.nbytes + self.times.nbytes
        for a in (self._positions, self._normals, self.local_positions, self.local_normals, self.uvs,
                  self.matrices):
            if a is not None:
                total += a.nbytes
        total += sum(np.asarray(a).nbytes for a in self.attributes.values())
        return int(total)

    def per_vertex_nbytes(self) -> int:
        """Bytes the per-vertex form's positions and normals take ((N_t, V, 3) float64 each): what a
        rigid object would hold without its matrices."""
        per = self.n_samples * self.n_vertices * 3 * 8
        has_normals = self._normals is not None or self.local_normals is not None
        return int(per * (2 if has_normals else 1))

    def validate(self) -> None:
        n = self.name
        f, t = self.faces, self.times
        if f.size == 0:
            raise MotionDataError(f"object '{n}': has no faces; give it a mesh with at least one face")
        if f.ndim != 2 or f.shape[1] != 3:
            raise MotionDataError(f"object '{n}': faces must be an (F, 3) array of triangles, got shape {f.shape}")
        if f.shape[0] == 0:
            raise MotionDataError(f"object '{n}': has no faces; give it a mesh with at least one face")
        if t.ndim != 1:
            raise MotionDataError(f"object '{n}': sample times must be a 1-D array, got shape {t.shape}")
        if t.shape[0] == 0:
            raise MotionDataError(f"object '{n}': needs at least one sample time")
        if not np.all(np.isfinite(t)):
            raise MotionDataError(f"object '{n}': sample times contain NaN or inf")
        if t.shape[0] > 1 and not np.all(np.diff(t) > 0):
            raise MotionDataError(f"object '{n}': sample times must be strictly increasing")
        if self.matrices is not None and self.matrices.shape != (t.shape[0], 4, 4):
            raise MotionDataError(f"object '{n}': matrices must be (N_t, 4, 4), got {self.matrices.shape}")
        if self.matrices is not None and not np.all(np.isfinite(self.matrices)):
            s = int(np.argwhere(~np.isfinite(self.matrices).all(axis=(1, 2)))[0, 0])
            raise MotionDataError(f"object '{n}': matrices contain NaN or inf (sample {s}, t={t[s]:g})")
        if self.is_rigid:
            self._validate_rigid()
        p = self.positions      # the rigid form computes it once here, to check what the kernel will read
        if p.ndim != 3 or p.shape[2] != 3:
            raise MotionDataError(f"object '{n}': positions must be (N_t, V, 3), got shape {p.shape}")
        if p.shape[0] != t.shape[0]:
            raise MotionDataError(
                f"object '{n}': {p.shape[0]} position samples for {t.shape[0]} sample times; they must match")
        if not np.all(np.isfinite(p)):
            bad = np.argwhere(~np.isfinite(p).all(axis=2))
            s, v = bad[0]
            why = " (its local position times the world matrix overflows)" if self.is_rigid else ""
            raise MotionDataError(
                f"object '{n}': position of vertex {v} at sample {s} (t={t[s]:g}) is NaN or inf{why}")
        if p.shape[1] == 0:
            raise MotionDataError(f"object '{n}': positions hold no vertices; give it a mesh with at least one face")
        if f.min() < 0 or f.max() >= p.shape[1]:
            raise MotionDataError(
                f"object '{n}': face indices must be in [0, {p.shape[1]}), found {f.min()}..{f.max()}")
        if self.uvs is not None and self.uvs.shape != (f.shape[0], 3, 2):
            raise MotionDataError(f"object '{n}': uvs must be (F, 3, 2) = ({f.shape[0]}, 3, 2), got {self.uvs.shape}")
        if self.uvs is not None and not np.all(np.isfinite(self.uvs)):
            raise MotionDataError(f"object '{n}': uvs contain NaN or inf")
        if self._normals is not None and self._normals.shape != p.shape:
            raise MotionDataError(f"object '{n}': normals must have the shape of positions {p.shape}, got {self._normals.shape}")
        if self._normals is not None and not np.all(np.isfinite(self._normals)):
            raise MotionDataError(f"object '{n}': normals contain NaN or inf")
        wn = self.normals if self.local_normals is not None else None
        if wn is not None and not np.all(np.isfinite(wn)):
            s = int(np.argwhere(~np.isfinite(wn).all(axis=(1, 2)))[0, 0])
            raise MotionDataError(f"object '{n}': world normals at sample {s} (t={t[s]:g}) are NaN or inf: the "
                                  "matrix's linear part is too close to singular to invert")
        for key, a in self.attributes.items():
            a = np.asarray(a)
            ok = (a.ndim == 2 and a.shape[0] == p.shape[1]) or (a.ndim == 3 and a.shape[:2] == p.shape[:2])
            if not ok:
                raise MotionDataError(f"object '{n}': attribute '{key}' must be (V, k) or (N_t, V, k), got {a.shape}")
            if not np.all(np.isfinite(a)):
                raise MotionDataError(f"object '{n}': attribute '{key}' contains NaN or inf")

    def _validate_rigid(self) -> None:
        n, lp, ln, m = self.name, self.local_positions, self.local_normals, self.matrices
        if lp.ndim != 2 or lp.shape[1] != 3:
            raise MotionDataError(f"object '{n}': local positions must be (V, 3), got shape {lp.shape}")
        if lp.shape[0] == 0:
            raise MotionDataError(f"object '{n}': local positions hold no vertices; give it a mesh with at least one face")
        if not np.all(np.isfinite(lp)):
            v = int(np.argwhere(~np.isfinite(lp).all(axis=1))[0, 0])
            raise MotionDataError(f"object '{n}': local position of vertex {v} is NaN or inf")
        if ln is not None and ln.shape != lp.shape:
            raise MotionDataError(f"object '{n}': local normals must have the shape of local positions "
                                  f"{lp.shape}, got {ln.shape}")
        if ln is not None and not np.all(np.isfinite(ln)):
            v = int(np.argwhere(~np.isfinite(ln).all(axis=1))[0, 0])
            raise MotionDataError(f"object '{n}': local normal of vertex {v} is NaN or inf")
        bottom = m[:, 3, :]
        if not np.all(bottom == np.array([0.0, 0.0, 0.0, 1.0])):
            s = int(np.argwhere(~(bottom == np.array([0.0, 0.0, 0.0, 1.0])).all(axis=1))[0, 0])
            raise MotionDataError(f"object '{n}': matrix at sample {s} (t={self.times[s]:g}) is not affine "
                                  f"(bottom row {bottom[s].tolist()}, must be [0, 0, 0, 1])")


def _face_indices(name: str, faces) -> np.ndarray:
    """Faces as int32 without silent damage: a plain cast would truncate 1.5 to 1 and wrap 2^31."""
    a = np.asarray(faces)
    if a.size and not (np.issubdtype(a.dtype, np.integer) or np.issubdtype(a.dtype, np.floating)):
        raise MotionDataError(f"object '{name}': face indices must be integers, got dtype {a.dtype}")
    if a.size and np.issubdtype(a.dtype, np.floating):
        if not np.all(np.isfinite(a)) or not np.all(a == np.round(a)):
            raise MotionDataError(f"object '{name}': face indices must be whole numbers")
    if a.size and (a.max() > np.iinfo(np.int32).max or a.min() < np.iinfo(np.int32).min):
        raise MotionDataError(f"object '{name}': face index {a.max()} does not fit in int32")
    return np.ascontiguousarray(a, dtype=np.int32)


def edges_of(faces: np.ndarray):
    """Unique edges of a triangle list in canonical order j < k (DESIGN.md §3).

    Returns (edges (E, 2) int32, face_edges (F, 3) int32, face_edge_sign (F, 3) int8).  Face corner c's
    edge is the one opposite corner c, i.e. (v[(c+1)%3], v[(c+2)%3]); its sign is +1 when that
    directed edge runs j -> k and -1 when it runs k -> j, so that sign * E_canonical is the face's own
    edge function and both faces sharing an edge read the same (bit-identical) polynomial.
    """
    faces = np.asarray(faces, dtype=np.int64)
    a = faces[:, [1, 2, 0]]
    b = faces[:, [2, 0, 1]]
    lo = np.minimum(a, b)
    hi = np.maximum(a, b)
    key = lo * (int(faces.max()) + 1 if faces.size else 1) + hi
    uniq, inv = np.unique(key.ravel(), return_inverse=True)
    first = np.zeros(uniq.shape[0], dtype=np.int64)
    first[inv[::-1]] = np.arange(inv.shape[0])[::-1]
    edges = np.stack([lo.ravel()[first], hi.ravel()[first]], axis=1).astype(np.int32)
    face_edges = inv.reshape(faces.shape).astype(np.int32)
    sign = np.where(a < b, 1, -1).astype(np.int8)
    return edges, face_edges, sign
