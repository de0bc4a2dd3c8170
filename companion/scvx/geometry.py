"""Geometry for the coupling constraints, vectorised over nodes, with analytic gradients.

All functions take arrays whose last axis is the coordinate axis (2 for the horizontal plane,
3 for space) and broadcast over leading axes (nodes).
"""

from __future__ import annotations

import numpy as np

#: The seed's smooth window: 1 on [0, 1], a Gaussian of this standard deviation outside.
WINDOW_SIGMA = 0.2


def window(x: np.ndarray, sigma: float = WINDOW_SIGMA) -> tuple[np.ndarray, np.ndarray]:
    """w(x) and dw/dx. C^1: the Gaussian's slope is zero where it meets the plateau."""
    x = np.asarray(x, dtype=float)
    out = np.where(x < 0, x, np.where(x > 1, x - 1, 0.0))  # distance outside [0, 1]
    w = np.exp(-out * out / (2 * sigma * sigma))
    return w, -out / (sigma * sigma) * w


def segment_point_distance(p1: np.ndarray, p2: np.ndarray, c: np.ndarray) -> np.ndarray:
    """Exact distance from point(s) c to the segment(s) [p1, p2] (any dimension)."""
    d = p2 - p1
    dd = np.sum(d * d, axis=-1)
    t = np.where(dd > 0, np.sum((c - p1) * d, axis=-1) / np.where(dd > 0, dd, 1.0), 0.0)
    t = np.clip(t, 0.0, 1.0)
    closest = p1 + t[..., None] * d
    return np.linalg.norm(closest - c, axis=-1)


def in_height_band(z_down: np.ndarray, z_range) -> np.ndarray:
    """Which heights (NED z) lie inside a cylinder's z_range (all, if it has none)."""
    z_down = np.asarray(z_down, float)
    if z_range is None:
        return np.ones(z_down.shape, bool)
    return (z_down >= z_range[0]) & (z_down <= z_range[1])


def _band_interval(pa: np.ndarray, pb: np.ndarray, z0: float, z1: float):
    """Where each segment pa[i] + s (pb[i] - pa[i]), s in [0, 1], is inside the height band
    [z0, z1]: its entry/exit parameters unclipped (first, last) and clipped to [0, 1] (lo, hi);
    ``flat`` segments (no height change) are in the band whole or not at all (``flat_in``)."""
    dz = pb[:, 2] - pa[:, 2]
    flat = dz == 0
    with np.errstate(divide="ignore", invalid="ignore"):
        s_lo = np.where(flat, -np.inf, (z0 - pa[:, 2]) / np.where(flat, 1.0, dz))
        s_hi = np.where(flat, np.inf, (z1 - pa[:, 2]) / np.where(flat, 1.0, dz))
    first, last = np.minimum(s_lo, s_hi), np.maximum(s_lo, s_hi)
    lo, hi = np.where(flat, 0.0, np.clip(first, 0, 1)), np.where(flat, 1.0, np.clip(last, 0, 1))
    flat_in = (pa[:, 2] >= z0) & (pa[:, 2] <= z1)
    return first, last, lo, hi, flat, flat_in


def clip_segments_to_band(pa: np.ndarray, pb: np.ndarray, z_range):
    """The parts of segments [pa[i], pb[i]] (3-D) inside the height band z_range, exactly.

    Returns (starts, ends) of the clipped segments that have a part of positive length in the
    band, or (None, None) if none does. No band: the segments unchanged."""
    if z_range is None:
        return pa, pb
    _, _, lo, hi, flat, flat_in = _band_interval(pa, pb, *z_range)
    keep = np.where(flat, flat_in, hi > lo)
    if not keep.any():
        return None, None
    d = pb - pa
    return (pa + lo[:, None] * d)[keep], (pa + hi[:, None] * d)[keep]


def band_segment_distance(pa: np.ndarray, pb: np.ndarray, c: np.ndarray, z_range) -> np.ndarray:
    """Horizontal distance from the axis c to the part of each segment [pa[i], pb[i]] (3-D)
    inside the height band z_range (row-aligned; +inf where no part of it is in the band; a
    segment that touches the band at one point counts)."""
    if z_range is None:
        return segment_point_distance(pa[:, :2], pb[:, :2], c)
    first, last, lo, hi, flat, flat_in = _band_interval(pa, pb, *z_range)
    keep = np.where(flat, flat_in, (last >= 0) & (first <= 1))
    d = pb - pa
    a, b = pa + lo[:, None] * d, pa + hi[:, None] * d
    return np.where(keep, segment_point_distance(a[:, :2], b[:, :2], c), np.inf)


#: A floor on a segment's squared length (m^2) in rod_clearance: a rod is metres long, so this
#: only keeps a degenerate segment (both ends at one point, 1 um apart) from dividing by zero.
MIN_SQUARED_LENGTH = 1e-12


def rod_clearance(p1: np.ndarray, p2: np.ndarray, c: np.ndarray, r: float):
    """The seed's (appendix A) windowed rod-vs-cylinder constraint, in the horizontal plane.

    With d = p2 - p1, the line's closest point to the axis c is at parameter
    x = (c - p1).d / |d|^2, Y = p1 + d*x - c. The seed's line constraint is r^2 - |Y|^2 <= 0,
    scaled by its smooth window w(x) (1 on [0, 1], Gaussian sigma = 0.2 outside). Scaling alone
    never switches the line constraint off (a Gaussian is never zero), so a rod merely
    *pointing* at the pillar would count as colliding and SCvx would have to pay virtual
    control for ever. The window therefore blends the line constraint into the constraint of
    the nearer end, which is what the segment's distance is once the closest point of the line
    lies beyond that end:

        s(p1, p2) = w(x) (r^2 - |Y|^2) + (1 - w(x)) (r^2 - |p_e - c|^2)   <= 0
        p_e = p2 if x > 1 else p1   (irrelevant on [0, 1], where 1 - w = 0: s stays C^1)

    On [0, 1] this is exactly "segment clear of the disc"; far outside it is exactly "nearer end
    clear"; in between it is conservative (|Y| <= |p_e - c|). Together with the vehicles' own
    keep-outs it never accepts a colliding rod.

    Returns s, ds/dp1, ds/dp2 (gradients along the last axis, 2-D inputs), and x.
    Derivatives (derived here; the seed's printed dY/dp1 and dY/dp2 have slips):
        dx/dp1 = (2 p1 - c - p2)/|d|^2 + 2 ((c - p1).d) d / |d|^4
        dx/dp2 = (c - p1)/|d|^2 - 2 ((c - p1).d) d / |d|^4
        dY/dp1 = (1 - x) I + d dx/dp1^T,   dY/dp2 = x I + d dx/dp2^T
        ds/dp  = w' (z_line - z_end) dx/dp + w dz_line/dp + (1 - w) dz_end/dp
    """
    d = p2 - p1
    dd = np.maximum(np.sum(d * d, axis=-1, keepdims=True), MIN_SQUARED_LENGTH)
    num = np.sum((c - p1) * d, axis=-1, keepdims=True)
    x = num / dd
    Y = p1 + d * x - c
    dx1 = (2 * p1 - c - p2) / dd + 2 * num * d / (dd * dd)
    dx2 = (c - p1) / dd - 2 * num * d / (dd * dd)
    # d|Y|^2/dp = 2 Y^T dY/dp ; with dY/dp1 = (1-x)I + d dx1^T:  2[(1-x) Y + (Y.d) dx1]
    yd = np.sum(Y * d, axis=-1, keepdims=True)
    dY2_dp1 = 2 * ((1 - x) * Y + yd * dx1)
    dY2_dp2 = 2 * (x * Y + yd * dx2)
    w, dw = window(x[..., 0])
    w, dw = w[..., None], dw[..., None]
    z_line = r * r - np.sum(Y * Y, axis=-1, keepdims=True)
    beyond_p2 = x > 1
    e = np.where(beyond_p2, p2, p1) - c  # the nearer end, relative to the axis
    z_end = r * r - np.sum(e * e, axis=-1, keepdims=True)
    s = w * z_line + (1 - w) * z_end
    blend = dw * (z_line - z_end)
    ds1 = blend * dx1 - w * dY2_dp1 + (1 - w) * np.where(beyond_p2, 0.0, -2 * e)
    ds2 = blend * dx2 - w * dY2_dp2 + (1 - w) * np.where(beyond_p2, -2 * e, 0.0)
    return s[..., 0], ds1, ds2, x[..., 0]
