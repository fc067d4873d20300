"""The instant render of objects without effects (DESIGN.md §1, §3 "Why not Embree for the TAO").

Objects without effects enter the composite as their surface at the current time, found by
closest-hit rays with Embree (embreex).  Embree works in float32, so it only picks the triangle: the
geometry is given to it camera-relative (which keeps float32 rounding at the scale of the scene
around the camera, not of the world coordinates), and the hit is then recomputed in float64 against
the picked triangle (barycentrics, planar depth, position), so depth and attributes are as exact as
the kernel's.  Rays start on the near plane, so nothing at depth <= clip_start is hit.

The result is ordinary Fragments (one per hit pixel sample, duration 0 at the current time) and so
shades, composites and filters exactly like the fragments of effect programs.
"""
from __future__ import annotations

import numpy as np

from ..tao.fragments import interpolate_positions
from ..tao.soa import Fragments


def positions_at(motion, time: float) -> np.ndarray:
    """(V, 3) vertex positions at `time`, linear between TAO samples, held beyond the ends."""
    return np.asarray(interpolate_positions(motion, np.array([float(time)])), dtype=np.float64)[0]


def _bracket(times: np.ndarray, t: float):
    if times.shape[0] == 1 or t <= times[0]:
        return 0, 0, 0.0
    if t >= times[-1]:
        n = times.shape[0] - 1
        return n, n, 0.0
    i = int(np.searchsorted(times, t, side="right") - 1)
    return i, i + 1, (t - times[i]) / (times[i + 1] - times[i])


def _lerp_samples(times: np.ndarray, data: np.ndarray, t: float) -> np.ndarray:
    i, j, a = _bracket(times, t)
    if i == j:
        return data[i].copy()
    return data[i] + a * (data[j] - data[i])


def velocities_at(motion, time: float) -> np.ndarray:
    """(V, 3) world velocity (units per frame) of the piecewise-linear motion at `time`
    (the interval that starts at `time` when it falls on a sample; 0 outside the sampled range)."""
    times = motion.times
    if times.shape[0] == 1 or time < times[0] or time >= times[-1]:
        return np.zeros((motion.n_vertices, 3))
    i = int(np.searchsorted(times, time, side="right") - 1)
    return (motion.positions[i + 1] - motion.positions[i]) / (times[i + 1] - times[i])


def _hit_float64(o, d, a, b, c):
    """Ray o + s d against triangles (a, b, c), all (n, 3) float64: (s, beta, gamma), Moller-Trumbore.
    The triangle was chosen by Embree; here only its plane and barycentrics are recomputed."""
    e1 = b - a
    e2 = c - a
    pv = np.cross(d, e2)
    det = np.einsum("ij,ij->i", e1, pv)
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / det
        tv = o - a
        beta = np.einsum("ij,ij->i", tv, pv) * inv
        qv = np.cross(tv, e1)
        gamma = np.einsum("ij,ij->i", d, qv) * inv
        s = np.einsum("ij,ij->i", e2, qv) * inv
    return s, beta, gamma


# how many surfaces a pixel sample sees through objects whose material has alpha (InstantScene.fragments)
SEE_THROUGH_LAYERS = 8


def instant_fragments(objects, camera, time: float, rows=None) -> Fragments:
    """Fragments of the nearest surface of `objects` at `time` for every pixel sample (of the pixel
    rows rows=(r0, r1) only, when given: the same fragments those rows get from the whole image).

    objects: list of (obj_index, MotionData).  Returns Fragments with visible = True, duration 0,
    segment = trace = bin = -1."""
    return InstantScene(objects, camera, time).fragments(rows)


class InstantScene:
    """The objects without effects posed at `time` in one Embree scene, built once per frame and
    asked band after band (effects/render.py): fragments(rows) casts the rows' rays only."""

    def __init__(self, objects, camera, time: float):
        self.objects = [(int(i), m) for i, m in objects]
        self.camera = camera
        self.time = float(time)
        self.scene = None
        if not self.objects:
            return
        from embreex import rtcore_scene
        from embreex.mesh_construction import TriangleMesh

        origin = camera.origin
        self.scene = rtcore_scene.EmbreeScene()
        self.posed = []
        for obj_index, motion in self.objects:
            p = positions_at(motion, time)
            if not np.all(np.isfinite(p)):
                raise ValueError(f"object '{motion.name}': positions at frame {time:g} are not finite")
            self.posed.append(p)
            rel = (p - origin).astype(np.float32)
            TriangleMesh(self.scene, rel[motion.faces])
        # committed here, once: Embree builds a scene at its first query, and two bands of rows may
        # query it at once (effects/bandpool.py)
        self.scene.run(np.zeros((0, 3), np.float32), np.zeros((0, 3), np.float32), output=1)

    def fragments(self, rows=None, see_through=()) -> Fragments:
        """The nearest surface per pixel sample; behind a surface of an object in see_through (one
        whose material has alpha below 1) also the next one, up to SEE_THROUGH_LAYERS deep."""
        if self.scene is None:
            return Fragments.empty(0)
        camera = self.camera
        origin = camera.origin
        p0 = camera.sample_range(rows)[0]
        o_world, d_world = camera.world_rays(None if rows is None else camera.sample_positions(rows=rows))
        fwd = -camera.rotation[:, 2]
        # push every ray origin to the near plane: planar depth clip_start along the ray
        step = camera.clip_start / (d_world @ fwd)
        o_near = (o_world + step[:, None] * d_world - origin).astype(np.float32)
        d32 = d_world.astype(np.float32)
        through = np.array(sorted({g for g, (i, _) in enumerate(self.objects) if i in set(see_through)}), np.int64)
        parts = []
        rays = np.arange(o_world.shape[0])
        for _layer in range(SEE_THROUGH_LAYERS if through.size else 1):
            hits = self.scene.run(o_near[rays], d32[rays], output=1)
            prim = np.full(o_world.shape[0], -1, np.int64)
            geom = np.full(o_world.shape[0], -1, np.int64)
            prim[rays] = np.asarray(hits["primID"], dtype=np.int64)
            geom[rays] = np.asarray(hits["geomID"], dtype=np.int64)
            hit = rays[prim[rays] >= 0]
            if hit.size == 0:
                break
            parts.append(self._hits(o_world, d_world, prim, geom, hit, p0))
            # rays that hit a see-through object go on from just beyond the hit (Embree picks the
            # next triangle; _hits recomputes each hit in float64 on the camera's own ray)
            go = np.isin(geom[rays], through) & (prim[rays] >= 0)
            tfar = np.asarray(hits["tfar"], dtype=np.float64)[go]
            rays = rays[go]
            if rays.size == 0:
                break
            o_near[rays] += (d32[rays] * (tfar * (1.0 + 1e-5) + 1e-6)[:, None]).astype(np.float32)
        return Fragments.concat(parts) if parts else Fragments.empty(0)

    def _hits(self, o_world, d_world, prim, geom, hit, p0) -> Fragments:
        camera, time, objects, posed = self.camera, self.time, self.objects, self.posed
        origin = camera.origin
        parts = []
        for g, (obj_index, motion) in enumerate(objects):
            rows = hit[geom[hit] == g]
            if rows.size == 0:
                continue
            face = prim[rows]
            tri = motion.faces[face]
            p = posed[g]
            a, b, c = (p[tri[:, k]] - origin for k in range(3))
            o = o_world[rows] - origin
            d = d_world[rows]
            s, beta, gamma = _hit_float64(o, d, a, b, c)
            bary = np.stack([1.0 - beta - gamma, beta, gamma], axis=1)
            # Embree's float32 hit may sit a rounding step outside the float64 triangle at an edge
            bary = np.clip(bary, 0.0, 1.0)
            bary /= bary.sum(axis=1, keepdims=True)
            rel = bary[:, :1] * a + bary[:, 1:2] * b + bary[:, 2:] * c
            pos = rel + origin
            depth = -(rel @ camera.rotation[:, 2])
            ok = np.isfinite(s) & (depth > camera.clip_start) & (depth <= camera.clip_end)
            if not ok.all():
                rows, face, tri, bary, rel, pos, depth = (x[ok] for x in (rows, face, tri, bary, rel, pos, depth))
                a, b, c, d = a[ok], b[ok], c[ok], d[ok]
            n = rows.size
            if n == 0:
                continue
            geo_n = np.cross(b - a, c - a)
            geo_n /= np.maximum(np.linalg.norm(geo_n, axis=1, keepdims=True), 1e-300)
            facing = np.where(np.einsum("ij,ij->i", geo_n, d) < 0, 1, -1).astype(np.int8)
            if motion.normals is not None:
                vn = _lerp_samples(motion.times, motion.normals, float(time))
                nrm = np.einsum("ij,ijk->ik", bary, vn[tri])
                ln = np.linalg.norm(nrm, axis=1, keepdims=True)
                nrm = np.where(ln > 0, nrm / np.where(ln > 0, ln, 1.0), geo_n)
            else:
                nrm = geo_n
            uv = (np.einsum("ij,ijk->ik", bary, motion.uvs[face]) if motion.uvs is not None else np.zeros((n, 2)))
            vel = np.einsum("ij,ijk->ik", bary, velocities_at(motion, float(time))[tri])
            parts.append(Fragments(
                sample=rows.astype(np.int64) + p0, obj=np.full(n, obj_index, np.int32), face=face.astype(np.int32),
                segment=np.full(n, -1, np.int64), trace=np.full(n, -1, np.int64), bin=np.full(n, -1, np.int64),
                time=np.full(n, float(time)), duration=np.zeros(n), bary=bary, depth=depth, position=pos,
                normal=nrm, uv=uv, velocity=vel, facing=facing, visible=np.ones(n, bool)))
        return Fragments.concat(parts)
