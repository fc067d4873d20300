"""The screen -> UV footprint of fragments, for filtered texture lookups (compiled; DESIGN.md §5).

Kept apart from effects/shade.py so that shade.py is plain Python: the numba cache digest covers
only modules with compiled code and what they import (tao/_numba.py compiled_sources), and the
surface model changes far more often than this kernel.
"""
from __future__ import annotations

import numpy as np

from ..tao._numba import njit, prange


@njit(parallel=True, cache=True, nogil=True)
def _footprint(face, i, w, cam_pos, faces, uvs, ortho, u0, v0, u1, v1, width, height, scale, out):
    """Per fragment: the screen -> UV Jacobian of its face posed at lerp(sample i, i + 1, w), in
    camera space (the camera map is affine, so posing there equals posing in the world and mapping),
    projected to pixels; 0 where the face is edge-on or behind the eye.  One pass, no temporaries."""
    n_t = cam_pos.shape[0]
    for r in prange(face.shape[0]):
        f = face[r]
        k0 = i[r]
        k1 = k0 + 1 if n_t > 1 else k0
        wr = w[r]
        px = np.empty(3)
        py = np.empty(3)
        bad = False
        for c in range(3):
            v = faces[f, c]
            x = cam_pos[k0, v, 0] + wr * (cam_pos[k1, v, 0] - cam_pos[k0, v, 0])
            y = cam_pos[k0, v, 1] + wr * (cam_pos[k1, v, 1] - cam_pos[k0, v, 1])
            if not ortho:
                z = -(cam_pos[k0, v, 2] + wr * (cam_pos[k1, v, 2] - cam_pos[k0, v, 2]))
                if not z > 0.0:
                    bad = True
                    break
                x = x / z
                y = y / z
            px[c] = (x - u0) / (u1 - u0) * width
            py[c] = (y - v0) / (v1 - v0) * height
        out[r, 0] = 0.0
        out[r, 1] = 0.0
        out[r, 2] = 0.0
        out[r, 3] = 0.0
        if bad:
            continue
        a00 = px[1] - px[0]
        a01 = px[2] - px[0]
        a10 = py[1] - py[0]
        a11 = py[2] - py[0]
        det = a00 * a11 - a01 * a10
        if not (np.isfinite(det) and abs(det) > 1e-12):
            continue
        i00 = a11 / det
        i01 = -a01 / det
        i10 = -a10 / det
        i11 = a00 / det
        du0 = uvs[f, 1, 0] - uvs[f, 0, 0]
        du1 = uvs[f, 2, 0] - uvs[f, 0, 0]
        dv0 = uvs[f, 1, 1] - uvs[f, 0, 1]
        dv1 = uvs[f, 2, 1] - uvs[f, 0, 1]
        out[r, 0] = (du0 * i00 + du1 * i10) / scale     # du/dx
        out[r, 1] = (dv0 * i00 + dv1 * i10) / scale     # dv/dx
        out[r, 2] = (du0 * i01 + du1 * i11) / scale     # du/dy
        out[r, 3] = (dv0 * i01 + dv1 * i11) / scale     # dv/dy


def uv_footprint(frags, motion, camera) -> np.ndarray | None:
    """(n, 4) (du/dx, dv/dx, du/dy, dv/dy) per pixel sample at each fragment, for filtered texture
    lookups: the affine map from screen to UV of the fragment's face, posed at the fragment's time
    (linear between TAO samples) and projected; divided by sqrt(samples per pixel), the spacing of
    the samples.  Faces seen edge-on get 0 (a finest-level lookup).  None without UVs."""
    if motion is None or motion.uvs is None or len(frags) == 0:
        return None
    face = np.asarray(frags.face, dtype=np.int64)
    if face.min() < 0 or face.max() >= motion.n_faces:
        return None  # synthetic fragments not on the object's faces: no footprint
    times = motion.times
    t = np.asarray(frags.time, dtype=np.float64)
    if times.shape[0] == 1:
        i = np.zeros(face.shape[0], np.int64)
        w = np.zeros(face.shape[0])
    else:
        i = np.clip(np.searchsorted(times, t, side="right") - 1, 0, times.shape[0] - 2)
        w = np.clip((t - times[i]) / (times[i + 1] - times[i]), 0.0, 1.0)
    cam_pos = camera.to_camera(motion.positions)
    u0, v0, u1, v1 = (float(x) for x in camera.frame)
    out = np.empty((face.shape[0], 4))
    _footprint(face, i, w, cam_pos, np.asarray(motion.faces, dtype=np.int64),
               np.asarray(motion.uvs, dtype=np.float64), bool(camera.is_ortho), u0, v0, u1, v1,
               float(camera.width), float(camera.height), float(np.sqrt(camera.samples)), out)
    return out
