"""A brute-force reference for the trace kernel, written independently of tao/kernel/.

Plain Python and numpy, one ray and one TVE at a time, with a different formulation: the moving
triangle's vertices are interpolated in camera space at each tau and intersected with the ray by
Moller-Trumbore (barycentrics u, v, distance t); the inside/front/back state is sampled on a dense tau
grid and every change of state is located by bisection to ~1e-15.  It shares no code with the kernel
beyond Camera (for the ray directions), so agreement is evidence, not tautology.  Changes of state that
both begin and end between two grid points (pieces shorter than 1/n_grid) can be missed; the tests
keep the scenes generic so that this does not happen.
"""
from __future__ import annotations

import numpy as np

OUT, FRONT, BACK = 0, 1, -1


def _state(p0, p1, p2, origin, direction, near):
    """State of the ray against triangles (..., 3) stacked along axis 0 (vectorised over tau)."""
    e1 = p1 - p0
    e2 = p2 - p0
    pvec = np.cross(direction, e2)
    det = np.einsum("...i,...i->...", e1, pvec)
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / det
        tvec = origin - p0
        u = np.einsum("...i,...i->...", tvec, pvec) * inv
        qvec = np.cross(tvec, e1)
        v = np.einsum("...i,...i->...", np.broadcast_to(direction, qvec.shape), qvec) * inv
        dist = np.einsum("...i,...i->...", e2, qvec) * inv
        depth = -(origin[2] + dist * direction[2])
    inside = (det != 0) & np.isfinite(inv) & (u > 0) & (v > 0) & (u + v < 1) & (depth > near)
    # det = e1 . (dir x e2) = -dir . (e1 x e2): positive when the face's normal points at the viewer
    return np.where(inside, np.where(det > 0, FRONT, BACK), OUT)


def trace_ray_tve(P0, P1, origin, direction, near, n_grid=4096):
    """Segments (tau0, tau1, facing) of one ray on one TVE: P0, P1 (3, 3) camera-space vertices at
    the interval's ends."""
    P0 = np.asarray(P0, float)
    P1 = np.asarray(P1, float)
    origin = np.asarray(origin, float)
    direction = np.asarray(direction, float)

    def at(tau):
        tau = np.atleast_1d(np.asarray(tau, float))[:, None]
        V = [P0[c][None, :] + tau * (P1[c] - P0[c])[None, :] for c in range(3)]
        return _state(V[0], V[1], V[2], origin, direction, near)

    taus = np.linspace(0.0, 1.0, n_grid + 1)
    # state on the open grid cells, judged at their midpoints (robust to ties at grid points)
    mids = 0.5 * (taus[:-1] + taus[1:])
    sm = at(mids)
    segs = []
    cur = None
    for k in range(n_grid):
        s = int(sm[k])
        # refine changes of state that happen between cell midpoints
        if cur is not None and s != cur[2]:
            a, b = mids[k - 1], mids[k]
            sa = cur[2]
            for _ in range(80):
                m = 0.5 * (a + b)
                if not (a < m < b):
                    break
                if int(at(m)[0]) == sa:
                    a = m
                else:
                    b = m
            x = 0.5 * (a + b)
            if cur[2] != OUT:
                segs.append((cur[0], x, cur[2]))
            cur = [x, None, s]
        elif cur is None:
            cur = [0.0, None, s]
    if cur is not None and cur[2] != OUT:
        segs.append((cur[0], 1.0, cur[2]))
    return segs


def trace_reference(motion, camera, near=None):
    """dict (sample, face) -> list of (t0, t1, facing) over the whole sampled range (moving objects)."""
    near = camera.clip_start if near is None else near
    cam = camera.to_camera(motion.positions)
    dirs = camera.sample_directions()
    times = motion.times
    out = {}
    for p in range(dirs.shape[0]):
        if camera.is_ortho:
            origin = np.array([dirs[p, 0], dirs[p, 1], 0.0])
            direction = np.array([0.0, 0.0, -1.0])
        else:
            origin = np.zeros(3)
            direction = dirs[p]
        for f, tri in enumerate(motion.faces):
            for i in range(times.shape[0] - 1):
                segs = trace_ray_tve(cam[i, tri], cam[i + 1, tri], origin, direction, near)
                for a, b, fa in segs:
                    ta = times[i] + a * (times[i + 1] - times[i])
                    tb = times[i] + b * (times[i + 1] - times[i])
                    out.setdefault((p, f), []).append((ta, tb, fa))
    return out
