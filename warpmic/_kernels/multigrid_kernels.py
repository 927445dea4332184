"""Geometric multigrid on the staggered velocity block: diagonal, Chebyshev smoothing, grid transfers.

Diagonal of the velocity block A (= −∂F_d/∂v_d(n), stencils of :mod:`.stokes_kernels`) at an interior
v_d node n:

    A_nn = 2 (η_n(n) + η_n(n − e_d)) / h_d² + Σ_{j≠d} [η_s(n + e_j) (1 − s_hi) + η_s(n) (1 − s_lo)] / h_j²

where s_lo / s_hi is the ghost sign of the wall next to n along j when n is the first / last node
(0 otherwise: an ordinary neighbour); Dirichlet rows have their scale s. With FSSA on, the
stabilising part max(0, θΔt g_d ∂ρ_d/∂x_d) of its diagonal term is added (the destabilising part,
under a dense layer, is left out so the diagonal stays positive).

Transfers between a fine and a coarse staggered grid over the same box (any cell counts, coarse
spacing up to twice the fine one): prolongation interpolates the coarse v_d multilinearly at the
fine node positions, with the ghost rule of each tangential wall in the half-cell strips
(:mod:`.lattice`); restriction is its transpose scaled by Π_d h_fine/h_coarse (full weighting).
Dirichlet rows of either grid take no part: corrections there stay zero.
"""


import functools
from typing import NamedTuple

import warp as wp

from .interpolation_kernels import index_funcs
from .lattice import DIMS, SCALARS, axis_funcs, component_funcs, types
from .stokes_kernels import bc_type, compressibility_type, fssa_funcs, fssa_type, stencil_funcs, tangential_axes


@functools.cache
def diagonal_kernel(dim: int, scalar: type, d: int):
    """inv_diag[n] = 1 / A_nn on every v_d node (module doc)."""
    vec, veci, _, _, _ = types(dim, scalar)
    array = wp.array(dtype=scalar, ndim=dim)
    BC = bc_type(dim, scalar)
    read, _ = index_funcs(dim, scalar)
    shift = stencil_funcs(dim, scalar)[0]
    dirichlet_scale = stencil_funcs(dim, scalar)[5]
    a, b = tangential_axes(dim, d)
    one, two = scalar(1.0), scalar(2.0)
    FSSA = fssa_type(dim, scalar)
    fssa_diagonal = fssa_funcs(dim, scalar)[1]

    @wp.func
    def shear_part(eta_s: array, n: veci, j: int, s_lo: scalar, s_hi: scalar, cells: veci, inv_h: vec) -> scalar:
        lo = one
        hi = one
        if n[j] == 0:
            lo = one - s_lo
        if n[j] == cells[j] - 1:
            hi = one - s_hi
        return (read(eta_s, shift(n, j, 1)) * hi + read(eta_s, n) * lo) * inv_h[j] * inv_h[j]

    @wp.func
    def diagonal(eta_c: array, eta_a: array, eta_b: array, bc: BC, n: veci, cells: veci, inv_h: vec, fs: FSSA,
                 gamma: scalar) -> scalar:
        if n[d] == cells[d] and bc.open_hi != 0:  # free-surface row (stokes_kernels module doc)
            diag_open = two * read(eta_c, shift(n, d, -1)) * inv_h[d] * inv_h[d]
            if fs.enabled != 0:
                diag_open += wp.max(scalar(0.0), -fs.theta[0] * fs.dt[0] * fs.gravity * read(fs.density, n) * inv_h[d])
            return diag_open
        if n[d] == 0 or n[d] == cells[d]:
            return dirichlet_scale(eta_c, n, d, cells, inv_h)
        diag = two * (read(eta_c, n) + read(eta_c, shift(n, d, -1))) * inv_h[d] * inv_h[d]
        diag += shear_part(eta_a, n, a, bc.sign[0], bc.sign[1], cells, inv_h)
        if wp.static(dim == 3):
            diag += shear_part(eta_b, n, b, bc.sign[2], bc.sign[3], cells, inv_h)
        if fs.enabled != 0:
            diag += fssa_diagonal(fs, n, d, cells, inv_h)
        if gamma != scalar(0.0):  # the augmented Lagrangian's γ (η_n(n) + η_n(n − e_d)) / h_d² (stokes_kernels doc)
            diag += gamma * (read(eta_c, n) + read(eta_c, shift(n, d, -1))) * inv_h[d] * inv_h[d]
        return diag

    if dim == 2:

        @wp.kernel(module="unique", enable_backward=False)
        def diagonal2(eta_c: array, eta_a: array, eta_b: array, bc: BC, cells: veci, inv_h: vec, inv_diag: array, fssa: FSSA,
                      augmentation: scalar):
            i, j = wp.tid()
            inv_diag[i, j] = one / diagonal(eta_c, eta_a, eta_b, bc, veci(i, j), cells, inv_h, fssa, augmentation)

        return diagonal2

    @wp.kernel(module="unique", enable_backward=False)
    def diagonal3(eta_c: array, eta_a: array, eta_b: array, bc: BC, cells: veci, inv_h: vec, inv_diag: array, fssa: FSSA,
                  augmentation: scalar):
        i, j, k = wp.tid()
        inv_diag[i, j, k] = one / diagonal(eta_c, eta_a, eta_b, bc, veci(i, j, k), cells, inv_h, fssa, augmentation)

    return diagonal3


@functools.cache
def schur_kernel(dim: int, scalar: type):
    """Inverse of the lumped SIMPLE Schur complement at each cell, in the scaled continuity rows:

        S_c ≈ −(η_n(c) / h_min) Σ_d [1/A(v_d at c) + 1/A(v_d at c + e_d)] / h_d²

    (the diagonal of D diag(A)⁻¹ G, faces on Dirichlet walls left out). It weights each cell by
    the velocity rows around it, so a cell next to a viscosity jump sees both sides. With
    compressibility (``comp.enabled``) the pressure diagonal −(η_n / h_min) β joins the sum:
    S_c ≈ −(η_n / h_min) (Σ_d ... + β(c)).
    """
    vec, veci, _, _, _ = types(dim, scalar)
    array = wp.array(dtype=scalar, ndim=dim)
    read, _ = index_funcs(dim, scalar)
    shift = stencil_funcs(dim, scalar)[0]
    zero = scalar(0.0)
    Compressibility = compressibility_type(dim, scalar)

    @wp.func
    def face(inv_diag: array, m: veci, d: int, cells: veci, open_axis: int) -> scalar:
        if m[d] == 0 or (m[d] == cells[d] and d != open_axis):
            return zero
        return read(inv_diag, m)

    @wp.func
    def inverse(dx: array, dy: array, dz: array, eta: array, c: veci, cells: veci, inv_h: vec, inv_hmin: scalar,
                open_axis: int, comp: Compressibility) -> scalar:
        s = (face(dx, c, 0, cells, open_axis) + face(dx, shift(c, 0, 1), 0, cells, open_axis)) * inv_h[0] * inv_h[0]
        s += (face(dy, c, 1, cells, open_axis) + face(dy, shift(c, 1, 1), 1, cells, open_axis)) * inv_h[1] * inv_h[1]
        if wp.static(dim == 3):
            s += (face(dz, c, 2, cells, open_axis) + face(dz, shift(c, 2, 1), 2, cells, open_axis)) * inv_h[2] * inv_h[2]
        if comp.enabled != 0:
            s += read(comp.beta, c)
        return -scalar(1.0) / (read(eta, c) * inv_hmin * s)

    if dim == 2:

        @wp.kernel(module="unique", enable_backward=False)
        def schur2(dx: array, dy: array, dz: array, eta: array, cells: veci, inv_h: vec, inv_hmin: scalar, out: array,
                   open_axis: int, comp: Compressibility):
            i, j = wp.tid()
            out[i, j] = inverse(dx, dy, dz, eta, veci(i, j), cells, inv_h, inv_hmin, open_axis, comp)

        return schur2

    @wp.kernel(module="unique", enable_backward=False)
    def schur3(dx: array, dy: array, dz: array, eta: array, cells: veci, inv_h: vec, inv_hmin: scalar, out: array,
               open_axis: int, comp: Compressibility):
        i, j, k = wp.tid()
        out[i, j, k] = inverse(dx, dy, dz, eta, veci(i, j, k), cells, inv_h, inv_hmin, open_axis, comp)

    return schur3


class ChebyshevKernels(NamedTuple):
    """Diagonal-preconditioned Chebyshev updates, a dense matvec (coarsest level, rigid modes), the deflation x += Z y."""

    start: wp.Kernel
    step: wp.Kernel
    dense_matvec: wp.Kernel
    add_modes: wp.Kernel


@functools.cache
def chebyshev_kernels(scalar: type) -> ChebyshevKernels:
    """The two updates of Chebyshev iteration preconditioned by the diagonal (Saad 2003, alg. 12.1)."""
    array = wp.array(dtype=scalar)

    @wp.kernel(module="unique", enable_backward=False)
    def start(r: array, inv_diag: array, c: scalar, d: array):
        """d = c D⁻¹ r."""
        i = wp.tid()
        d[i] = c * inv_diag[i] * r[i]

    @wp.kernel(module="unique", enable_backward=False)
    def step(x: array, d: array, r: array, inv_diag: array, c1: scalar, c2: scalar):
        """x += d (the step whose residual r already holds), then d = c1 d + c2 D⁻¹ r."""
        i = wp.tid()
        di = d[i]
        x[i] = x[i] + di
        d[i] = c1 * di + c2 * inv_diag[i] * r[i]

    @wp.kernel(module="unique", enable_backward=False)
    def dense_matvec(m: wp.array2d(dtype=scalar), x: array, out: array):
        """out = M x: the coarsest level's exact inverse, and E⁻¹ c for the few rigid-body modes."""
        i = wp.tid()
        s = scalar(0.0)
        for j in range(x.shape[0]):
            s += m[i, j] * x[j]
        out[i] = s

    @wp.kernel(module="unique", enable_backward=False)
    def add_modes(z: wp.array2d(dtype=scalar), y: array, x: array):
        """x += Σ_k y_k z_k (the deflation correction)."""
        i = wp.tid()
        s = scalar(0.0)
        for k in range(y.shape[0]):
            s += y[k] * z[k, i]
        x[i] = x[i] + s

    return ChebyshevKernels(start, step, dense_matvec, add_modes)


class GridTransferKernels(NamedTuple):
    """Coarse → fine prolongation and its transpose, the fine → coarse restriction."""

    prolong: wp.Kernel
    restrict: wp.Kernel


@functools.cache
def transfer_funcs(dim: int, scalar: type):
    """Multilinear weights of a fine v_d node on the coarse lattice (ghost rules in the wall strips),
    shared by the transfer and Galerkin kernels: (weights, corner, position, unknown) —
    ``weights(lattice, point)`` the per-axis nodes i0, i1 and weights w0, w1, ``corner(i0, i1, w0, w1, c)``
    corner c's node and weight, ``position(node, origin, h)`` its point, ``unknown(node, d, cells,
    open_hi)`` whether it is not a Dirichlet wall node of v_d."""
    vec, veci, _, _, Lattice = types(dim, scalar)
    sample_weights = axis_funcs(scalar)[0]
    get = component_funcs(dim, scalar)[0]

    @wp.func
    def weights(lat: Lattice, p: vec):
        i0 = veci()
        i1 = veci()
        w0 = vec()
        w1 = vec()
        for k in range(wp.static(dim)):
            s = (p[k] - lat.origin[k]) * lat.inv_h[k]
            a0, a1, b0, b1, _d0, _d1 = sample_weights(s, lat.n[k], lat.ghost[k, 0], lat.ghost[k, 1], lat.ghost[k, 2], lat.ghost[k, 3])
            i0[k] = a0
            i1[k] = a1
            w0[k] = b0
            w1[k] = b1
        return i0, i1, w0, w1

    @wp.func
    def corner(i0: veci, i1: veci, w0: vec, w1: vec, c: int):
        idx = veci()
        w = scalar(1.0)
        for k in range(wp.static(dim)):
            if (c >> k) & 1:
                idx[k] = i1[k]
                w *= w1[k]
            else:
                idx[k] = i0[k]
                w *= w0[k]
        return idx, w

    @wp.func
    def position(n: veci, origin: vec, h: vec) -> vec:
        p = vec()
        for k in range(wp.static(dim)):
            p[k] = origin[k] + scalar(n[k]) * h[k]
        return p

    @wp.func
    def unknown(n: veci, d: int, cells: veci, open_hi: int) -> bool:
        """Whether v_d node n is an unknown (not a Dirichlet wall node; a free-surface wall's are)."""
        nd = get(n, d)
        return nd != 0 and (nd != get(cells, d) or open_hi != 0)

    return weights, corner, position, unknown


@functools.cache
def rt0_weights(dim: int, scalar: type):
    """The lowest-order Raviart-Thomas weights of a fine v_d node on the coarse v_d lattice of a nested
    level (coarse cells = fine cells / 2 or = fine cells along each axis): ``weights_rt0(lattice, point, d)``,
    the same (i0, i1, w0, w1) as :func:`transfer_funcs`' ``weights``, linear along d (a fine face on a coarse face
    takes its value, one midway the mean of the two) and constant across d (the value of the coarse cell holding
    the fine one: w0 = 1 on node round(s), w1 = 0), so a coarse field's fine divergence on each fine cell is its
    coarse divergence on the cell holding it. No wall strips arise (the face lattice along d spans the box; across
    d the fine cell centre is inside its coarse cell), so the ghost rules are not read."""
    vec, veci, _, _, Lattice = types(dim, scalar)
    weights = transfer_funcs(dim, scalar)[0]

    @wp.func
    def weights_rt0(lat: Lattice, p: vec, d: int):
        i0, i1, w0, w1 = weights(lat, p)  # along d: the linear weights between the coarse faces (no wall strip)
        for k in range(wp.static(dim)):
            if k != d:
                s = (p[k] - lat.origin[k]) * lat.inv_h[k]
                a = wp.clamp(int(wp.floor(s + scalar(0.5))), 0, lat.n[k] - 1)
                i0[k] = a
                i1[k] = a
                w0[k] = scalar(1.0)
                w1[k] = scalar(0.0)
        return i0, i1, w0, w1

    return weights_rt0


@functools.cache
def transfer_kernels(dim: int, scalar: type, rt0: bool = False) -> GridTransferKernels:
    """Prolongation (add the interpolated coarse correction) and restriction (its transpose); ``rt0``: with the
    Raviart-Thomas weights (:func:`rt0_weights`) in place of the multilinear ones."""
    vec, veci, _, _, Lattice = types(dim, scalar)
    array = wp.array(dtype=scalar, ndim=dim)
    read, add = index_funcs(dim, scalar)
    corners = 2**dim
    weights, corner, position, unknown = transfer_funcs(dim, scalar)
    weights_rt0 = rt0_weights(dim, scalar)

    @wp.func
    def prolong_at(coarse: array, lat: Lattice, n: veci, origin: vec, h: vec, d: int, cells_c: veci, open_hi: int) -> scalar:
        value = scalar(0.0)
        if wp.static(rt0):
            j0, j1, v0, v1 = weights_rt0(lat, position(n, origin, h), d)
            for c in range(wp.static(corners)):
                idx, w = corner(j0, j1, v0, v1, c)
                if w != scalar(0.0) and unknown(idx, d, cells_c, open_hi):
                    value += w * read(coarse, idx)
        else:
            i0, i1, w0, w1 = weights(lat, position(n, origin, h))
            for c in range(wp.static(corners)):
                idx, w = corner(i0, i1, w0, w1, c)
                if unknown(idx, d, cells_c, open_hi):
                    value += w * read(coarse, idx)
        return value

    @wp.func
    def restrict_at(value: scalar, lat: Lattice, n: veci, origin: vec, h: vec, d: int, cells_c: veci, coarse: array,
                    open_hi: int):
        if wp.static(rt0):
            j0, j1, v0, v1 = weights_rt0(lat, position(n, origin, h), d)
            for c in range(wp.static(corners)):
                idx, w = corner(j0, j1, v0, v1, c)
                if w != scalar(0.0) and unknown(idx, d, cells_c, open_hi):
                    add(coarse, idx, w * value)
        else:
            i0, i1, w0, w1 = weights(lat, position(n, origin, h))
            for c in range(wp.static(corners)):
                idx, w = corner(i0, i1, w0, w1, c)
                if unknown(idx, d, cells_c, open_hi):
                    add(coarse, idx, w * value)

    if dim == 2:

        @wp.kernel(module="unique", enable_backward=False)
        def prolong2(coarse: array, lat: Lattice, cells_c: veci, fine: array, origin: vec, h: vec, d: int, cells_f: veci,
                     open_hi: int):
            i, j = wp.tid()
            n = veci(i, j)
            if unknown(n, d, cells_f, open_hi):
                fine[i, j] = fine[i, j] + prolong_at(coarse, lat, n, origin, h, d, cells_c, open_hi)

        @wp.kernel(module="unique", enable_backward=False)
        def restrict2(fine: array, origin: vec, h: vec, d: int, cells_f: veci, scale: scalar, lat: Lattice, cells_c: veci, coarse: array,
                      open_hi: int):
            i, j = wp.tid()
            n = veci(i, j)
            if unknown(n, d, cells_f, open_hi):
                restrict_at(scale * fine[i, j], lat, n, origin, h, d, cells_c, coarse, open_hi)

        return GridTransferKernels(prolong2, restrict2)

    @wp.kernel(module="unique", enable_backward=False)
    def prolong3(coarse: array, lat: Lattice, cells_c: veci, fine: array, origin: vec, h: vec, d: int, cells_f: veci,
                 open_hi: int):
        i, j, k = wp.tid()
        n = veci(i, j, k)
        if unknown(n, d, cells_f, open_hi):
            fine[i, j, k] = fine[i, j, k] + prolong_at(coarse, lat, n, origin, h, d, cells_c, open_hi)

    @wp.kernel(module="unique", enable_backward=False)
    def restrict3(fine: array, origin: vec, h: vec, d: int, cells_f: veci, scale: scalar, lat: Lattice, cells_c: veci, coarse: array,
                  open_hi: int):
        i, j, k = wp.tid()
        n = veci(i, j, k)
        if unknown(n, d, cells_f, open_hi):
            restrict_at(scale * fine[i, j, k], lat, n, origin, h, d, cells_c, coarse, open_hi)

    return GridTransferKernels(prolong3, restrict3)


@functools.cache
def coarsen_kernel(dim: int, scalar: type):
    """Coarse viscosity at one location: the tent-weighted mean of the fine values
    (what :func:`warpmic.stokes.multigrid.coarsen_viscosity` launches).

    Along each axis the weight of fine node i at coarse node c is max(0, 1 − |x_i − x_c| / H)
    (H the coarse spacing); the weights multiply across axes and the mean divides by their sum.
    Both grids' node coordinates along axis a are ``x0[a] + i h[a]`` (fine) and ``X0[a] + c H[a]``
    (coarse), which covers every staggered location. ``geometric`` selects the mean: 0 arithmetic,
    1 geometric (averages log η), 2 harmonic (averages 1/η), 3 the maximum over the tent's support
    (weights > 0).
    """
    vec, veci, _, _, _ = types(dim, scalar)
    array = wp.array(dtype=scalar, ndim=dim)
    zero, one = scalar(0.0), scalar(1.0)

    @wp.func
    def axis_range(c: int, a: int, x0: vec, h: vec, n_f: veci, X0: vec, H: vec):
        xc = X0[a] + scalar(c) * H[a]
        lo = wp.max(int(wp.floor((xc - H[a] - x0[a]) / h[a])), 0)
        hi = wp.min(int(wp.ceil((xc + H[a] - x0[a]) / h[a])), n_f[a] - 1)
        return xc, lo, hi

    @wp.func
    def tent(i: int, a: int, xc: scalar, x0: vec, h: vec, H: vec) -> scalar:
        return wp.max(zero, one - wp.abs(x0[a] + scalar(i) * h[a] - xc) / H[a])

    @wp.func
    def value(v: scalar, geometric: int) -> scalar:
        if geometric == 1:
            return wp.log(v)
        if geometric == 2:
            return one / v
        return v

    @wp.func
    def accumulate(total: scalar, w: scalar, v: scalar, geometric: int) -> scalar:
        if geometric == 3:
            return wp.max(total, v)
        return total + w * value(v, geometric)

    @wp.func
    def finish(total: scalar, weight: scalar, geometric: int) -> scalar:
        if geometric == 1:
            return wp.exp(total / weight)
        if geometric == 2:
            return weight / total
        if geometric == 3:
            return total
        return total / weight

    if dim == 2:
        @wp.kernel(module="unique", enable_backward=False)
        def coarsen2(fine: array, x0: vec, h: vec, n_f: veci, X0: vec, H: vec, geometric: int, coarse: array):
            ci, cj = wp.tid()
            xi, ilo, ihi = axis_range(ci, 0, x0, h, n_f, X0, H)
            xj, jlo, jhi = axis_range(cj, 1, x0, h, n_f, X0, H)
            total = zero
            weight = zero
            for i in range(ilo, ihi + 1):
                wi = tent(i, 0, xi, x0, h, H)
                for j in range(jlo, jhi + 1):
                    w = wi * tent(j, 1, xj, x0, h, H)
                    if w > zero:
                        total = accumulate(total, w, fine[i, j], geometric)
                        weight += w
            coarse[ci, cj] = finish(total, weight, geometric)

        return coarsen2

    @wp.kernel(module="unique", enable_backward=False)
    def coarsen3(fine: array, x0: vec, h: vec, n_f: veci, X0: vec, H: vec, geometric: int, coarse: array):
        ci, cj, ck = wp.tid()
        xi, ilo, ihi = axis_range(ci, 0, x0, h, n_f, X0, H)
        xj, jlo, jhi = axis_range(cj, 1, x0, h, n_f, X0, H)
        xk, klo, khi = axis_range(ck, 2, x0, h, n_f, X0, H)
        total = zero
        weight = zero
        for i in range(ilo, ihi + 1):
            wi = tent(i, 0, xi, x0, h, H)
            for j in range(jlo, jhi + 1):
                wij = wi * tent(j, 1, xj, x0, h, H)
                for k in range(klo, khi + 1):
                    w = wij * tent(k, 2, xk, x0, h, H)
                    if w > zero:
                        total = accumulate(total, w, fine[i, j, k], geometric)
                        weight += w
        coarse[ci, cj, ck] = finish(total, weight, geometric)

    return coarsen3


GS_TILE = 256  # entries of a vector per tile in the Gram-Schmidt dot products (= block_dim)
GS_CHUNK_BYTES = 32  # per thread and basis row: 4 float64 or 8 float32 tiles per block


def gs_chunk(scalar: type) -> int:
    """Tiles per block of the ``dots`` launch. Measured on an H100 (22 rows of 6.7e7 entries,
    benchmarks/results/gram_schmidt_dots_*.json): float64 4.5 ms with 4 tiles per block against
    7.3 ms with 1 and 7.6 ms with 16; float32 2.4 ms with 8 against 8.4 ms with 1."""
    return max(1, GS_CHUNK_BYTES // wp.types.type_size_in_bytes(scalar))


def gs_blocks(n: int, chunk: int) -> int:
    """Blocks of the ``dots`` launch for vectors of n entries."""
    return max(1, -(-n // (chunk * GS_TILE)))


class GramSchmidtKernels(NamedTuple):
    """Classical Gram-Schmidt: the basis dot products h = Vᵀw and w ← w − V h."""

    dots: wp.Kernel
    subtract: wp.Kernel


@functools.cache
def gram_schmidt_kernels(scalar: type) -> GramSchmidtKernels:
    """Classical Gram-Schmidt in two passes over memory (the FGMRES basis as rows of a 2D array).

    ``dots``: out[i] += Σ_t V[i, t] w[t] for i < count, and out[count] += Σ_t w[t]²; launched
    tiled (``block_dim`` = ``GS_TILE``), one block per ``chunk`` tiles of ``GS_TILE`` entries
    (:func:`gs_blocks`): each V row read once, w once per row from cache, one reduction and one
    atomic add per row and block (:func:`gs_chunk` tiles per block). With one tile per block the
    atomics on the count + 1 sums and the reductions bounded the kernel: 7.3 ms for 22 rows of
    6.7e7 float64 on an H100, 56 % of the copy bandwidth; 4.5 ms (92 %) with 4 tiles per block.
    ``subtract``: w[t] −= Σ_{i<count} h[i] V[i, t], h read on the device.
    """
    array = wp.array(dtype=scalar)

    @wp.kernel(module="unique", enable_backward=False)
    def dots(V: wp.array2d(dtype=scalar), w: array, count: int, chunk: int, out: array):
        b = wp.tid()
        base = b * chunk * GS_TILE
        for i in range(count):
            acc = wp.tile_zeros(shape=GS_TILE, dtype=scalar)
            for c in range(chunk):
                wt = wp.tile_load(w, shape=GS_TILE, offset=base + c * GS_TILE)
                vt = wp.tile_load(V[i], shape=GS_TILE, offset=base + c * GS_TILE)
                acc += wp.tile_map(wp.mul, vt, wt)
            wp.tile_atomic_add(out, wp.tile_sum(acc), offset=i)
        acc = wp.tile_zeros(shape=GS_TILE, dtype=scalar)
        for c in range(chunk):
            wt = wp.tile_load(w, shape=GS_TILE, offset=base + c * GS_TILE)
            acc += wp.tile_map(wp.mul, wt, wt)
        wp.tile_atomic_add(out, wp.tile_sum(acc), offset=count)

    @wp.kernel(module="unique", enable_backward=False)
    def subtract(V: wp.array2d(dtype=scalar), h: array, count: int, w: array):
        t = wp.tid()
        s = w[t]
        for i in range(count):
            s -= h[i] * V[i, t]
        w[t] = s

    return GramSchmidtKernels(dots, subtract)


class ModeKernels(NamedTuple):
    """Sparse rigid-body modes Z: the dot products Zᵀ r and the correction x += Z y."""

    dots: wp.Kernel
    add: wp.Kernel


@functools.cache
def mode_kernels(scalar: type) -> ModeKernels:
    """Deflation with sparse rigid-body modes: body b's k modes live on its own velocity nodes only,
    stored as entries e (node ``index[e]``, body ``body[e]``, the k values ``values[e, :]``); mode
    number m = body · k + j. ``dots``: out[m] += Σ_e values[e, j] r[index[e]] (Zᵀ r); ``add``:
    x[index[e]] += Σ_j values[e, j] y[body[e] · k + j] (x += Z y). Atomic adds: entries of
    neighbouring bodies may share a node. Work ∝ the bodies' volume, not the grid's times the
    number of modes (a dense Z of 32 spheres at 128³ is 192 × 6.3e6 values, read twice per
    correction)."""
    array = wp.array(dtype=scalar)
    values_t = wp.array2d(dtype=scalar)

    @wp.kernel(module="unique", enable_backward=False)
    def dots(index: wp.array(dtype=wp.int32), body: wp.array(dtype=wp.int32), values: values_t, r: array, out: array):
        e = wp.tid()
        k = values.shape[1]
        v = r[index[e]]
        for j in range(k):
            wp.atomic_add(out, body[e] * k + j, values[e, j] * v)

    @wp.kernel(module="unique", enable_backward=False)
    def add(index: wp.array(dtype=wp.int32), body: wp.array(dtype=wp.int32), values: values_t, y: array, x: array):
        e = wp.tid()
        k = values.shape[1]
        s = scalar(0.0)
        for j in range(k):
            s += values[e, j] * y[body[e] * k + j]
        wp.atomic_add(x, index[e], s)

    return ModeKernels(dots, add)


class CGKernels(NamedTuple):
    """One conjugate-gradient iteration on the device: x += α p, r −= α q, then p = z + β p."""

    step: wp.Kernel
    direction: wp.Kernel


@functools.cache
def cg_kernels(scalar: type) -> CGKernels:
    """Conjugate-gradient updates whose coefficients stay on the device (1-element arrays), so an
    inner CG on the velocity block is a fixed launch sequence: captured in a CUDA graph (GPU) or
    replayed (CPU) like the plain V-cycle, with no host read per iteration.

    ``step``: α = ρ / (pᵀq) (0 when pᵀq is not positive and finite: a breakdown leaves x and r as
    they are), x += α p, r −= α q. ``direction``: β = ρ_new / ρ (0 when ρ is not positive), p = z + β p,
    and ρ ← ρ_new.
    """
    array = wp.array(dtype=scalar)

    @wp.func
    def ratio(num: scalar, den: scalar) -> scalar:
        if den > scalar(0.0) and wp.isfinite(den) and wp.isfinite(num):
            return num / den
        return scalar(0.0)

    @wp.kernel(module="unique", enable_backward=False)
    def step(rho: array, pq: array, p: array, q: array, x: array, r: array):
        i = wp.tid()
        alpha = ratio(rho[0], pq[0])
        x[i] = x[i] + alpha * p[i]
        r[i] = r[i] - alpha * q[i]

    @wp.kernel(module="unique", enable_backward=False)
    def direction(rho_new: array, rho: array, z: array, p: array):
        i = wp.tid()
        p[i] = z[i] + ratio(rho_new[0], rho[0]) * p[i]

    return CGKernels(step, direction)


@functools.cache
def random_kernel(scalar: type):
    """out[i] = uniform in [−1, 1) from Warp's counter-based generator (seed, i): the same numbers
    on every device, generated where the array lives (a host draw of 5e7 normals and its upload
    took a second of every refresh at 256³)."""

    @wp.kernel(module="unique", enable_backward=False)
    def uniform(seed: int, out: wp.array(dtype=scalar)):
        i = wp.tid()
        state = wp.rand_init(seed, i)
        out[i] = scalar(2.0) * scalar(wp.randf(state)) - scalar(1.0)

    return uniform


@functools.cache
def block_kernel(scalar: type):
    """Small dense block solves on disjoint sets of velocity rows: for each block c (one thread),
    x[index[c, a]] += Σ_b inverse[c, a, b] r[index[c, b]] over its slots a, b < s (``index`` −1
    marks an unused slot). The stiff-edge blocks of
    :class:`warpmic.stokes.multigrid.MultigridPreconditioner` (``edge_blocks``): the blocks are
    disjoint, so no atomics."""
    array = wp.array(dtype=scalar)

    @wp.kernel(module="unique", enable_backward=False)
    def block_solve(index: wp.array2d(dtype=wp.int32), inverse: wp.array3d(dtype=scalar), r: array, x: array):
        c = wp.tid()
        s = index.shape[1]
        for a in range(s):
            row = index[c, a]
            if row < 0:
                continue
            acc = scalar(0.0)
            for b in range(s):
                col = index[c, b]
                if col >= 0:
                    acc += inverse[c, a, b] * r[col]
            x[row] = x[row] + acc

    return block_solve


for _dim in DIMS:
    for _scalar in SCALARS:
        transfer_kernels(_dim, _scalar)
        schur_kernel(_dim, _scalar)
        coarsen_kernel(_dim, _scalar)
        for _d in range(_dim):
            diagonal_kernel(_dim, _scalar, _d)
for _scalar in SCALARS:
    cg_kernels(_scalar)
    mode_kernels(_scalar)
    chebyshev_kernels(_scalar)
    gram_schmidt_kernels(_scalar)
    random_kernel(_scalar)
    block_kernel(_scalar)


@functools.cache
def add_constant_kernel(scalar: type):
    """x[i] += c (flat): the augmented Lagrangian's shift of the lumped Schur diagonal, Ŝ⁻¹ − γ h_min
    (:class:`warpmic.stokes.multigrid.MultigridPreconditioner`, ``augmentation``)."""

    @wp.kernel(module="unique", enable_backward=False)
    def add_constant(x: wp.array(dtype=scalar), c: scalar):
        i = wp.tid()
        x[i] = x[i] + c

    return add_constant


@functools.cache
def cast_kernel(scalar: type):
    """out[i] = x[i] in the other precision: float64 → float32 (rounded to nearest) or float32 →
    float64 (exact), flat vectors; the mixed-precision V-cycle's input and output
    (:class:`warpmic.stokes.multigrid.MultigridPreconditioner`, ``precision="mixed"``)."""
    target = wp.float32 if scalar == wp.float64 else wp.float64

    @wp.kernel(module="unique", enable_backward=False)
    def cast(x: wp.array(dtype=scalar), out: wp.array(dtype=target)):
        i = wp.tid()
        out[i] = target(x[i])

    return cast
