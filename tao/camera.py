"""Camera: pixel samples and the camera-space frame the trace kernel works in (DESIGN.md §3).

The kernel works in camera space, which is camera-relative by construction: a world point v maps to
R^T (v - C) in float64, so huge world coordinates cancel before anything else is computed.

Homogeneous convention shared by both projections: a pixel sample is a direction D = (u, v, -1) and a
vertex is H = (x, y, z) in camera space for a perspective camera, H = (x, y, -1) for an orthographic
one.  The ray passes inside a triangle exactly when the three edge functions D . (H_j x H_k) share a
sign, and a triangle lying on the plane z = -1 gives identical edge functions under both projections.
Depth is planar camera depth (-z), the same for both.
"""
from __future__ import annotations

import copy
from dataclasses import dataclass

import numpy as np


@dataclass
class Camera:
    """A pinhole (PERSP) or orthographic (ORTHO) camera.

    matrix_world  (4, 4) camera-to-world transform, Blender convention (looks down local -Z, +Y up);
                  any scale in it is removed
    width, height resolution in pixels; row 0 is the bottom row (Blender's render result order)
    frame         (u0, v0, u1, v1): the view rectangle on the image plane z = -1 (PERSP) or in
                  camera-space x, y units (ORTHO); lens shift is already included
    clip_start, clip_end  planar depth range; nothing at depth <= clip_start is ever hit
    samples       pixel samples per pixel (1 = the pixel centre exactly)
    seed          seed of the stratified jitter when samples > 1
    """

    # rows (r0, r1) of a camera made by in_rows (not a field: None for every camera made directly)
    band = None

    matrix_world: np.ndarray
    width: int
    height: int
    frame: tuple
    projection: str = "PERSP"
    clip_start: float = 0.1
    clip_end: float = 1000.0
    samples: int = 1
    seed: int = 0

    def __post_init__(self):
        m = np.array(self.matrix_world, dtype=np.float64).reshape(4, 4)
        r = m[:3, :3]
        scale = np.linalg.norm(r, axis=0)
        if np.any(scale <= 0) or not np.all(np.isfinite(m)):
            raise ValueError("camera: matrix_world must be a finite, non-degenerate transform")
        self.rotation = r / scale  # columns: camera x, y, z axes in world space
        # Blender stores matrices in float32 (6e-8): anything far beyond that is a real shear, which
        # no pinhole camera has and which would silently bend every ray
        if np.abs(self.rotation.T @ self.rotation - np.eye(3)).max() > 1e-5:
            raise ValueError("camera: matrix_world has shear (its axes are not perpendicular); "
                             "remove the shear from the camera or its parents")
        self.origin = m[:3, 3].copy()
        self.matrix_world = m
        if self.projection not in ("PERSP", "ORTHO"):
            raise ValueError(f"camera: projection must be 'PERSP' or 'ORTHO', got {self.projection!r}")
        if int(self.width) < 1 or int(self.height) < 1:
            raise ValueError(f"camera: resolution must be at least 1x1, got {self.width}x{self.height}")
        if int(self.samples) < 1:
            raise ValueError(f"camera: samples per pixel must be >= 1, got {self.samples}")
        frame = tuple(self.frame)
        if len(frame) != 4:
            raise ValueError(f"camera: frame must be (u0, v0, u1, v1), got {self.frame!r}")
        u0, v0, u1, v1 = (float(x) for x in frame)
        if not (np.all(np.isfinite([u0, v0, u1, v1])) and u1 > u0 and v1 > v0):
            raise ValueError(f"camera: frame must be finite with u1 > u0 and v1 > v0, got {self.frame}")
        if not (0.0 <= self.clip_start < self.clip_end):
            raise ValueError("camera: need 0 <= clip_start < clip_end")
        self.frame = (u0, v0, u1, v1)
        self.width = int(self.width)
        self.height = int(self.height)
        self.samples = int(self.samples)

    @property
    def is_ortho(self) -> bool:
        return self.projection == "ORTHO"

    @property
    def n_pixel_samples(self) -> int:
        return self.width * self.height * self.samples

    # -- transforms -------------------------------------------------------------------------------
    def to_camera(self, world: np.ndarray) -> np.ndarray:
        """World points (..., 3) -> camera space, float64; subtract the origin first (exact for nearby
        large coordinates, Sterbenz), then rotate."""
        rel = np.asarray(world, dtype=np.float64) - self.origin
        return rel @ self.rotation

    def to_homogeneous(self, cam: np.ndarray) -> np.ndarray:
        """Camera-space points -> the kernel's homogeneous vertices H (see module doc)."""
        cam = np.asarray(cam, dtype=np.float64)
        if not self.is_ortho:
            return cam
        h = cam.copy()
        h[..., 2] = -1.0
        return h

    def project(self, cam: np.ndarray) -> np.ndarray:
        """Camera-space points (..., 3) -> continuous pixel coordinates (..., 2) (x right, y up).
        Points at or behind the eye (PERSP) give non-finite values; callers clip."""
        cam = np.asarray(cam, dtype=np.float64)
        if self.is_ortho:
            u, v = cam[..., 0], cam[..., 1]
        else:
            with np.errstate(divide="ignore", invalid="ignore"):
                w = -cam[..., 2]
                u = np.where(w > 0, cam[..., 0] / w, np.nan)
                v = np.where(w > 0, cam[..., 1] / w, np.nan)
        u0, v0, u1, v1 = self.frame
        px = (u - u0) / (u1 - u0) * self.width
        py = (v - v0) / (v1 - v0) * self.height
        return np.stack([px, py], axis=-1)

    # -- pixel samples ----------------------------------------------------------------------------
    # rows: (r0, r1), the pixel rows r0 <= row < r1 only (a band of the image, effects/render.py):
    # the same values, bit for bit, as the whole image's arrays give those rows, at the cost of the
    # rows alone.
    def _rows(self, rows):
        if rows is None:
            return 0, self.height
        r0, r1 = (int(r) for r in rows)
        if not 0 <= r0 <= r1 <= self.height:
            raise ValueError(f"camera: rows must satisfy 0 <= r0 <= r1 <= {self.height}, got {rows!r}")
        return r0, r1

    def sample_offsets(self, rows=None) -> np.ndarray:
        """(H*W, S, 2) sub-pixel offsets in [0, 1)^2 ((r1 - r0)*W, S, 2 for rows).  S = 1 gives the
        pixel centre exactly; otherwise stratified jitter on a ceil(sqrt(S)) grid with a fixed seed
        (deterministic): one draw of the seeded stream per value in pixel, sample, axis order, so a
        band of rows skips the draws of the rows before it (PCG64.advance) and gets the same bits."""
        r0, r1 = self._rows(rows)
        n_pix = (r1 - r0) * self.width
        s = self.samples
        if s == 1:
            return np.full((n_pix, 1, 2), 0.5)
        m = int(np.ceil(np.sqrt(s)))
        grid_rows = int(np.ceil(s / m))
        k = np.arange(s)
        cell = np.stack([(k % m) / m, (k // m) / grid_rows], axis=1)
        rng = np.random.default_rng(self.seed)
        if r0:
            rng.bit_generator.advance(r0 * self.width * s * 2)
        out = rng.random((n_pix, s, 2))
        out *= np.array([1.0 / m, 1.0 / grid_rows])     # in place: the bits of cell + jitter * scale
        out += cell[None, :, :]
        return out

    def sample_positions(self, rows=None) -> np.ndarray:
        """(P, 2) continuous pixel coordinates of every pixel sample; sample index
        p = (row * width + column) * samples + s.  rows=(r0, r1): the samples of those rows only,
        p - r0 * width * samples."""
        if rows is None and self.band is not None:
            return self.sparse_rows(self.sample_positions(self.band), self.band)
        r0, r1 = self._rows(rows)
        pos = self.sample_offsets(rows).reshape(r1 - r0, self.width, self.samples, 2)
        # each pixel's corner added in place (the bits of corner + offset)
        pos[..., 0] += np.arange(self.width, dtype=np.float64)[None, :, None]
        pos[..., 1] += np.arange(r0, r1, dtype=np.float64)[:, None, None]
        return pos.reshape(-1, 2)

    def sample_directions(self, positions: np.ndarray | None = None, rows=None) -> np.ndarray:
        """(P, 3) kernel directions D = (u, v, -1) of the pixel samples (camera space), of `positions`
        when given, else of all samples or of the rows (r0, r1).  The trace kernel reads only u and v:
        it relies on the third component being exactly -1."""
        if positions is None:
            if rows is None and self.band is not None:
                return self.sparse_rows(self.sample_directions(rows=self.band), self.band)
            positions = self.sample_positions(rows)
        u0, v0, u1, v1 = self.frame
        d = np.empty((positions.shape[0], 3))
        d[:, 0] = u0 + positions[:, 0] / self.width * (u1 - u0)
        d[:, 1] = v0 + positions[:, 1] / self.height * (v1 - v0)
        d[:, 2] = -1.0
        return d

    def sample_range(self, rows=None) -> tuple:
        """[p0, p1): the pixel sample indices of the rows (r0, r1) (all samples: rows None)."""
        r0, r1 = self._rows(rows)
        n = self.width * self.samples
        return r0 * n, r1 * n

    def sparse_rows(self, values: np.ndarray, rows) -> np.ndarray:
        """A (P, ...) array indexed by global pixel sample that holds `values` (the rows' samples,
        e.g. sample_directions(rows=rows)) at the rows and 0 elsewhere.  The zeros are never written,
        and numpy's np.zeros maps their pages only when they are touched, so the array costs the
        memory of the rows alone; for code that indexes pixel samples globally but reads only these
        rows (the trace kernel's directions, effects/render.py's bands)."""
        p0, p1 = self.sample_range(rows)
        values = np.asarray(values, dtype=np.float64)
        if values.shape[0] != p1 - p0:
            raise ValueError(f"camera: sparse_rows needs the {p1 - p0} samples of rows {rows!r}, got "
                             f"{values.shape[0]}")
        out = np.zeros((self.n_pixel_samples,) + values.shape[1:])
        out[p0:p1] = values
        return out

    def in_rows(self, rows) -> "Camera":
        """This camera for work on the pixel rows (r0, r1) only, by code that asks for every pixel
        sample's position or direction (sample_positions() / sample_directions() without arguments)
        and then reads only the rows' (tao/fragments.py, the trace kernel): those two return
        sparse_rows arrays.  Everything else, sample indices included, is this camera's."""
        cam = copy.copy(self)
        cam.band = self._rows(rows)
        return cam

    def world_rays(self, positions: np.ndarray | None = None):
        """(origins (P, 3), unit directions (P, 3)) in world space, for closest-hit ray casting."""
        d = self.sample_directions(positions)
        if self.is_ortho:
            o_cam = d.copy()
            o_cam[:, 2] = 0.0
            dirs_cam = np.broadcast_to(np.array([0.0, 0.0, -1.0]), d.shape)
        else:
            o_cam = np.zeros_like(d)
            dirs_cam = d / np.linalg.norm(d, axis=1, keepdims=True)
        origins = o_cam @ self.rotation.T + self.origin
        dirs = dirs_cam @ self.rotation.T
        return origins, dirs


def look_at(eye, target, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """A camera matrix_world looking from eye at target (Blender convention: local -Z forward)."""
    eye = np.asarray(eye, dtype=np.float64)
    f = np.asarray(target, dtype=np.float64) - eye
    f /= np.linalg.norm(f)
    up = np.asarray(up, dtype=np.float64)
    x = np.cross(f, up)
    if np.linalg.norm(x) < 1e-12:
        x = np.cross(f, np.array([0.0, 1.0, 0.0]))
    x /= np.linalg.norm(x)
    y = np.cross(x, f)
    m = np.eye(4)
    m[:3, 0], m[:3, 1], m[:3, 2], m[:3, 3] = x, y, -f, eye
    return m


def perspective_frame(width: int, height: int, lens_mm: float = 50.0, sensor_mm: float = 36.0,
                      fit: str = "AUTO", shift=(0.0, 0.0)) -> tuple:
    """Blender's view rectangle on z = -1 for a perspective camera (sensor fit, lens shift)."""
    half = 0.5 * sensor_mm / lens_mm
    return _fit_frame(width, height, half, fit, shift)


def ortho_frame(width: int, height: int, ortho_scale: float, fit: str = "AUTO", shift=(0.0, 0.0)) -> tuple:
    """Blender's view rectangle in camera-space units for an orthographic camera."""
    return _fit_frame(width, height, 0.5 * ortho_scale, fit, shift)


def _fit_frame(width, height, half, fit, shift):
    if fit == "AUTO":
        fit = "HORIZONTAL" if width >= height else "VERTICAL"
    if fit == "HORIZONTAL":
        hx, hy = half, half * height / width
    else:
        hx, hy = half * width / height, half
    # Blender (BKE_camera_params_compute_viewplane): shift is in units of the *fitted* frame
    # dimension, i.e. 2 * half: the width for HORIZONTAL, the height for VERTICAL
    sx, sy = shift[0] * 2.0 * half, shift[1] * 2.0 * half
    return (-hx + sx, -hy + sy, hx + sx, hy + sy)
