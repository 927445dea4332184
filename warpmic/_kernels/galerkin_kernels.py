"""Galerkin coarse operators of the velocity V-cycle: A_c = R A_f P on the device (issue 16).

P is the prolongation of :func:`.multigrid_kernels.transfer_kernels` (multilinear weights of each fine
v_d node on the coarse v_d lattice, ghost rules in the wall strips, Dirichlet rows and columns out)
(or, with ``rt0``, its Raviart-Thomas weights, :func:`.multigrid_kernels.rt0_weights`: linear along d, constant
across; the zero weights skipped, so the pattern is RT0's) and R = (Π_k h_f,k / h_c,k) Pᵀ its restriction, so the
coarse operator the cycle sees is

    (A_c)_IJ = s Σ_f Σ_g P_fI (A_f)_fg P_gJ,   s = Π_k h_f,k / h_c,k.

Matrices are in ELL layout over the flat velocity rows (v_x, v_y[, v_z] in C order, as
:class:`~warpmic.stokes.system.StokesSystem` lays them out): ``width`` slots a row, slot k of row i at
k · rows + i (consecutive rows' k-th entries are adjacent: coalesced on the GPU), a column −1 an
empty slot. Rows and columns are decoded to (component, node index)
through a :class:`Layout`. One thread per coarse row I: P's column I as a row of fine nodes f (a
window of fine nodes around I, weights from the transfer functions, so P here is the kernels' P;
:func:`restriction_rows`, once per hierarchy), their stencil entries g and the coarse corners J of
P's row g, each added into row I's slot of J − I (a box of offsets, ``radius`` per axis, per
component): no atomics, so the sum is deterministic. The symbolic pass flags the slots (and counts
any J outside the box, which the host turns into a larger box) over chunks of rows, each chunk's
flag table reused; the numeric pass (each refresh) reads P's rows with their coarse columns
(:func:`prolongation_keys`) and finds each J in row I's ascending columns by bisection, so no table
outlives the set-up.

The fine operator itself is read off the matrix-free one by probing: 3^dim colours per component
(node index mod 3 along each axis), whose nodes are at least three apart, so within one row's
stencil (offsets −1..1 per axis) each colour has at most one column.
"""

import functools
from typing import NamedTuple

import warp as wp

from .lattice import axis_funcs, types
from .multigrid_kernels import rt0_weights, transfer_funcs


@functools.cache
def layout_type(dim: int, scalar: type):
    """The :class:`Layout` struct of one (dimension, scalar): where each velocity component's rows start."""
    veci = types(dim, scalar)[1]

    @wp.struct
    class Layout:
        start: wp.vec4i  # first flat row of v_x, v_y, v_z and the end (2D: start[2] = start[3] = end)
        shape0: veci  # node counts of v_x, v_y, v_z (2D: shape2 a copy of shape1)
        shape1: veci
        shape2: veci
        cells: veci
        open_axis: int  # the free-surface axis (its upper wall's v_d nodes are unknowns), −1 for none

    return Layout


@functools.cache
def layout_funcs(dim: int, scalar: type):
    """Flat row ↔ (component, node) of a :class:`Layout`, and the probing colour of a node."""
    veci = types(dim, scalar)[1]
    Layout = layout_type(dim, scalar)

    @wp.func
    def shape_of(L: Layout, comp: int) -> veci:
        if comp == 0:
            return L.shape0
        if comp == 1:
            return L.shape1
        return L.shape2

    @wp.func
    def decode(L: Layout, flat: int):
        comp = int(0)
        if flat >= L.start[1]:
            comp = 1
        if wp.static(dim == 3):
            if flat >= L.start[2]:
                comp = 2
        s = shape_of(L, comp)
        local = flat - L.start[comp]
        m = veci()
        for kk in range(wp.static(dim)):
            k = wp.static(dim - 1) - kk
            m[k] = local % s[k]
            local = local // s[k]
        return comp, m

    @wp.func
    def inside(L: Layout, comp: int, m: veci) -> bool:
        s = shape_of(L, comp)
        ok = True
        for k in range(wp.static(dim)):
            if m[k] < 0 or m[k] >= s[k]:
                ok = False
        return ok

    @wp.func
    def encode(L: Layout, comp: int, m: veci) -> int:
        s = shape_of(L, comp)
        flat = int(0)
        for k in range(wp.static(dim)):
            flat = flat * s[k] + m[k]
        return L.start[comp] + flat

    @wp.func
    def colour(comp: int, m: veci) -> int:
        c = comp
        for k in range(wp.static(dim)):
            c = c * 3 + m[k] % 3
        return c

    return shape_of, decode, inside, encode, colour


def stencil_width(dim: int) -> int:
    """Slots per fine row: the own component at 0, ±e_k, each other component j at 0, e_j, −e_d, e_j − e_d."""
    return 1 + 2 * dim + 4 * (dim - 1)


class FineKernels(NamedTuple):
    pattern: wp.Kernel
    colours: wp.Kernel
    probe_vector: wp.Kernel
    probe_scatter: wp.Kernel


@functools.cache
def fine_kernels(dim: int, scalar: type) -> FineKernels:
    """The fine level's stencil pattern (:func:`stencil_width` slots a row) and its probing."""
    veci = types(dim, scalar)[1]
    Layout = layout_type(dim, scalar)
    _, decode, inside, encode, colour = layout_funcs(dim, scalar)
    unknown = transfer_funcs(dim, scalar)[3]
    width = stencil_width(dim)

    @wp.func
    def put(L: Layout, comp: int, m: veci, cols: wp.array(dtype=wp.int32), s: int, n: int, r: int) -> int:
        """Slot s of row r = the flat row of node m of v_comp, if inside the grid: the next free slot."""
        if inside(L, comp, m):
            cols[s * n + r] = encode(L, comp, m)
            return s + 1
        return s

    @wp.kernel(module="unique", enable_backward=False)
    def pattern(L: Layout, cols: wp.array(dtype=wp.int32)):
        """Row r's candidate columns (ELL, slot 0 the diagonal, those inside the grid packed, −1 pads; a
        Dirichlet row has its diagonal alone)."""
        r = wp.tid()
        n = L.start[3]
        d, m = decode(L, r)
        for s in range(width):
            cols[s * n + r] = -1
        cols[r] = r
        if not unknown(m, d, L.cells, int(d == L.open_axis)):
            return  # Dirichlet row: the diagonal alone
        s = int(1)
        for k in range(wp.static(dim)):
            e = veci()
            e[k] = 1
            s = put(L, d, m - e, cols, s, n, r)
            s = put(L, d, m + e, cols, s, n, r)
        ed = veci()
        for k in range(wp.static(dim)):
            if k == d:
                ed[k] = 1
        for j in range(wp.static(dim)):
            if j != d:
                ej = veci()
                ej[j] = 1
                s = put(L, j, m, cols, s, n, r)
                s = put(L, j, m + ej, cols, s, n, r)
                s = put(L, j, m - ed, cols, s, n, r)
                s = put(L, j, m + ej - ed, cols, s, n, r)

    @wp.kernel(module="unique", enable_backward=False)
    def colours(L: Layout, out: wp.array(dtype=wp.int32)):
        """The probing colour of each row's node: comp · 3^dim + Σ_k (m_k mod 3) 3^(dim−1−k)."""
        i = wp.tid()
        d, m = decode(L, i)
        out[i] = colour(d, m)

    @wp.kernel(module="unique", enable_backward=False)
    def probe_vector(colours: wp.array(dtype=wp.int32), c: int, e: wp.array(dtype=scalar)):
        """e = the indicator of colour c."""
        i = wp.tid()
        e[i] = wp.where(colours[i] == c, scalar(1.0), scalar(0.0))

    @wp.kernel(module="unique", enable_backward=False)
    def probe_scatter(colours: wp.array(dtype=wp.int32), cols: wp.array(dtype=wp.int32), y: wp.array(dtype=scalar),
                      c: int, vals: wp.array(dtype=scalar)):
        """vals[at] = (A e_c)[r] where slot at's column has colour c (the only one of that colour in row r)."""
        s, r = wp.tid()
        at = s * y.shape[0] + r
        col = cols[at]
        if col >= 0:
            if colours[col] == c:
                vals[at] = y[r]

    return FineKernels(pattern, colours, probe_vector, probe_scatter)


class GalerkinKernels(NamedTuple):
    product: wp.Kernel  # the symbolic pass
    count: wp.Kernel
    fill: wp.Kernel
    restriction_rows: wp.Kernel
    prolongation_keys: wp.Kernel
    numeric: wp.Kernel


@functools.cache
def transfer_type(dim: int, scalar: type):
    """The :class:`Transfer` struct: the coarse lattices (with the wall ghost rules) and the fine node origins."""
    vec, veci, _, _, Lattice = types(dim, scalar)

    @wp.struct
    class Transfer:
        lat0: Lattice  # coarse v_x lattice (the prolongation's)
        lat1: Lattice
        lat2: Lattice  # 2D: a copy of lat1
        origin0: vec  # position of fine v_x node 0 [m]
        origin1: vec
        origin2: vec
        h: vec  # fine spacing [m]
        scale: scalar  # Π h_f / h_c: R = scale Pᵀ

    return Transfer


@functools.cache
def galerkin_kernels(dim: int, scalar: type, rt0: bool = False) -> GalerkinKernels:
    """The triple product R A P (module doc): symbolic and numeric passes, row counts, column fill. ``rt0``: P
    the Raviart-Thomas prolongation (:func:`.multigrid_kernels.rt0_weights`; its zero weights drop out of the
    pattern, so the coarse rows hold only what RT0 couples)."""
    vec, veci, _, _, Lattice = types(dim, scalar)
    Layout = layout_type(dim, scalar)
    Transfer = transfer_type(dim, scalar)
    shape_of, decode, inside, encode, _ = layout_funcs(dim, scalar)
    multilinear_weights, corner, position, unknown = transfer_funcs(dim, scalar)
    weights_rt0 = rt0_weights(dim, scalar)
    corners = 2**dim
    window = 3  # fine nodes within 3 of the coarse node's nearest (P's support: under 2 fine spacings + a strip)
    span = 2 * window + 1
    sample_weights = axis_funcs(scalar)[0]
    axis_weights = wp.types.matrix((dim, span), scalar)

    @wp.func
    def lattice_of(T: Transfer, comp: int) -> Lattice:
        if comp == 0:
            return T.lat0
        if comp == 1:
            return T.lat1
        return T.lat2

    @wp.func
    def origin_of(T: Transfer, comp: int) -> vec:
        if comp == 0:
            return T.origin0
        if comp == 1:
            return T.origin1
        return T.origin2

    @wp.func
    def weights(lat: Lattice, p: vec, d: int):
        """The prolongation's weights of a fine v_d node at p (multilinear, or RT0 with ``rt0``)."""
        if wp.static(rt0):
            return weights_rt0(lat, p, d)
        return multilinear_weights(lat, p)

    @wp.func
    def column_weights(lat: Lattice, of: vec, h: vec, centre: veci, target: veci, d: int) -> axis_weights:
        """P[f, target] = Π_k W[k, f_k − centre_k + window] (the weights are tensor products): the 1D
        weight of each fine index of the window on the coarse node target (both of component d)."""
        W = axis_weights()
        for k in range(wp.static(dim)):
            for t in range(span):
                s = (of[k] + scalar(centre[k] - window + t) * h[k] - lat.origin[k]) * lat.inv_h[k]
                a0, a1, b0, b1, _d0, _d1 = sample_weights(s, lat.n[k], lat.ghost[k, 0], lat.ghost[k, 1], lat.ghost[k, 2],
                                                          lat.ghost[k, 3])
                if wp.static(rt0):
                    if k != d:  # constant across d: the coarse cell holding the fine one (rt0_weights)
                        a0 = wp.clamp(int(wp.floor(s + scalar(0.5))), 0, lat.n[k] - 1)
                        a1 = a0
                        b0 = scalar(1.0)
                        b1 = scalar(0.0)
                w = scalar(0.0)
                if a0 == target[k]:
                    w += b0
                if a1 == target[k]:
                    w += b1
                W[k, t] = w
        return W

    @wp.func
    def slot(comp: int, delta: veci, radius: int) -> int:
        """Slot of the offset delta of component comp in a row's box, −1 outside it."""
        w = 2 * radius + 1
        s = comp
        for k in range(wp.static(dim)):
            if delta[k] < -radius or delta[k] > radius:
                return -1
            s = s * w + delta[k] + radius
        return s

    @wp.kernel(module="unique", enable_backward=False)
    def product(T: Transfer, Lf: Layout, Lc: Layout, r_width: int, r_rows: wp.array(dtype=wp.int32), f_width: int,
                f_cols: wp.array(dtype=wp.int32), radius: int, slots: int, row0: int, table: wp.array(dtype=wp.int32),
                overflow: wp.array(dtype=wp.int32)):
        """The symbolic pass over row I = row0 + thread of R A_f P: flags its slots in ``table`` (a
        chunk of rows from row0, ``slots`` a row), counts columns outside the box in ``overflow``. P's
        column I from :func:`restriction_rows`, P's rows from the transfer functions, so the pattern is
        the kernels' P's."""
        t = wp.tid()
        I = row0 + t
        n_f, n_c = Lf.start[3], Lc.start[3]
        d, mI = decode(Lc, I)
        base = t * slots
        table[base + slot(d, veci(), radius)] = 1  # always in the pattern: a Dirichlet row keeps 1 there
        for r in range(r_width):
            row = r_rows[r * n_c + I]
            if row < 0:
                break  # the pads (a Dirichlet row has none)
            for e in range(f_width):
                g = f_cols[e * n_f + row]
                if g < 0:
                    break
                j, mg = decode(Lf, g)
                if not unknown(mg, j, Lf.cells, int(j == Lf.open_axis)):
                    continue
                i0, i1, w0, w1 = weights(lattice_of(T, j), position(mg, origin_of(T, j), T.h), j)
                for c in range(wp.static(corners)):
                    idx, w = corner(i0, i1, w0, w1, c)
                    if w == scalar(0.0) or not unknown(idx, j, Lc.cells, int(j == Lc.open_axis)):
                        continue
                    s = slot(j, idx - mI, radius)
                    if s < 0:
                        wp.atomic_add(overflow, 0, 1)
                        continue
                    table[base + s] = 1

    @wp.kernel(module="unique", enable_backward=False)
    def restriction_rows(T: Transfer, Lf: Layout, Lc: Layout, r_width: int, r_rows: wp.array(dtype=wp.int32),
                         r_vals: wp.array(dtype=scalar), counts: wp.array(dtype=wp.int32)):
        """P's column I as an ELL row (fine unknown rows f, weights P_fI; the R of the numeric pass up to
        its scale), the first ``r_width`` of them; counts[I] = how many there are."""
        I = wp.tid()
        n_c = Lc.start[3]
        d, mI = decode(Lc, I)
        k_out = int(0)
        if unknown(mI, d, Lc.cells, int(d == Lc.open_axis)):
            lat = lattice_of(T, d)
            of = origin_of(T, d)
            centre = veci()
            for k in range(wp.static(dim)):
                X = lat.origin[k] + scalar(mI[k]) / lat.inv_h[k]
                centre[k] = int(wp.round((X - of[k]) / T.h[k]))
            W = column_weights(lat, of, T.h, centre, mI, d)
            total = 1
            for k in range(wp.static(dim)):
                total *= span
            for q in range(total):
                f = veci()
                wf = scalar(1.0)
                rest = q
                for k in range(wp.static(dim)):
                    t = rest % span
                    f[k] = centre[k] - window + t
                    wf *= W[k, t]
                    rest = rest // span
                if wf == scalar(0.0) or not inside(Lf, d, f):
                    continue
                if not unknown(f, d, Lf.cells, int(d == Lf.open_axis)):
                    continue
                if k_out < r_width:
                    r_rows[k_out * n_c + I] = encode(Lf, d, f)
                    r_vals[k_out * n_c + I] = wf
                k_out += 1
        counts[I] = k_out
        for k in range(k_out, r_width):
            r_rows[k * n_c + I] = -1

    @wp.kernel(module="unique", enable_backward=False)
    def prolongation_keys(T: Transfer, Lf: Layout, Lc: Layout, keys: wp.array(dtype=wp.int32),
                          p_vals: wp.array(dtype=scalar)):
        """P's row g (2^dim corners, slot c at c · n_f + g): the coarse column J (flat) and its weight,
        −1 where there is none."""
        g = wp.tid()
        n_f = Lf.start[3]
        j, mg = decode(Lf, g)
        live = unknown(mg, j, Lf.cells, int(j == Lf.open_axis))
        i0, i1, w0, w1 = weights(lattice_of(T, j), position(mg, origin_of(T, j), T.h), j)
        for c in range(wp.static(corners)):
            idx, w = corner(i0, i1, w0, w1, c)
            key = int(-1)
            if live and w != scalar(0.0) and unknown(idx, j, Lc.cells, int(j == Lc.open_axis)):
                key = encode(Lc, j, idx)
            keys[c * n_f + g] = key
            p_vals[c * n_f + g] = w

    @wp.func
    def position_of(c_cols: wp.array(dtype=wp.int32), c_width: int, n_c: int, I: int, J: int) -> int:
        """The ELL position of column J in row I (its columns ascending, −1 pads last; J is in the pattern)."""
        lo = int(0)
        hi = c_width
        while lo < hi:
            mid = (lo + hi) // 2
            c = c_cols[mid * n_c + I]
            if c >= 0 and c < J:
                lo = mid + 1
            else:
                hi = mid
        return wp.min(lo, c_width - 1) * n_c + I

    @wp.kernel(module="unique", enable_backward=False)
    def numeric(Lf: Layout, Lc: Layout, f_width: int, f_cols: wp.array(dtype=wp.int32), f_vals: wp.array(dtype=scalar),
                r_width: int, r_rows: wp.array(dtype=wp.int32), r_vals: wp.array(dtype=scalar),
                keys: wp.array(dtype=wp.int32), p_vals: wp.array(dtype=scalar), c_width: int,
                c_cols: wp.array(dtype=wp.int32), c_vals: wp.array(dtype=scalar), scale: scalar):
        """Row I of R A_f P = scale Σ_f P_fI Σ_g (A_f)_fg P_gJ, each J found in the row's sorted columns."""
        I = wp.tid()
        n_f, n_c = Lf.start[3], Lc.start[3]
        d, mI = decode(Lc, I)
        for k in range(c_width):
            c_vals[k * n_c + I] = scalar(0.0)
        if not unknown(mI, d, Lc.cells, int(d == Lc.open_axis)):
            c_vals[position_of(c_cols, c_width, n_c, I, I)] = scalar(1.0)  # any positive value: b = 0 there, P never reads it
            return
        for r in range(r_width):
            f = r_rows[r * n_c + I]
            if f < 0:
                break
            wf = scale * r_vals[r * n_c + I]
            for e in range(f_width):
                g = f_cols[e * n_f + f]
                if g < 0:
                    break
                a = wf * f_vals[e * n_f + f]
                if a == scalar(0.0):
                    continue
                for c in range(wp.static(corners)):
                    J = keys[c * n_f + g]
                    if J >= 0:
                        p = position_of(c_cols, c_width, n_c, I, J)
                        c_vals[p] = c_vals[p] + a * p_vals[c * n_f + g]

    @wp.kernel(module="unique", enable_backward=False)
    def count(table: wp.array(dtype=wp.int32), slots: int, row0: int, counts: wp.array(dtype=wp.int32)):
        t = wp.tid()
        n = int(0)
        for s in range(slots):
            if table[t * slots + s] != 0:
                n += 1
        counts[row0 + t] = n

    @wp.kernel(module="unique", enable_backward=False)
    def fill(Lc: Layout, radius: int, slots: int, table: wp.array(dtype=wp.int32), row0: int, c_width: int,
             c_cols: wp.array(dtype=wp.int32)):
        """Row I = row0 + thread's columns in slot order (ascending: components, then the box in C order;
        −1 pads to ``c_width``) from its flags in the chunk's ``table``."""
        t = wp.tid()
        I = row0 + t
        n_c = Lc.start[3]
        d, mI = decode(Lc, I)
        w = 2 * radius + 1
        per = int(1)
        for k in range(wp.static(dim)):
            per *= w
        k_out = int(0)
        for s in range(slots):
            if table[t * slots + s] == 0:
                continue
            j = s // per
            rest = s - j * per
            m = veci()
            for kk in range(wp.static(dim)):
                k = wp.static(dim - 1) - kk
                m[k] = mI[k] + rest % w - radius
                rest = rest // w
            c_cols[k_out * n_c + I] = encode(Lc, j, m)
            k_out += 1
        for k in range(k_out, c_width):
            c_cols[k * n_c + I] = -1

    return GalerkinKernels(product, count, fill, restriction_rows, prolongation_keys, numeric)


class SparseKernels(NamedTuple):
    apply: wp.Kernel
    diagonal_inverse: wp.Kernel


@functools.cache
def sparse_kernels(scalar: type) -> SparseKernels:
    """ELL products and diagonals (module doc; columns −1: empty slots)."""
    array = wp.array(dtype=scalar)
    index = wp.array(dtype=wp.int32)

    @wp.kernel(module="unique", enable_backward=False)
    def apply(width: int, cols: index, vals: array, x: array, alpha: scalar, y: array, beta: scalar, out: array):
        """out = α A x + β y (y read only where β ≠ 0; out may be y); a row's pads are its last slots."""
        i = wp.tid()
        n = out.shape[0]
        s = scalar(0.0)
        for k in range(width):
            c = cols[k * n + i]
            if c < 0:
                break
            s += vals[k * n + i] * x[c]
        v = alpha * s
        if beta != scalar(0.0):
            v += beta * y[i]
        out[i] = v

    @wp.kernel(module="unique", enable_backward=False)
    def diagonal_inverse(width: int, cols: index, vals: array, out: array):
        """out = 1 / A_ii (0 where A_ii = 0)."""
        i = wp.tid()
        n = out.shape[0]
        a = scalar(0.0)
        for k in range(width):
            if cols[k * n + i] == i:
                a = vals[k * n + i]
        out[i] = wp.where(a != scalar(0.0), scalar(1.0) / a, scalar(0.0))

    return SparseKernels(apply, diagonal_inverse)
