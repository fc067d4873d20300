"""Deterministic gradient noise in space and time (numpy, vectorised), plus fBm.

Lattice gradients come from an integer hash of the cell corner and the seed (splitmix64 finaliser on
uint64, wrapping arithmetic), so the same inputs give the same values on every machine and run; no
global random state is touched.

Range: Perlin-style gradient noise with *unit* gradients in N dimensions is bounded by sqrt(N)/2
(the bound is reached only at a cell centre with all gradients aligned), so dividing by it and
mapping to [0, 1] is exact; the final clip only guards rounding.
"""
from __future__ import annotations

import numpy as np

_M1 = np.uint64(0xBF58476D1CE4E5B9)
_M2 = np.uint64(0x94D049BB133111EB)
_PRIMES = (np.uint64(0x9E3779B97F4A7C15), np.uint64(0xC2B2AE3D27D4EB4F), np.uint64(0x165667B19E3779F9),
           np.uint64(0xD6E8FEB86659FD93), np.uint64(0xFF51AFD7ED558CCD))


def _mix(h):
    h = h ^ (h >> np.uint64(30))
    h = h * _M1
    h = h ^ (h >> np.uint64(27))
    h = h * _M2
    return h ^ (h >> np.uint64(31))


def _hash(corner_ints, seed: int):
    """uint64 hash of integer lattice coordinates (list of int64 arrays) and the seed."""
    with np.errstate(over="ignore"):
        h = np.full(corner_ints[0].shape, np.uint64(seed & 0xFFFFFFFFFFFFFFFF)) * _PRIMES[4]
        for d, c in enumerate(corner_ints):
            h = _mix(h ^ (c.astype(np.uint64) * _PRIMES[d]))
        return h


def _gradients(h, dim):
    """Unit gradient vectors (..., dim) from 16-bit slices of the hash."""
    comps = []
    for d in range(dim):
        bits = (h >> np.uint64(16 * d)) & np.uint64(0xFFFF)
        comps.append(bits.astype(np.float64) * (2.0 / 65535.0) - 1.0)
    g = np.stack(comps, axis=-1)
    n = np.linalg.norm(g, axis=-1, keepdims=True)
    # A zero vector needs all 16-bit slices at 32767.5, which is impossible; the guard is for safety.
    return g / np.where(n > 0, n, 1.0)


def _fade(t):
    return t * t * t * (t * (t * 6.0 - 15.0) + 10.0)


def _gradient_noise(p: np.ndarray, seed: int) -> np.ndarray:
    """Signed gradient noise of p (n, dim), roughly in [-sqrt(dim)/2, sqrt(dim)/2]."""
    dim = p.shape[1]
    cell = np.floor(p)
    f = p - cell
    ci = cell.astype(np.int64)
    w = _fade(f)
    out = np.zeros(p.shape[0])
    for corner in range(1 << dim):
        offs = np.array([(corner >> d) & 1 for d in range(dim)], dtype=np.int64)
        ints = [ci[:, d] + offs[d] for d in range(dim)]
        g = _gradients(_hash(ints, seed), dim)
        dot = np.einsum("ij,ij->i", g, f - offs)
        weight = np.ones(p.shape[0])
        for d in range(dim):
            weight *= w[:, d] if offs[d] else 1.0 - w[:, d]
        out += weight * dot
    return out


def _to_unit(n: np.ndarray, dim: int) -> np.ndarray:
    return np.clip(0.5 + n / np.sqrt(dim), 0.0, 1.0)


def _check_points(p, dim, name):
    p = np.asarray(p, dtype=np.float64)
    if p.ndim == 1 and p.shape[0] == dim:
        p = p[None, :]
    if p.ndim != 2 or p.shape[1] != dim:
        raise ValueError(f"{name}: points must be (n, {dim}), got shape {p.shape}")
    if not np.all(np.isfinite(p)):
        raise ValueError(f"{name}: points must be finite")
    return p


def noise3(p, scale: float = 1.0, seed: int = 0) -> np.ndarray:
    """Gradient noise of 3D points p (n, 3) at frequency `scale`, in [0, 1]; 0.5 on lattice points."""
    p = _check_points(p, 3, "noise3")
    return _to_unit(_gradient_noise(p * float(scale), int(seed)), 3)


def noise4(p, t, scale: float = 1.0, time_scale: float = 1.0, seed: int = 0) -> np.ndarray:
    """Space-time gradient noise: points p (n, 3) at times t (n,) or scalar, in [0, 1]."""
    p = _check_points(p, 3, "noise4")
    t = np.broadcast_to(np.asarray(t, dtype=np.float64), (p.shape[0],))
    q = np.concatenate([p * float(scale), (t * float(time_scale))[:, None]], axis=1)
    return _to_unit(_gradient_noise(q, int(seed)), 4)


def _fbm(fn, octaves, lacunarity, gain):
    if int(octaves) < 1:
        raise ValueError(f"fbm: octaves must be >= 1, got {octaves}")
    if not gain > 0:
        raise ValueError(f"fbm: gain must be > 0, got {gain}")
    total = 0.0
    norm = 0.0
    amp = 1.0
    freq = 1.0
    for o in range(int(octaves)):
        total = total + amp * fn(freq, o)
        norm += amp
        amp *= gain
        freq *= lacunarity
    # A weighted mean of values in [0, 1] stays in [0, 1].
    return total / norm


def fbm3(p, scale: float = 1.0, seed: int = 0, octaves: int = 4, lacunarity: float = 2.0,
         gain: float = 0.5) -> np.ndarray:
    """Fractal Brownian motion of noise3: octaves at frequency scale*lacunarity^o, amplitude gain^o."""
    return _fbm(lambda f, o: noise3(p, scale * f, seed + 7919 * o), octaves, lacunarity, gain)


def fbm4(p, t, scale: float = 1.0, time_scale: float = 1.0, seed: int = 0, octaves: int = 4,
         lacunarity: float = 2.0, gain: float = 0.5) -> np.ndarray:
    """fBm of noise4 (time frequency scales with the octave too)."""
    return _fbm(lambda f, o: noise4(p, t, scale * f, time_scale * f, seed + 7919 * o), octaves, lacunarity, gain)
