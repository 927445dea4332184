"""Kernels of the free surface (:mod:`warpmic.surface`): the FSSA time step, the topography chain.

Surface markers (:class:`warpmic.surface.Topography`) sit on a regular lattice of the horizontal
coordinates: point p (flat, C order over the lattice counts n) at X_p = origin + index(p) · spacing
on the horizontal axes, its height on the vertical (last) axis. ``resample`` puts the advected
surface back on the lattice: ξ + Δ(ξ) = X_p by fixed-point iterations, Δ and z the advected
horizontal displacement and height interpolated (multi)linearly over the lattice, h_p = z(ξ).

FSSA step. The Stokes solve of a step comes before its time step is known, so the stabilisation
uses the step about to be taken as the last one: Δt_FSSA = dt_prev when dt_prev > 0, else the
model's fallback (its ``max_dt`` when finite, 0 otherwise: the first step then runs unstabilised).
"""

import functools
from typing import NamedTuple

import warp as wp

from .advection_kernels import sampler_type
from .lattice import DIMS, SCALARS, types


@functools.cache
def fssa_dt_kernel(scalar: type):
    """out[0] = dt[0] if dt[0] > 0 else fallback (module doc)."""

    @wp.kernel(module="unique", enable_backward=False)
    def fssa_dt(dt: wp.array(dtype=scalar), fallback: scalar, out: wp.array(dtype=scalar)):
        value = dt[0]
        out[0] = wp.where(value > scalar(0.0), value, fallback)

    return fssa_dt


class SurfaceKernels(NamedTuple):
    """Surface-marker lattice: placement, resampling after advection, the height statistics, and for a
    free-surface wall the markers on the wall, their displacement and the topography's load."""

    place: wp.Kernel
    resample: wp.Kernel
    reset_stats: wp.Kernel
    stats: wp.Kernel
    place_flat: wp.Kernel
    displace: wp.Kernel
    load: wp.Kernel


FIXED_POINT_ITERATIONS = 8  # ξ ← X − Δ(ξ): the error shrinks by |∂Δ/∂x| ~ |∇u| dt ≪ 1 per iteration


@functools.cache
def surface_kernels(dim: int, scalar: type) -> SurfaceKernels:
    vec, veci, _, _, _ = types(dim, scalar)
    array = wp.array(dtype=scalar)
    f64 = wp.array(dtype=wp.float64)
    points = wp.array(dtype=vec)

    @wp.func
    def lattice_index(p: int, n: veci) -> veci:
        m = veci()
        if wp.static(dim == 2):
            m[0] = p
        else:
            m[0] = p // n[1]
            m[1] = p - m[0] * n[1]
        return m

    @wp.func
    def lattice_point(p: int, origin: vec, spacing: vec, n: veci) -> vec:
        """X_p on the horizontal axes (the vertical component 0)."""
        m = lattice_index(p, n)
        x = vec()
        for k in range(wp.static(dim - 1)):
            x[k] = origin[k] + scalar(m[k]) * spacing[k]
        return x

    @wp.func
    def axis_weight(x: scalar, k: int, origin: vec, spacing: vec, n: veci):
        """Lower node (clamped so that node + 1 exists) and the weight of the upper one along axis k."""
        s = wp.clamp((x - origin[k]) / spacing[k], scalar(0.0), scalar(n[k] - 1))
        i0 = wp.min(int(wp.floor(s)), n[k] - 2)
        return i0, s - scalar(i0)

    @wp.func
    def sample(pos: points, xi: vec, origin: vec, spacing: vec, n: veci) -> vec:
        """The advected (displacement on the horizontal axes, height on the vertical) at ξ, (multi)linear."""
        out = vec()
        i0, fi = axis_weight(xi[0], 0, origin, spacing, n)
        if wp.static(dim == 2):
            for c in range(2):
                w = wp.where(c == 0, scalar(1.0) - fi, fi)
                i = i0 + c
                q = pos[i]
                out[0] += w * (q[0] - (origin[0] + scalar(i) * spacing[0]))
                out[1] += w * q[1]
            return out
        j0, fj = axis_weight(xi[1], 1, origin, spacing, n)
        for c in range(4):
            wi = wp.where(c % 2 == 0, scalar(1.0) - fi, fi)
            wj = wp.where(c // 2 == 0, scalar(1.0) - fj, fj)
            i = i0 + c % 2
            j = j0 + c // 2
            q = pos[i * n[1] + j]
            w = wi * wj
            out[0] += w * (q[0] - (origin[0] + scalar(i) * spacing[0]))
            out[1] += w * (q[1] - (origin[1] + scalar(j) * spacing[1]))
            out[2] += w * q[2]
        return out

    @wp.kernel(module="unique", enable_backward=False)
    def place(height: array, origin: vec, spacing: vec, n: veci, pos: points):
        p = wp.tid()
        x = lattice_point(p, origin, spacing, n)
        x[dim - 1] = height[p]
        pos[p] = x

    @wp.kernel(module="unique", enable_backward=False)
    def resample(pos: points, origin: vec, spacing: vec, n: veci, height: array):
        p = wp.tid()
        target = lattice_point(p, origin, spacing, n)
        xi = target
        for _ in range(FIXED_POINT_ITERATIONS):
            s = sample(pos, xi, origin, spacing, n)
            for k in range(wp.static(dim - 1)):
                xi[k] = target[k] - s[k]
        height[p] = sample(pos, xi, origin, spacing, n)[dim - 1]

    @wp.kernel(module="unique", enable_backward=False)
    def reset_stats(top: f64, bottom: f64, mean: f64):
        top[0] = wp.float64(-1.0e300)
        bottom[0] = wp.float64(1.0e300)
        mean[0] = wp.float64(0.0)

    @wp.kernel(module="unique", enable_backward=False)
    def stats(height: array, weights: f64, mean0: f64, top: f64, bottom: f64, mean: f64):
        p = wp.tid()
        v = wp.float64(height[p]) - mean0[0]
        wp.atomic_max(top, 0, v)
        wp.atomic_min(bottom, 0, v)
        wp.atomic_add(mean, 0, weights[p] * v)

    @wp.kernel(module="unique", enable_backward=False)
    def place_flat(origin: vec, spacing: vec, n: veci, z: scalar, pos: points):
        """Surface markers on the lattice at height z (a free-surface wall: where the flow is sampled)."""
        p = wp.tid()
        x = lattice_point(p, origin, spacing, n)
        x[dim - 1] = z
        pos[p] = x

    @wp.func
    def lattice_derivative(vel: points, p: int, k: int, spacing: vec, n: veci) -> scalar:
        """∂u_k/∂x_k along lattice axis k at point p (central; one-sided at the walls)."""
        m = lattice_index(p, n)
        stride = int(1)
        if wp.static(dim == 3):
            if k == 0:
                stride = n[1]
        lo = wp.max(m[k] - 1, 0)
        hi = wp.min(m[k] + 1, n[k] - 1)
        return (vel[p + (hi - m[k]) * stride][k] - vel[p + (lo - m[k]) * stride][k]) / (scalar(hi - lo) * spacing[k])

    @wp.kernel(module="unique", enable_backward=False)
    def displace(height: array, vel: points, dt: array, origin: vec, spacing: vec, n: veci, top: scalar, pos: points):
        """Explicit step of the surface on a free-surface wall: X + u_h dt, h + w̃ dt, ``vel`` the
        velocity sampled on the wall (z = top) at the lattice points, w̃ = w + (h − top) ∂w/∂z its
        vertical velocity continued to the surface's height, ∂w/∂z = −∇_h·u_h (incompressible). With
        w alone the surface's mean drifts by −∫u_h·∇h dt, O(A²) (1.3 m of a 7 km relaxed cosine); with
        w̃ the update is h_t = w − ∇_h·((h − top) u_h), whose mean stays."""
        p = wp.tid()
        x = lattice_point(p, origin, spacing, n)
        u = vel[p]
        divergence = scalar(0.0)
        for k in range(wp.static(dim - 1)):
            x[k] += u[k] * dt[0]
            divergence += lattice_derivative(vel, p, k, spacing, n)
        x[dim - 1] = height[p] + (u[dim - 1] - (height[p] - top) * divergence) * dt[0]
        pos[p] = x

    @wp.func
    def height_at(height: array, x: vec, origin: vec, spacing: vec, n: veci) -> scalar:
        i0, fi = axis_weight(x[0], 0, origin, spacing, n)
        if wp.static(dim == 2):
            return (scalar(1.0) - fi) * height[i0] + fi * height[i0 + 1]
        j0, fj = axis_weight(x[1], 1, origin, spacing, n)
        lo = (scalar(1.0) - fj) * height[i0 * n[1] + j0] + fj * height[i0 * n[1] + j0 + 1]
        hi = (scalar(1.0) - fj) * height[(i0 + 1) * n[1] + j0] + fj * height[(i0 + 1) * n[1] + j0 + 1]
        return (scalar(1.0) - fi) * lo + fi * hi

    grid_array = wp.array(dtype=scalar, ndim=dim)

    @wp.func
    def wall_load(height: array, x: vec, origin: vec, spacing: vec, n: veci, r: scalar, g: scalar, top: scalar) -> scalar:
        return r * g * (height_at(height, x, origin, spacing, n) - top)

    if dim == 2:
        @wp.kernel(module="unique", enable_backward=False)
        def load(height: array, origin: vec, spacing: vec, n: veci, node0: vec, h: vec, density: grid_array, rho: scalar,
                 use_field: int, g: scalar, top: scalar, traction: grid_array):
            """σ_nn = ρ g (h − top) at the free-surface wall's v_d nodes (launched over the wall's slab):
            the weight of the topography above the wall (negative: compression), or the pull of the rock
            missing below it; ρ the density at the wall node (``use_field``) or ``rho``."""
            i, k = wp.tid()
            x = vec(node0[0] + scalar(i) * h[0], scalar(0.0))
            r = rho
            if use_field != 0:  # a dummy array otherwise: not read
                r = density[i, density.shape[1] - 1]
            traction[i, k] = wall_load(height, x, origin, spacing, n, r, g, top)
    else:
        @wp.kernel(module="unique", enable_backward=False)
        def load(height: array, origin: vec, spacing: vec, n: veci, node0: vec, h: vec, density: grid_array, rho: scalar,
                 use_field: int, g: scalar, top: scalar, traction: grid_array):
            """As in 2D, over the (x, y) slab of the wall."""
            i, j, k = wp.tid()
            x = vec(node0[0] + scalar(i) * h[0], node0[1] + scalar(j) * h[1], scalar(0.0))
            r = rho
            if use_field != 0:
                r = density[i, j, density.shape[2] - 1]
            traction[i, j, k] = wall_load(height, x, origin, spacing, n, r, g, top)

    return SurfaceKernels(place, resample, reset_stats, stats, place_flat, displace, load)


class SurfaceFlowKernels(NamedTuple):
    """The flow at the surface markers, cubic along the horizontal axes (``sample``), and the stages of
    their explicit Runge–Kutta step (``stage``: out = start + c·dt·k clamped into the box; ``accumulate``:
    acc += w·k)."""

    sample: wp.Kernel
    stage: wp.Kernel
    accumulate: wp.Kernel


@functools.cache
def surface_flow_kernels(dim: int, scalar: type) -> SurfaceFlowKernels:
    """Velocity at the surface markers: Catmull–Rom (cubic) interpolation along the horizontal axes,
    linear along the vertical, each component on its own staggered lattice (the velocity's sampler
    struct). Why not (multi)linear: the surface lattice has points on the cell faces and at the cell
    centres; linear interpolation of the vertical velocity (on the x-centres) to the face points
    underestimates a mode of wavenumber k by (kΔx)²/8, so over a full relaxation those points keep
    A(kΔx)²/8 of the initial topography A (44 m of 7 km at 100 km cells): an odd-even sawtooth on the
    surface. The cubic's error is O((kΔx)⁴). Beyond the last node along an axis the value comes from
    the velocity's wall rules on a cell-centred axis with a mirror rule (free slip: f₋ₘ = f_{m−1};
    no slip: −f_{m−1}), else from the point reflection f₋ₘ = 2f₀ − f_m (a node lattice, whose wall
    value of an impermeable wall is 0; exact for linear fields)."""
    vec, veci, _, _, Lattice = types(dim, scalar)
    Sampler = sampler_type(dim, scalar)
    vec4 = wp.types.vector(4, scalar)
    grid_array = wp.array(dtype=scalar, ndim=dim)
    array = wp.array(dtype=scalar)
    points = wp.array(dtype=vec)
    one, two, zero, minus = scalar(1.0), scalar(2.0), scalar(0.0), scalar(-1.0)

    @wp.func
    def axis_map(j: int, n: int, centred: int, a_lo: scalar, b_lo: scalar, a_hi: scalar, b_hi: scalar):
        """Node index j (possibly a ghost) as c1·f[j1] + c2·f[j2] of in-range nodes (class doc)."""
        if j < 0:
            m = wp.min(-j, n - 1)
            if centred != 0 and b_lo == zero:
                return m - 1, a_lo, m - 1, zero
            return 0, two, m, minus
        if j > n - 1:
            m = wp.min(j - (n - 1), n - 1)
            if centred != 0 and b_hi == zero:
                return n - m, a_hi, n - m, zero
            return n - 1, two, n - 1 - m, minus
        return j, one, j, zero

    @wp.func
    def catmull_rom(t: scalar) -> vec4:
        """Weights of nodes i−1, i, i+1, i+2 at t ∈ [0, 1] between i and i+1."""
        t2 = t * t
        t3 = t2 * t
        return vec4(scalar(-0.5) * t3 + t2 - scalar(0.5) * t, scalar(1.5) * t3 - scalar(2.5) * t2 + one,
                    scalar(-1.5) * t3 + two * t2 + scalar(0.5) * t, scalar(0.5) * t3 - scalar(0.5) * t2)

    @wp.func
    def coordinate(x: scalar, lat: Lattice, k: int):
        """Lower node index (kept within one ghost of the lattice) and the fraction along axis k."""
        s = (x - lat.origin[k]) * lat.inv_h[k]
        s = wp.clamp(s, minus, scalar(lat.n[k]))
        i = wp.clamp(int(wp.floor(s)), -1, lat.n[k] - 1)
        return i, wp.clamp(s - scalar(i), zero, one)

    if dim == 2:
        @wp.func
        def read(f: grid_array, lat: Lattice, d: int, i: int, j: int) -> scalar:
            g = lat.ghost
            i1, ci1, i2, ci2 = axis_map(i, lat.n[0], int(d != 0), g[0, 0], g[0, 1], g[0, 2], g[0, 3])
            j1, cj1, j2, cj2 = axis_map(j, lat.n[1], int(d != 1), g[1, 0], g[1, 1], g[1, 2], g[1, 3])
            return ci1 * (cj1 * f[i1, j1] + cj2 * f[i1, j2]) + ci2 * (cj1 * f[i2, j1] + cj2 * f[i2, j2])

        @wp.func
        def component(f: grid_array, lat: Lattice, d: int, x: vec) -> scalar:
            i, ti = coordinate(x[0], lat, 0)
            j, tj = coordinate(x[1], lat, 1)
            w = catmull_rom(ti)
            value = zero
            for a in range(4):
                value += w[a] * ((one - tj) * read(f, lat, d, i - 1 + a, j) + tj * read(f, lat, d, i - 1 + a, j + 1))
            return value
    else:
        @wp.func
        def read(f: grid_array, lat: Lattice, d: int, i: int, j: int, k: int) -> scalar:
            g = lat.ghost
            i1, ci1, i2, ci2 = axis_map(i, lat.n[0], int(d != 0), g[0, 0], g[0, 1], g[0, 2], g[0, 3])
            j1, cj1, j2, cj2 = axis_map(j, lat.n[1], int(d != 1), g[1, 0], g[1, 1], g[1, 2], g[1, 3])
            k1, ck1, k2, ck2 = axis_map(k, lat.n[2], int(d != 2), g[2, 0], g[2, 1], g[2, 2], g[2, 3])
            lo = ci1 * (cj1 * f[i1, j1, k1] + cj2 * f[i1, j2, k1]) + ci2 * (cj1 * f[i2, j1, k1] + cj2 * f[i2, j2, k1])
            hi = ci1 * (cj1 * f[i1, j1, k2] + cj2 * f[i1, j2, k2]) + ci2 * (cj1 * f[i2, j1, k2] + cj2 * f[i2, j2, k2])
            return ck1 * lo + ck2 * hi

        @wp.func
        def component(f: grid_array, lat: Lattice, d: int, x: vec) -> scalar:
            i, ti = coordinate(x[0], lat, 0)
            j, tj = coordinate(x[1], lat, 1)
            k, tk = coordinate(x[2], lat, 2)
            wi = catmull_rom(ti)
            wj = catmull_rom(tj)
            value = zero
            for a in range(4):
                for b in range(4):
                    value += wi[a] * wj[b] * ((one - tk) * read(f, lat, d, i - 1 + a, j - 1 + b, k)
                                              + tk * read(f, lat, d, i - 1 + a, j - 1 + b, k + 1))
            return value

    @wp.kernel(module="unique", enable_backward=False)
    def sample(s: Sampler, pos: points, out: points):
        p = wp.tid()
        x = pos[p]
        v = vec()
        v[0] = component(s.vx, s.latx, 0, x)
        v[1] = component(s.vy, s.laty, 1, x)
        if wp.static(dim == 3):
            v[2] = component(s.vz, s.latz, 2, x)
        out[p] = v

    @wp.kernel(module="unique", enable_backward=False)
    def stage(start: points, k: points, c: scalar, dt: array, lower: vec, upper: vec, out: points):
        p = wp.tid()
        y = start[p] + (c * dt[0]) * k[p]
        for a in range(dim):
            y[a] = wp.clamp(y[a], lower[a], upper[a])
        out[p] = y

    @wp.kernel(module="unique", enable_backward=False)
    def accumulate(acc: points, k: points, w: scalar):
        p = wp.tid()
        acc[p] = acc[p] + w * k[p]

    return SurfaceFlowKernels(sample, stage, accumulate)


class CutCellKernels(NamedTuple):
    """The density of the cells a sticky-air surface cuts, from the tracked surface (``phase``: per
    marker, r = 1 for rock, 0 for air, and r·ρ; ``density``: per vertical-velocity node, see
    :func:`cut_cell_kernels`)."""

    phase: wp.Kernel
    density: wp.Kernel


@functools.cache
def cut_cell_kernels(dim: int, scalar: type) -> CutCellKernels:
    """Cut-cell density. The vertical-velocity node n at x_n (where gravity acts) owns the control
    volume V_n = x_n ± h/2; its rock fraction below the tracked surface h(x) (piecewise (bi)linear
    on the surface lattice) is

        f_n = 1/|V_n| ∫_{V_n} [z < h(x_h)] dV = 1/(Δx_h Δz) ∫ clamp(h(x_h) − (z_n − Δz/2), 0, Δz) dx_h,

    integrated exactly along x on each lattice segment (h linear there: with G(a) = ∫₀^a clamp(s, 0, Δz) ds,
    ∫_p^q clamp(a(x), 0, Δz) dx = (q − p)(G(a_q) − G(a_p))/(a_q − a_p)) and, in 3D, by the midpoint
    rule over ``rows`` rows along y (second order; exact where the plane does not leave the cell).
    Nodes whose scatter support (x_n ± h, the markers' tent) the surface crosses take

        ρ_n = f_n ρ̄_rock + (1 − f_n) ρ̄_air,   ρ̄_rock = ψ_n/φ_n,   ρ̄_air = (ρ_m − ψ_n)/(1 − φ_n),

    φ_n, ψ_n the scattered (same weights as ρ_m) rock indicator r and r·ρ, ρ_m the scattered density:
    ρ̄_rock, ρ̄_air are the means of the rock and of the air markers around the node. Where no
    rock (air) marker is near (φ_n (1 − φ_n) below 1e-9), ``rock`` (``air``) stands in. Other nodes
    keep ρ_m. ``fraction`` receives f_n (−1 at the nodes left alone).

    The same blend serves a viscosity scattered with a harmonic (``mode`` 1) or geometric (2) mean: it
    then acts on T(η) = 1/η or log η (what those means average arithmetically; mode 0: T(ρ) = ρ), any
    node location (x_n ± h/2 clipped to the walls), η = T⁻¹(f T̄_rock + (1 − f) T̄_air)."""
    vec, veci, _, _, _ = types(dim, scalar)
    array = wp.array(dtype=scalar)
    grid_array = wp.array(dtype=scalar, ndim=dim)
    ids = wp.array(dtype=wp.int32)
    zero, one, half = scalar(0.0), scalar(1.0), scalar(0.5)
    tiny = scalar(1.0e-9)

    @wp.func
    def forward(v: scalar, mode: int) -> scalar:
        """T(v): the quantity the scatter averages arithmetically (0: v, 1: 1/v harmonic, 2: log v geometric)."""
        if mode == 1:
            return one / v
        if mode == 2:
            return wp.log(v)
        return v

    @wp.func
    def backward(t: scalar, mode: int) -> scalar:
        if mode == 1:
            return one / t
        if mode == 2:
            return wp.exp(t)
        return t

    @wp.kernel(module="unique", enable_backward=False)
    def phase(material: ids, air: ids, values: array, mode: int, rock: array, rock_value: array):
        p = wp.tid()
        m = wp.clamp(material[p], 0, air.shape[0] - 1)
        r = wp.where(air[m] != 0, zero, one)
        rock[p] = r
        rock_value[p] = r * forward(values[p], mode)

    @wp.func
    def ramp_integral(a: scalar, depth: scalar) -> scalar:
        """G(a) = ∫₀^a clamp(s, 0, depth) ds."""
        if a <= zero:
            return zero
        if a <= depth:
            return half * a * a
        return depth * (a - half * depth)

    @wp.func
    def segment(a0: scalar, a1: scalar, length: scalar, depth: scalar) -> scalar:
        """∫ clamp(a, 0, depth) dx over a segment of ``length`` on which a goes linearly a0 → a1."""
        if wp.abs(a1 - a0) < scalar(1.0e-4) * depth:
            return length * wp.clamp(half * (a0 + a1), zero, depth)
        return length * (ramp_integral(a1, depth) - ramp_integral(a0, depth)) / (a1 - a0)

    @wp.func
    def row_height(height: array, i: int, y_row: int, fy: scalar, n: veci) -> scalar:
        """h at lattice x-node i on the row (2D: the chain; 3D: between lattice rows y_row, y_row + 1)."""
        if wp.static(dim == 2):
            return height[i]
        return (one - fy) * height[i * n[1] + y_row] + fy * height[i * n[1] + y_row + 1]

    @wp.func
    def row_integral(height: array, y_row: int, fy: scalar, xa: scalar, xb: scalar, base: scalar, depth: scalar,
                     origin: vec, spacing: vec, n: veci) -> scalar:
        """∫_{xa}^{xb} clamp(h(x) − base, 0, depth) dx along one row, exact on each lattice segment."""
        lo = origin[0]
        s = spacing[0]
        xa = wp.clamp(xa, lo, lo + scalar(n[0] - 1) * s)
        xb = wp.clamp(xb, lo, lo + scalar(n[0] - 1) * s)
        m0 = wp.clamp(int(wp.floor((xa - lo) / s)), 0, n[0] - 2)
        m1 = wp.clamp(int(wp.floor((xb - lo) / s)), 0, n[0] - 2)
        total = zero
        for m in range(m0, m1 + 1):
            x0 = lo + scalar(m) * s
            p = wp.max(xa, x0)
            q = wp.min(xb, x0 + s)
            if q > p:
                h0 = row_height(height, m, y_row, fy, n)
                h1 = row_height(height, m + 1, y_row, fy, n)
                ap = h0 + (h1 - h0) * (p - x0) / s - base
                aq = h0 + (h1 - h0) * (q - x0) / s - base
                total += segment(ap, aq, q - p, depth)
        return total

    @wp.func
    def lattice_range(x0: scalar, x1: scalar, k: int, origin: vec, spacing: vec, n: veci):
        """Lattice indices along axis k covering [x0, x1] (one beyond each end, clamped)."""
        a = wp.clamp(int(wp.floor((x0 - origin[k]) / spacing[k])), 0, n[k] - 1)
        b = wp.clamp(int(wp.ceil((x1 - origin[k]) / spacing[k])), 0, n[k] - 1)
        return a, b

    @wp.func
    def flat(i: int, j: int, n: veci) -> int:
        """Flat index of lattice point (i) in 2D, (i, j) in 3D."""
        if wp.static(dim == 2):
            return i
        return i * n[1] + j

    @wp.func
    def crosses(height: array, x: vec, h: vec, origin: vec, spacing: vec, n: veci) -> int:
        """Whether the surface passes through the tent x ± h (from the lattice points covering it: a
        superset, which is harmless, see the kernel doc)."""
        z = x[dim - 1]
        i0, i1 = lattice_range(x[0] - h[0], x[0] + h[0], 0, origin, spacing, n)
        j0 = int(0)
        j1 = int(0)
        if wp.static(dim == 3):
            j0, j1 = lattice_range(x[1] - h[1], x[1] + h[1], 1, origin, spacing, n)
        below = int(0)
        above = int(0)
        for i in range(i0, i1 + 1):
            for j in range(j0, j1 + 1):
                v = height[flat(i, j, n)]
                if v > z - h[dim - 1]:
                    above = 1
                if v < z + h[dim - 1]:
                    below = 1
        return above * below

    @wp.func
    def rock_fraction(height: array, x: vec, h: vec, rows: int, origin: vec, spacing: vec, n: veci) -> scalar:
        """f of the box x ± h/2, its horizontal extent clipped to the box's walls (nodes on a wall)."""
        depth = h[dim - 1]
        base = x[dim - 1] - half * depth
        xa = wp.max(x[0] - half * h[0], origin[0])
        xb = wp.min(x[0] + half * h[0], origin[0] + scalar(n[0] - 1) * spacing[0])
        if wp.static(dim == 2):
            return row_integral(height, 0, zero, xa, xb, base, depth, origin, spacing, n) / ((xb - xa) * depth)
        ya = wp.max(x[1] - half * h[1], origin[1])
        yb = wp.min(x[1] + half * h[1], origin[1] + scalar(n[1] - 1) * spacing[1])
        total = zero
        for r in range(rows):
            y = ya + (scalar(r) + half) * (yb - ya) / scalar(rows)
            sy = wp.clamp((y - origin[1]) / spacing[1], zero, scalar(n[1] - 1))
            y_row = wp.min(int(wp.floor(sy)), n[1] - 2)
            total += row_integral(height, y_row, sy - scalar(y_row), xa, xb, base, depth, origin, spacing, n)
        return total / (scalar(rows) * (xb - xa) * depth)

    @wp.func
    def blend(f: scalar, rho_m: scalar, phi: scalar, psi: scalar, rock: scalar, air: scalar, mode: int) -> scalar:
        t = forward(rho_m, mode)
        t_rock = wp.where(phi > tiny, psi / wp.max(phi, tiny), forward(rock, mode))
        t_air = wp.where(one - phi > tiny, (t - psi) / wp.max(one - phi, tiny), forward(air, mode))
        return backward(f * t_rock + (one - f) * t_air, mode)

    if dim == 2:
        @wp.kernel(module="unique", enable_backward=False)
        def density(height: array, origin: vec, spacing: vec, n: veci, node0: vec, h: vec, rows: int,
                    rho_m: grid_array, phi: grid_array, psi: grid_array, rock: scalar, air: scalar,
                    out: grid_array, fraction: grid_array, mode: int):
            i, j = wp.tid()
            x = vec(node0[0] + scalar(i) * h[0], node0[1] + scalar(j) * h[1])
            if crosses(height, x, h, origin, spacing, n) == 0:
                out[i, j] = rho_m[i, j]
                fraction[i, j] = scalar(-1.0)
                return
            f = rock_fraction(height, x, h, rows, origin, spacing, n)
            fraction[i, j] = f
            out[i, j] = blend(f, rho_m[i, j], phi[i, j], psi[i, j], rock, air, mode)
    else:
        @wp.kernel(module="unique", enable_backward=False)
        def density(height: array, origin: vec, spacing: vec, n: veci, node0: vec, h: vec, rows: int,
                    rho_m: grid_array, phi: grid_array, psi: grid_array, rock: scalar, air: scalar,
                    out: grid_array, fraction: grid_array, mode: int):
            i, j, k = wp.tid()
            x = vec(node0[0] + scalar(i) * h[0], node0[1] + scalar(j) * h[1], node0[2] + scalar(k) * h[2])
            if crosses(height, x, h, origin, spacing, n) == 0:
                out[i, j, k] = rho_m[i, j, k]
                fraction[i, j, k] = scalar(-1.0)
                return
            f = rock_fraction(height, x, h, rows, origin, spacing, n)
            fraction[i, j, k] = f
            out[i, j, k] = blend(f, rho_m[i, j, k], phi[i, j, k], psi[i, j, k], rock, air, mode)

    return CutCellKernels(phase, density)


for _scalar in SCALARS:
    fssa_dt_kernel(_scalar)
    for _dim in DIMS:
        surface_kernels(_dim, _scalar)
        surface_flow_kernels(_dim, _scalar)
        cut_cell_kernels(_dim, _scalar)


class TranslationModeKernels(NamedTuple):
    """The FSSA translation mode of the Schur preconditioner (:mod:`warpmic.stokes.fssa_schur`)."""

    mode: wp.Kernel
    add: wp.Kernel


@functools.cache
def translation_mode_kernels(dim: int, scalar: type) -> TranslationModeKernels:
    """``mode``: z(c) = ½ (ρ_d(c) + ρ_d(c + e_d)) at each cell c, ρ_d the FSSA density at the v_d nodes (one
    more node than cells along d), the cell's density between its two faces along d (indices in range by
    construction: c_d ≤ cells_d − 1, so c + e_d ≤ cells_d).
    ``add``: out[i] += z[i] · c[0] · e_inv[0] (flat arrays; c, e_inv 1-element device arrays)."""
    array = wp.array(dtype=scalar, ndim=dim)
    flat = wp.array(dtype=scalar)
    half = scalar(0.5)

    if dim == 2:

        @wp.kernel(module="unique", enable_backward=False)
        def mode2(rho: array, d: int, out: array):
            i, j = wp.tid()
            up = rho[i, j]
            if d == 0:
                up = rho[i + 1, j]
            else:
                up = rho[i, j + 1]
            out[i, j] = half * (rho[i, j] + up)

        mode = mode2
    else:

        @wp.kernel(module="unique", enable_backward=False)
        def mode3(rho: array, d: int, out: array):
            i, j, k = wp.tid()
            up = rho[i, j, k]
            if d == 0:
                up = rho[i + 1, j, k]
            elif d == 1:
                up = rho[i, j + 1, k]
            else:
                up = rho[i, j, k + 1]
            out[i, j, k] = half * (rho[i, j, k] + up)

        mode = mode3

    @wp.kernel(module="unique", enable_backward=False)
    def add(z: flat, c: flat, e_inv: flat, out: flat):
        i = wp.tid()
        out[i] = out[i] + z[i] * c[0] * e_inv[0]

    return TranslationModeKernels(mode, add)
