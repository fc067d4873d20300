"""The exact trace kernel (DESIGN.md §3): pixel rays against the TVEs of a TAO.

A TVE is face f over interval [t_i, t_{i+1}] with every vertex moving linearly in tau in [0, 1].  For an
edge (j, k) (canonical j < k) and a kernel direction d the edge function is the quadratic

    E(tau) = d . (a_j(tau) x a_k(tau)) = c + b tau + a tau^2,
    c = d . N0,  b = d . N1,  a = d . N2,
    N0 = a_j x a_k,  N1 = a_j x D_k + D_j x a_k,  N2 = D_j x D_k          (a = H(t_i), D = H(t_{i+1}) - H(t_i))

with H the camera-space homogeneous vertices (tao/camera.py).  N0, N1, N2 are computed once per (edge,
interval) and shared by both faces of the edge, so the two faces read bit-identical polynomials and
agree on every root.  E at tau = 1 is d . (a_j(t_{i+1}) x a_k(t_{i+1})) from the sample itself, which
is exactly E at tau = 0 of the next interval: segments of consecutive intervals abut bit-exactly.

Per pixel sample and edge the quadratic is reduced to a piecewise-constant sign over [0, 1]: the
vertex tau_v = -b / 2a splits [0, 1] into monotone brackets, a bracket holds a root exactly when the
signs at its ends differ strictly, and the root (cancellation-free quadratic formula, discriminant by
an FMA difference of products) is clamped into its bracket.  The signs of a bracket come from its end
values, never from evaluating E near a root, so both faces of an edge see the same sign on either side
of the same root.  A face is hit on the pieces between the cuts where its three face-signed edge signs
agree; adjacent hit pieces merge.  No depth sorting and no entry/exit pairing.

Tie rule (E exactly 0 over a bracket, e.g. a ray on a shared edge of a static mesh): the edge takes the
sign of d . N at the image-plane perturbation d + (eps, eps^2, 0), i.e. sign(N.x), else sign(N.y), with
N the edge's normal at tau = 1/2.  The rule depends on the edge only, so one of the two faces claims
the ray (never both, never neither), and, being one perturbation for all edges, one face of a fan
claims a ray through a shared vertex.  A face seen edge-on has all three edges at 0 with mixed tie
signs: no hit and no division.

Near plane: the homogeneous test is for the whole line through the eye.  Depth at tau is
sum_c e_c (w_c - near) / sum_c e_c + near with e_c the face-signed edge values, so inside a hit piece
(sign sigma) depth > near  <=>  sigma * sum_c e_c(tau) (w_c(tau) - near) > 0, a cubic in tau.  Only TVEs
with vertices on both sides of the near plane need it (convexity: otherwise all or none of the TVE is
in front); there the cubic is cut at its roots (monotone brackets from its derivative, then bisection
to full precision) and the cut ends are marked CROSS_WINDOW (the trace is clipped there).

Segment ends (tao/soa.py kinds): CROSS_EDGE with the object edge crossed at an exact root, or edge -1
when the ray passes exactly through a vertex (two edges change sign at the same root); CROSS_SAMPLE at
tau = 0 / 1 inside a window, with edge >= 0 when that edge's value is exactly 0 there (the ray is on
the edge at the sample time, so the trace may continue on the neighbouring face); CROSS_WINDOW at a
window end, at the end of the sampled range, or at the near plane.  A static object (one sample) is
traced once as a single virtual interval (interval 0, tau 0..1) and each hit spans each whole window.

Work: one pass.  Runs of consecutive intervals (chunks; split only to bound the edge coefficients'
memory) have their TVEs' candidate boxes binned into bands of a few pixel rows; tasks of consecutive
bands run concurrently on a thread pool (numba nogil functions), each visiting, band by band, every
TVE that reaches into it face by face in interval order (so a ray's pieces on one face merge across
sample times into one segment) and writing each segment once into arrays of its own.  Within its box
a TVE in front of the near plane tests, row by row, only the columns of the convex hull of its six
projected vertices (the swept triangle lies inside it: about half the box on a spinning ball).  With the object
in one chunk, each task then connects its traces while they are in cache (every segment of a pixel
sample is in its band).  Cancel and progress between tasks; the parts are joined in band order.

Layout (pbrt-v4's split of a kernel: math, per-primitive test, scheduling, driver):

    roots.py      sign of a number, cancellation-free quadratic root in a bracket, an edge's
                  piecewise-constant sign over [0, 1] with the tie rule
    edges.py      per (edge, interval) coefficients N0, N1, N2 and the tie sign
    boxes.py      candidate pixels: TVE screen boxes, test counts, per-row hull spans
    nearplane.py  the near-plane cubic and its positive parts
    tve.py        the per-TVE test, writing segments (inlined into bands._visit_band)
    output.py     the output fields in one order, their buffers, skipped end attributes
    bands.py      band lists, the band visits of one thread task, connecting a task's traces
    driver.py     Python: windows, the prepared object, chunks, thread pool, progress, cancel,
                  trace_object / trace_scene
"""
from .driver import TraceCancelled, kernels_ready, prepare_object, trace_object, trace_scene

__all__ = ["TraceCancelled", "kernels_ready", "prepare_object", "trace_object", "trace_scene"]
