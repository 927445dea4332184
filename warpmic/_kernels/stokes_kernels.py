"""Conservative staggered finite differences of variable-viscosity Stokes flow (Gerya 2019, ch. 7).

Momentum for component d at its node n (interior along d), and continuity at cell centre c:

    F_d(n) = [σ'_dd(n) − σ'_dd(n − e_d)] / h_d + Σ_{j≠d} [σ'_dj(n + e_j) − σ'_dj(n)] / h_j
             − [P(n) − P(n − e_d)] / h_d + f_d(n)                                  (= 0)
    F_P(c) = (η_n(c) / h_min) Σ_d [v_d(c + e_d) − v_d(c)] / h_d                     (= 0)

    σ'_dd(c) = 2 η_n(c) [v_d(c + e_d) − v_d(c)] / h_d                   at centres
    σ'_dj(e) = η_s(e) ([v_d(e) − v_d(e − e_j)] / h_j + [v_j(e) − v_j(e − e_d)] / h_d)   at nodes / edges

with f_d = ρ g_d + body force at the v_d nodes. Index conventions: v_d node n sits between centres
n − e_d and n; between shear nodes n and n + e_j along tangential axis j; cell c is bounded by the
v_d nodes c and c + e_d.

Boundaries. The v_d nodes on the walls normal to d are Dirichlet: interior rows read their values
from the boundary arrays (``w * dirichlet``), never from the unknown, and their own row is
``F = s (w * dirichlet − v)`` with a positive scale s ~ η/h², so the velocity block stays symmetric.
Beyond a wall normal to a tangential axis j, v_d is a ghost node ``sign * v_inside + w * c``:
free slip (sign +1, c 0), no slip (sign −1, c 0), prescribed tangential velocity (sign −1, c = 2 v_wall).
``w = 1`` gives the full affine residual F(x); ``w = 0`` drops boundary values and forcing, giving
−K x for the linear operator K of the iterative solvers.

The continuity row is multiplied by η_n / h_min so both blocks carry [Pa/m] and their residuals can be
added in one norm at viscosity contrasts of 1e6.

Free surface (``ComponentBC.open_hi``, the upper wall of the vertical axis d): its v_d nodes are
unknowns with the row of the zero total normal stress on the half cell below the wall,

    F_d(n) = −[σ'_dd(c) − P(c)] / h_d + f_d(n),    c = n − e_d the top cell,

f_d(n) there half the cell's weight, ρ g_d / 2, plus t / h_d, t = ``ComponentBC.traction`` the normal
traction on the surface [Pa] (0, or the load ρ g_d h of a topography h). With FSSA the row adds
the traction of the surface moved by θΔt v_d, ρ_d g_d θΔt v_d / h_d. The shear stress on the wall is zero (the v_d wall values read
by the shear stencils stay 0, free slip for the tangential ghosts), the continuity rows of the top
cells read the unknown (``open_axis``), and the pressure is no longer defined up to a constant.

Free-surface stabilisation (FSSA; Kaus, Mühlhaus & May 2010, PEPI 181, 12; Duretz et al. 2011): the
body force is evaluated at the density advected over θΔt, ρ(t + θΔt) ≈ ρ − θΔt v·∇ρ, which adds to
each momentum row with g_d ≠ 0 the term linear in v

    F_d(n) −= θ Δt g_d Σ_k v̄_k(n) ∂ρ_d/∂x_k(n)

with ρ_d the density at the v_d nodes, ∂/∂x_d a central difference over the v_d nodes n ± e_d,
∂/∂x_k (k ≠ d) a central difference along k (one-sided next to the walls), v̄_d = v_d(n) and v̄_k the
mean of the four v_k nodes around n in the (d, k) plane (the ones the shear stencil reads). It is
off (``FSSA.enabled == 0``) by default and then changes no bit of F. θ and Δt are 1-element device
arrays, so a time loop changes them without a host sync. The FSSA band (``FSSA.banded``,
:func:`fssa_band_kernels`): the interior term vanishes wherever the density its stencil reads is
uniform, so it may be added by a second launch over the list of the nodes where it does not (the
surface band and internal interfaces), the momentum kernel then skipping it; the same operator to
rounding. The free-surface row's FSSA traction stays in the momentum kernel either way.

Augmented Lagrangian (``augmentation`` γ, the last argument of the momentum kernels; issue 16, session 10): the
interior momentum rows gain the grad-div term of a bulk viscosity γ η_n at the cell centres,

    F_d(n) += γ [η_n(n) (∇·v)(n) − η_n(n − e_d) (∇·v)(n − e_d)] / h_d,

(∇·v)(c) the continuity rows' divergence (so the velocity block becomes A + γ G diag(η_n) Gᵀ, symmetric positive
definite, with A's sparsity pattern). The multigrid preconditioner applies it to its velocity blocks only
(:mod:`warpmic.stokes.multigrid`), by the ``augmented`` kernel variants; every other launch is the plain kernel,
which ignores the argument.

Compressibility (elastic, ``Compressibility.enabled``; contract 6 of issue 12): the continuity row
becomes ∇·v + β (P − P_old) = 0, β = 1/(K Δt) [1/(Pa s)] at the cell centres,

    F_P(c) = (η_n(c) / h_min) [Σ_d [v_d(c + e_d) − v_d(c)] / h_d + β(c) (P(c) − w P_old(c))],

a pressure-diagonal term (−η_n β / h_min in K) and a forcing β P_old (dropped with w = 0). Off
(``enabled == 0``, the default) it changes no bit of F.
"""


import functools
from typing import NamedTuple

import warp as wp

from .interpolation_kernels import index_funcs
from .lattice import DIMS, SCALARS, component_funcs, types


@functools.cache
def bc_type(dim: int, scalar: type):
    """Boundary data of one velocity component v_d, for the kernels (see module doc)."""
    array = wp.array(dtype=scalar, ndim=dim)
    vec4 = wp.types.vector(4, scalar)

    @wp.struct
    class ComponentBC:
        dirichlet: array  # v_d on the walls normal to d; shape of v_d, interior entries unused [m/s]
        tangent_a: array  # ghost constants c on the walls normal to tangential axis a (size 2 along a)
        tangent_b: array  # same for tangential axis b (3D; a 1-element dummy in 2D)
        sign: vec4  # ghost = sign * v_inside + w * c, for (a low, a high, b low, b high)
        open_hi: int  # 1: the wall at n_d = cells_d is a free surface, its v_d nodes unknowns (module doc)
        traction: array  # σ_nn on that free surface [Pa], 1 along d (a 1-element dummy otherwise)

    return ComponentBC


@functools.cache
def fssa_type(dim: int, scalar: type):
    """FSSA data of one momentum component v_d, for the kernels (see module doc)."""
    array = wp.array(dtype=scalar, ndim=dim)
    flat = wp.array(dtype=scalar)
    veci = wp.types.vector(dim, wp.int32)

    @wp.struct
    class FSSA:
        density: array  # ρ_d at the v_d nodes [kg/m³] (a 1-element dummy when off)
        theta: flat  # θ, 1 element [-]
        dt: flat  # Δt, 1 element [s]
        gravity: scalar  # g_d [m/s²]
        enabled: int  # 0: no term (the operator of every other scene, bit for bit)
        band: wp.array(dtype=veci)  # the interior v_d nodes whose term is non-zero (fssa_band_kernels)
        band_count: wp.array(dtype=wp.int32)  # 1 element: the entries of ``band`` in use
        banded: int  # 1: the momentum kernel leaves the interior term to the band launch (module doc)

    return FSSA


@functools.cache
def compressibility_type(dim: int, scalar: type):
    """Compressibility data of the continuity rows, for the kernels (see module doc)."""
    array = wp.array(dtype=scalar, ndim=dim)

    @wp.struct
    class Compressibility:
        beta: array  # β = 1/(K Δt) at the cell centres [1/(Pa s)] (a 1-element dummy when off)
        p_old: array  # P_old at the cell centres [Pa] (a 1-element dummy when off)
        enabled: int  # 0: incompressible (the operator of every other scene, bit for bit)

    return Compressibility


def tangential_axes(dim: int, d: int) -> tuple[int, int]:
    """The axes other than d, (a, b); b is -1 in 2D."""
    others = [j for j in range(dim) if j != d]
    return (others[0], others[1] if dim == 3 else -1)


@functools.cache
def stencil_funcs(dim: int, scalar: type, homogeneous: bool = False):
    """Reads of velocities with Dirichlet walls and ghost nodes, and the stresses.

    ``homogeneous``: the variant for w = 0 (the linear operator −K x of the iterative solvers), where
    every boundary value is zero: the wall and ghost constants are not read (the same values, up to
    the sign of a zero)."""
    vec, veci, _, _, _ = types(dim, scalar)
    array = wp.array(dtype=scalar, ndim=dim)
    BC = bc_type(dim, scalar)
    read, _ = index_funcs(dim, scalar)
    two = scalar(2.0)

    get, put, getf = component_funcs(dim, scalar)

    @wp.func
    def shift(m: veci, axis: int, delta: int) -> veci:
        return put(m, axis, get(m, axis) + delta)

    @wp.func
    def inside(x: array, bc: BC, w: scalar, m: veci, d: int, cells: veci) -> scalar:
        """v_d at a node of its lattice: the boundary value on the walls normal to d."""
        md = get(m, d)
        if md == 0 or (md == get(cells, d) and bc.open_hi == 0):
            if wp.static(homogeneous):
                return scalar(0.0)
            return w * read(bc.dirichlet, m)
        return read(x, m)

    @wp.func
    def ghost(x: array, bc: BC, w: scalar, m: veci, d: int, axis: int, n_axis: int, sign_lo: scalar, sign_hi: scalar,
              tangent: array, cells: veci) -> scalar:
        """v_d at a ghost index m beyond the wall of tangential ``axis`` (m[axis] = −1 or n_axis)."""
        hi = int(get(m, axis) >= 0)
        value = wp.where(hi == 1, sign_hi, sign_lo) * inside(x, bc, w, put(m, axis, hi * (n_axis - 1)), d, cells)
        if wp.static(homogeneous):
            return value
        return value + w * read(tangent, put(m, axis, hi))

    @wp.func
    def own(x: array, bc: BC, w: scalar, m: veci, d: int, a: int, b: int, cells: veci) -> scalar:
        """v_d at index m: Dirichlet on the walls normal to d, ghosts beyond the tangential walls.

        At most one tangential index is ever outside (ghost = sign * inside + w * c). Where a ghost
        lies beyond a corner of a Dirichlet wall (only the pseudo-transient corner stresses, which no
        equation uses, ask for it) the same rule is applied to the wall value.
        """
        ma = get(m, a)
        na = get(cells, a)
        if ma < 0 or ma == na:
            return ghost(x, bc, w, m, d, a, na, bc.sign[0], bc.sign[1], bc.tangent_a, cells)
        if wp.static(dim == 3):
            mb = get(m, b)
            nb = get(cells, b)
            if mb < 0 or mb == nb:
                return ghost(x, bc, w, m, d, b, nb, bc.sign[2], bc.sign[3], bc.tangent_b, cells)
        return inside(x, bc, w, m, d, cells)

    @wp.func
    def other(x: array, dirichlet: array, w: scalar, m: veci, j: int, cells: veci) -> scalar:
        """v_j at index m of its own lattice (always inside it): Dirichlet on the walls normal to j."""
        mj = get(m, j)
        if mj == 0 or mj == get(cells, j):
            if wp.static(homogeneous):
                return scalar(0.0)
            return w * read(dirichlet, m)
        return read(x, m)

    @wp.func
    def normal_stress(x: array, bc: BC, eta_c: array, w: scalar, c: veci, d: int, a: int, b: int, cells: veci, inv_h: vec) -> scalar:
        """σ'_dd at centre c."""
        dv = own(x, bc, w, shift(c, d, 1), d, a, b, cells) - own(x, bc, w, c, d, a, b, cells)
        return two * read(eta_c, c) * dv * getf(inv_h, d)

    @wp.func
    def shear_rate(
        x: array, bc: BC, xj: array, dir_j: array, w: scalar,
        e: veci, d: int, j: int, a: int, b: int, cells: veci, inv_h: vec,
    ) -> scalar:
        """2 ε̇_dj = ∂v_d/∂x_j + ∂v_j/∂x_d at shear node e (a basic node in 2D, an edge in 3D)."""
        dvd = (own(x, bc, w, e, d, a, b, cells) - own(x, bc, w, shift(e, j, -1), d, a, b, cells)) * getf(inv_h, j)
        dvj = (other(xj, dir_j, w, e, j, cells) - other(xj, dir_j, w, shift(e, d, -1), j, cells)) * getf(inv_h, d)
        return dvd + dvj

    @wp.func
    def shear_stress(
        x: array, bc: BC, xj: array, dir_j: array, eta_s: array, w: scalar,
        e: veci, d: int, j: int, a: int, b: int, cells: veci, inv_h: vec,
    ) -> scalar:
        """σ'_dj at shear node e."""
        return read(eta_s, e) * shear_rate(x, bc, xj, dir_j, w, e, d, j, a, b, cells, inv_h)

    @wp.func
    def dirichlet_scale(eta_c: array, n: veci, d: int, cells: veci, inv_h: vec) -> scalar:
        """Scale s ~ η/h² of a Dirichlet row, from the centre next to the wall node n."""
        c = n
        if get(n, d) == get(cells, d):
            c = put(n, d, get(cells, d) - 1)
        h2 = scalar(0.0)
        for k in range(wp.static(dim)):
            h2 += inv_h[k] * inv_h[k]
        return two * read(eta_c, c) * h2

    return shift, own, other, normal_stress, shear_stress, dirichlet_scale, shear_rate


@functools.cache
def fssa_funcs(dim: int, scalar: type, homogeneous: bool = False):
    """The FSSA term θΔt g_d (v̄·∇ρ_d) at an interior v_d node and its diagonal part (module doc)."""
    vec, veci, _, _, _ = types(dim, scalar)
    array = wp.array(dtype=scalar, ndim=dim)
    FSSA = fssa_type(dim, scalar)
    read, _ = index_funcs(dim, scalar)
    get, put, _ = component_funcs(dim, scalar)
    shift, _, other = stencil_funcs(dim, scalar, homogeneous)[:3]
    zero, half, quarter = scalar(0.0), scalar(0.5), scalar(0.25)

    @wp.func
    def gradient(rho: array, n: veci, k: int, d: int, cells: veci, inv_h: vec) -> scalar:
        """∂ρ_d/∂x_k at the v_d node n (interior along d; clamped one-sided along k ≠ d at the walls)."""
        if k == d:
            return (read(rho, shift(n, d, 1)) - read(rho, shift(n, d, -1))) * half * inv_h[d]
        nk = get(n, k)
        lo = wp.max(nk - 1, 0)
        hi = wp.min(nk + 1, get(cells, k) - 1)
        if hi <= lo:
            return zero
        return (read(rho, put(n, k, hi)) - read(rho, put(n, k, lo))) * inv_h[k] / scalar(hi - lo)

    @wp.func
    def mean_other(xk: array, dir_k: array, w: scalar, n: veci, k: int, d: int, cells: veci) -> scalar:
        """v_k at the v_d node n: the mean of the four v_k nodes around it in the (d, k) plane."""
        up = shift(n, k, 1)
        s = other(xk, dir_k, w, n, k, cells) + other(xk, dir_k, w, shift(n, d, -1), k, cells)
        s += other(xk, dir_k, w, up, k, cells) + other(xk, dir_k, w, shift(up, d, -1), k, cells)
        return quarter * s

    @wp.func
    def term(xd: array, xa: array, xb: array, dir_a: array, dir_b: array, fs: FSSA, w: scalar, n: veci,
             d: int, a: int, b: int, cells: veci, inv_h: vec) -> scalar:
        """θ Δt g_d Σ_k v̄_k ∂ρ_d/∂x_k at the interior v_d node n (what F_d loses)."""
        s = read(xd, n) * gradient(fs.density, n, d, d, cells, inv_h)
        s += mean_other(xa, dir_a, w, n, a, d, cells) * gradient(fs.density, n, a, d, cells, inv_h)
        if wp.static(dim == 3):
            s += mean_other(xb, dir_b, w, n, b, d, cells) * gradient(fs.density, n, b, d, cells, inv_h)
        return fs.theta[0] * fs.dt[0] * fs.gravity * s

    @wp.func
    def diagonal(fs: FSSA, n: veci, d: int, cells: veci, inv_h: vec) -> scalar:
        """The stabilising part max(0, θ Δt g_d ∂ρ_d/∂x_d) of the term's diagonal (for smoothers)."""
        return wp.max(zero, fs.theta[0] * fs.dt[0] * fs.gravity * gradient(fs.density, n, d, d, cells, inv_h))

    return term, diagonal, gradient


@functools.cache
def momentum_kernel(dim: int, scalar: type, d: int, homogeneous: bool = False, augmented: bool = False):
    """out = alpha * F_d(x) + beta * y on every v_d node (F_d of the module doc).

    ``homogeneous``: the variant for w = 0 and P = 0 (the velocity block of the multigrid), which
    reads neither the pressure, the forcing nor the boundary values (two of the ten arrays a v_d
    node reads); it gives the general kernel's values up to the sign of a zero. ``augmented``: the
    variant with the augmented Lagrangian's grad-div term of coefficient ``augmentation`` (module doc);
    the others take that argument and ignore it, so their code is the plain operator's."""
    vec, veci, _, _, _ = types(dim, scalar)
    array = wp.array(dtype=scalar, ndim=dim)
    BC = bc_type(dim, scalar)
    read, _ = index_funcs(dim, scalar)
    shift, own, other, normal_stress, shear_stress, dirichlet_scale, _ = stencil_funcs(dim, scalar, homogeneous)
    put = component_funcs(dim, scalar)[1]
    half, two = scalar(0.5), scalar(2.0)
    FSSA = fssa_type(dim, scalar)
    fssa_term = fssa_funcs(dim, scalar, homogeneous)[0]
    a, b = tangential_axes(dim, d)

    @wp.func
    def cross_divergence(xa: array, xb: array, dir_a: array, dir_b: array, w: scalar, c: veci, cells: veci,
                         inv_h: vec) -> scalar:
        """Σ_{j≠d} ∂v_j/∂x_j at centre c (the continuity rows' differences; Dirichlet wall values times w)."""
        s = (other(xa, dir_a, w, shift(c, a, 1), a, cells) - other(xa, dir_a, w, c, a, cells)) * inv_h[a]
        if wp.static(dim == 3):
            s += (other(xb, dir_b, w, shift(c, b, 1), b, cells) - other(xb, dir_b, w, c, b, cells)) * inv_h[b]
        return s

    @wp.func
    def augmented_normal(xd: array, xa: array, xb: array, eta_c: array, bc: BC, dir_a: array, dir_b: array, w: scalar,
                         n: veci, cells: veci, inv_h: vec, gamma: scalar) -> scalar:
        """[σ'_dd + γ η_n ∇·v](n) − [...](n − e_d), over h_d, at an interior v_d node n: the normal stresses with
        the augmented Lagrangian's bulk viscosity, η_n ((2 + γ) ∂v_d/∂x_d + γ Σ_{j≠d} ∂v_j/∂x_j) at each centre."""
        c = shift(n, d, -1)
        v = own(xd, bc, w, n, d, a, b, cells)
        hi = (own(xd, bc, w, shift(n, d, 1), d, a, b, cells) - v) * inv_h[d]
        lo = (v - own(xd, bc, w, c, d, a, b, cells)) * inv_h[d]
        k = two + gamma
        s = read(eta_c, n) * (k * hi + gamma * cross_divergence(xa, xb, dir_a, dir_b, w, n, cells, inv_h))
        s -= read(eta_c, c) * (k * lo + gamma * cross_divergence(xa, xb, dir_a, dir_b, w, c, cells, inv_h))
        return s * inv_h[d]

    @wp.func
    def residual(
        xd: array, xa: array, xb: array, p: array, eta_c: array, eta_a: array, eta_b: array,
        force: array, bc: BC, dir_a: array, dir_b: array, w: scalar, n: veci, cells: veci, inv_h: vec, fs: FSSA,
        gamma: scalar,
    ) -> scalar:
        if n[d] == cells[d] and bc.open_hi != 0:  # free surface: −(σ'_dd − P)(top cell) / h_d + w f_d
            c = shift(n, d, -1)
            g = -normal_stress(xd, bc, eta_c, w, c, d, a, b, cells, inv_h) * inv_h[d]
            if fs.enabled != 0:  # FSSA: the traction of the surface moved by θΔt v, ρ g_d θΔt v_d / h_d
                g += fs.theta[0] * fs.dt[0] * fs.gravity * read(fs.density, n) * read(xd, n) * inv_h[d]
            if wp.static(homogeneous):
                return g
            t = read(bc.traction, put(n, d, 0))
            return g + read(p, c) * inv_h[d] + w * (half * read(force, n) + t * inv_h[d])
        if n[d] == 0 or n[d] == cells[d]:
            if wp.static(homogeneous):
                return -dirichlet_scale(eta_c, n, d, cells, inv_h) * read(xd, n)
            return dirichlet_scale(eta_c, n, d, cells, inv_h) * (w * read(bc.dirichlet, n) - read(xd, n))
        if wp.static(augmented):  # augmented Lagrangian: ∂_d(γ η_n ∇·v), a bulk viscosity γ η_n (module doc)
            f = augmented_normal(xd, xa, xb, eta_c, bc, dir_a, dir_b, w, n, cells, inv_h, gamma)
        else:
            f = (normal_stress(xd, bc, eta_c, w, n, d, a, b, cells, inv_h)
                 - normal_stress(xd, bc, eta_c, w, shift(n, d, -1), d, a, b, cells, inv_h)) * inv_h[d]
        f += (shear_stress(xd, bc, xa, dir_a, eta_a, w, shift(n, a, 1), d, a, a, b, cells, inv_h)
              - shear_stress(xd, bc, xa, dir_a, eta_a, w, n, d, a, a, b, cells, inv_h)) * inv_h[a]
        if wp.static(dim == 3):
            f += (shear_stress(xd, bc, xb, dir_b, eta_b, w, shift(n, b, 1), d, b, a, b, cells, inv_h)
                  - shear_stress(xd, bc, xb, dir_b, eta_b, w, n, d, b, a, b, cells, inv_h)) * inv_h[b]
        if fs.enabled != 0 and fs.banded == 0:  # banded: added by the band launch (fssa_band_kernels)
            f -= fssa_term(xd, xa, xb, dir_a, dir_b, fs, w, n, d, a, b, cells, inv_h)
        if wp.static(homogeneous):
            return f
        f -= (read(p, n) - read(p, shift(n, d, -1))) * inv_h[d]
        return f + w * read(force, n)

    if dim == 2:

        @wp.kernel(module="unique", enable_backward=False)
        def momentum2(
            xd: array, xa: array, xb: array, p: array, eta_c: array, eta_a: array, eta_b: array,
            force: array, bc: BC, dir_a: array, dir_b: array, w: scalar, cells: veci, inv_h: vec,
            alpha: scalar, y: array, beta: scalar, out: array, fssa: FSSA, augmentation: scalar,
        ):
            i, j = wp.tid()
            n = veci(i, j)
            f = residual(xd, xa, xb, p, eta_c, eta_a, eta_b, force, bc, dir_a, dir_b, w, n, cells, inv_h, fssa,
                         augmentation)
            out[i, j] = alpha * f + beta * y[i, j]

        return momentum2

    @wp.kernel(module="unique", enable_backward=False)
    def momentum3(
        xd: array, xa: array, xb: array, p: array, eta_c: array, eta_a: array, eta_b: array,
        force: array, bc: BC, dir_a: array, dir_b: array, w: scalar, cells: veci, inv_h: vec,
        alpha: scalar, y: array, beta: scalar, out: array, fssa: FSSA, augmentation: scalar,
    ):
        i, j, k = wp.tid()
        n = veci(i, j, k)
        f = residual(xd, xa, xb, p, eta_c, eta_a, eta_b, force, bc, dir_a, dir_b, w, n, cells, inv_h, fssa, augmentation)
        out[i, j, k] = alpha * f + beta * y[i, j, k]

    return momentum3


@functools.cache
def continuity_kernel(dim: int, scalar: type):
    """out = alpha * F_P(x) + beta * y at every cell centre (F_P of the module doc)."""
    vec, veci, _, _, _ = types(dim, scalar)
    array = wp.array(dtype=scalar, ndim=dim)
    read, _ = index_funcs(dim, scalar)
    shift, own, other, normal_stress, shear_stress, dirichlet_scale, _ = stencil_funcs(dim, scalar)
    get = component_funcs(dim, scalar)[0]
    Compressibility = compressibility_type(dim, scalar)

    @wp.func
    def upper(x: array, dirichlet: array, w: scalar, c: veci, j: int, cells: veci, open_axis: int) -> scalar:
        """v_j at the upper face of cell c: the unknown on a free-surface wall (``open_axis``)."""
        m = shift(c, j, 1)
        if j == open_axis and get(m, j) == get(cells, j):
            return read(x, m)
        return other(x, dirichlet, w, m, j, cells)

    @wp.func
    def residual(
        vx: array, vy: array, vz: array, dx: array, dy: array, dz: array, eta_c: array,
        w: scalar, c: veci, cells: veci, inv_h: vec, inv_hmin: scalar, open_axis: int, p: array,
        comp: Compressibility,
    ) -> scalar:
        div = (upper(vx, dx, w, c, 0, cells, open_axis) - other(vx, dx, w, c, 0, cells)) * inv_h[0]
        div += (upper(vy, dy, w, c, 1, cells, open_axis) - other(vy, dy, w, c, 1, cells)) * inv_h[1]
        if wp.static(dim == 3):
            div += (upper(vz, dz, w, c, 2, cells, open_axis) - other(vz, dz, w, c, 2, cells)) * inv_h[2]
        if comp.enabled != 0:  # ∇·v + β (P − w P_old)
            div += read(comp.beta, c) * (read(p, c) - w * read(comp.p_old, c))
        return read(eta_c, c) * inv_hmin * div

    if dim == 2:

        @wp.kernel(module="unique", enable_backward=False)
        def continuity2(
            vx: array, vy: array, vz: array, dx: array, dy: array, dz: array, eta_c: array,
            w: scalar, cells: veci, inv_h: vec, inv_hmin: scalar, alpha: scalar, y: array, beta: scalar, out: array,
            open_axis: int, p: array, comp: Compressibility,
        ):
            i, j = wp.tid()
            f = residual(vx, vy, vz, dx, dy, dz, eta_c, w, veci(i, j), cells, inv_h, inv_hmin, open_axis, p, comp)
            out[i, j] = alpha * f + beta * y[i, j]

        return continuity2

    @wp.kernel(module="unique", enable_backward=False)
    def continuity3(
        vx: array, vy: array, vz: array, dx: array, dy: array, dz: array, eta_c: array,
        w: scalar, cells: veci, inv_h: vec, inv_hmin: scalar, alpha: scalar, y: array, beta: scalar, out: array,
        open_axis: int, p: array, comp: Compressibility,
    ):
        i, j, k = wp.tid()
        f = residual(vx, vy, vz, dx, dy, dz, eta_c, w, veci(i, j, k), cells, inv_h, inv_hmin, open_axis, p, comp)
        out[i, j, k] = alpha * f + beta * y[i, j, k]

    return continuity3


class VectorKernels(NamedTuple):
    """Element-wise vector operations of the Stokes solvers."""

    square: wp.Kernel
    axpby: wp.Kernel
    scaled_update: wp.Kernel
    scale_into: wp.Kernel
    count_nonfinite: wp.Kernel
    divide_into: wp.Kernel
    count_nonpositive: wp.Kernel
    subtract_mean: wp.Kernel


@functools.cache
def vector_kernels(scalar: type) -> VectorKernels:
    """Flat-vector helpers: squared entries for device norms, scaled updates."""
    array = wp.array(dtype=scalar)

    @wp.kernel(module="unique", enable_backward=False)
    def square(x: array, out: array):
        i = wp.tid()
        out[i] = x[i] * x[i]

    @wp.kernel(module="unique", enable_backward=False)
    def axpby(alpha: scalar, x: array, beta: scalar, y: array, out: array):
        """out = alpha x + beta y (out may alias y)."""
        i = wp.tid()
        out[i] = alpha * x[i] + beta * y[i]

    @wp.kernel(module="unique", enable_backward=False)
    def scaled_update(x: array, r: array, inv_diag: array, omega: scalar):
        """Jacobi-type update x += ω r / D."""
        i = wp.tid()
        x[i] = x[i] + omega * r[i] * inv_diag[i]

    @wp.kernel(module="unique", enable_backward=False)
    def scale_into(x: array, s: array, out: array):
        """out = x * s, entry by entry."""
        i = wp.tid()
        out[i] = x[i] * s[i]

    @wp.kernel(module="unique", enable_backward=False)
    def divide_into(x: array, s: array, out: array):
        """out = x / s, entry by entry."""
        i = wp.tid()
        out[i] = x[i] / s[i]

    @wp.kernel(module="unique", enable_backward=False)
    def count_nonfinite(x: array, count: wp.array(dtype=wp.int32)):
        i = wp.tid()
        if not wp.isfinite(x[i]):
            wp.atomic_add(count, 0, 1)

    @wp.kernel(module="unique", enable_backward=False)
    def count_nonpositive(x: array, count: wp.array(dtype=wp.int32)):
        i = wp.tid()
        if not (wp.isfinite(x[i]) and x[i] > scalar(0.0)):
            wp.atomic_add(count, 0, 1)

    @wp.kernel(module="unique", enable_backward=False)
    def subtract_mean(x: array, total: array, count: int):
        i = wp.tid()
        x[i] = x[i] - total[0] / scalar(count)

    return VectorKernels(square, axpby, scaled_update, scale_into, count_nonfinite, divide_into, count_nonpositive, subtract_mean)


@functools.cache
def copy_wall_kernel(dim: int, scalar: type):
    """dst[n] = src[n] on the slab n[d] = i (launched over the slab's shape, 1 along d)."""
    array = wp.array(dtype=scalar, ndim=dim)
    if dim == 2:
        @wp.kernel(module="unique", enable_backward=False)
        def copy_wall2(src: array, dst: array, d: int, i: int):
            a, b = wp.tid()
            n = wp.vec2i(a, b)
            n[d] = i
            dst[n[0], n[1]] = src[n[0], n[1]]

        return copy_wall2

    @wp.kernel(module="unique", enable_backward=False)
    def copy_wall3(src: array, dst: array, d: int, i: int):
        a, b, c = wp.tid()
        n = wp.vec3i(a, b, c)
        n[d] = i
        dst[n[0], n[1], n[2]] = src[n[0], n[1], n[2]]

    return copy_wall3


for _dim in DIMS:
    for _scalar in SCALARS:
        for _d in range(_dim):
            momentum_kernel(_dim, _scalar, _d)
            momentum_kernel(_dim, _scalar, _d, True)
            momentum_kernel(_dim, _scalar, _d, True, True)  # the multigrid's augmented velocity blocks
        continuity_kernel(_dim, _scalar)
        copy_wall_kernel(_dim, _scalar)
for _scalar in SCALARS:
    vector_kernels(_scalar)


class FSSABandKernels(NamedTuple):
    """The sparse FSSA term of one momentum component (module doc, "the FSSA band")."""

    mark: wp.Kernel
    add: wp.Kernel
    scale: wp.Kernel


@functools.cache
def fssa_band_kernels(dim: int, scalar: type, d: int) -> FSSABandKernels:
    """The FSSA band of component d: the interior v_d nodes at which some ∂ρ_d/∂x_k of the term's stencil
    is non-zero, and the term added there alone.

    θΔt g_d Σ_k v̄_k ∂ρ_d/∂x_k vanishes (exactly: every factor ∂ρ_d/∂x_k is a difference of equal
    values times 1/h) wherever the density the stencil reads is uniform, so away from the surface
    and the internal density interfaces the fused term of :func:`momentum_kernel` adds zeros. With
    ``FSSA.banded`` = 1 the momentum kernel skips it and ``add`` applies it on the ``band`` list
    only: out[n] −= α θΔt g_d Σ_k v̄_k ∂ρ_d/∂x_k(n), the same value to rounding (one addition
    more). ``mark`` (launched over the v_d lattice, ``band_count`` zeroed before) appends each band
    node with an atomic counter; the count may exceed the list's length (the host then enlarges
    the list and marks again), and the order of the list (atomic, on CUDA not deterministic) does
    not matter: each entry writes its own row. ``add`` is launched over the list's length and reads
    the count on the device, so a captured graph replays with a new band of the same capacity.

    A density scattered from markers is uniform only to rounding inside a material (Σ w ρ / Σ w: the
    drunken sailor's lid at 3300.000000000002 kg/m³, 77 % of the nodes "non-uniform" at 64 × 76), so
    ``mark`` counts a gradient only above ``floor`` (per unit length): ``relative`` (1e-9 in float64,
    1e-5 in float32, :func:`band_floor`) times max |ρ_d| (``scale``, an atomic max into ``largest[0]``).
    The term left out there is below that fraction of the term a full density step gives.
    """
    _, veci, _, _, _ = types(dim, scalar)
    array = wp.array(dtype=scalar, ndim=dim)
    FSSA = fssa_type(dim, scalar)
    _, add_at = index_funcs(dim, scalar)
    term, _, gradient = fssa_funcs(dim, scalar)
    vec = types(dim, scalar)[0]
    a, b = tangential_axes(dim, d)

    @wp.func
    def sees(rho: array, n: veci, cells: veci, inv_h: vec, floor: scalar) -> int:
        """1 where the interior row n carries an FSSA coefficient (a gradient of ``term``) above ``floor``/h_k."""
        if n[d] == 0 or n[d] >= cells[d]:  # wall and free-surface rows: the momentum kernel's own
            return 0
        hit = int(0)
        for k in range(wp.static(dim)):
            if wp.abs(gradient(rho, n, k, d, cells, inv_h)) > floor * inv_h[k]:
                hit = 1
        return hit

    @wp.func
    def append(fs: FSSA, n: veci, cells: veci, inv_h: vec, floor: scalar):
        if sees(fs.density, n, cells, inv_h, floor) != 0:
            slot = wp.atomic_add(fs.band_count, 0, 1)
            if slot < fs.band.shape[0]:
                fs.band[slot] = n

    @wp.kernel(module="unique", enable_backward=False)
    def add(xd: array, xa: array, xb: array, dir_a: array, dir_b: array, fs: FSSA, w: scalar, cells: veci, inv_h: vec,
            alpha: scalar, out: array):
        t = wp.tid()
        if t >= fs.band_count[0]:
            return
        n = fs.band[t]  # one entry per node: the atomic add meets no other
        add_at(out, n, -alpha * term(xd, xa, xb, dir_a, dir_b, fs, w, n, d, a, b, cells, inv_h))

    flat = wp.array(dtype=scalar)

    @wp.kernel(module="unique", enable_backward=False)
    def scale(rho: flat, out: flat):
        """out[0] = max(out[0], |ρ|) over the entries (out zeroed before)."""
        wp.atomic_max(out, 0, wp.abs(rho[wp.tid()]))

    if dim == 2:

        @wp.kernel(module="unique", enable_backward=False)
        def mark2(fs: FSSA, cells: veci, inv_h: vec, largest: flat, relative: scalar):
            i, j = wp.tid()
            append(fs, veci(i, j), cells, inv_h, relative * largest[0])

        return FSSABandKernels(mark2, add, scale)

    @wp.kernel(module="unique", enable_backward=False)
    def mark3(fs: FSSA, cells: veci, inv_h: vec, largest: flat, relative: scalar):
        i, j, k = wp.tid()
        append(fs, veci(i, j, k), cells, inv_h, relative * largest[0])

    return FSSABandKernels(mark3, add, scale)


def band_floor(scalar: type) -> float:
    """The relative density difference below which :func:`fssa_band_kernels` counts no gradient."""
    return 1.0e-9 if scalar == wp.float64 else 1.0e-5


for _dim in DIMS:
    for _scalar in SCALARS:
        for _d in range(_dim):
            fssa_band_kernels(_dim, _scalar, _d)
