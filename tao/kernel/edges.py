"""Edge coefficients (DESIGN.md §3): per (edge, interval) the vectors N0 (at the samples), N1 and N2
of the edge quadratic E(tau) = d . (N0 + N1 tau + N2 tau^2), and the edge's tie sign, computed once
and shared by both faces of the edge, so both read bit-identical polynomials."""
from __future__ import annotations

from .._numba import njit, prange
from .roots import _sgn


@njit(cache=True, inline="always")
def _cross(ax, ay, az, bx, by, bz):
    return ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx


@njit(parallel=True, cache=True)
def _edge_coeffs(H, edges, s0, n_int, Ns, N1, N2, tie):
    """Ns[e, s] = a_j x a_k at sample s0+s (both tau = 1 of interval s0+s-1 and tau = 0 of s0+s read it),
    N1, N2 per interval, and the tie sign (perturbation rule, see module doc) per interval."""
    ne = edges.shape[0]
    for e in prange(ne):
        j = edges[e, 0]
        k = edges[e, 1]
        for s in range(n_int + 1):
            g = s0 + s
            x, y, z = _cross(H[g, j, 0], H[g, j, 1], H[g, j, 2], H[g, k, 0], H[g, k, 1], H[g, k, 2])
            Ns[e, s, 0] = x
            Ns[e, s, 1] = y
            Ns[e, s, 2] = z
        for s in range(n_int):
            g = s0 + s
            ajx, ajy, ajz = H[g, j, 0], H[g, j, 1], H[g, j, 2]
            akx, aky, akz = H[g, k, 0], H[g, k, 1], H[g, k, 2]
            djx, djy, djz = H[g + 1, j, 0] - ajx, H[g + 1, j, 1] - ajy, H[g + 1, j, 2] - ajz
            dkx, dky, dkz = H[g + 1, k, 0] - akx, H[g + 1, k, 1] - aky, H[g + 1, k, 2] - akz
            p1x, p1y, p1z = _cross(ajx, ajy, ajz, dkx, dky, dkz)
            p2x, p2y, p2z = _cross(djx, djy, djz, akx, aky, akz)
            n1x, n1y, n1z = p1x + p2x, p1y + p2y, p1z + p2z
            n2x, n2y, n2z = _cross(djx, djy, djz, dkx, dky, dkz)
            N1[e, s, 0] = n1x
            N1[e, s, 1] = n1y
            N1[e, s, 2] = n1z
            N2[e, s, 0] = n2x
            N2[e, s, 1] = n2y
            N2[e, s, 2] = n2z
            mx = Ns[e, s, 0] + 0.5 * n1x + 0.25 * n2x
            my = Ns[e, s, 1] + 0.5 * n1y + 0.25 * n2y
            t = _sgn(mx)
            if t == 0:
                t = _sgn(my)
            if t == 0:
                t = _sgn(Ns[e, s, 0])
            if t == 0:
                t = _sgn(Ns[e, s, 1])
            if t == 0:
                t = _sgn(Ns[e, s + 1, 0])
            if t == 0:
                t = _sgn(Ns[e, s + 1, 1])
            tie[e, s] = t
