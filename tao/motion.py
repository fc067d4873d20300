"""Motion data: what the TAO is built from (DESIGN.md §2).

An object with static topology is sampled at times t_0 < ... < t_n.  We keep only per-sample vertex
data plus the face list; TVEs (face f over interval i) and bilinear patches (edge e over interval i)
are implicit.  Memory is N_t * V * 3 float64 per attribute.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Optional

import numpy as np


class MotionDataError(ValueError):
    """Raised for motion data that cannot form a TAO; the message names the object and the fix."""


@dataclass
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
    matrices    optional (N_t, 4, 4) world matrices when the object is rigid (positions are then
                local_positions transformed; kept so rigid objects can be stored by matrix only)
    """

    name: str
    faces: np.ndarray
    times: np.ndarray
    positions: np.ndarray
    uvs: Optional[np.ndarray] = None
    normals: Optional[np.ndarray] = None
    attributes: dict = field(default_factory=dict)
    matrices: Optional[np.ndarray] = None

    def __post_init__(self):
        self.faces = _face_indices(self.name, self.faces)
        self.times = np.ascontiguousarray(np.atleast_1d(self.times), dtype=np.float64)
        self.positions = np.ascontiguousarray(self.positions, dtype=np.float64)
        if self.uvs is not None:
            self.uvs = np.ascontiguousarray(self.uvs, dtype=np.float64)
        if self.normals is not None:
            self.normals = np.ascontiguousarray(self.normals, dtype=np.float64)
        if self.matrices is not None:
            self.matrices = np.ascontiguousarray(self.matrices, dtype=np.float64)
        self.validate()

    @property
    def n_samples(self) -> int:
        return int(self.times.shape[0])

    @property
    def n_vertices(self) -> int:
        return int(self.positions.shape[1])

    @property
    def n_faces(self) -> int:
        return int(self.faces.shape[0])

    @property
    def is_static(self) -> bool:
        return self.n_samples == 1

    def nbytes(self) -> int:
        """Memory held by the TAO's per-sample data (what Table 1 of the paper calls TAO memory)."""
        total = self.faces.nbytes + self.times.nbytes + self.positions.nbytes
        for a in (self.uvs, self.normals, self.matrices):
            if a is not None:
                total += a.nbytes
        total += sum(np.asarray(a).nbytes for a in self.attributes.values())
        return int(total)

    def validate(self) -> None:
        n = self.name
        f, t, p = self.faces, self.times, self.positions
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
        if p.ndim != 3 or p.shape[2] != 3:
            raise MotionDataError(f"object '{n}': positions must be (N_t, V, 3), got shape {p.shape}")
        if p.shape[0] != t.shape[0]:
            raise MotionDataError(
                f"object '{n}': {p.shape[0]} position samples for {t.shape[0]} sample times; they must match")
        if not np.all(np.isfinite(p)):
            bad = np.argwhere(~np.isfinite(p).all(axis=2))
            s, v = bad[0]
            raise MotionDataError(
                f"object '{n}': position of vertex {v} at sample {s} (t={t[s]:g}) is NaN or inf")
        if p.shape[1] == 0:
            raise MotionDataError(f"object '{n}': positions hold no vertices; give it a mesh with at least one face")
        if f.min() < 0 or f.max() >= p.shape[1]:
            raise MotionDataError(
                f"object '{n}': face indices must be in [0, {p.shape[1]}), found {f.min()}..{f.max()}")
        if self.uvs is not None and self.uvs.shape != (f.shape[0], 3, 2):
            raise MotionDataError(f"object '{n}': uvs must be (F, 3, 2) = ({f.shape[0]}, 3, 2), got {self.uvs.shape}")
        if self.uvs is not None and not np.all(np.isfinite(self.uvs)):
            raise MotionDataError(f"object '{n}': uvs contain NaN or inf")
        if self.normals is not None and self.normals.shape != p.shape:
            raise MotionDataError(f"object '{n}': normals must have the shape of positions {p.shape}, got {self.normals.shape}")
        if self.normals is not None and not np.all(np.isfinite(self.normals)):
            raise MotionDataError(f"object '{n}': normals contain NaN or inf")
        if self.matrices is not None and self.matrices.shape != (t.shape[0], 4, 4):
            raise MotionDataError(f"object '{n}': matrices must be (N_t, 4, 4), got {self.matrices.shape}")
        if self.matrices is not None and not np.all(np.isfinite(self.matrices)):
            raise MotionDataError(f"object '{n}': matrices contain NaN or inf")
        for key, a in self.attributes.items():
            a = np.asarray(a)
            ok = (a.ndim == 2 and a.shape[0] == p.shape[1]) or (a.ndim == 3 and a.shape[:2] == p.shape[:2])
            if not ok:
                raise MotionDataError(f"object '{n}': attribute '{key}' must be (V, k) or (N_t, V, k), got {a.shape}")
            if not np.all(np.isfinite(a)):
                raise MotionDataError(f"object '{n}': attribute '{key}' contains NaN or inf")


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
