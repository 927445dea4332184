"""Kernels of the rheology (warpmic/rheology): strain rate and spin on the staggered grid, the
visco-elasto-plastic effective viscosity on the markers, the old-stress force, the stress update.

Strain rate (deviatoric, ε̇'_ij = ½(∂v_i/∂x_j + ∂v_j/∂x_i) − δ_ij ∇·v / dim) where the Stokes
discretisation keeps stress: normal components at the cell centres, shear components at the shear
locations (basic nodes in 2D, edges ``xy``, ``xz``, ``yz`` in 3D), read through the Stokes stencils
(walls, ghosts and boundary values exactly as the momentum rows see them). The spin
W_pq = ½(∂v_p/∂x_q − ∂v_q/∂x_p) sits at the shear locations too.

Marker viscosity (per marker, material c):
    creep       1/η_c = Σ_k 1/η_k (harmonic sum of up to three laws, each clipped to its bounds),
                clipped to the material's [η_min, η_max]
    elasticity  η_ve = (1/η_c + 1/(G Δt_e))⁻¹
    plasticity  ε̇_eff = ε̇' + τ_old / (2 G Δt_e),  τ_trial = 2 η_ve ε̇_eff,II,
                τ_y = max(C cos φ + P sin φ, τ_min) (C, φ softened linearly with plastic strain),
                yield where τ_trial > τ_y: λ̇ = (τ_trial − τ_y) / (η_ve + η_vp) (Duretz et al. 2019),
                τ_II = τ_trial − η_ve λ̇ and η_vep = τ_II / (2 ε̇_eff,II); plastic strain rate λ̇ / 2.
Invariants: X_II = (½ X_ij X_ij)^½.
"""

import functools
from typing import NamedTuple

import warp as wp

from .lattice import DIMS, SCALARS, component_funcs, types
from .interpolation_kernels import index_funcs
from .stokes_kernels import bc_type, stencil_funcs, tangential_axes

# creep law kinds in the per-material table (warpmic/rheology/laws.py); NONE marks an unused slot
NONE, CONSTANT, FRANK_KAMENETSKII, ARRHENIUS, POWER_LAW = -1, 0, 1, 2, 3
MAX_LAWS = 3
GAS_CONSTANT = 8.314462618  # R [J/(mol K)]
LAW_PARAMETERS = wp.types.vector(8, wp.float64)
# per-material parameters: indices of MATERIAL_PARAMETERS
(ETA_MIN, ETA_MAX, INV_G, PLASTIC, STRAIN_0, STRAIN_1, COHESION_0, COHESION_1, PHI_0, PHI_1, ETA_VP,
 TAU_MIN) = range(12)
MATERIAL_PARAMETERS = wp.types.vector(16, wp.float64)
KINDS = wp.types.vector(MAX_LAWS, wp.int32)


@functools.cache
def creep_funcs():
    """log η of one creep law and of a material's harmonic sum (float64)."""

    @wp.func
    def law_log_viscosity(kind: int, p: LAW_PARAMETERS, temperature: wp.float64, pressure: wp.float64,
                          rate: wp.float64) -> wp.float64:
        """log η of one law, clipped to its own bounds (p[4], p[5]).

        CONSTANT p = (η, ...); FRANK_KAMENETSKII p = (η0, γ, T0, -, min, max); ARRHENIUS
        p = (A, E, V, n, min, max, T_offset); POWER_LAW p = (log c, n, E, V, min, max, T_offset) with
        η = c ε̇_II^((1−n)/n) exp((E + P V) / (n R (T + T_offset))), c = F A^(−1/n) (laws.py)."""
        value = wp.log(p[0])
        if kind == 1:
            value = wp.log(p[0]) - p[1] * (temperature - p[2])
        elif kind == 2:
            tk = temperature + p[6]
            if tk <= wp.float64(0.0):
                value = wp.float64(wp.inf)
            else:
                value = wp.log(p[0]) + (p[1] + pressure * p[2]) / (p[3] * wp.float64(GAS_CONSTANT) * tk)
        elif kind == 3:
            n = p[1]
            value = p[0]
            if n != wp.float64(1.0):
                value += (wp.float64(1.0) - n) / n * wp.log(rate)
            if p[2] != wp.float64(0.0) or p[3] != wp.float64(0.0):
                tk = temperature + p[6]
                if tk <= wp.float64(0.0):
                    value = wp.float64(wp.inf)
                else:
                    value += (p[2] + pressure * p[3]) / (n * wp.float64(GAS_CONSTANT) * tk)
        if wp.isnan(value):
            return value
        return wp.clamp(value, wp.log(p[4]), wp.log(p[5]))

    @wp.func
    def creep_log_viscosity(kinds: KINDS, p0: LAW_PARAMETERS, p1: LAW_PARAMETERS, p2: LAW_PARAMETERS,
                            temperature: wp.float64, pressure: wp.float64, rate: wp.float64) -> wp.float64:
        """log of the harmonic sum 1/η = Σ_k 1/η_k over the material's laws (NaN when one has no value)."""
        inverse = wp.float64(0.0)
        for k in range(MAX_LAWS):
            if kinds[k] >= 0:
                p = p0
                if k == 1:
                    p = p1
                elif k == 2:
                    p = p2
                value = law_log_viscosity(kinds[k], p, temperature, pressure, rate)
                if wp.isnan(value):
                    return value
                inverse += wp.exp(-value)
        return -wp.log(inverse)

    return law_log_viscosity, creep_log_viscosity


@functools.cache
def bound_func():
    """η from a material's log η: clipped to its [η_min, η_max] (a bound met exactly), overflow counted."""

    @wp.func
    def bounded(log_eta: wp.float64, eta_min: wp.float64, eta_max: wp.float64, big: wp.float64, c: int,
                temperature: wp.float64, bad: wp.array(dtype=wp.int32), bad_range: wp.array(dtype=wp.float64, ndim=2)):
        """exp(log η) clipped to [η_min, η_max]; NaN or beyond ±``big`` (log of the dtype's largest value) is
        counted for material ``c`` in ``bad`` with its temperature range in ``bad_range``."""
        value_log = log_eta
        overflow = int(0)
        if wp.isnan(value_log):
            overflow = 1
        else:
            value_log = wp.clamp(value_log, wp.log(eta_min), wp.log(eta_max))
            if value_log > big or value_log < -big:
                overflow = 1
        if overflow != 0:
            wp.atomic_add(bad, c, 1)
            wp.atomic_min(bad_range, c, 0, temperature)
            wp.atomic_max(bad_range, c, 1, temperature)
        value = wp.exp(wp.clamp(value_log, -big, big))
        if value_log >= wp.log(eta_max):  # a bound is met exactly, not by exp(log)
            value = eta_max
        elif value_log <= wp.log(eta_min):
            value = eta_min
        return value

    return bounded


@functools.cache
def tensor_funcs(dim: int):
    """Second invariants of symmetric tensors stored by component (xx, yy, zz, xy, xz, yz)."""

    @wp.func
    def invariant(xx: wp.float64, yy: wp.float64, zz: wp.float64, xy: wp.float64, xz: wp.float64,
                  yz: wp.float64) -> wp.float64:
        """X_II = (½ X_ij X_ij)^½ (2D: zz, xz, yz ignored)."""
        if wp.static(dim == 2):
            return wp.sqrt(wp.float64(0.5) * (xx * xx + yy * yy) + xy * xy)
        return wp.sqrt(wp.float64(0.5) * (xx * xx + yy * yy + zz * zz) + xy * xy + xz * xz + yz * yz)

    return invariant


@functools.cache
def soften_func():
    @wp.func
    def soften(strain: wp.float64, s0: wp.float64, s1: wp.float64, a: wp.float64, b: wp.float64) -> wp.float64:
        """a at plastic strain ≤ s0, b at ≥ s1, linear between (s1 > s0; s1 == s0: no softening)."""
        if s1 <= s0:
            return a
        f = wp.clamp((strain - s0) / (s1 - s0), wp.float64(0.0), wp.float64(1.0))
        return a + f * (b - a)

    return soften


class MarkerRheologyKernels(NamedTuple):
    """The effective viscosity on the markers, and the count of yielding markers as a fraction."""

    viscosity: wp.Kernel
    fraction: wp.Kernel


@functools.cache
def marker_rheology_kernels(dim: int, scalar: type) -> MarkerRheologyKernels:
    """Effective viscosity η_eff on each marker (module doc), from its strain rate and old stress."""
    _, creep = creep_funcs()
    bounded = bound_func()
    invariant = tensor_funcs(dim)
    soften = soften_func()
    array = wp.array(dtype=scalar)

    @wp.kernel(module="unique", enable_backward=False)
    def viscosity(material: wp.array(dtype=wp.int32), temperature: array, pressure: array,
                  exx: array, eyy: array, ezz: array, exy: array, exz: array, eyz: array,
                  txx: array, tyy: array, tzz: array, txy: array, txz: array, tyz: array,
                  plastic_strain: array, elastic: int, plastic: int, reference_rate: wp.float64,
                  elastic_dt: wp.float64, kinds: wp.array(dtype=KINDS), laws: wp.array(dtype=LAW_PARAMETERS, ndim=2),
                  params: wp.array(dtype=MATERIAL_PARAMETERS), limit: wp.float64,
                  eta: array, plastic_rate: array, yielded: wp.array(dtype=wp.int32),
                  bad: wp.array(dtype=wp.int32), bad_range: wp.array(dtype=wp.float64, ndim=2)):
        """η_eff[m]; ``reference_rate`` > 0 replaces ε̇_II in the creep laws (no flow yet); markers whose
        creep law has no finite value are counted per material with their temperature range."""
        m = wp.tid()
        c = wp.clamp(material[m], 0, kinds.shape[0] - 1)
        q = params[c]
        sxx = wp.float64(exx[m])
        syy = wp.float64(eyy[m])
        sxy = wp.float64(exy[m])
        szz = wp.float64(0.0)
        sxz = wp.float64(0.0)
        syz = wp.float64(0.0)
        if wp.static(dim == 3):
            szz = wp.float64(ezz[m])
            sxz = wp.float64(exz[m])
            syz = wp.float64(eyz[m])
        rate = invariant(sxx, syy, szz, sxy, sxz, syz)
        if reference_rate > wp.float64(0.0):
            rate = reference_rate
        tm = wp.float64(temperature[m])
        pm = wp.float64(pressure[m])
        log_eta = creep(kinds[c], laws[c, 0], laws[c, 1], laws[c, 2], tm, pm, rate)
        value = bounded(log_eta, q[ETA_MIN], q[ETA_MAX], wp.log(limit), c, tm, bad, bad_range)
        inv_g = q[INV_G]
        if elastic != 0 and inv_g > wp.float64(0.0):
            value = wp.float64(1.0) / (wp.float64(1.0) / value + inv_g / elastic_dt)
        lam = wp.float64(0.0)
        if plastic != 0 and q[PLASTIC] != wp.float64(0.0):
            # the effective strain rate carries the old stress: τ = 2 η_ve ε̇_eff
            if elastic != 0 and inv_g > wp.float64(0.0):
                k = inv_g / (wp.float64(2.0) * elastic_dt)
                sxx += k * wp.float64(txx[m])
                syy += k * wp.float64(tyy[m])
                sxy += k * wp.float64(txy[m])
                if wp.static(dim == 3):
                    szz += k * wp.float64(tzz[m])
                    sxz += k * wp.float64(txz[m])
                    syz += k * wp.float64(tyz[m])
            eff = invariant(sxx, syy, szz, sxy, sxz, syz)
            strain = wp.float64(plastic_strain[m])
            cohesion = soften(strain, q[STRAIN_0], q[STRAIN_1], q[COHESION_0], q[COHESION_1])
            phi = soften(strain, q[STRAIN_0], q[STRAIN_1], q[PHI_0], q[PHI_1])
            tau_y = wp.max(cohesion * wp.cos(phi) + pm * wp.sin(phi), q[TAU_MIN])
            trial = wp.float64(2.0) * value * eff
            if trial > tau_y and eff > wp.float64(0.0):
                lam = (trial - tau_y) / (value + q[ETA_VP])
                value = (trial - value * lam) / (wp.float64(2.0) * eff)
                wp.atomic_add(yielded, 0, 1)
        eta[m] = scalar(value)
        plastic_rate[m] = scalar(wp.float64(0.5) * lam)

    @wp.kernel(module="unique", enable_backward=False)
    def fraction(count: wp.array(dtype=wp.int32), total: int, out: wp.array(dtype=wp.float64)):
        out[0] = wp.float64(count[0]) / wp.float64(wp.max(total, 1))

    return MarkerRheologyKernels(viscosity, fraction)


@functools.cache
def index_func(dim: int, scalar: type):
    """The grid index of a 3D launch (2D grids launch with a last extent of 1)."""
    _, veci, _, _, _ = types(dim, scalar)

    @wp.func
    def index(t: wp.vec3i) -> veci:
        if wp.static(dim == 2):
            return veci(t[0], t[1])
        else:
            return veci(t[0], t[1], t[2])

    return index


@functools.cache
def normal_strain_rate_kernel(dim: int, scalar: type):
    """ε̇'_dd at every centre (a 3D launch; 2D with a last extent of 1)."""
    _, veci, _, _, _ = types(dim, scalar)
    array = wp.array(dtype=scalar, ndim=dim)
    BC = bc_type(dim, scalar)
    shift, own, _, _, _, _, _ = stencil_funcs(dim, scalar)
    one = scalar(1.0)
    half = scalar(0.5)
    index = index_func(dim, scalar)

    @wp.kernel(module="unique", enable_backward=False)
    def normal(vx: array, vy: array, vz: array, bcx: BC, bcy: BC, bcz: BC, cells: veci, inv_h: types(dim, scalar)[0],
               out_xx: array, out_yy: array, out_zz: array):
        i, j, k = wp.tid()
        c = index(wp.vec3i(i, j, k))
        rx = (own(vx, bcx, one, shift(c, 0, 1), 0, 1, wp.static(2 if dim == 3 else -1), cells)
              - own(vx, bcx, one, c, 0, 1, wp.static(2 if dim == 3 else -1), cells)) * inv_h[0]
        ry = (own(vy, bcy, one, shift(c, 1, 1), 1, 0, wp.static(2 if dim == 3 else -1), cells)
              - own(vy, bcy, one, c, 1, 0, wp.static(2 if dim == 3 else -1), cells)) * inv_h[1]
        if wp.static(dim == 2):
            mean = half * (rx + ry)
            out_xx[c[0], c[1]] = rx - mean
            out_yy[c[0], c[1]] = ry - mean
        else:
            rz = (own(vz, bcz, one, shift(c, 2, 1), 2, 0, 1, cells) - own(vz, bcz, one, c, 2, 0, 1, cells)) * inv_h[2]
            mean = (rx + ry + rz) / scalar(3.0)
            out_xx[c[0], c[1], c[2]] = rx - mean
            out_yy[c[0], c[1], c[2]] = ry - mean
            out_zz[c[0], c[1], c[2]] = rz - mean

    return normal


@functools.cache
def shear_strain_rate_kernel(dim: int, scalar: type, d: int, j: int):
    """ε̇_pq and W_pq at the shear location of axes (p, q) = (d, j).

    The shear rate at a node uses the stencil of component p (derivative along q) where that node is
    interior along p, else that of component q; a node on walls of both axes (a 2D corner, a 3D edge
    on two walls) takes the value of its neighbour inside along p."""
    p, q = d, j
    _, veci, _, _, _ = types(dim, scalar)
    array = wp.array(dtype=scalar, ndim=dim)
    BC = bc_type(dim, scalar)
    get, put, getf = component_funcs(dim, scalar)
    shift, own, other, _, _, _, _ = stencil_funcs(dim, scalar)
    one = scalar(1.0)
    half = scalar(0.5)
    ap, bp = tangential_axes(dim, p)
    aq, bq = tangential_axes(dim, q)
    index = index_func(dim, scalar)

    @wp.kernel(module="unique", enable_backward=False)
    def shear(xp: array, bcp: BC, xq: array, bcq: BC, cells: veci, inv_h: types(dim, scalar)[0],
              rate: array, spin: array):
        i, j, k = wp.tid()
        e = index(wp.vec3i(i, j, k))
        out = e
        np_ = get(cells, wp.static(p))
        nq = get(cells, wp.static(q))
        ep = get(e, wp.static(p))
        eq = get(e, wp.static(q))
        dpq = scalar(0.0)  # ∂v_p/∂x_q
        dqp = scalar(0.0)  # ∂v_q/∂x_p
        if (ep > 0 and ep < np_) or not (eq > 0 and eq < nq):
            e = put(e, wp.static(p), wp.clamp(ep, 1, np_ - 1))
            dpq = (own(xp, bcp, one, e, wp.static(p), wp.static(ap), wp.static(bp), cells)
                   - own(xp, bcp, one, shift(e, wp.static(q), -1), wp.static(p), wp.static(ap), wp.static(bp), cells)) * getf(inv_h, wp.static(q))
            dqp = (other(xq, bcq.dirichlet, one, e, wp.static(q), cells)
                   - other(xq, bcq.dirichlet, one, shift(e, wp.static(p), -1), wp.static(q), cells)) * getf(inv_h, wp.static(p))
        else:
            dqp = (own(xq, bcq, one, e, wp.static(q), wp.static(aq), wp.static(bq), cells)
                   - own(xq, bcq, one, shift(e, wp.static(p), -1), wp.static(q), wp.static(aq), wp.static(bq), cells)) * getf(inv_h, wp.static(p))
            dpq = (other(xp, bcp.dirichlet, one, e, wp.static(p), cells)
                   - other(xp, bcp.dirichlet, one, shift(e, wp.static(q), -1), wp.static(p), cells)) * getf(inv_h, wp.static(q))
        if wp.static(dim == 2):
            rate[out[0], out[1]] = half * (dpq + dqp)
            spin[out[0], out[1]] = half * (dpq - dqp)
        else:
            rate[out[0], out[1], out[2]] = half * (dpq + dqp)
            spin[out[0], out[1], out[2]] = half * (dpq - dqp)

    return shear


@functools.cache
def elastic_force_kernel(dim: int, scalar: type, d: int):
    """f_d = Σ_j ∂(χ τ_old)_dj / ∂x_j at the interior v_d nodes (0 on the walls normal to d), χ = η/(G Δt_e):
    the same conservative differences as the momentum rows; the shear term vanishes on a free-slip wall
    (its total shear stress is zero there, as in the momentum rows). ``sign``: the ghost signs of v_d
    on the walls of its tangential axes (a low, a high, b low, b high): +1 free slip, −1 fixed."""
    _, veci, _, _, _ = types(dim, scalar)
    array = wp.array(dtype=scalar, ndim=dim)
    read, _ = index_funcs(dim, scalar)
    get, put, getf = component_funcs(dim, scalar)
    a, b = tangential_axes(dim, d)
    index = index_func(dim, scalar)

    @wp.func
    def chi_tau(tau: array, eta: array, inv_g: array, m: veci, inv_dt: scalar) -> scalar:
        return read(eta, m) * read(inv_g, m) * inv_dt * read(tau, m)

    @wp.func
    def shear_term(tau: array, eta: array, inv_g: array, n: veci, axis: int, lo: scalar, hi: scalar,
                   cells: veci, inv_dt: scalar, inv_h: scalar) -> scalar:
        top = put(n, axis, get(n, axis) + 1)
        s_top = chi_tau(tau, eta, inv_g, top, inv_dt)
        s_bottom = chi_tau(tau, eta, inv_g, n, inv_dt)
        if get(n, axis) == 0 and lo > scalar(0.0):
            s_bottom = scalar(0.0)
        if get(top, axis) == get(cells, axis) and hi > scalar(0.0):
            s_top = scalar(0.0)
        return (s_top - s_bottom) * inv_h

    @wp.kernel(module="unique", enable_backward=False)
    def force(t_dd: array, eta_c: array, g_c: array, t_a: array, eta_a: array, g_a: array,
              t_b: array, eta_b: array, g_b: array, sign: wp.types.vector(4, scalar), cells: veci, inv_h: types(dim, scalar)[0],
              elastic_dt: scalar, out: array):
        i, j, k = wp.tid()
        n = index(wp.vec3i(i, j, k))
        nd = get(n, wp.static(d))
        f = scalar(0.0)
        inv_dt = scalar(1.0) / elastic_dt
        if nd > 0 and nd < get(cells, wp.static(d)):
            f = (chi_tau(t_dd, eta_c, g_c, n, inv_dt) - chi_tau(t_dd, eta_c, g_c, put(n, wp.static(d), nd - 1), inv_dt)) * getf(inv_h, wp.static(d))
            f += shear_term(t_a, eta_a, g_a, n, wp.static(a), sign[0], sign[1], cells, inv_dt, getf(inv_h, wp.static(a)))
            if wp.static(dim == 3):
                f += shear_term(t_b, eta_b, g_b, n, wp.static(b), sign[2], sign[3], cells, inv_dt, getf(inv_h, wp.static(b)))
        if wp.static(dim == 2):
            out[i, j] = f
        else:
            out[i, j, k] = f

    return force


@functools.cache
def nodal_stress_kernel(scalar: type):
    """τ = τ_old + f (2 η ε̇ + χ τ_old − τ_old) at one location (flat arrays), f = min(1, dt/Δt_e), χ = η/(G Δt_e)."""
    array = wp.array(dtype=scalar)

    @wp.kernel(module="unique", enable_backward=False)
    def nodal(rate: array, eta: array, inv_g: array, old: array, elastic: int, elastic_dt: scalar,
              dt: wp.array(dtype=scalar), out: array):
        i = wp.tid()
        viscous = scalar(2.0) * eta[i] * rate[i]
        if elastic == 0:
            out[i] = viscous
            return
        f = wp.min(scalar(1.0), dt[0] / elastic_dt)
        target = viscous + eta[i] * inv_g[i] / elastic_dt * old[i]
        out[i] = old[i] + f * (target - old[i])

    return nodal


@functools.cache
def pressure_relax_kernel(scalar: type):
    """The compressible continuity's old pressure after a step (flat arrays at the cell centres):
    P_old ← P_old + f (P − P_old), f = min(1, dt/Δt_e), the fraction rule of the elastic stress
    (:func:`nodal_stress_kernel`): a step of Δt_e takes the solved P."""
    array = wp.array(dtype=scalar)

    @wp.kernel(module="unique", enable_backward=False)
    def relax(pressure: array, elastic_dt: scalar, dt: wp.array(dtype=scalar), p_old: array):
        i = wp.tid()
        f = wp.min(scalar(1.0), dt[0] / elastic_dt)
        p_old[i] = p_old[i] + f * (pressure[i] - p_old[i])

    return relax


@functools.cache
def rotation_func():
    """R s Rᵀ with R the rotation by the vector θ (angle |θ|, Rodrigues' formula); s unchanged for θ = 0."""
    matrix = wp.types.matrix((3, 3), wp.float64)

    @wp.func
    def rotate(s: matrix, theta: wp.vec3d) -> matrix:
        zero = wp.float64(0.0)
        angle = wp.length(theta)
        if angle > zero:
            u = theta / angle
            kx = matrix(zero, -u[2], u[1], u[2], zero, -u[0], -u[1], u[0], zero)
            r = wp.identity(3, dtype=wp.float64) + wp.sin(angle) * kx + (wp.float64(1.0) - wp.cos(angle)) * (kx * kx)
            return r * s * wp.transpose(r)
        return s

    return rotate


@functools.cache
def store_func(dim: int, scalar: type):
    """The end of a marker stress update: τ ← R τ Rᵀ with the rotation vector θ = ω dt (ω_x = −W_yz,
    ω_y = W_xz, ω_z = −W_xy; 2D: ω_z only) stored in τ's components, and ε_p ← ε_p + dt ε̇_p if ``plastic``."""
    array = wp.array(dtype=scalar)
    matrix = wp.types.matrix((3, 3), wp.float64)
    rotate = rotation_func()

    @wp.func
    def store(sxx: wp.float64, syy: wp.float64, szz: wp.float64, sxy: wp.float64, sxz: wp.float64, syz: wp.float64,
              w_xy: array, w_xz: array, w_yz: array, h: wp.float64, m: int,
              txx: array, tyy: array, tzz: array, txy: array, txz: array, tyz: array,
              plastic_rate: array, plastic_strain: array, plastic: int):
        zero = wp.float64(0.0)
        theta = wp.vec3d(zero, zero, -wp.float64(w_xy[m]) * h)
        if wp.static(dim == 3):
            theta = wp.vec3d(-wp.float64(w_yz[m]) * h, wp.float64(w_xz[m]) * h, -wp.float64(w_xy[m]) * h)
        s = rotate(matrix(sxx, sxy, sxz, sxy, syy, syz, sxz, syz, szz), theta)
        txx[m] = scalar(s[0, 0])
        tyy[m] = scalar(s[1, 1])
        txy[m] = scalar(s[0, 1])
        if wp.static(dim == 3):
            tzz[m] = scalar(s[2, 2])
            txz[m] = scalar(s[0, 2])
            tyz[m] = scalar(s[1, 2])
        if plastic != 0:
            plastic_strain[m] = plastic_strain[m] + scalar(h * wp.float64(plastic_rate[m]))

    return store


@functools.cache
def stress_update_kernel(dim: int, scalar: type):
    """The marker stress after a converged step (Gerya 2019, ch. 12-13):

        τ_e = 2 η_eff (ε̇' + τ_old / (2 G Δt_e)),   τ ← τ_old + f (τ_e − τ_old),  f = min(1, dt/Δt_e)
        subgrid diffusion  τ ← τ + (τ_nodal − τ)(1 − exp(−d dt G / η_eff))
        rotation           τ ← R τ Rᵀ,  R the rotation by the spin over dt (analytical; 2D angle ω dt)
        plastic strain     ε_p ← ε_p + dt ε̇_p

    Components xx, yy, zz, xy, xz, yz (2D: zz, xz, yz dummies, not read); ``w_*``: the spin
    W_pq = ½(∂v_p/∂x_q − ∂v_q/∂x_p) at the markers."""
    array = wp.array(dtype=scalar)
    store = store_func(dim, scalar)

    @wp.func
    def advance(old: scalar, rate: scalar, nodal: scalar, e: wp.float64, k: wp.float64, f: wp.float64,
                relax: wp.float64) -> wp.float64:
        o = wp.float64(old)
        value = o + f * (wp.float64(2.0) * e * (wp.float64(rate) + k * o) - o)
        return value + (wp.float64(nodal) - value) * relax

    @wp.kernel(module="unique", enable_backward=False)
    def update(material: wp.array(dtype=wp.int32), params: wp.array(dtype=MATERIAL_PARAMETERS),
               rxx: array, ryy: array, rzz: array, rxy: array, rxz: array, ryz: array,
               nxx: array, nyy: array, nzz: array, nxy: array, nxz: array, nyz: array,
               w_xy: array, w_xz: array, w_yz: array,
               txx: array, tyy: array, tzz: array, txy: array, txz: array, tyz: array,
               eta: array, plastic_rate: array, plastic_strain: array, plastic: int,
               diffusion: wp.float64, elastic_dt: wp.float64, dt: wp.array(dtype=scalar)):
        m = wp.tid()
        c = wp.clamp(material[m], 0, params.shape[0] - 1)
        inv_g = params[c][INV_G]
        h = wp.float64(dt[0])
        e = wp.float64(eta[m])
        f = wp.min(wp.float64(1.0), h / elastic_dt)
        relax = wp.float64(0.0)
        if diffusion > wp.float64(0.0) and inv_g > wp.float64(0.0):
            relax = wp.float64(1.0) - wp.exp(-diffusion * h / (e * inv_g))
        k = inv_g / (wp.float64(2.0) * elastic_dt)
        zero = wp.float64(0.0)
        sxx = advance(txx[m], rxx[m], nxx[m], e, k, f, relax)
        syy = advance(tyy[m], ryy[m], nyy[m], e, k, f, relax)
        sxy = advance(txy[m], rxy[m], nxy[m], e, k, f, relax)
        szz = zero
        sxz = zero
        syz = zero
        if wp.static(dim == 3):
            szz = advance(tzz[m], rzz[m], nzz[m], e, k, f, relax)
            sxz = advance(txz[m], rxz[m], nxz[m], e, k, f, relax)
            syz = advance(tyz[m], ryz[m], nyz[m], e, k, f, relax)
        store(sxx, syy, szz, sxy, sxz, syz, w_xy, w_xz, w_yz, h, m, txx, tyy, tzz, txy, txz, tyz, plastic_rate,
              plastic_strain, plastic)

    return update


@functools.cache
def yield_parameter_kernel(scalar: type):
    """Per marker the Drucker-Prager parameters of its material, softened by its plastic strain (for the
    grid yield, :mod:`warpmic.rheology.cycle`): C cos φ [Pa], sin φ, η_vp [Pa s], τ_min [Pa] and 1 for a
    plastic material (0 otherwise, its other outputs 0)."""
    soften = soften_func()
    array = wp.array(dtype=scalar)

    @wp.kernel(module="unique", enable_backward=False)
    def parameters(material: wp.array(dtype=wp.int32), params: wp.array(dtype=MATERIAL_PARAMETERS),
                   plastic_strain: array, c_cos: array, sin_phi: array, eta_vp: array, tau_min: array,
                   plastic: array):
        m = wp.tid()
        c = wp.clamp(material[m], 0, params.shape[0] - 1)
        q = params[c]
        zero = scalar(0.0)
        c_cos[m] = zero
        sin_phi[m] = zero
        eta_vp[m] = zero
        tau_min[m] = zero
        plastic[m] = zero
        if q[PLASTIC] != wp.float64(0.0):
            strain = wp.float64(plastic_strain[m])
            cohesion = soften(strain, q[STRAIN_0], q[STRAIN_1], q[COHESION_0], q[COHESION_1])
            phi = soften(strain, q[STRAIN_0], q[STRAIN_1], q[PHI_0], q[PHI_1])
            c_cos[m] = scalar(cohesion * wp.cos(phi))
            sin_phi[m] = scalar(wp.sin(phi))
            eta_vp[m] = scalar(q[ETA_VP])
            tau_min[m] = scalar(q[TAU_MIN])
            plastic[m] = scalar(1.0)

    return parameters


@functools.cache
def grid_yield_kernel(scalar: type, at_nodes: bool):
    """Drucker-Prager yield at the 2D Stokes locations (cell centres, or the basic nodes where τ_xy
    lives, ``at_nodes``), the centre-vertex evaluation of JustRelax.jl: at each location

        ε̇_eff = ε̇' + τ_old / (2 G Δt_e)   (every component; those stored elsewhere averaged from the
                                           four neighbours: τ_xy to a centre from its nodes, the normal
                                           ones to a node from its cells, clamped at the walls)
        τ_trial = 2 η_ve ε̇_eff_II,  τ_y = max(C cos φ + P sin φ, τ_min)   (P averaged likewise to a node)
        yielding (τ_trial > τ_y, the location's plastic weight ≥ 1 − 1e-9, i.e. only plastic markers):
        λ = (τ_trial − τ_y) / (η_ve + η_vp),  η ← (τ_trial − η_ve λ) / (2 ε̇_eff_II),  rate ← λ/2

    so that 2 η ε̇_eff_II = τ_y + η_vp λ (= τ_y without regularisation). ``eta`` holds η_ve on entry
    (the marker η_ve scattered) and η_vep on exit; ``rate`` gets the plastic strain rate ε̇_p (0 where
    not yielding); ``yielded`` counts the yielding locations. Launched over the location's shape."""
    array = wp.array(dtype=scalar, ndim=2)
    two = wp.float64(2.0)

    @wp.kernel(module="unique", enable_backward=False)
    def grid_yield(exx: array, eyy: array, exy: array, txx: array, tyy: array, txy: array, pressure: array,
                   inv_g: array, c_cos: array, sin_phi: array, eta_vp: array, tau_min: array, plastic: array,
                   elastic_dt: wp.float64, eta: array, rate: array, yielded: wp.array(dtype=wp.int32)):
        i, j = wp.tid()
        nx = exx.shape[0]
        ny = exx.shape[1]
        k = wp.float64(inv_g[i, j]) / (two * elastic_dt)
        sxx = wp.float64(0.0)
        syy = wp.float64(0.0)
        sxy = wp.float64(0.0)
        p = wp.float64(0.0)
        if wp.static(at_nodes):
            for a in range(2):
                for b in range(2):
                    ci = wp.clamp(i - 1 + a, 0, nx - 1)
                    cj = wp.clamp(j - 1 + b, 0, ny - 1)
                    sxx += wp.float64(0.25) * (wp.float64(exx[ci, cj]) + k * wp.float64(txx[ci, cj]))
                    syy += wp.float64(0.25) * (wp.float64(eyy[ci, cj]) + k * wp.float64(tyy[ci, cj]))
                    p += wp.float64(0.25) * wp.float64(pressure[ci, cj])
            sxy = wp.float64(exy[i, j]) + k * wp.float64(txy[i, j])
        else:
            sxx = wp.float64(exx[i, j]) + k * wp.float64(txx[i, j])
            syy = wp.float64(eyy[i, j]) + k * wp.float64(tyy[i, j])
            p = wp.float64(pressure[i, j])
            for a in range(2):
                for b in range(2):
                    sxy += wp.float64(0.25) * (wp.float64(exy[i + a, j + b]) + k * wp.float64(txy[i + a, j + b]))
        eff = wp.sqrt(wp.float64(0.5) * (sxx * sxx + syy * syy) + sxy * sxy)
        value = wp.float64(eta[i, j])
        tau_y = wp.max(wp.float64(c_cos[i, j]) + p * wp.float64(sin_phi[i, j]), wp.float64(tau_min[i, j]))
        trial = two * value * eff
        lam = wp.float64(0.0)
        if wp.float64(plastic[i, j]) >= wp.float64(1.0 - 1.0e-9) and trial > tau_y and eff > wp.float64(0.0):
            lam = (trial - tau_y) / (value + wp.float64(eta_vp[i, j]))
            eta[i, j] = scalar((trial - value * lam) / (two * eff))
            wp.atomic_add(yielded, 0, 1)
        rate[i, j] = scalar(wp.float64(0.5) * lam)

    return grid_yield


@functools.cache
def stress_increment_kernel(dim: int, scalar: type):
    """The marker stress of the grid yield (:func:`grid_yield_kernel`), after a converged step:

        τ ← τ + (τ_nodal − τ_nodal,old)        the grid's stress increment at the marker
        subgrid diffusion  τ ← τ + (τ_nodal − τ)(1 − exp(−d dt G / η_ve))
        rotation           τ ← R τ Rᵀ (as :func:`stress_update_kernel`)
        plastic strain     ε_p ← ε_p + dt ε̇_p   (ε̇_p the grid's, at the marker)

    Components as :func:`stress_update_kernel` (``o*`` the old nodal stress at the marker)."""
    array = wp.array(dtype=scalar)
    store = store_func(dim, scalar)

    @wp.func
    def advance(tau: scalar, nodal: scalar, old: scalar, relax: wp.float64) -> wp.float64:
        value = wp.float64(tau) + wp.float64(nodal) - wp.float64(old)
        return value + (wp.float64(nodal) - value) * relax

    @wp.kernel(module="unique", enable_backward=False)
    def update(material: wp.array(dtype=wp.int32), params: wp.array(dtype=MATERIAL_PARAMETERS),
               nxx: array, nyy: array, nzz: array, nxy: array, nxz: array, nyz: array,
               oxx: array, oyy: array, ozz: array, oxy: array, oxz: array, oyz: array,
               w_xy: array, w_xz: array, w_yz: array,
               txx: array, tyy: array, tzz: array, txy: array, txz: array, tyz: array,
               eta: array, plastic_rate: array, plastic_strain: array, plastic: int,
               diffusion: wp.float64, dt: wp.array(dtype=scalar)):
        m = wp.tid()
        c = wp.clamp(material[m], 0, params.shape[0] - 1)
        inv_g = params[c][INV_G]
        h = wp.float64(dt[0])
        relax = wp.float64(0.0)
        if diffusion > wp.float64(0.0) and inv_g > wp.float64(0.0):
            relax = wp.float64(1.0) - wp.exp(-diffusion * h / (wp.float64(eta[m]) * inv_g))
        zero = wp.float64(0.0)
        sxx = advance(txx[m], nxx[m], oxx[m], relax)
        syy = advance(tyy[m], nyy[m], oyy[m], relax)
        sxy = advance(txy[m], nxy[m], oxy[m], relax)
        szz = zero
        sxz = zero
        syz = zero
        if wp.static(dim == 3):
            szz = advance(tzz[m], nzz[m], ozz[m], relax)
            sxz = advance(txz[m], nxz[m], oxz[m], relax)
            syz = advance(tyz[m], nyz[m], oyz[m], relax)
        store(sxx, syy, szz, sxy, sxz, syz, w_xy, w_xz, w_yz, h, m, txx, tyy, tzz, txy, txz, tyz, plastic_rate,
              plastic_strain, plastic)

    return update


for _scalar in SCALARS:
    marker_rheology_kernels(2, _scalar)
    marker_rheology_kernels(3, _scalar)


@functools.cache
def grid_law_kernel(dim: int, scalar: type) -> wp.Kernel:
    """η at the nodes of one viscosity location from the grid temperature (``Model(viscosity_laws_at="nodes")``).

    At location node ``i`` (a 3D launch; 2D with a last extent of 1) T is the mean of the 2^k basic nodes
    around it, k the number of axes along which the location is centred (``centred[d]`` = 1: the cell
    centre in 2D averages its 4 corners, the basic node takes its own value); a fixed-temperature node reads
    its boundary value (``fixed``, ``fixed_value``: flat over the basic nodes, strides ``stride``). Each
    material c with a fraction f_c > 0 there (``fractions[c, flat index]``; ``materials == 1``: f = 1, the
    array is not read) gets its law η_c(T) (creep_log_viscosity with P = 0 and ε̇_II = 1: the laws allowed
    here read neither), clipped to its bounds as on the markers, and the materials are combined by
    ``mode`` (0 arithmetic Σ f η / Σ f, 1 harmonic Σ f / Σ (f/η), 2 geometric exp(Σ f log η / Σ f)); a
    location with Σ f = 0 keeps its value. A value beyond ±log(``limit``) is counted per material in
    ``bad`` with the T range in ``bad_range``, as the marker kernel does."""
    _, creep = creep_funcs()
    bounded = bound_func()
    _, veci, _, _, _ = types(dim, scalar)
    array = wp.array(dtype=scalar, ndim=dim)

    @wp.kernel(module="unique", enable_backward=False)
    def law_at_nodes(temperature: array, fixed: wp.array(dtype=wp.int32), fixed_value: wp.array(dtype=scalar),
                     stride: veci, centred: veci, fractions: wp.array(dtype=scalar, ndim=2), materials: int,
                     mode: int, kinds: wp.array(dtype=KINDS), laws: wp.array(dtype=LAW_PARAMETERS, ndim=2),
                     params: wp.array(dtype=MATERIAL_PARAMETERS), limit: wp.float64, out: array,
                     bad: wp.array(dtype=wp.int32), bad_range: wp.array(dtype=wp.float64, ndim=2)):
        i, j, k = wp.tid()
        ck = int(0)
        if wp.static(dim == 3):
            ck = centred[2]
        total = wp.float64(0.0)
        count = int(0)
        for a in range(centred[0] + 1):  # the 2^k basic nodes around the location
            for b in range(centred[1] + 1):
                for e in range(ck + 1):
                    ni = wp.min(i + a, temperature.shape[0] - 1)
                    nj = wp.min(j + b, temperature.shape[1] - 1)
                    flat = ni * stride[0] + nj * stride[1]
                    t = wp.float64(0.0)
                    if wp.static(dim == 2):
                        t = wp.float64(temperature[ni, nj])
                    else:
                        nk = wp.min(k + e, temperature.shape[2] - 1)
                        flat += nk * stride[2]
                        t = wp.float64(temperature[ni, nj, nk])
                    if fixed[flat] != 0:
                        t = wp.float64(fixed_value[flat])
                    total += t
                    count += 1
        tm = total / wp.float64(count)
        location = i * out.shape[1] + j
        if wp.static(dim == 3):
            location = location * out.shape[2] + k
        big = wp.log(limit)
        weight = wp.float64(0.0)
        acc = wp.float64(0.0)
        for m in range(materials):
            f = wp.float64(1.0)
            if materials > 1:
                f = wp.float64(fractions[m, wp.min(location, fractions.shape[1] - 1)])
            if f > wp.float64(0.0):
                q = params[m]
                log_eta = creep(kinds[m], laws[m, 0], laws[m, 1], laws[m, 2], tm, wp.float64(0.0), wp.float64(1.0))
                value = bounded(log_eta, q[ETA_MIN], q[ETA_MAX], big, m, tm, bad, bad_range)
                weight += f
                if mode == 1:
                    acc += f / value
                elif mode == 2:
                    acc += f * wp.log(value)
                else:
                    acc += f * value
        if weight > wp.float64(0.0):
            eta = acc / weight
            if mode == 1:
                eta = weight / acc
            elif mode == 2:
                eta = wp.exp(acc / weight)
            if wp.static(dim == 2):
                out[i, j] = scalar(eta)
            else:
                out[i, j, k] = scalar(eta)

    return law_at_nodes


for _scalar in SCALARS:
    grid_law_kernel(2, _scalar)
    grid_law_kernel(3, _scalar)
