"""Node lattices of the staggered grid and the per-axis interpolation weights.

A *lattice* is the set of nodes of one staggered location: node ``i`` along axis ``d`` sits at
``origin[d] + i / inv_h[d]``, ``0 <= i < n[d]``. A point maps to the lattice coordinate
``s = (x - origin) * inv_h``; the linear weights of nodes ``i0 = floor(s)`` and ``i0 + 1`` are
``1 - (s - i0)`` and ``s - i0``, the 1D factors of Gerya's w = (1 - Δx/dx)(1 - Δy/dy)(1 - Δz/dz).

Staggered locations leave a half-cell strip between the wall and their first node. Sampling
there uses a ghost node beyond the wall, ``ghost = a * v[edge] + b * v[next]``, one ``(a, b)`` per
side and axis, stored in the lattice's ``ghost`` matrix as ``[a_lo, b_lo, a_hi, b_hi]``:
linear extrapolation ``(2, -1)``, free slip / zero gradient ``(1, 0)``, no slip ``(-1, 0)``.
Cell indices are always clamped, so no point, inside or outside the box, reads past an array.
"""


import functools

import warp as wp

SCALARS = (wp.float32, wp.float64)
DIMS = (2, 3)


@functools.cache
def types(dim: int, scalar: type):
    """Kernel-side types for one (dimension, scalar): vec, int vec, mat, Lattice struct."""
    vec = wp.types.vector(dim, scalar)
    veci = wp.types.vector(dim, wp.int32)
    mat = wp.types.matrix((dim, dim), scalar)
    ghost_mat = wp.types.matrix((dim, 4), scalar)

    @wp.struct
    class Lattice:
        origin: vec  # position of node 0 [m]
        inv_h: vec  # 1 / spacing [1/m]
        n: veci  # node count per axis
        ghost: ghost_mat  # [a_lo, b_lo, a_hi, b_hi] per axis, see module doc

    return vec, veci, mat, ghost_mat, Lattice


@functools.cache
def axis_funcs(scalar: type):
    """1D weight functions for one scalar type."""
    one = scalar(1.0)
    zero = scalar(0.0)

    @wp.func
    def sample_weights(s: scalar, n: int, a_lo: scalar, b_lo: scalar, a_hi: scalar, b_hi: scalar):
        """Nodes (i0, i1), weights (w0, w1) and d(w)/ds at lattice coordinate s, with ghost-node strips."""
        if n == 1:
            return 0, 0, one, zero, zero, zero
        i0 = wp.clamp(int(wp.floor(s)), 0, n - 2)
        top = scalar(n - 1)
        if s < zero:
            return 0, 1, one + s - s * a_lo, -s * b_lo, one - a_lo, -b_lo
        if s > top:
            t = s - top
            return n - 2, n - 1, t * b_hi, one - t + t * a_hi, b_hi, a_hi - one
        f = s - scalar(i0)
        return i0, i0 + 1, one - f, f, -one, one

    @wp.func
    def scatter_weights(s: scalar, n: int):
        """Full-cell support: the two bracketing nodes with w = max(0, 1 - |s - i|).

        Between nodes this is the usual (1 - f, f); in a wall strip beyond the last node only that
        node gets weight, 1 - |Δ|/h as in Gerya's definition (the weights then sum to less than one).
        """
        if n == 1:
            return 0, 0, wp.max(one - wp.abs(s), zero), zero
        i0 = wp.clamp(int(wp.floor(s)), 0, n - 2)
        f = s - scalar(i0)
        return i0, i0 + 1, wp.max(one - wp.abs(f), zero), wp.max(one - wp.abs(f - one), zero)

    @wp.func
    def nearest_weight(s: scalar, n: int):
        """Nearest-node ("1-cell") support: the closest node and weight 1 - |s - i| (>= 1/2 inside the box)."""
        i = wp.clamp(int(wp.floor(s + scalar(0.5))), 0, n - 1)
        return i, wp.max(one - wp.abs(s - scalar(i)), zero)

    return sample_weights, scatter_weights, nearest_weight


@functools.cache
def component_funcs(dim: int, scalar: type):
    """One component of an index or coordinate vector picked by an axis number known only at run time.

    ``m[axis]`` with a run-time ``axis`` puts the whole vector in local memory on CUDA (the 3D
    momentum kernel made 696 local stores, counted in its PTX); these read and write through
    static indices only, so the vector stays in registers: ``get(m, axis)``, ``put(m, axis, value)``
    (a copy of m with one entry replaced) and ``getf(v, axis)`` for a float vector.
    """
    vec, veci, _, _, _ = types(dim, scalar)

    @wp.func
    def get(m: veci, axis: int) -> int:
        if wp.static(dim == 3):
            if axis == 2:
                return m[2]
        if axis == 1:
            return m[1]
        return m[0]

    @wp.func
    def put(m: veci, axis: int, value: int) -> veci:
        if wp.static(dim == 2):
            if axis == 0:
                return veci(value, m[1])
            return veci(m[0], value)
        else:
            if axis == 0:
                return veci(value, m[1], m[2])
            if axis == 1:
                return veci(m[0], value, m[2])
            return veci(m[0], m[1], value)

    @wp.func
    def getf(v: vec, axis: int) -> scalar:
        if wp.static(dim == 3):
            if axis == 2:
                return v[2]
        if axis == 1:
            return v[1]
        return v[0]

    return get, put, getf
