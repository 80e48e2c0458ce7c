"""Discrete multiple-surface sliding control design (appendix B, eqs. B.3-B.9, B.11).

System (B.1) with surfaces ``S_i = x_i - x_id``, ``i = 1..m``, saturation functions
``sigma_i(s) = sat(s/delta_i)`` (so ``sigma_i(delta_i) = 1`` and
``d sigma_i/ds = 1/delta_i`` inside the layer), loop time ``dt``, and per surface

* ``B_i = B1_i + B2_i + B3_i``: bounds on the change within one loop of the desired
  rate (B1), of the state rate (B2), and on the model error and noise (B3);
* ``C_i``: relative uncertainty of the control gain, ``|dg_i/g_i| <= C_i < 1``;
* ``g_i`` (``i < m``): the gain ``|g_i^k|`` that couples surface ``i+1`` into ``i``.

Feasibility (Lemma B.2 recursion of B.3): the smallest boundary layers are

    delta_m,min = dt B_m / (1 - C_m),
    delta_i,min = dt (B_i + g_i delta_(i+1),min) / (1 - C_i),

and delta_1-regulation is achievable iff ``delta_1 > delta_1,min(dt)``.  Given
``delta_i`` the next layer must satisfy (B.3) ``delta_(i+1) < ((1 - C_i) delta_i/dt - B_i)/g_i``;
the design takes the middle of ``(delta_(i+1),min, that bound)``.  The gain range
is (B.4)/(B.6) intersected with (B.9) ``k_i <= delta_i/dt``; the design gain is
its middle.
"""
from __future__ import annotations

import dataclasses
import math

from ..errors import Infeasible


class MsscInfeasible(Infeasible):
    """The requested delta_1-regulation cannot be achieved; the message says what would fix it."""


@dataclasses.dataclass(frozen=True)
class MsscDesign:
    """Result of :func:`design` (lists indexed by surface, 0-based)."""

    dt: float
    delta: tuple      # boundary layers delta_i
    delta_min: tuple  # smallest feasible layers (B.11)
    k_min: tuple      # lower gain bound (B.4)/(B.6), exclusive
    k_max: tuple      # upper gain bound, min of (B.4)/(B.6) and (B.9)
    k: tuple          # design gains (middle of the range)


def _sums(B):
    return [float(sum(b)) if isinstance(b, (tuple, list)) else float(b) for b in B]


def min_layers(dt, B, C, g):
    """Smallest boundary layers delta_i,min of (B.11) for loop time dt."""
    Bs = _sums(B)
    m = len(Bs)
    out = [0.0] * m
    out[m - 1] = dt * Bs[m - 1] / (1.0 - C[m - 1])
    for i in range(m - 2, -1, -1):
        out[i] = dt * (Bs[i] + abs(g[i]) * out[i + 1]) / (1.0 - C[i])
    return out


def max_loop_time(B, C, g, delta_1):
    """Largest loop time for which delta_1-regulation is achievable (delta_1,min grows with dt)."""
    lo, hi = 0.0, 1.0
    while min_layers(hi, B, C, g)[0] < delta_1:
        hi *= 2.0
        if hi > 1e6:
            return math.inf
    for _ in range(100):
        mid = 0.5 * (lo + hi)
        if min_layers(mid, B, C, g)[0] < delta_1:
            lo = mid
        else:
            hi = mid
    return lo


def design(dt, B, C, g, delta_1):
    """Boundary layers and gains of the discrete MSSC, or :class:`MsscInfeasible` saying which condition fails.

    ``B``: per surface either the sum B1+B2+B3 or a (B1, B2, B3) tuple; ``C``: per
    surface; ``g``: ``m - 1`` coupling gains; ``delta_1``: desired bound of |S_1|.
    """
    Bs = _sums(B)
    m = len(Bs)
    if m < 1 or len(C) != m or len(g) != m - 1:
        raise ValueError(f"need m >= 1 bounds, m values of C and m-1 values of g (got {len(Bs)}, {len(C)}, {len(g)})")
    if not dt > 0 or not delta_1 > 0:
        raise MsscInfeasible(f"loop time ({dt}) and delta_1 ({delta_1}) must be > 0")
    for i, c in enumerate(C):
        if not 0.0 <= c < 1.0:
            raise MsscInfeasible(f"assumption (a) fails: C_{i + 1} = {c} must be in [0, 1)")
    if any(b < 0 for b in Bs):
        raise MsscInfeasible("bounds B must be >= 0")
    dmin = min_layers(dt, Bs, C, g)
    if not delta_1 > dmin[0]:
        dt_max = max_loop_time(Bs, C, g, delta_1)
        raise MsscInfeasible(
            f"delta_1-regulation not achievable (B.3/B.11): need delta_1 > {dmin[0]:.6g} "
            f"or loop time < {dt_max:.6g} s (given delta_1 = {delta_1:.6g}, loop time = {dt:.6g} s)")
    delta = [float(delta_1)]
    for i in range(m - 1):
        upper = ((1.0 - C[i]) * delta[i] / dt - Bs[i]) / abs(g[i])
        delta.append(dmin[i + 1] + 0.5 * (upper - dmin[i + 1]))
    k_min, k_max, k = [], [], []
    for i in range(m):
        coupling = abs(g[i]) * delta[i + 1] if i < m - 1 else 0.0
        lo = (Bs[i] + coupling) / (1.0 - C[i])
        hi = min((2.0 * delta[i] / dt - Bs[i] - coupling) / (1.0 + C[i]), delta[i] / dt)
        k_min.append(lo)
        k_max.append(hi)
        k.append(0.5 * (lo + hi))
    return MsscDesign(dt, tuple(delta), tuple(dmin), tuple(k_min), tuple(k_max), tuple(k))
