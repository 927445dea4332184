"""Heat: the energy equation on the grid and the marker temperature cycle (Gerya 2010/2019, ch. 10).

    ρ c_p DT/Dt = ∇·(k ∇T) + H                                              [W/m³]

T [K] lives on the markers, which carry the advection (D/Dt); each step the grid solves the
diffusion part over Δt at the **basic nodes** (``at="nodes"``, the cell corners; Gerya 2010 ch. 10
puts T there, so fixed-temperature walls are node values and need no ghost nodes), finite-volume
and conservative: the flux between two nodes uses the conductivity of the face between them, the
harmonic mean of the two nodal k (see :mod:`warpmic._kernels.thermal_kernels` for the stencil).
Time stepping is implicit, backward Euler (θ = 1, O(Δt)) or Crank–Nicolson (θ = ½, O(Δt²)); the
matrix-free operator is solved by Jacobi-preconditioned CG on the device (``diffusion_order=4``: a
fourth-order ∇·(k∇T) by deferred correction, an explicit source on the same operator, :class:`ThermalSolver`),
convergence checked on the device and read every ``check_every`` iterations; no convergence raises :class:`ThermalError`
with the residual history, like :class:`~warpmic.StokesError`.

Boundary conditions per side (``left``/``right`` normal to x, ``bottom``/``top`` y, ``back``/``front``
z in 3D): a number (fixed temperature), ``"insulating"`` (zero flux, the default), ``("flux", q)``
(q [W/m²] out of the box, −k ∂T/∂n) or ``("temperature", T)``. A corner node on a fixed-temperature
side is fixed; on two such sides it takes the value of the later axis (y over x, z over y).

The MIC cycle (:class:`TemperatureCycle`, run by :class:`~warpmic.Model` when the scene gives
``temperature_bc``):

1. markers → nodes, ρc_p-weighted: T⁰_n = Σ w ρc_m T_m / Σ w ρc_m (the scatter of the other fields);
2. the grid solve over Δt: T⁰ → T¹;
3. back to the markers by ``transfer``:
   ``"values"``      T_m = T¹(x_m) (smears sub-grid detail at every step),
   ``"increments"``  T_m += (T¹ − T⁰)(x_m) (Gerya eq. 10.19),
   ``"subgrid"``     (default) first relax each marker toward the nodal field with its own diffusion
   time, δT_m = (T⁰(x_m) − T_m)(1 − exp(−d Δt/Δt_diff)), Δt_diff = ρc_m / (k_m Σ_d 2/h_d²), d the
   ``subgrid_diffusion`` coefficient (default 1, Gerya's d ≈ 1), T_m += δT_m; scatter δT_m (ρc-weighted)
   to δT_n and add the remaining increment T_m += (T¹ − T⁰ − δT_n)(x_m) (Gerya eqs. 10.16-10.20).
   At a fixed-temperature node T¹ = T⁰, so the remaining increment there is −δT_n: it gives the markers beside
   the wall most of their relaxation toward the wall temperature back. ``wall_relaxation=True`` takes δT_n = 0
   at those nodes instead, so that the markers keep it (the wall is a reservoir: the heat they exchange with it
   is not the grid's to account for).

T⁰ of step 1 by ``scatter``:
   ``"plain"``    (default) T⁰ = S(T_m), the marker → node scatter alone;
   ``"debiased"`` T⁰ = S + w (S − R S), S = S(T_m) with the wall temperatures imposed, R = S∘I the round
   trip nodes → markers → nodes at the markers' places (I the bilinear gather). S is a tent-weighted mean
   over ±h: S(T) = T + ½ M T'' + O(h⁴) per axis, M = Σw d²/Σw (d the marker–node distance; 0.172 h² on a
   regular lattice of 4 a cell, h²/6 for uniform markers), and R S = S + M T'' + O(h⁴): the bilinear gather's
   own h² error, ½ d (h − d) T'', has the same tent moment as d² for uniform markers. So with w =
   ``debias_weight`` = ½ (default), ½ (S − R S) = −½ M T'' cancels S's h² term (exactly for a quadratic on a
   regular lattice; w = 1 for markers that hold the nodal field's bilinear interpolant, S = R T), with the markers' own
   distribution, also beside the walls (the bottom layer of Blankenbach 2a: plain S under-reads the wall
   flux by 4.7 % at 64², every step; the interior cools until the walls balance at a colder state, v_rms
   −10 %). No memory: nothing to checkpoint, nothing to advect. The change is 1 + w (1 − R) on S, at most
   ×(1 + w) on the shortest waves, and for w ∈ [0, 1] the marker cycle stays a contraction (R's eigenvalues
   λ are in [0, 1], and I (1 + w (1 − R)) S has λ (1 + w (1 − λ)) ∈ [0, 1]). Cost: one gather and one scatter more
   per step. Tried first and dropped (benchmarks/results/README.md, session 9): T⁰ = S + e, e = T¹ − S kept
   from the step before, which keeps the first scatter's bias in the grid and lets e grow at fixed nodes
   under a steady flow (2a 32²: max|e| 0.3).

ρc_p is ρ0 c_p (Boussinesq: the density changes only in the buoyancy, :meth:`TemperatureCycle.marker_density`).
"""

from __future__ import annotations

import math
from typing import Mapping

import numpy as np
import warp as wp

from ._kernels import thermal_kernels as K
from .grid import Grid, GridField, lattice
from .interpolation import gather, scatter
from .velocity import SIDES

__all__ = ["ThermalError", "ThermalSolver", "ThermalSolution", "TemperatureCycle", "SteadyState",
           "temperature_boundaries", "nusselt", "rotating_gaussian"]

SCHEMES = {"backward_euler": 1.0, "crank_nicolson": 0.5}
TRANSFERS = ("values", "increments", "subgrid")
# ThermalSolver(fixed_wall_rows=...): the rows beside a fixed-temperature wall of diffusion_order=4
FIXED_WALL_ROWS = {"one_sided": K.WALL_FIXED, "second_order": K.WALL_FIXED_PLAIN, "interior": K.WALL_FIXED_INTERIOR}
CORRECTION_SOURCES = ("start", "previous")  # TemperatureCycle(correction_from=...): the T of the explicit (L4 − L2) T
BUOYANCIES = ("markers", "nodes")  # TemperatureCycle(buoyancy=...): where the Boussinesq ρ(T) comes from
SCATTERS = ("plain", "debiased")


class ThermalError(RuntimeError):
    """A thermal solve that did not converge; ``residuals`` is its relative residual history."""

    def __init__(self, message: str, residuals: list[float], iterations: int) -> None:
        super().__init__(message)
        self.residuals = list(residuals)
        self.iterations = iterations


def temperature_boundaries(dim: int, bc: Mapping | None) -> dict[str, tuple[str, float]]:
    """Normalise ``bc`` to ``{side: ("temperature" | "flux", value)}`` for every side (default insulating)."""
    known = [s for pair in SIDES[:dim] for s in pair]
    bc = dict(bc or {})
    unknown = sorted(set(bc) - set(known))
    if unknown:
        raise ValueError(f"temperature_bc names unknown side(s) {unknown}; a {dim}D box has {known}")
    out = {}
    for side in known:
        rule = bc.get(side, "insulating")
        if isinstance(rule, str):
            if rule == "periodic":
                # the thermal side follows the mechanics: wm.Model refuses periodic walls (neither the
                # marker scatter nor the Stokes solve wraps), so a periodic temperature would meet a walled flow
                raise ValueError(f"temperature_bc[{side!r}] = 'periodic' is not supported: periodic walls need a "
                                 "periodic flow, and wm.Model's scatter and Stokes solve are not periodic yet; use a "
                                 "temperature, 'insulating' or ('flux', q)")
            if rule not in ("insulating", "zero_flux"):
                raise ValueError(f"temperature_bc[{side!r}] = {rule!r}: expected a temperature, 'insulating', "
                                 "('flux', q) or ('temperature', T)")
            kind, value = "flux", 0.0
        elif isinstance(rule, Mapping) and len(rule) == 1:
            kind, value = next(iter(rule.items()))
        elif isinstance(rule, (tuple, list)) and len(rule) == 2 and isinstance(rule[0], str):
            kind, value = rule
        else:
            kind, value = "temperature", rule
        if kind not in ("temperature", "flux"):
            raise ValueError(f"temperature_bc[{side!r}]: unknown kind {kind!r}, expected 'temperature' or 'flux'")
        try:
            value = float(value)
        except (TypeError, ValueError):
            raise ValueError(f"temperature_bc[{side!r}] must be a number, got {value!r}") from None
        if not math.isfinite(value):
            raise ValueError(f"temperature_bc[{side!r}] must be finite, got {value!r}")
        out[side] = (kind, value)
    return out


class ThermalSolution:
    """``temperature`` (a :class:`~warpmic.GridField` at ``"nodes"``), CG ``iterations``, relative
    ``residuals`` as checked."""

    def __init__(self, temperature: GridField, iterations: int, residuals: list[float]) -> None:
        self.temperature = temperature
        self.iterations = iterations
        self.residuals = residuals


class ThermalSolver:
    """Implicit diffusion ρc ∂T/∂t = ∇·(k∇T) + H on the basic nodes of ``grid`` (module doc).

    ``bc``: per-side thermal conditions (:func:`temperature_boundaries`); ``scheme``:
    ``"backward_euler"`` or ``"crank_nicolson"``; CG stops at ‖r‖ ≤ max(rtol ‖r₀‖, atol) (‖·‖ of
    the volume-scaled residual), ``max_iterations`` (default 10 × nodes^(1/dim) + 100), checked
    every ``check_every`` iterations.

    ``diffusion_order``: 2 (default) or 4. With 4 the implicit operator stays the second-order L2 (SPD, the
    same CG) and the fourth-order part enters as an explicit source from T⁰ (deferred correction):

        (ρc/Δt − θ L2) T¹ = (ρc/Δt + (1−θ) L2) T⁰ + (L4 − L2) T⁰ + H,

    L4 the fourth-order central ∇·(k∇T) where k is constant over the stencil, (L4 − L2) T = −k δ⁴T/(12h²) per
    axis (the one-sided rows beside fixed walls, the mirror at insulating ones, no correction where k varies or
    beside a nonzero-flux wall: :func:`warpmic._kernels.thermal_kernels.correction_kernel`). At a steady state
    (T¹ = T⁰) it solves L4 T = −H: fourth order in space, still O(Δt) (θ = 1) or O(Δt²) (θ = ½) in time. The
    steady solve (``dt`` None) iterates the correction to that fixed point (up to ``correction_sweeps``
    solves; the sweep's change of T contracts by about ⅓ each). Stability, per Fourier mode with
    s_d = sin²(ξ_d h_d/2) ∈ [0, 1], a_d = kΔt/(ρc h_d²): L2 → −4 Σ a_d s_d, L4 − L2 → −(4/3) Σ a_d s_d²,

        G = (1 − 4(1−θ) Σ a_d s_d − (4/3) Σ a_d s_d²) / (1 + 4θ Σ a_d s_d),

    always ≤ 1; for θ = 1, G ≥ −1 ⟺ 2 + 4 Σ a_d s_d (1 − s_d/3) ≥ 0, true for every Δt (the shortest wave:
    (1 − 4a/3)/(1 + 4a) → −⅓); for θ = ½ (Crank–Nicolson), G ≥ −1 ⟺ (4/3) Σ a_d s_d² ≤ 2: stable only for
    Σ_d a_d ≤ 3/2 (tests/test_thermal_fourth_order.py measures both on the shortest wave).
    ``fixed_wall_rows``: the row beside a fixed-temperature wall, ``"one_sided"`` (default; the one-sided L4 of
    T_w … T₅) or ``"second_order"`` (no correction there: L2's O(h²) truncation error in that one row adds only
    O(h⁴) to T, so the order stays 4; the implied wall flux then leans on T₁–T₃ instead of T₂–T₅) or ``"interior"``
    (no correction in the three rows beside the wall: only where the central stencil reads no node closer than
    two rows to it, so neither the wall row nor the first row, where a marker scatter is one-sided or biased,
    enters; O(h⁴) in T as for ``"second_order"``). All are
    conservative in the interior only: the wall flux the scheme implies is no longer the two-point (T_w − T₁)/h.
    """

    def __init__(self, grid: Grid, *, bc: Mapping | None = None, scheme: str = "backward_euler",
                 rtol: float = 1e-10, atol: float = 0.0, max_iterations: int | None = None,
                 check_every: int = 10, diffusion_order: int = 2, correction_sweeps: int = 100,
                 fixed_wall_rows: str = "one_sided") -> None:
        if isinstance(diffusion_order, bool) or diffusion_order not in (2, 4):
            raise ValueError(f"diffusion_order must be 2 or 4, got {diffusion_order!r}")
        if scheme not in SCHEMES:
            raise ValueError(f"unknown thermal scheme {scheme!r}: expected one of {sorted(SCHEMES)}")
        if not (rtol >= 0.0 and atol >= 0.0 and rtol + atol > 0.0):
            raise ValueError(f"rtol and atol must be non-negative, not both zero; got {rtol!r}, {atol!r}")
        self.grid = grid
        self.bc = temperature_boundaries(grid.dim, bc)
        self.scheme = scheme
        self.theta = SCHEMES[scheme]
        self.rtol, self.atol = float(rtol), float(atol)
        shape = grid.shape("nodes")
        self.size = int(np.prod(shape))
        self.max_iterations = int(max_iterations or 10 * round(self.size ** (1.0 / grid.dim)) + 100)
        self.check_every = max(1, int(check_every))
        dev, scalar = grid.device, grid.scalar
        Geometry = K.geometry_type(grid.dim, scalar)
        g = Geometry()
        strides = [int(np.prod(shape[d + 1:])) for d in range(grid.dim)]
        _, veci, _, _, _ = _types(grid)
        vec = grid.vec
        g.n = veci(*shape)
        g.stride = veci(*strides)
        g.inv_h2 = vec(*(1.0 / h**2 for h in grid.spacing))
        self.geometry = g

        fixed, value, wall = self._boundary_arrays(shape)
        self.fixed_mask = fixed
        self.fixed = wp.array(fixed.ravel().astype(np.int32), dtype=wp.int32, device=dev)
        self.fixed_value = wp.array(value.ravel().astype(grid.dtype), dtype=scalar, device=dev)
        self.wall_source = wp.array(wall.ravel().astype(grid.dtype), dtype=scalar, device=dev)
        n = self.size
        self._r, self._z, self._p, self._ap, self._inv = (wp.zeros(n, dtype=scalar, device=dev) for _ in range(5))
        self._rz, self._pap, self._rr = (wp.zeros(self.max_iterations + 2, dtype=wp.float64, device=dev) for _ in range(3))
        self._tol2 = wp.zeros(1, dtype=wp.float64, device=dev)
        self._dt = wp.zeros(1, dtype=scalar, device=dev)
        self._properties: dict[str, wp.array] = {}
        if fixed_wall_rows not in FIXED_WALL_ROWS:
            raise ValueError(f"fixed_wall_rows must be one of {FIXED_WALL_ROWS}, got {fixed_wall_rows!r}")
        self.fixed_wall_rows = fixed_wall_rows
        self.diffusion_order = int(diffusion_order)
        self.correction_sweeps = max(1, int(correction_sweeps))
        if self.diffusion_order == 4:
            self._setup_fourth_order(shape)
        self.parallel = None  # a decomposed grid (issue 14): the CG's halo exchanges and reductions over the ranks
        if grid.decomposition is not None and grid.decomposition.distributed:
            from .parallel.thermal import BlockThermal

            self.parallel = BlockThermal(self, max_iterations=max_iterations)

    # ------------------------------------------------------------------ setup
    def _setup_fourth_order(self, shape) -> None:
        """``diffusion_order=4``: the wall kinds per axis end and the corrected-source buffer."""
        grid = self.grid
        if grid.decomposition is not None:
            raise ValueError("diffusion_order=4 is not supported on a decomposed grid (its stencil reaches two "
                             "nodes, the halo is one); use diffusion_order=2")
        if min(shape) < 6:
            raise ValueError(f"diffusion_order=4 needs at least 6 nodes (5 cells) on every axis, the grid has "
                             f"{tuple(shape)} nodes")
        kinds = []
        for pair in SIDES[: grid.dim]:
            ends = []
            for side in pair:
                kind, value = self.bc[side]
                fixed = FIXED_WALL_ROWS[self.fixed_wall_rows]
                ends.append(fixed if kind == "temperature" else K.WALL_MIRROR if value == 0.0 else K.WALL_FLUX)
            kinds.append(ends)
        _, veci, _, _, _ = _types(grid)
        self._wall_lo = veci(*[e[0] for e in kinds])
        self._wall_hi = veci(*[e[1] for e in kinds])
        self._corrected = wp.zeros(self.size, dtype=grid.scalar, device=grid.device)

    def _boundary_arrays(self, shape, walls=None):
        """(fixed mask, fixed values, wall flux source −q w/(s_d h_d)) on the nodes, numpy. ``walls``: per
        axis (lower, upper), whether that end of the array is a wall of the box (default: both; a rank's
        block of a decomposed grid has walls only where it touches the box)."""
        grid = self.grid
        walls = walls or [(True, True)] * grid.dim
        fixed = np.zeros(shape, dtype=bool)
        value = np.zeros(shape)
        wall = np.zeros(shape)
        weights = [np.where(((np.arange(n) == 0) & lo) | ((np.arange(n) == n - 1) & hi), 0.5, 1.0) if n > 1 else np.ones(1)
                   for n, (lo, hi) in zip(shape, walls)]
        w = weights[0]
        for s in weights[1:]:
            w = np.multiply.outer(w, s)
        for d, pair in enumerate(SIDES[: grid.dim]):
            for end, side, present in zip((0, -1), pair, walls[d]):
                kind, v = self.bc[side]
                if not present:
                    continue
                sl = [slice(None)] * grid.dim
                sl[d] = end
                sl = tuple(sl)
                if kind == "temperature":
                    fixed[sl] = True
                    value[sl] = v
                else:
                    wall[sl] += -v * w[sl] / (0.5 * grid.spacing[d])
        wall[fixed] = 0.0
        return fixed, value, wall

    def _property(self, name: str, values) -> wp.array:
        """A flat node array of ``values`` (a number, a GridField at nodes, a numpy array of node shape)."""
        grid = self.grid
        if isinstance(values, GridField):
            if values.grid is not grid or values.at != "nodes":
                raise ValueError(f"{name} must be a field at 'nodes' on the solver's grid")
            return values.data.flatten()
        if isinstance(values, wp.array):
            return values.flatten()
        arr = np.asarray(values, dtype=np.float64)
        if arr.ndim == 0:
            if not np.isfinite(arr) or (name != "heat_source" and arr < 0):
                raise ValueError(f"{name} must be finite{'' if name == 'heat_source' else ' and non-negative'}, got {float(arr)!r}")
            out = self._properties.get(name)
            if out is None:
                out = self._properties[name] = wp.empty(self.size, dtype=grid.scalar, device=grid.device)
            out.fill_(grid.scalar(float(arr)))
            return out
        return grid.array(np.broadcast_to(arr, grid.shape("nodes")), "nodes", name=name).flatten()

    def _rate(self, dt) -> tuple[wp.array, int]:
        if dt is None:
            return self._dt, 1
        if isinstance(dt, wp.array):
            return dt, 0
        dt = float(dt)
        if not dt > 0.0:
            raise ValueError(f"dt must be positive (None for the steady equation), got {dt!r}")
        if math.isinf(dt):
            return self._dt, 1
        self._dt.fill_(self.grid.scalar(dt))
        return self._dt, 0

    # ------------------------------------------------------------------ operator and solve
    def correction(self, temperature: GridField, *, conductivity=1.0, heat_source=0.0,
                   out: wp.array | None = None) -> wp.array:
        """``diffusion_order=4``'s source H + (L4 − L2) T [W/m³] at the nodes (flat; H at fixed nodes),
        from ``temperature`` (module doc of :func:`~warpmic._kernels.thermal_kernels.correction_kernel`)."""
        grid = self.grid
        if self.diffusion_order != 4:
            raise ValueError("correction() belongs to diffusion_order=4")
        k = self._property("conductivity", conductivity)
        source = self._property("heat_source", heat_source)
        out = self._corrected if out is None else out
        wp.launch(K.correction_kernel(grid.dim, grid.scalar), dim=self.size,
                  inputs=[temperature.data.flatten(), k, self.fixed, self._wall_lo, self._wall_hi, self.geometry,
                          source, out], device=grid.device)
        return out

    def apply(self, x: GridField, dt=None, *, density_heat_capacity=1.0, conductivity=1.0) -> GridField:
        """A x of the θ-scheme (identity rows at fixed-temperature nodes), for tests."""
        grid = self.grid
        operator = K.cg_kernels(grid.dim, grid.scalar).operator
        rhocp = self._property("density_heat_capacity", density_heat_capacity)
        k = self._property("conductivity", conductivity)
        dt_arr, steady = self._rate(dt)
        out = GridField(grid, "nodes")
        wp.launch(operator, dim=self.size, inputs=[x.data.flatten(), rhocp, k, self.fixed, dt_arr, steady,
                                                   grid.scalar(self.theta), self.geometry, out.data.flatten()],
                  device=grid.device)
        return out

    def solve(self, temperature: GridField, dt=None, *, density_heat_capacity=1.0, conductivity=1.0,
              heat_source=0.0, out: GridField | None = None, guess: GridField | None = None,
              correction_source: GridField | None = None) -> ThermalSolution:
        """T¹ from T⁰ = ``temperature`` over ``dt`` [s] (a number, a 1-element device array, or None /
        inf for the steady equation ∇·(k∇T) + H = 0).

        ``density_heat_capacity`` ρc_p [J/(m³ K)], ``conductivity`` k [W/(m K)], ``heat_source`` H
        [W/m³]: numbers or fields at ``"nodes"``. ``out``: the field to write (may be ``temperature``).
        ``correction_source`` (``diffusion_order=4``, a time step): the T [K] the explicit (L4 − L2) T is
        taken from instead of T⁰, e.g. the last step's solution (:class:`TemperatureCycle`'s
        ``correction_from="previous"``); read before ``out`` is written, so it may be ``out``.
        """
        grid = self.grid
        if temperature.grid is not grid or temperature.at != "nodes":
            raise ValueError("temperature must be a field at 'nodes' on the solver's grid")
        rhocp = self._property("density_heat_capacity", density_heat_capacity)
        k = self._property("conductivity", conductivity)
        source = self._property("heat_source", heat_source)
        dt_arr, steady = self._rate(dt)
        if self.diffusion_order == 2:
            if correction_source is not None:
                raise ValueError("correction_source belongs to diffusion_order=4")
            return self._solve(temperature, dt_arr, steady, rhocp, k, source, out, guess)
        if correction_source is not None and (correction_source.grid is not grid or correction_source.at != "nodes"):
            raise ValueError("correction_source must be a field at 'nodes' on the solver's grid")
        corrected = self.correction(temperature if correction_source is None else correction_source, conductivity=k,
                                    heat_source=source)
        solution = self._solve(temperature, dt_arr, steady, rhocp, k, corrected, out, guess)
        if not steady:
            return solution
        # the steady equation: sweep the correction to its fixed point L4 T = −H (class doc)
        out = solution.temperature
        previous = wp.clone(out.data)
        iterations = solution.iterations
        for sweep in range(1, self.correction_sweeps + 1):
            self.correction(out, conductivity=k, heat_source=source, out=corrected)
            solution = self._solve(out, dt_arr, steady, rhocp, k, corrected, out, None)
            iterations += solution.iterations
            now = out.data.numpy()
            change = float(np.max(np.abs(now - previous.numpy())))
            if change <= max(self.rtol, 1e-14) * max(float(np.max(np.abs(now))), 1e-300):
                return ThermalSolution(out, iterations, solution.residuals)
            wp.copy(previous, out.data)
        raise ThermalError(f"the steady fourth-order correction did not settle in {self.correction_sweeps} sweeps "
                           f"(last change of T {change:.3e})", solution.residuals, iterations)

    def _solve(self, temperature: GridField, dt_arr: wp.array, steady: int, rhocp: wp.array, k: wp.array,
               source: wp.array, out: GridField | None, guess: GridField | None) -> ThermalSolution:
        """The CG of :meth:`solve` with the nodal arrays ready."""
        grid = self.grid
        cg = K.cg_kernels(grid.dim, grid.scalar)
        theta = grid.scalar(self.theta)
        dev, n, g = grid.device, self.size, self.geometry
        t_old = temperature.data.flatten()
        # the old field is read by the right-hand side: keep it when writing in place
        if out is None:
            out = GridField(grid, "nodes")
        if out.data.ptr == temperature.data.ptr:
            t_old = wp.clone(t_old)
        x = out.data.flatten()
        wp.copy(x, (guess or temperature).data.flatten())
        wp.launch(cg.impose, dim=n, inputs=[x, self.fixed, self.fixed_value], device=dev)
        par, fixed = self.parallel, self.fixed  # a decomposed grid: the halo nodes are rows of the neighbours' CG
        if par is not None:
            fixed = par.fixed
            par.exchange(out.data)
        for a in (self._rz, self._pap, self._rr):
            a.zero_()
        r, z, p, ap, inv = self._r, self._z, self._p, self._ap, self._inv
        rz, pap, rr, tol2 = self._rz, self._pap, self._rr, self._tol2
        # the CG kernels reduce their dot products per block: whole blocks of threads (K.padded)
        m, block = K.padded(n), K.CG_BLOCK
        wp.launch(cg.start, dim=m, inputs=[t_old, x, rhocp, k, source, self.wall_source, fixed, dt_arr, steady,
                                           theta, g, r, z, p, inv, rz, rr, n], device=dev, block_dim=block)
        if par is not None:
            par.reduce(0, rz, rr)
        wp.launch(cg.tolerance, dim=1, inputs=[rr, self.rtol**2, self.atol**2, tol2], device=dev)
        it = 0
        while True:
            history = rr.numpy()[: it + 1]
            limit = float(tol2.numpy()[0])
            done = np.nonzero(history <= limit)[0]
            if done.size:
                iterations = int(done[0])
                break
            if it >= self.max_iterations:
                r0 = math.sqrt(history[0]) or 1.0
                residuals = [math.sqrt(v) / r0 for v in history]
                raise ThermalError(
                    f"thermal CG did not converge in {self.max_iterations} iterations (rtol {self.rtol:g}, "
                    f"atol {self.atol:g}): relative residual {residuals[-1]:.3e}; history "
                    f"{', '.join(f'{v:.2e}' for v in residuals[:: max(1, len(residuals) // 8)])}",
                    residuals, it)
            for _ in range(min(self.check_every, self.max_iterations - it)):
                if par is not None:
                    par.exchange(p, layers=1)
                wp.launch(cg.matvec, dim=m, inputs=[it, p, rhocp, k, fixed, dt_arr, steady, theta, g, ap, pap, rr, tol2, n],
                          device=dev, block_dim=block)
                if par is not None:
                    par.reduce(it, pap)
                wp.launch(cg.update, dim=m, inputs=[it, x, r, z, p, ap, inv, rz, pap, rr, tol2, n], device=dev,
                          block_dim=block)
                if par is not None:
                    par.reduce(it + 1, rz, rr)
                wp.launch(cg.direction, dim=n, inputs=[it, p, z, rz, rr, tol2], device=dev)
                it += 1
        if par is not None:
            par.exchange(out.data)
        history = rr.numpy()[: iterations + 1]
        r0 = math.sqrt(history[0]) or 1.0
        return ThermalSolution(out, iterations, [math.sqrt(v) / r0 for v in history])


def _types(grid: Grid):
    from ._kernels.lattice import types

    return types(grid.dim, grid.scalar)


def nusselt(temperature: GridField, *, temperature_difference: float = 1.0,
            out: dict[str, wp.array] | None = None) -> dict[str, wp.array]:
    """Nusselt numbers at the top and bottom walls and the volume-mean temperature, as 1-element
    float64 device arrays ``{"nusselt", "nusselt_bottom", "mean_temperature"}``:

        Nu = −(H / ΔT) (1/A) ∫_wall ∂T/∂z dA          (vertical axis: the last one; H its extent)

    ∂T/∂z as the finite-volume flux between the wall node and the next one (see
    :func:`warpmic._kernels.thermal_kernels.nusselt_kernels` for why not a 3-point formula), the
    wall integral by the trapezoidal rule.
    """
    grid = temperature.grid
    if grid.decomposition is not None and grid.decomposition.distributed:  # over the ranks' owned nodes (issue 14)
        from .parallel.thermal import nusselt as block_nusselt

        return block_nusselt(temperature, temperature_difference=temperature_difference, out=out)
    dev = grid.device
    out = {} if out is None else out  # filled in place: a model's counters dict
    for name in ("nusselt", "nusselt_bottom", "mean_temperature"):
        if name not in out:
            out[name] = wp.zeros(1, dtype=wp.float64, device=dev)
    shape = grid.shape("nodes")
    g = K.geometry_type(grid.dim, grid.scalar)()
    _, veci, _, _, _ = _types(grid)
    g.n = veci(*shape)
    g.stride = veci(*[int(np.prod(shape[d + 1:])) for d in range(grid.dim)])
    g.inv_h2 = grid.vec(*(1.0 / h**2 for h in grid.spacing))
    sums, finish = K.nusselt_kernels(grid.dim, grid.scalar)
    acc = wp.zeros(3, dtype=wp.float64, device=dev)
    wp.launch(sums, dim=int(np.prod(shape)), inputs=[temperature.data.flatten(), g, acc], device=dev)
    area = float(np.prod(grid.cells[:-1]))
    height = grid.extent[-1]
    scale = height / (grid.spacing[-1] * temperature_difference)
    wp.launch(finish, dim=1, inputs=[acc, scale, float(grid.cell_count), area, out["nusselt"], out["nusselt_bottom"],
                                     out["mean_temperature"]], device=dev)
    return out


class TemperatureCycle:
    """The marker temperature cycle of one MIC step (module doc), for :class:`~warpmic.Model`.

    ``markers[field]`` holds T; ``materials`` give ρ (ρ0), c_p, k, H (default 0), α and the
    reference temperature T0 (Boussinesq). ``bc``: the thermal walls (:func:`temperature_boundaries`);
    ``transfer``: ``"subgrid"`` (default), ``"increments"`` or ``"values"``; ``subgrid_diffusion``: d;
    ``scheme``, ``rtol``, ``atol``, ``max_iterations``, ``check_every``, ``diffusion_order``,
    ``fixed_wall_rows``: :class:`ThermalSolver`.
    ``counters``: a dict that receives the 1-element float64 device arrays ``nusselt``,
    ``nusselt_bottom``, ``mean_temperature`` (updated each step, from T¹), and with ``scatter="debiased"``
    ``scatter_correction``, max|w (S − R S)| [K] over the nodes, the step's largest T⁰ correction.
    ``scatter``: how T⁰ is read from the markers, ``"plain"`` (default) or ``"debiased"`` (module doc), with
    ``debias_weight`` w in T⁰ = S + w (S − R S): ½ (default) for markers that hold the field itself, 1 for
    markers that hold its bilinear interpolant (then S = R T); in [0, 1], where the marker cycle is a contraction.
    ``wall_relaxation``: keep the subgrid relaxation of the markers beside fixed-temperature walls (module doc).
    ``correction_from`` (``diffusion_order=4``): the nodal T the explicit fourth-order part (L4 − L2) T is taken
    from, ``"start"`` (default: this step's marker scatter T⁰) or ``"previous"`` (the last step's grid solution
    T¹, :attr:`temperature`, with the wall values imposed): the step solves

        (ρc/Δt − L2) T¹ = ρc/Δt T⁰ + (L4 − L2) T¹_prev + H,

    which at a steady state (T¹ = T¹_prev) is still L4 T = −H, but whose explicit part no longer reads the
    re-scattered markers (their smoothing beside the walls, a relative O(h²) error of δ⁴T⁰ in the boundary
    layers, enters the source with the weights 9/12 … 1/12 of the wall rows every step). The lag is one step:
    an O(Δt) change of an O(h²) source. (Blankenbach 2a at 64², flow frozen: no change against ``"start"``,
    benchmarks/results/README.md, session 11.)
    ``buoyancy``: where :class:`~warpmic.Model` takes the Boussinesq density ρ0 (1 − α (T − T0)) of the Stokes
    solve from, ``"markers"`` (default: ρ_m of each marker's T, scattered to the velocity nodes) or ``"nodes"``
    (:meth:`nodal_density`: from the cycle's own T⁰, the ``scatter`` of the markers where they are, walls
    imposed, averaged to the velocity nodes; one material's ρ0, α, T0, or several with the same ones). The plain
    tent scatter of ρ_m smooths the thin boundary layers' buoyancy as the plain scatter smooths their T⁰; with
    ``"nodes"`` the flow is driven by the T the energy equation sees (as an Eulerian scheme's is); the step then
    reuses that T⁰ (no second scatter).
    ``shear_heating``: add H_s = 2η ε̇'_ij ε̇'_ij to H, ``adiabatic_heating``: add H_a = α ρ0 T⁰ (v·g)
    (T in kelvin; explicit, from T⁰), each from the flow and viscosity :meth:`step` is given
    (:mod:`warpmic.heating`).
    """

    def __init__(self, grid: Grid, markers, materials, *, bc: Mapping | None = None, transfer: str = "subgrid",
                 subgrid_diffusion: float = 1.0, field: str = "T", counters: dict | None = None,
                 shear_heating: bool = False, adiabatic_heating: bool = False, scatter: str = "plain",
                 debias_weight: float = 0.5, wall_relaxation: bool = False, correction_from: str = "start",
                 buoyancy: str = "markers", **solver_options) -> None:
        from .materials import MaterialError

        if transfer not in TRANSFERS:
            raise ValueError(f"unknown temperature transfer {transfer!r}: expected one of {TRANSFERS}")
        if scatter not in SCATTERS:
            raise ValueError(f"unknown temperature scatter {scatter!r}: expected one of {SCATTERS}")
        weight = float(debias_weight)
        if not 0.0 <= weight <= 1.0:  # above 1 the marker cycle's I (1 + w (1 − R)) S can exceed 1 (module doc)
            raise ValueError(f"debias_weight must be in [0, 1], got {debias_weight!r}")
        d = float(subgrid_diffusion)
        if not (math.isfinite(d) and d >= 0.0):
            raise ValueError(f"subgrid_diffusion must be a non-negative number, got {subgrid_diffusion!r}")
        if field not in markers:
            raise ValueError(f"a scene with temperature_bc needs the marker temperatures: markers.add_field({field!r}, T)")
        self.grid, self.markers, self.materials = grid, markers, materials
        self.field, self.transfer, self.subgrid_diffusion = field, transfer, d
        for name, flag in (("shear_heating", shear_heating), ("adiabatic_heating", adiabatic_heating),
                           ("wall_relaxation", wall_relaxation)):
            if not isinstance(flag, (bool, np.bool_)):
                raise ValueError(f"{name} must be True or False, got {flag!r}")
        self.shear_heating, self.adiabatic_heating = bool(shear_heating), bool(adiabatic_heating)
        self.wall_relaxation = bool(wall_relaxation)
        self._heating_cache: dict = {}
        self.solver = ThermalSolver(grid, bc=bc, **solver_options)
        if correction_from not in CORRECTION_SOURCES:
            raise ValueError(f"unknown correction_from {correction_from!r}: expected one of {CORRECTION_SOURCES}")
        if correction_from != "start" and self.solver.diffusion_order != 4:
            raise ValueError(f"correction_from={correction_from!r} belongs to diffusion_order=4 (the explicit "
                             f"fourth-order part); this cycle has diffusion_order={self.solver.diffusion_order}")
        self.correction_from = correction_from
        missing = [m.name for m in materials if m.heat_capacity is None or m.thermal_conductivity is None]
        if missing:
            raise MaterialError(f"material(s) {missing} need thermal_conductivity and heat_capacity in a scene with temperature")
        rho = materials.values("density")
        rhocp = rho * materials.values("heat_capacity")
        tables = {
            "rhocp": rhocp,
            "conductivity": materials.values("thermal_conductivity"),
            "heat_source": np.nan_to_num(materials.values("radiogenic_heat"), nan=0.0),
            "density": rho,
            "expansion": np.nan_to_num(materials.values("thermal_expansion"), nan=0.0),
            "reference": np.array([getattr(m, "reference_temperature", None) or 0.0 for m in materials]),
        }
        if np.any(rhocp <= 0.0):
            bad = [m.name for m, v in zip(materials, rhocp) if v <= 0.0]
            raise MaterialError(f"material(s) {bad}: ρ c_p must be positive in a scene with temperature")
        self._uniform = {name: bool(np.all(v == v[0])) for name, v in tables.items()}
        if buoyancy not in BUOYANCIES:
            raise ValueError(f"unknown buoyancy {buoyancy!r}: expected one of {BUOYANCIES}")
        varying = [name for name in ("density", "expansion", "reference") if not self._uniform[name]]
        if buoyancy == "nodes" and varying:
            raise ValueError(f"buoyancy='nodes' needs one ρ0, α and reference temperature for every material; "
                             f"materials {[m.name for m in materials]} differ in {varying} (use buoyancy='markers')")
        if buoyancy == "nodes" and grid.decomposition is not None and grid.decomposition.distributed:
            raise ValueError("buoyancy='nodes' is not supported on a decomposed grid (a block's velocity nodes at its "
                             "edges need the neighbour's T⁰); use buoyancy='markers'")
        self.buoyancy = buoyancy
        self._tables = {name: wp.array(v.astype(grid.dtype), dtype=grid.scalar, device=grid.device) for name, v in tables.items()}
        self._values = {name: float(v[0]) for name, v in tables.items()}
        bcs = self.solver.bc
        vertical = SIDES[grid.dim - 1]
        fixed = [bcs[s][1] for s in vertical if bcs[s][0] == "temperature"]
        self.temperature_difference = (fixed[0] - fixed[1]) if len(fixed) == 2 and fixed[0] != fixed[1] else 1.0
        self.counters = nusselt(GridField(grid, "nodes"), out=counters if counters is not None else {})
        self.scatter, self.debias_weight = scatter, weight
        if scatter == "debiased":
            self.counters.setdefault("scatter_correction", wp.zeros(1, dtype=wp.float64, device=grid.device))
        self._marker: dict[str, wp.array] = {}
        self._nodal: dict[str, GridField] = {}
        self._start_made = False  # nodal_density made the coming step's T⁰ (buoyancy="nodes")
        self._unknown = wp.zeros(3, dtype=wp.int32, device=grid.device)
        self.temperature = GridField(grid, "nodes")
        """T [K] at the basic nodes: after each step the grid solution T¹, before the first the marker scatter."""
        self.last_solution: ThermalSolution | None = None
        self.check_markers()
        self._to_nodes(self.temperature)
        if self.temperature.empty_nodes:
            raise ValueError(f"{self.temperature.empty_nodes} temperature node(s) have no marker near them; "
                             "fill the box with markers (wm.Markers.fill) or use more markers per cell")

    # ------------------------------------------------------------------ marker properties
    @property
    def buoyant(self) -> bool:
        """Whether the temperature changes the density (some material has α ≠ 0)."""
        return bool(np.any(self.materials.values("thermal_expansion")[~np.isnan(self.materials.values("thermal_expansion"))] != 0.0))

    def check_markers(self) -> None:
        """Raise ValueError when a marker temperature is NaN or infinite (one host read)."""
        count = K.field_kernels(self.grid.scalar).count_nonfinite
        bad = wp.zeros(1, dtype=wp.int32, device=self.grid.device)
        if self.markers.count:
            wp.launch(count, dim=self.markers.count, inputs=[self.markers[self.field], bad], device=self.grid.device)
        n = int(bad.numpy()[0])
        if n:
            raise ValueError(f"{n} marker temperature(s) in markers[{self.field!r}] are NaN or infinite")

    def _per_marker(self, name: str) -> wp.array:
        """The material table ``name`` read at each marker (device lookup)."""
        from ._kernels.material_kernels import property_kernel

        markers, grid = self.markers, self.grid
        out = self._marker.get(name)
        if out is None or out.shape != (markers.count,):
            out = self._marker[name] = wp.empty(markers.count, dtype=grid.scalar, device=grid.device)
        if markers.count:
            wp.launch(property_kernel(grid.scalar), dim=markers.count,
                      inputs=[markers.material, self._tables[name], out, self._unknown], device=grid.device)
        return out

    def _scratch(self, name: str) -> wp.array:
        out = self._marker.get(name)
        if out is None or out.shape != (self.markers.count,):
            out = self._marker[name] = wp.empty(self.markers.count, dtype=self.grid.scalar, device=self.grid.device)
        return out

    def marker_density(self, *, out: wp.array | None = None) -> wp.array:
        """Boussinesq ρ_m = ρ0 (1 − α (T_m − T0)) [kg/m³] of each marker's material."""
        markers, grid = self.markers, self.grid
        if out is None or out.shape != (markers.count,):
            out = wp.empty(markers.count, dtype=grid.scalar, device=grid.device)
        if markers.count:
            kernel = K.marker_physics_kernels(grid.scalar).boussinesq
            t = self._tables
            wp.launch(kernel, dim=markers.count, inputs=[markers.material, markers[self.field], t["density"],
                                                         t["expansion"], t["reference"], out], device=grid.device)
        return out

    def nodal_density(self, fields: dict, gravity) -> dict:
        """``buoyancy="nodes"``: overwrite ``fields[at]`` (the velocity nodes along which ``gravity`` acts, GridFields)
        with ρ0 (1 − α (T̄ − T0)) [kg/m³], T̄ the mean of the basic nodes around each velocity node of T⁰ =
        :meth:`start` at the markers' present places (:func:`~warpmic._kernels.thermal_kernels.nodal_boussinesq_kernel`).
        Returns ``fields``. That T⁰ is also the next :meth:`step`'s (made once a step): call this with the markers
        where the step will find them (the Model's stage order: density before the temperature stage, advection
        after)."""
        grid = self.grid
        start = self.start(self._nodal_scratch("old"))
        self._start_made = True
        kernel = K.nodal_boussinesq_kernel(grid.dim, grid.scalar)
        v = self._values
        for d, at in enumerate(("vx", "vy", "vz")[: grid.dim]):
            field = fields.get(at)
            if gravity[d] == 0.0 or not isinstance(field, GridField):
                continue
            wp.launch(kernel, dim=field.data.shape, device=grid.device,
                      inputs=[start.data, d, grid.scalar(v["density"]), grid.scalar(v["expansion"]),
                              grid.scalar(v["reference"]), field.data])
        return fields

    def _nodal_scratch(self, name: str) -> GridField:
        """The cycle's own nodal field ``name``, made on first use and kept (its values are the last step's)."""
        field = self._nodal.get(name)
        if field is None:
            field = self._nodal[name] = GridField(self.grid, "nodes")
        return field

    def _nodal_field(self, name: str, values, *, weights: GridField | None = None) -> GridField:
        """Scatter marker ``values`` to the nodes; with ``weights`` (Σwρc at the nodes) the ρc-weighted
        mean Σ w ρc B / Σ w ρc, from the scatter of ρc B."""
        markers, grid = self.markers, self.grid
        field = self._nodal.get(name)
        if weights is None:
            self._nodal[name] = scatter(markers, values, at="nodes", out=field, check=False)
            return self._nodal[name]
        fields = K.field_kernels(grid.scalar)
        ratio, product = fields.ratio, fields.product
        weighted = self._scratch("weighted")
        if markers.count:
            wp.launch(product, dim=markers.count, inputs=[values, self._marker["rhocp"], weighted], device=grid.device)
        num = self._nodal[name + "*rhocp"] = scatter(markers, weighted, at="nodes", out=self._nodal.get(name + "*rhocp"), check=False)
        field = self._nodal[name] = field or GridField(grid, "nodes")
        wp.launch(ratio, dim=self.solver.size, inputs=[num.data.flatten(), weights.data.flatten(), field.data.flatten()],
                  device=grid.device)
        field.empty_count = num.empty_count
        return field

    def _to_nodes(self, out: GridField) -> None:
        """Step 1: T⁰ at the nodes (ρc-weighted) and the nodal ρc, k, H (numbers when uniform)."""
        t_markers = self.markers[self.field]
        self._properties = {}
        weights = None
        for name in ("rhocp", "conductivity", "heat_source"):
            if self._uniform[name]:
                self._properties[name] = self._values[name]
            else:
                self._properties[name] = self._nodal_field(name, self._per_marker(name))
        if not self._uniform["rhocp"]:
            weights = self._properties["rhocp"]
        field = self._nodal_field("T0", t_markers, weights=weights)
        wp.copy(out.data, field.data)
        out.empty_count = field.empty_count

    # ------------------------------------------------------------------ the step
    def _heat(self, old: GridField, velocity, viscosity, gravity):
        """H at the nodes: the radiogenic H, plus shear and adiabatic heating where switched on."""
        from .heating import adiabatic_heating, shear_heating

        base = self._properties["heat_source"]
        if not (self.shear_heating or self.adiabatic_heating):
            return base
        if velocity is None or (self.shear_heating and viscosity is None) or (self.adiabatic_heating and gravity is None):
            raise ValueError("shear/adiabatic heating needs the step's velocity, viscosity and gravity: "
                             "TemperatureCycle.step(dt, velocity=..., viscosity=..., gravity=...)")
        grid = self.grid
        heat = self._nodal_scratch("heat")
        if isinstance(base, GridField):
            wp.copy(heat.data, base.data)
        else:
            heat.data.fill_(grid.scalar(float(base)))
        if self.shear_heating:
            shear_heating(velocity, viscosity, out=heat, add=True, _cache=self._heating_cache)
        if self.adiabatic_heating:
            if self._uniform["density"] and self._uniform["expansion"]:
                coefficient = self._values["density"] * self._values["expansion"]
            else:
                product = K.field_kernels(grid.scalar).product
                values = self._scratch("expansion_density")
                if self.markers.count:
                    wp.launch(product, dim=self.markers.count,
                              inputs=[self._per_marker("density"), self._per_marker("expansion"), values], device=grid.device)
                coefficient = self._nodal_field("expansion_density", values)
            adiabatic_heating(old, velocity, gravity, expansion_density=coefficient, out=heat, add=True,
                              _cache=self._heating_cache)
        return heat

    def start(self, out: GridField) -> GridField:
        """Step 1 of the cycle into ``out`` (a field at ``"nodes"``): T⁰ [K] from the markers where they are now,
        by ``scatter`` (module doc), the wall temperatures imposed; also the nodal ρc, k, H of the step."""
        grid = self.grid
        self._to_nodes(out)
        # T⁰ takes the wall temperatures first (as Gerya's codes do): otherwise a wall node's increment
        # T_wall − (marker mean near the wall) pulls the markers beside it to the wall value each step
        # (a too-thin boundary layer, Nu −18 % at 32² in Blankenbach 1a); the subgrid relaxation then
        # brings them toward the wall temperature at their own diffusion rate instead
        wp.launch(K.cg_kernels(grid.dim, grid.scalar).impose, dim=self.solver.size,
                  inputs=[out.data.flatten(), self.solver.fixed, self.solver.fixed_value], device=grid.device)
        if self.scatter == "debiased":
            self._debias(out)
        return out

    def step(self, dt: wp.array | float, *, velocity=None, viscosity=None, gravity=None) -> ThermalSolution:
        """One temperature cycle over ``dt`` [s] (module doc): markers → T⁰ → solve → T¹ → markers.

        ``velocity`` (a :class:`~warpmic.Velocity`), ``viscosity`` (a number or fields by location, as
        the Stokes solve takes it) and ``gravity``: the flow of the step, read only by shear and
        adiabatic heating."""
        markers = self.markers
        # T⁰: made by nodal_density for this step's buoyancy (the markers not moved since), else here
        old = self._nodal_scratch("old") if self._start_made else self.start(self._nodal_scratch("old"))
        self._start_made = False
        p = self._properties
        heat = self._heat(old, velocity, viscosity, gravity)
        previous = None
        if self.correction_from == "previous":  # the last T¹ (before the first step the marker scatter), walls imposed
            previous = self._nodal_scratch("previous")
            wp.copy(previous.data, self.temperature.data)
            wp.launch(K.cg_kernels(self.grid.dim, self.grid.scalar).impose, dim=self.solver.size, device=self.grid.device,
                      inputs=[previous.data.flatten(), self.solver.fixed, self.solver.fixed_value])
        solution = self.solver.solve(old, dt, density_heat_capacity=p["rhocp"], conductivity=p["conductivity"],
                                     heat_source=heat, out=self.temperature, correction_source=previous)
        self.last_solution = solution
        if self.transfer == "values":
            gather(self.temperature, markers, self.field)
        elif self.transfer == "increments":
            gather(self.temperature, markers, self.field, old=old)
        else:
            self._subgrid(old, dt)
        nusselt(self.temperature, temperature_difference=self.temperature_difference, out=self.counters)
        return solution

    def _debias(self, start: GridField) -> None:
        """``scatter="debiased"``: T⁰ += w (T⁰ − R T⁰) at the free nodes, R T⁰ the ρc-weighted scatter of T⁰
        gathered to the markers (module doc); ``start`` holds S with the wall values imposed."""
        from ._kernels.interpolation_kernels import SET, transfer_kernels

        grid, markers = self.grid, self.markers
        at_markers = self._scratch("round_trip")
        if markers.count:
            wp.launch(transfer_kernels(grid.dim, grid.scalar).gather, dim=markers.count, device=grid.device,
                      inputs=[lattice(grid, "nodes"), markers.positions, start.data, start.data, SET, at_markers])
        smoothed = self._nodal_scratch("round_trip")
        wp.copy(smoothed.data, start.data)  # a node no marker reaches keeps T⁰: no correction there
        weights = None if self._uniform["rhocp"] else self._properties["rhocp"]
        smoothed = self._nodal_field("round_trip", at_markers, weights=weights)
        largest = self.counters["scatter_correction"]
        largest.zero_()
        wp.launch(K.field_kernels(grid.scalar).sharpen, dim=self.solver.size, device=grid.device,
                  inputs=[start.data.flatten(), smoothed.data.flatten(), self.solver.fixed,
                          grid.scalar(self.debias_weight), largest])

    def _subgrid(self, old: GridField, dt) -> None:
        """Gerya's subgrid diffusion, then the remaining increment (module doc, ``"subgrid"``)."""
        grid, markers = self.grid, self.markers
        if not isinstance(dt, wp.array):
            dt = wp.full(1, grid.scalar(float(dt)), dtype=grid.scalar, device=grid.device)
        rhocp = self._per_marker("rhocp")
        k = self._per_marker("conductivity")
        delta = self._scratch("delta")
        if markers.count:
            wp.launch(K.subgrid_kernel(grid.dim, grid.scalar), dim=markers.count,
                      inputs=[lattice(grid, "nodes"), markers.positions, old.data, rhocp, k, dt,
                              grid.scalar(self.subgrid_diffusion), markers[self.field], delta], device=grid.device)
        weights = None if self._uniform["rhocp"] else self._properties["rhocp"]
        delta_nodes = self._nodal_field("delta", delta, weights=weights)
        # T⁰ + δT_n: what the gather subtracts, so that the markers get T¹ − T⁰ − δT_n
        shifted = self._nodal_scratch("shifted")
        wp.launch(K.field_kernels(grid.scalar).axpy, dim=self.solver.size,
                  inputs=[old.data.flatten(), delta_nodes.data.flatten(), shifted.data.flatten()], device=grid.device)
        if self.wall_relaxation:  # no −δT_n at the fixed nodes: the relaxation toward the wall value stays
            wp.launch(K.cg_kernels(grid.dim, grid.scalar).impose, dim=self.solver.size,
                      inputs=[shifted.data.flatten(), self.solver.fixed, self.solver.fixed_value], device=grid.device)
        gather(self.temperature, markers, self.field, old=shifted)


class SteadyState:
    """A stop test for a convecting run: steady when the Nusselt number (top) and v_rms no longer change.

    ``window = 1``: both change by less than ``tol`` (relative, |ΔX|/|X|) from one step to the next,
    ``patience`` steps in a row. ``window = W > 1``: the means of the last w steps and of the w
    before differ by less than ``tol`` (relative), w = max(W, ``fraction`` × steps so far): for MIC
    runs, where the marker scatter makes Nu and v_rms jitter from step to step (~1e-4 … 1e-3
    relative at 32², 16 markers per cell) while their means settle. ``fraction`` > 0 lets the
    windows grow with the run, so that a slow drift (Blankenbach 1b and 2a, whose early steps are
    short) is not taken for a steady state: with W = 100 alone, 1b stopped at t = 0.063 and 2a at
    t = 0.030 at 32², far from steady.

    ``span`` > 0 [s, model time]: every window also covers at least this much model time, and the test
    compares the last **three** windows: steady when the newest mean differs from both earlier ones by
    less than ``tol``. Windows counted in steps make the test's accuracy depend on Δt: a pattern that
    drifts with a time constant τ stops with a remaining error of about tol τ / (w Δt), and a mean
    at a turning point (Nu overshooting, then falling back) passes two windows on either side of it.
    Measured on Busse et al.'s 3D case 1a (16 × 10 × 16): with 100-step windows (0.04 of a
    diffusion time) the run stopped at t = 0.19 with Nu +8.4 % and the cross-roll ratio at 1.4,
    just past Nu's overshoot; an Eulerian solve of the same grid reaches its steady state only after
    t ≈ 2-3, Nu and v_rms moving by 3-4 % on the way (benchmarks/results/README.md).

    As a Simulation callback, ``wm.Simulation(model, callbacks=[SteadyState(1e-4, window=100)],
    stop_iteration=N)`` ends the run (by setting ``sim.stop_iteration`` to the current step) once
    steady; ``reached``, ``reason`` and ``values`` (the last means) tell. One host read of two
    scalars per call.
    """

    def __init__(self, tol: float, *, window: int = 1, patience: int = 3, fraction: float = 0.0,
                 span: float = 0.0) -> None:
        if not tol > 0.0:
            raise ValueError(f"the steady-state tolerance must be positive, got {tol!r}")
        if int(window) < 1 or int(patience) < 1:
            raise ValueError(f"window and patience must be positive, got {window!r}, {patience!r}")
        if not 0.0 <= fraction < 0.5:
            raise ValueError(f"fraction must be in [0, 0.5), got {fraction!r}")
        if not (math.isfinite(span) and span >= 0.0):
            raise ValueError(f"span must be a non-negative model time, got {span!r}")
        self.tol, self.window, self.patience, self.fraction = float(tol), int(window), int(patience), float(fraction)
        self.span = float(span)
        self._samples: list[tuple[float, float]] = []
        self._times: list[float] = []
        self._calm = 0
        self.reached = False
        self.reason: str | None = None
        self.values: tuple[float, float] | None = None

    def change(self, model) -> float:
        """Read Nu and v_rms now; the relative change of their (window) means, inf until known."""
        nu = float(model.counters["nusselt"].numpy()[0])
        v = math.sqrt(float(model.vrms().numpy()[0]) / model.grid.cell_count)
        self._samples.append((nu, v))
        w = max(self.window, int(self.fraction * len(self._samples)))
        count = 2
        if self.span > 0.0:
            count = 3
            self._times.append(float(model.time))
            # the samples of the last `span` of model time (at least w of them)
            covered = len(self._times) - int(np.searchsorted(self._times, self._times[-1] - self.span, side="right"))
            if self._times[-1] - self._times[0] < count * self.span:
                return math.inf
            w = max(w, covered)
        if len(self._samples) < count * w:
            return math.inf
        if not self.fraction and not self.span:
            del self._samples[: len(self._samples) - count * w]
        samples = np.array(self._samples[-count * w:])
        means = [samples[i * w:(i + 1) * w].mean(axis=0) for i in range(count)]
        new = means[-1]
        self.values = (float(new[0]), float(new[1]))
        scale = np.maximum(np.abs(new), 1e-300)
        return float(max(np.max(np.abs(new - old) / scale) for old in means[:-1]))

    def __call__(self, sim) -> None:
        change = self.change(sim.model)
        self._calm = self._calm + 1 if change < self.tol else 0
        if self._calm >= (self.patience if self.window == 1 else 1) and not self.reached:
            self.reached = True
            what = "per step" if self.window == 1 else "between the means of the last two windows"
            self.reason = f"steady: Nu and v_rms changed by < {self.tol:g} {what}"
            sim.stop_iteration = sim.model.iteration


def rotating_gaussian(x: np.ndarray, y: np.ndarray, t: float, *, diffusivity: float = 1e-4, width: float = 0.04,
                      centre: tuple[float, float] = (0.5, 0.75), angular_velocity: float = 2 * math.pi,
                      axis: tuple[float, float] = (0.5, 0.5)) -> np.ndarray:
    """The reference of the hot-blob test: a Gaussian of peak 1 and width σ0 = ``width`` at ``centre``,
    carried by rigid rotation about ``axis`` at ω = ``angular_velocity`` [1/s] and diffusing with κ =
    ``diffusivity`` [m²/s]: T = (σ0²/σ²) exp(−|x − x_c(t)|² / (2σ²)), σ² = σ0² + 2κt (an isotropic
    Gaussian, so rotation and diffusion commute), x_c(t) the rotated centre."""
    s2 = width**2 + 2.0 * diffusivity * t
    a = angular_velocity * t
    dx, dy = centre[0] - axis[0], centre[1] - axis[1]
    xc = axis[0] + dx * math.cos(a) - dy * math.sin(a)
    yc = axis[1] + dx * math.sin(a) + dy * math.cos(a)
    return width**2 / s2 * np.exp(-((x - xc) ** 2 + (y - yc) ** 2) / (2.0 * s2))
