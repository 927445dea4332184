"""The energy equation on the basic nodes: matrix-free finite-volume operator and preconditioned CG.

    ρ c_p ∂T/∂t = ∇·(k ∇T) + H        (the marker advection carries D/Dt, see warpmic/thermal.py)

Temperature lives at the basic nodes (``nodes``: cell corners, as Gerya 2010, ch. 10, and his
exercises put it), on flat arrays in the grid's x-first C order: node ``(i, j[, k])`` is entry
``Σ_d i_d stride_d``. Node ``n`` owns the dual cell of half-widths clipped at the walls, volume
``w_n Π_d h_d`` with ``w_n = Π_d s_d``, ``s_d = ½`` on a wall normal to d, else 1. The flux through the
face between nodes n and m = n ± e_d is ``k_f (T_n − T_m) / h_d`` over the face area
``(w_n / s_d) Π_{d'≠d} h_d'``, with ``k_f = 2 k_n k_m / (k_n + k_m)`` (the harmonic mean: conductors
in series, so the scheme is conservative). Divided by ``Π_d h_d`` the θ-scheme reads

    (A T)_n = w_n a ρc_n T_n + θ Σ_d Σ_± (w_n / s_d) k_f / h_d² (T_n − T_n±e_d),     a = 1 / Δt

(θ = 1 backward Euler, ½ Crank–Nicolson, a = 0 and θ = 1 the steady equation), a symmetric
positive (semi-)definite matrix. Missing neighbours beyond a wall are a zero flux; a fixed flux q
[W/m²] out of the domain adds ``−q w_n / (s_d h_d)`` to the right-hand side (``wall_source``), a
fixed temperature makes the node a Dirichlet row (``fixed = 1``): the identity, and the CG vectors
stay zero there so the iteration runs on the free nodes only.

The CG runs with all its scalars on the device: iteration ``it`` reads ``rz[it]`` and ``pAp[it]``
and accumulates ``rz[it + 1]``, ``rr[it + 1]`` (float64 whatever the grid precision) by a sum over
each block of ``CG_BLOCK`` threads and one atomic add per block (``wp.tile``/``wp.tile_sum``: a
million nodes on one address would serialise a million atomics on the GPU; on the CPU a block is one
thread, the same sums in the same order as plain atomics); the launches cover ``padded(size)``
threads, those past ``size`` add zero;
once ``rr[it] <= tol2[0]`` every kernel of that and later iterations returns at once, so the host
checks convergence only every few iterations, and the history ``rr`` names the residuals.
"""

import functools
from typing import NamedTuple

import warp as wp

from .interpolation_kernels import index_funcs, sampling_funcs
from .lattice import DIMS, SCALARS, types

CG_BLOCK = 256  # threads per block of the CG kernels (their dot products are block sums)


def padded(size: int) -> int:
    """The launch size of the CG kernels: ``size`` rounded up to whole blocks (every thread of a block
    must reach the block sum)."""
    return -(-size // CG_BLOCK) * CG_BLOCK


@functools.cache
def geometry_type(dim: int, scalar: type):
    vec, veci, _, _, _ = types(dim, scalar)

    @wp.struct
    class Geometry:
        n: veci  # nodes per axis
        stride: veci  # flat-index stride per axis
        inv_h2: vec  # 1 / h_d²

    return Geometry


@functools.cache
def operator_funcs(dim: int, scalar: type):
    vec, veci, _, _, _ = types(dim, scalar)
    Geometry = geometry_type(dim, scalar)
    half = scalar(0.5)
    one = scalar(1.0)
    zero = scalar(0.0)
    two = scalar(2.0)

    @wp.func
    def unravel(n: int, g: Geometry) -> veci:
        idx = veci()
        for d in range(wp.static(dim)):
            idx[d] = (n // g.stride[d]) % g.n[d]
        return idx

    @wp.func
    def wall_factor(i: int, count: int) -> scalar:
        """s_d: ½ for a node on a wall normal to d (its dual cell is cut in half), else 1."""
        if count > 1 and (i == 0 or i == count - 1):
            return half
        return one

    @wp.func
    def face_conductivity(a: scalar, b: scalar) -> scalar:
        s = a + b
        if s > zero:
            return two * a * b / s
        return zero

    @wp.func
    def volume_weight(idx: veci, g: Geometry) -> scalar:
        w = one
        for d in range(wp.static(dim)):
            w *= wall_factor(idx[d], g.n[d])
        return w

    @wp.func
    def apply(n: int, x: wp.array(dtype=scalar), rhocp: wp.array(dtype=scalar), k: wp.array(dtype=scalar),
              a: scalar, theta: scalar, g: Geometry):
        """((A x)_n, A_nn): the θ-scheme operator of the module doc at one free node."""
        idx = unravel(n, g)
        w = volume_weight(idx, g)
        xn = x[n]
        kn = k[n]
        diag = w * a * rhocp[n]
        acc = diag * xn
        for d in range(wp.static(dim)):
            f = theta * w / wall_factor(idx[d], g.n[d]) * g.inv_h2[d]
            if idx[d] > 0:
                m = n - g.stride[d]
                c = f * face_conductivity(kn, k[m])
                acc += c * (xn - x[m])
                diag += c
            if idx[d] < g.n[d] - 1:
                m = n + g.stride[d]
                c = f * face_conductivity(kn, k[m])
                acc += c * (xn - x[m])
                diag += c
        return acc, diag

    return unravel, wall_factor, volume_weight, apply


class HeatCGKernels(NamedTuple):
    """The heat equation's preconditioned CG: operator, start, tolerance, matvec, update, direction, fixed T."""

    operator: wp.Kernel
    start: wp.Kernel
    tolerance: wp.Kernel
    matvec: wp.Kernel
    update: wp.Kernel
    direction: wp.Kernel
    impose: wp.Kernel


@functools.cache
def cg_kernels(dim: int, scalar: type) -> HeatCGKernels:
    """Kernels of the Jacobi-preconditioned CG on the θ-scheme operator (module doc)."""
    Geometry = geometry_type(dim, scalar)
    unravel, _, volume_weight, apply = operator_funcs(dim, scalar)
    zero = scalar(0.0)
    one = scalar(1.0)

    @wp.func
    def block_add(out: wp.array(dtype=wp.float64), index: int, value: wp.float64):
        """out[index] += Σ value over the block (every thread of the block must call it)."""
        wp.tile_atomic_add(out, wp.tile_sum(wp.tile(value)), offset=index)

    @wp.func
    def rate(dt: wp.array(dtype=scalar), steady: int) -> scalar:
        if steady != 0:
            return zero
        return one / dt[0]

    @wp.kernel(module="unique", enable_backward=False)
    def operator(x: wp.array(dtype=scalar), rhocp: wp.array(dtype=scalar), k: wp.array(dtype=scalar),
                 fixed: wp.array(dtype=wp.int32), dt: wp.array(dtype=scalar), steady: int, theta: scalar,
                 g: Geometry, y: wp.array(dtype=scalar)):
        """y = A x (identity rows at fixed-temperature nodes): for tests and residual checks."""
        n = wp.tid()
        if fixed[n] != 0:
            y[n] = x[n]
        else:
            ax, _diag = apply(n, x, rhocp, k, rate(dt, steady), theta, g)
            y[n] = ax

    @wp.kernel(module="unique", enable_backward=False)
    def start(t_old: wp.array(dtype=scalar), t: wp.array(dtype=scalar), rhocp: wp.array(dtype=scalar),
              k: wp.array(dtype=scalar), source: wp.array(dtype=scalar), wall_source: wp.array(dtype=scalar),
              fixed: wp.array(dtype=wp.int32), dt: wp.array(dtype=scalar), steady: int, theta: scalar, g: Geometry,
              r: wp.array(dtype=scalar), z: wp.array(dtype=scalar), p: wp.array(dtype=scalar),
              inv_diag: wp.array(dtype=scalar), rz: wp.array(dtype=wp.float64), rr: wp.array(dtype=wp.float64),
              size: int):
        """r = b − A t with b = w a ρc T_old − (1−θ) K T_old + w H + q_wall; z = p = r / A_nn."""
        n = wp.tid()
        res = zero
        zn = zero
        if n < size:
            inv = zero
            if fixed[n] == 0:
                a = rate(dt, steady)
                ka_old, _d0 = apply(n, t_old, rhocp, k, zero, one - theta, g)  # (1−θ) K T_old
                at, diag = apply(n, t, rhocp, k, a, theta, g)
                w = volume_weight(unravel(n, g), g)
                res = w * a * rhocp[n] * t_old[n] - ka_old + w * source[n] + wall_source[n] - at
                if diag > zero:
                    inv = one / diag
                zn = res * inv
            r[n] = res
            z[n] = zn
            p[n] = zn
            inv_diag[n] = inv
        block_add(rz, 0, wp.float64(res) * wp.float64(zn))
        block_add(rr, 0, wp.float64(res) * wp.float64(res))

    @wp.kernel(module="unique", enable_backward=False)
    def tolerance(rr: wp.array(dtype=wp.float64), rtol2: wp.float64, atol2: wp.float64, tol2: wp.array(dtype=wp.float64)):
        tol2[0] = wp.max(rtol2 * rr[0], atol2)

    @wp.kernel(module="unique", enable_backward=False)
    def matvec(it: int, p: wp.array(dtype=scalar), rhocp: wp.array(dtype=scalar), k: wp.array(dtype=scalar),
               fixed: wp.array(dtype=wp.int32), dt: wp.array(dtype=scalar), steady: int, theta: scalar, g: Geometry,
               ap: wp.array(dtype=scalar), pap: wp.array(dtype=wp.float64), rr: wp.array(dtype=wp.float64),
               tol2: wp.array(dtype=wp.float64), size: int):
        """Ap = A p on the free nodes and pAp[it] = p·Ap."""
        if rr[it] <= tol2[0]:  # the same for every thread: whole blocks return
            return
        n = wp.tid()
        part = wp.float64(0.0)
        if n < size:
            v = zero
            if fixed[n] == 0:
                v, _diag = apply(n, p, rhocp, k, rate(dt, steady), theta, g)
            ap[n] = v
            part = wp.float64(p[n]) * wp.float64(v)
        block_add(pap, it, part)

    @wp.kernel(module="unique", enable_backward=False)
    def update(it: int, x: wp.array(dtype=scalar), r: wp.array(dtype=scalar), z: wp.array(dtype=scalar),
               p: wp.array(dtype=scalar), ap: wp.array(dtype=scalar), inv_diag: wp.array(dtype=scalar),
               rz: wp.array(dtype=wp.float64), pap: wp.array(dtype=wp.float64), rr: wp.array(dtype=wp.float64),
               tol2: wp.array(dtype=wp.float64), size: int):
        """x += α p, r −= α Ap, z = r / diag, rz[it+1] = r·z, rr[it+1] = r·r, α = rz[it] / pAp[it]."""
        if rr[it] <= tol2[0]:
            return
        n = wp.tid()
        rn = zero
        zn = zero
        if n < size:
            alpha = wp.float64(0.0)
            if pap[it] > wp.float64(0.0):
                alpha = rz[it] / pap[it]
            a = scalar(alpha)
            x[n] = x[n] + a * p[n]
            rn = r[n] - a * ap[n]
            zn = rn * inv_diag[n]
            r[n] = rn
            z[n] = zn
        block_add(rz, it + 1, wp.float64(rn) * wp.float64(zn))
        block_add(rr, it + 1, wp.float64(rn) * wp.float64(rn))

    @wp.kernel(module="unique", enable_backward=False)
    def direction(it: int, p: wp.array(dtype=scalar), z: wp.array(dtype=scalar), rz: wp.array(dtype=wp.float64),
                  rr: wp.array(dtype=wp.float64), tol2: wp.array(dtype=wp.float64)):
        """p = z + β p, β = rz[it+1] / rz[it]."""
        if rr[it] <= tol2[0] or rr[it + 1] <= tol2[0]:
            return
        n = wp.tid()
        beta = wp.float64(0.0)
        if rz[it] > wp.float64(0.0):
            beta = rz[it + 1] / rz[it]
        p[n] = z[n] + scalar(beta) * p[n]

    @wp.kernel(module="unique", enable_backward=False)
    def impose(t: wp.array(dtype=scalar), fixed: wp.array(dtype=wp.int32), value: wp.array(dtype=scalar)):
        """Fixed-temperature nodes take their boundary value."""
        n = wp.tid()
        if fixed[n] != 0:
            t[n] = value[n]

    return HeatCGKernels(operator, start, tolerance, matvec, update, direction, impose)


class FieldKernels(NamedTuple):
    """Element-wise nodal-field operations of the thermal stage."""

    ratio: wp.Kernel
    product: wp.Kernel
    axpy: wp.Kernel
    count_nonfinite: wp.Kernel
    sharpen: wp.Kernel


@functools.cache
def field_kernels(scalar: type) -> FieldKernels:
    """Elementwise helpers of the temperature cycle (flat arrays)."""
    zero = scalar(0.0)

    @wp.kernel(module="unique", enable_backward=False)
    def ratio(num: wp.array(dtype=scalar), den: wp.array(dtype=scalar), out: wp.array(dtype=scalar)):
        """out = num / den where den > 0 (the ρc_p-weighted mean Σwρc T / Σwρc); else keep out."""
        n = wp.tid()
        if den[n] > zero:
            out[n] = num[n] / den[n]

    @wp.kernel(module="unique", enable_backward=False)
    def product(a: wp.array(dtype=scalar), b: wp.array(dtype=scalar), out: wp.array(dtype=scalar)):
        n = wp.tid()
        out[n] = a[n] * b[n]

    @wp.kernel(module="unique", enable_backward=False)
    def axpy(a: wp.array(dtype=scalar), b: wp.array(dtype=scalar), out: wp.array(dtype=scalar)):
        """out = a + b."""
        n = wp.tid()
        out[n] = a[n] + b[n]

    @wp.kernel(module="unique", enable_backward=False)
    def count_nonfinite(values: wp.array(dtype=scalar), bad: wp.array(dtype=wp.int32)):
        m = wp.tid()
        if not wp.isfinite(values[m]):
            wp.atomic_add(bad, 0, 1)

    @wp.kernel(module="unique", enable_backward=False)
    def sharpen(t: wp.array(dtype=scalar), smoothed: wp.array(dtype=scalar), fixed: wp.array(dtype=wp.int32),
                weight: scalar, largest: wp.array(dtype=wp.float64)):
        """The debiased scatter (warpmic/thermal.py): t += weight (t − R t) at the free nodes, R t = ``smoothed``
        (fixed-temperature nodes keep their value); ``largest[0]`` takes the largest |change| (an atomic max:
        zero it first)."""
        n = wp.tid()
        c = zero
        if fixed[n] == 0:
            c = weight * (t[n] - smoothed[n])
            t[n] = t[n] + c
        wp.atomic_max(largest, 0, wp.float64(wp.abs(c)))

    return FieldKernels(ratio, product, axpy, count_nonfinite, sharpen)


@functools.cache
def subgrid_kernel(dim: int, scalar: type):
    """Gerya (2010, eq. 10.16-10.18) subgrid diffusion on the markers:

        δT_m = (T_nodes(x_m) − T_m) (1 − exp(−d Δt / Δt_diff)),   Δt_diff = ρc_m / (k_m Σ_d 2 / h_d²)

    T_m += δT_m; ``delta`` keeps δT_m (ρc-weighted to the nodes next, and taken from the grid increment).
    """
    vec, _, _, _, Lattice = types(dim, scalar)
    sample, _ = sampling_funcs(dim, scalar)
    one = scalar(1.0)
    two = scalar(2.0)

    @wp.kernel(module="unique", enable_backward=False)
    def subgrid(lat: Lattice, positions: wp.array(dtype=vec), nodal: wp.array(dtype=scalar, ndim=dim),
                rhocp: wp.array(dtype=scalar), k: wp.array(dtype=scalar), dt: wp.array(dtype=scalar),
                coefficient: scalar, t: wp.array(dtype=scalar), delta: wp.array(dtype=scalar)):
        m = wp.tid()
        s = scalar(0.0)
        for d in range(wp.static(dim)):
            s += two * lat.inv_h[d] * lat.inv_h[d]
        relax = scalar(0.0)
        if rhocp[m] > scalar(0.0):
            relax = one - wp.exp(-coefficient * dt[0] * k[m] * s / rhocp[m])
        dtm = (sample(nodal, lat, positions[m]) - t[m]) * relax
        t[m] = t[m] + dtm
        delta[m] = dtm

    return subgrid


class HeatingKernels(NamedTuple):
    """Shear (viscous) and adiabatic heating at the basic nodes, added to a heat-source array."""

    shear: wp.Kernel
    adiabatic: wp.Kernel


@functools.cache
def heating_kernels(dim: int, scalar: type) -> HeatingKernels:
    """Heat sources of the flow at the basic nodes [W/m³], each ADDED to ``out`` (flat, node order).

    Shear heating (Gerya 2019, eq. 9.26/10.3) H_s = 2η ε̇'_ij ε̇'_ij = σ'_ij ε̇'_ij, each part at the
    location where the Stokes scheme has its stress (so that Σ H_s dV is the discrete work of the
    flow, the energy identity the tests check): the normal part 2η_c Σ_d (ε̇_dd − ∇·v/dim)² at the
    cell centres, ε̇_dd = (v_d(c + e_d) − v_d(c)) / h_d; the shear part 2η_s · 2 ε̇_dj² at the shear
    nodes (2D: the basic nodes; 3D: the edges), ε̇_dj = ½ (∂v_d/∂x_j + ∂v_j/∂x_d) from the two
    neighbouring velocity nodes, beyond a wall the ghost node of the velocity's wall rule (the
    lattice ``ghost``: free slip, no slip, linear). Each part is averaged to the basic node from the
    cells (edges) around it that exist: Σ_n w_n H_n Π h keeps every cell's (edge's) dissipation once.

    Adiabatic heating H_a = α ρ T (v·g) with v sampled at the node (the component lattices with
    their wall rules) and T the node temperature at the start of the step (explicit).
    """
    vec, veci, _, _, Lattice = types(dim, scalar)
    read, _ = index_funcs(dim, scalar)
    sample, _ = sampling_funcs(dim, scalar)
    array = wp.array(dtype=scalar, ndim=dim)
    zero = scalar(0.0)
    half = scalar(0.5)
    two = scalar(2.0)
    four = scalar(4.0)
    inv_dim = scalar(1.0 / dim)
    corners = 2**dim

    @wp.func
    def node_of(t: int, nodes: Lattice) -> veci:
        """The index of flat node t (x-first C order: the last axis fastest)."""
        idx = veci()
        rest = t
        for r in range(wp.static(dim)):
            d = dim - 1 - r
            idx[d] = rest % nodes.n[d]
            rest = rest // nodes.n[d]
        return idx

    @wp.func
    def shifted(e: veci, axis: int, value: int) -> veci:
        out = veci()
        for d in range(wp.static(dim)):
            out[d] = e[d]
        out[axis] = value
        return out

    @wp.func
    def clamped(a: array, e: veci) -> scalar:
        idx = veci()
        for d in range(wp.static(dim)):
            idx[d] = wp.clamp(e[d], 0, a.shape[d] - 1)
        return read(a, idx)

    @wp.func
    def across(v: array, lat: Lattice, e: veci, j: int) -> scalar:
        """∂v_d/∂x_j at a location of zero offset along j (between v_d nodes e − e_j and e), with the
        wall's ghost node beyond the first/last v_d node along j."""
        n = lat.n[j]
        if e[j] <= 0:
            v0 = clamped(v, shifted(e, j, 0))
            v1 = clamped(v, shifted(e, j, 1))
            return (v0 - (lat.ghost[j, 0] * v0 + lat.ghost[j, 1] * v1)) * lat.inv_h[j]
        if e[j] >= n:
            vl = clamped(v, shifted(e, j, n - 1))
            vp = clamped(v, shifted(e, j, n - 2))
            return (lat.ghost[j, 2] * vl + lat.ghost[j, 3] * vp - vl) * lat.inv_h[j]
        return (clamped(v, e) - clamped(v, shifted(e, j, e[j] - 1))) * lat.inv_h[j]

    @wp.func
    def along(v: array, lat: Lattice, c: veci, d: int) -> scalar:
        """ε̇_dd of cell c: (v_d(c + e_d) − v_d(c)) / h_d."""
        return (clamped(v, shifted(c, d, c[d] + 1)) - clamped(v, c)) * lat.inv_h[d]

    @wp.func
    def shear_part(vd: array, latd: Lattice, d: int, vj: array, latj: Lattice, j: int, eta: array,
                   idx: veci, cells: veci) -> scalar:
        """4 η_s ε̇_dj² averaged over the shear locations of the pair (d, j) at this node."""
        acc = zero
        count = int(0)
        if wp.static(dim == 2):
            rate = half * (across(vd, latd, idx, j) + across(vj, latj, idx, d))
            acc = four * clamped(eta, idx) * rate * rate
            count = 1
        else:
            o = 3 - d - j
            for s in range(2):
                eo = idx[o] - 1 + s
                if eo >= 0 and eo < cells[o]:
                    e = shifted(idx, o, eo)
                    rate = half * (across(vd, latd, e, j) + across(vj, latj, e, d))
                    acc += four * clamped(eta, e) * rate * rate
                    count += 1
        if count == 0:
            return zero
        return acc / scalar(count)

    @wp.kernel(module="unique", enable_backward=False)
    def shear(vx: array, vy: array, vz: array, latx: Lattice, laty: Lattice, latz: Lattice,
              eta_c: array, eta_0: array, eta_1: array, eta_2: array, nodes: Lattice,
              out: wp.array(dtype=scalar)):
        """out[n] += H_s at basic node n (eta_0, eta_1, eta_2: the shear viscosity of the pairs
        (x, y), (x, z), (y, z); 2D: eta_0 at the nodes, the others unused)."""
        t = wp.tid()
        idx = node_of(t, nodes)
        cells = veci()
        for d in range(wp.static(dim)):
            cells[d] = wp.max(nodes.n[d] - 1, 1)
        normal = zero
        count = int(0)
        for k in range(wp.static(corners)):
            c = veci()
            inside = True
            for d in range(wp.static(dim)):
                c[d] = idx[d] - ((k >> d) & 1)
                if c[d] < 0 or c[d] >= cells[d]:
                    inside = False
            if inside:
                exx = along(vx, latx, c, 0)
                eyy = along(vy, laty, c, 1)
                ezz = zero
                if wp.static(dim == 3):
                    ezz = along(vz, latz, c, 2)
                mean = (exx + eyy + ezz) * inv_dim
                s = (exx - mean) * (exx - mean) + (eyy - mean) * (eyy - mean)
                if wp.static(dim == 3):
                    s += (ezz - mean) * (ezz - mean)
                normal += two * clamped(eta_c, c) * s
                count += 1
        if count > 0:
            normal = normal / scalar(count)
        heat = normal + shear_part(vx, latx, 0, vy, laty, 1, eta_0, idx, cells)
        if wp.static(dim == 3):
            heat += shear_part(vx, latx, 0, vz, latz, 2, eta_1, idx, cells)
            heat += shear_part(vy, laty, 1, vz, latz, 2, eta_2, idx, cells)
        out[t] = out[t] + heat

    @wp.kernel(module="unique", enable_backward=False)
    def adiabatic(vx: array, vy: array, vz: array, latx: Lattice, laty: Lattice, latz: Lattice,
                  gravity: vec, expansion_density: wp.array(dtype=scalar), t_old: wp.array(dtype=scalar),
                  nodes: Lattice, out: wp.array(dtype=scalar)):
        """out[n] += α ρ T⁰ (v·g) at basic node n (``expansion_density`` = α ρ at the nodes)."""
        t = wp.tid()
        idx = node_of(t, nodes)
        p = vec()
        for d in range(wp.static(dim)):
            p[d] = nodes.origin[d] + scalar(idx[d]) / nodes.inv_h[d]
        work = gravity[0] * sample(vx, latx, p) + gravity[1] * sample(vy, laty, p)
        if wp.static(dim == 3):
            work += gravity[2] * sample(vz, latz, p)
        out[t] = out[t] + expansion_density[t] * t_old[t] * work

    return HeatingKernels(shear, adiabatic)


class MarkerPhysicsKernels(NamedTuple):
    """Temperature-dependent marker density (Boussinesq); the viscosity laws are warpmic/rheology's
    (:func:`warpmic._kernels.rheology_kernels.marker_rheology_kernels`)."""

    boussinesq: wp.Kernel


@functools.cache
def marker_physics_kernels(scalar: type) -> MarkerPhysicsKernels:
    """Temperature on the markers → density (Boussinesq)."""
    one = scalar(1.0)

    @wp.kernel(module="unique", enable_backward=False)
    def boussinesq(material: wp.array(dtype=wp.int32), t: wp.array(dtype=scalar), rho0: wp.array(dtype=scalar),
                   alpha: wp.array(dtype=scalar), t0: wp.array(dtype=scalar), rho: wp.array(dtype=scalar)):
        """ρ_m = ρ0 (1 − α (T_m − T0)) of the marker's material (ids are checked by the model)."""
        m = wp.tid()
        c = wp.clamp(material[m], 0, rho0.shape[0] - 1)
        rho[m] = rho0[c] * (one - alpha[c] * (t[m] - t0[c]))

    return MarkerPhysicsKernels(boussinesq)


class NusseltKernels(NamedTuple):
    """Atomic sums over the top and bottom walls and the volume, then Nu_top, Nu_bottom and the mean T."""

    sums: wp.Kernel
    finish: wp.Kernel


@functools.cache
def nusselt_kernels(dim: int, scalar: type) -> NusseltKernels:
    """Nusselt numbers and the mean temperature of a nodal field (flat arrays, vertical axis last).

    Nu_top = −(H / ΔT) ⟨∂T/∂z⟩_top, Nu_bottom = −(H / ΔT) ⟨∂T/∂z⟩_bottom (Blankenbach et al. 1989
    normalise the top flux by the mean bottom temperature; here by ΔT = T_bottom − T_top, the same
    for fixed-temperature walls), ⟨⟩ the trapezoidal mean over the wall and ∂T/∂z the finite-volume
    flux between the wall node and the first node inside, (T_1 − T_0) / h_z: the flux through the
    wall's half cell that the scheme conserves (at steady state it differs from the wall flux only by
    the half cell's along-wall conduction, O(h²) on a fixed-temperature wall). The one-sided 3-point
    derivative, formally O(h²), doubles the weight of the first interior node, which the marker
    scatter makes the noisiest: +6 % against −0.5 % for this one at 32² in Blankenbach 1a.
    Accumulated into ``out = [Σ top, Σ bottom, Σ T w]`` by atomics.
    """
    Geometry = geometry_type(dim, scalar)
    unravel, _, volume_weight, _ = operator_funcs(dim, scalar)
    last = dim - 1

    @wp.kernel(module="unique", enable_backward=False)
    def sums(t: wp.array(dtype=scalar), g: Geometry, out: wp.array(dtype=wp.float64)):
        n = wp.tid()
        idx = unravel(n, g)
        w = wp.float64(volume_weight(idx, g))
        wp.atomic_add(out, 2, w * wp.float64(t[n]))
        nz = g.n[last]
        if nz < 2:
            return
        s = g.stride[last]
        # the wall weight: the volume weight without its vertical factor (½ on walls): 2w
        ww = wp.float64(2.0) * w
        if idx[last] == nz - 1:
            wp.atomic_add(out, 0, ww * (wp.float64(t[n]) - wp.float64(t[n - s])))
        if idx[last] == 0:
            wp.atomic_add(out, 1, ww * (wp.float64(t[n + s]) - wp.float64(t[n])))

    @wp.kernel(module="unique", enable_backward=False)
    def finish(out: wp.array(dtype=wp.float64), scale: wp.float64, volume: wp.float64, area: wp.float64,
               nu_top: wp.array(dtype=wp.float64), nu_bottom: wp.array(dtype=wp.float64),
               mean: wp.array(dtype=wp.float64)):
        """scale = H / (h_z ΔT); area and volume: Σ of the weights over a wall and over all nodes."""
        nu_top[0] = -scale * out[0] / area
        nu_bottom[0] = -scale * out[1] / area
        mean[0] = out[2] / volume

    return NusseltKernels(sums, finish)


# the wall kinds of the fourth-order correction, per axis end (warpmic/thermal.py, ``diffusion_order=4``)
WALL_FIXED, WALL_MIRROR, WALL_FLUX, WALL_FIXED_PLAIN, WALL_FIXED_INTERIOR = 0, 1, 2, 3, 4


@functools.cache
def correction_kernel(dim: int, scalar: type):
    """The deferred correction of ``diffusion_order=4`` (warpmic/thermal.py): at each free node

        out_n = source_n + Σ_d c_d,     c_d = k_n (L4_d − L2_d) T / h_d²    [W/m³]

    per axis d, with L2_d = T₋₁ − 2T₀ + T₁ and L4_d = (−T₋₂ + 16T₋₁ − 30T₀ + 16T₁ − T₂)/12, so in the interior
    c_d = −k δ⁴T / (12 h²), δ⁴T = T₋₂ − 4T₋₁ + 6T₀ − 4T₁ + T₂ (= −k h² ∂⁴T/12 + O(h⁴)).
    ``lo``/``hi``: the kind of each axis end, WALL_FIXED (fixed temperature: the node next to the wall, index 1
    or n−2, takes the one-sided L4 = (10T_w − 15T₁ − 4T₂ + 14T₃ − 6T₄ + T₅)/12, exact for polynomials of
    degree 5), WALL_MIRROR (insulating: the ghosts T₋ₖ = T_k, exact for an even field; a zero-flux wall's
    field has ∂T = 0 but not ∂³T = 0, which leaves an O(h) error of the correction in the two rows beside
    that wall), WALL_FLUX (a fixed flux q ≠ 0: the field is not even, the mirror would add O(q/h), so c_d = 0
    in the rows whose stencil reaches past that wall), WALL_FIXED_PLAIN (fixed temperature, no correction in the
    row beside the wall: its O(h²) truncation error there adds only O(h⁴) to the steady T, the discrete Green's
    function of a wall-adjacent source being O(h²); the row two from the wall takes the central stencil, which
    reads the wall node), WALL_FIXED_INTERIOR (fixed temperature, no correction in the three rows beside the wall,
    indices 1-3 or n−4…n−2: the correction only where its central stencil reads no node closer than two rows to
    the wall, O(h⁴) in T as for WALL_FIXED_PLAIN). Where k differs anywhere in an axis stencil, c_d = 0
    there (the scheme stays second order in that axis at that node). At least 6 nodes on every axis (checked
    by the host; indices clamped anyway). Fixed nodes: out = source.
    """
    _, veci, _, _, _ = types(dim, scalar)
    Geometry = geometry_type(dim, scalar)
    unravel, _, _, _ = operator_funcs(dim, scalar)
    zero = scalar(0.0)
    two = scalar(2.0)
    twelfth = scalar(1.0 / 12.0)
    one_sided = wp.types.vector(length=6, dtype=scalar)
    central = wp.types.vector(length=5, dtype=scalar)

    @wp.func
    def mirror(j: int, count: int) -> int:
        if j < 0:
            return wp.min(-j, count - 1)
        if j > count - 1:
            return wp.max(2 * (count - 1) - j, 0)
        return j

    @wp.kernel(module="unique", enable_backward=False)
    def correct(t: wp.array(dtype=scalar), k: wp.array(dtype=scalar), fixed: wp.array(dtype=wp.int32),
                lo: veci, hi: veci, g: Geometry, source: wp.array(dtype=scalar), out: wp.array(dtype=scalar)):
        n = wp.tid()
        total = source[n]
        if fixed[n] == 0:
            idx = unravel(n, g)
            kn = k[n]
            wall = one_sided(scalar(10.0), scalar(-15.0), scalar(-4.0), scalar(14.0), scalar(-6.0), scalar(1.0))
            inner = central(scalar(-1.0), scalar(4.0), scalar(-6.0), scalar(4.0), scalar(-1.0))
            for d in range(wp.static(dim)):
                i = idx[d]
                count = g.n[d]
                s = g.stride[d]
                first = n - i * s  # the axis' first node
                c = zero
                usable = True
                if (i < 2 and lo[d] == WALL_FLUX) or (i > count - 3 and hi[d] == WALL_FLUX):
                    usable = False
                if (i == 1 and lo[d] == WALL_FIXED_PLAIN) or (i == count - 2 and hi[d] == WALL_FIXED_PLAIN):
                    usable = False
                if (i < 4 and lo[d] == WALL_FIXED_INTERIOR) or (i > count - 5 and hi[d] == WALL_FIXED_INTERIOR):
                    usable = False
                if usable and i == 1 and lo[d] == WALL_FIXED:  # the wall node, then five inward
                    for q in range(6):
                        m = first + wp.min(q, count - 1) * s
                        if k[m] != kn:
                            usable = False
                        c += wall[q] * twelfth * t[m]
                    c -= t[n - s] - two * t[n] + t[n + s]
                elif usable and i == count - 2 and hi[d] == WALL_FIXED:
                    for q in range(6):
                        m = first + wp.max(count - 1 - q, 0) * s
                        if k[m] != kn:
                            usable = False
                        c += wall[q] * twelfth * t[m]
                    c -= t[n - s] - two * t[n] + t[n + s]
                elif usable:
                    for q in range(5):
                        m = first + mirror(i + q - 2, count) * s
                        if k[m] != kn:
                            usable = False
                        c += inner[q] * twelfth * t[m]
                if usable:
                    total += kn * c * g.inv_h2[d]
        out[n] = total

    return correct


@functools.cache
def nodal_boussinesq_kernel(dim: int, scalar: type):
    """Boussinesq ρ = ρ0 (1 − α (T̄ − T0)) at the velocity nodes of ``axis`` from the nodal T (``buoyancy="nodes"``,
    warpmic/thermal.py): a v_axis node lies on the basic nodes along ``axis`` and at cell centres along the other
    axes, so T̄ is the mean of its 2^(dim−1) neighbouring basic nodes, ½ (T_a + T_b) in 2D, ¼ Σ of four in 3D
    (node indices clamped to the array). Launched over the velocity component's shape."""
    one = scalar(1.0)
    half = scalar(0.5)
    quarter = scalar(0.25)

    if dim == 2:
        @wp.kernel(module="unique", enable_backward=False)
        def face2(t: wp.array2d(dtype=scalar), axis: int, rho0: scalar, alpha: scalar, t0: scalar,
                  out: wp.array2d(dtype=scalar)):
            i, j = wp.tid()
            nx = t.shape[0] - 1
            ny = t.shape[1] - 1
            a = t[wp.min(i, nx), wp.min(j, ny)]
            b = a
            if axis == 0:  # v_x: nodes along x, centres along y
                b = t[wp.min(i, nx), wp.min(j + 1, ny)]
            else:
                b = t[wp.min(i + 1, nx), wp.min(j, ny)]
            out[i, j] = rho0 * (one - alpha * (half * (a + b) - t0))

        return face2

    @wp.kernel(module="unique", enable_backward=False)
    def face3(t: wp.array3d(dtype=scalar), axis: int, rho0: scalar, alpha: scalar, t0: scalar,
              out: wp.array3d(dtype=scalar)):
        i, j, k = wp.tid()
        nx = t.shape[0] - 1
        ny = t.shape[1] - 1
        nz = t.shape[2] - 1
        # the four corners: the face's own node and one step along each centred axis, and both
        total = scalar(0.0)
        for c in range(4):
            s1 = c % 2
            s2 = c // 2
            ii = i
            jj = j
            kk = k
            if axis == 0:
                jj = j + s1
                kk = k + s2
            elif axis == 1:
                ii = i + s1
                kk = k + s2
            else:
                ii = i + s1
                jj = j + s2
            total += t[wp.min(ii, nx), wp.min(jj, ny), wp.min(kk, nz)]
        out[i, j, k] = rho0 * (one - alpha * (quarter * total - t0))

    return face3


for _scalar in SCALARS:
    field_kernels(_scalar)
    marker_physics_kernels(_scalar)
    for _dim in DIMS:
        cg_kernels(_dim, _scalar)
        subgrid_kernel(_dim, _scalar)
        nusselt_kernels(_dim, _scalar)
        heating_kernels(_dim, _scalar)
        correction_kernel(_dim, _scalar)
        nodal_boussinesq_kernel(_dim, _scalar)
