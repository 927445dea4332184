"""Accelerated pseudo-transient (APT) Stokes solver (Räss et al. 2022, GMD 15, 5757).

Iteration: :mod:`warpmic._kernels.pseudo_transient_kernels`. Parameters, from the paper's viscous
Stokes solver: numerical Reynolds number Re = 5π, bulk-to-shear ratio r = 1, pseudo-velocity
Ṽ = CFL · h_min with CFL = 0.9/√dim, L = the largest box extent, and per cell

    η_loc = max of η_n over the cell and its neighbours (the stiffest nearby viscosity),
    Δτ_v = Ṽ L / (Re η_loc)    (velocity pseudo-step; averaged to the velocity nodes),
    G̃ = Ṽ² / (Δτ_v (r + 2)),   (pressure / stress relaxation; averaged to the shear nodes).

The damping therefore comes from the resolution (through Ṽ and L), the step from the local
viscosity. Every ``check_every`` iterations the full residual F(x) of the operator is reduced on
the device; the host reads one number per check. On CUDA the ``check_every`` iterations and the
residual are one captured graph (nothing in it changes between launches except the device arrays).
"""

from __future__ import annotations

import math
import warnings

import numpy as np
import warp as wp

from .._kernels import pseudo_transient_kernels as PK
from .._kernels import stokes_kernels as K
from .._kernels.stokes_kernels import tangential_axes
from .system import StokesSystem, shear_location

__all__ = ["PseudoTransient", "solve_pseudo_transient"]

class PseudoTransient:
    """The APT iteration of one :class:`StokesSystem`, on a flat solution vector x (updated in place)."""

    def __init__(self, system: StokesSystem, x: wp.array, *, reynolds: float = 5.0 * math.pi, ratio: float = 1.0,
                 cfl: float | None = None) -> None:
        self.system = system
        grid, dim = system.grid, system.dim
        self.x = x
        cfl = 0.9 / math.sqrt(dim) if cfl is None else float(cfl)
        vpdt = cfl * min(grid.spacing)
        length = max(grid.extent)
        # on the device (no copy of η to the host per solve): η_loc = the 3^dim local maximum of η_n,
        # dtau_c = vpdt L / (Re η_loc), G_c = vpdt² / (dtau_c (r + 2)); dtau at the v_d nodes and G
        # at the shear nodes are the minima of the cells beside them
        sc, dev = grid.scalar, grid.device
        veci = wp.types.vector(dim, wp.int32)
        centres, to_nodes = PK.parameter_kernels(dim, sc)
        dtau_c, self.G_c = grid.zeros("centers"), grid.zeros("centers")
        wp.launch(centres, dim=grid.cells, device=dev,
                  inputs=[system.eta["centers"], system.cells_v, sc(vpdt * length / reynolds),
                          sc(vpdt * reynolds / (length * (ratio + 2.0))), dtau_c, self.G_c])
        self.ratio = sc(ratio)
        self.pairs = [(d, j) for d in range(dim) for j in range(d + 1, dim)]

        def nodes(src: wp.array, axes, at: str) -> wp.array:
            out = grid.zeros(at)
            wp.launch(to_nodes, dim=grid.shape(at), device=dev,
                      inputs=[src, veci(*(1 if a in axes else 0 for a in range(dim))), system.cells_v, out])
            return out

        self.dtau = [nodes(dtau_c, (d,), ("vx", "vy", "vz")[d]) for d in range(dim)]
        self.G_s = {pair: nodes(self.G_c, pair, shear_location(dim, *pair)) for pair in self.pairs}
        self.tau_n = [grid.zeros("centers") for _ in range(dim)]
        self.tau_s = {pair: grid.zeros(shear_location(dim, *pair)) for pair in self.pairs}
        self.r = system.zeros()
        self.sum_sq = wp.zeros(1, dtype=grid.scalar, device=grid.device)
        self.floor_sq = wp.zeros(1, dtype=grid.scalar, device=grid.device)
        self.inv_diag = system.velocity_diagonal_inverse()

    def tau(self, d: int, j: int) -> wp.array:
        return self.tau_n[d] if d == j else self.tau_s[(min(d, j), max(d, j))]

    def iterate(self, count: int) -> None:
        """``count`` APT iterations (kernel launches only, no host sync)."""
        system, grid, dim = self.system, self.system.grid, self.system.dim
        sc, dev = grid.scalar, grid.device
        views = system.views(self.x)
        v, p = views[:dim], views[dim]
        dummy = system.dummy
        centre = PK.centre_kernel(dim, sc)
        for _ in range(count):
            wp.launch(centre, dim=system.shapes[dim], device=dev,
                      inputs=[v[0], v[1], v[2] if dim == 3 else dummy, p, self.tau_n[0], self.tau_n[1],
                              self.tau_n[2] if dim == 3 else dummy, system.eta["centers"], self.G_c, self.ratio,
                              system.inv_h_v])
            for d, j in self.pairs:
                loc = shear_location(dim, d, j)
                wp.launch(PK.shear_kernel(dim, sc, d, j), dim=grid.shape(loc), device=dev,
                          inputs=[v[d], v[j], system.bc[d], system.bc[j], self.tau_s[(d, j)], system.eta[loc],
                                  self.G_s[(d, j)], system.cells_v, system.inv_h_v])
            for d in range(dim):
                a, b = tangential_axes(dim, d)
                wp.launch(PK.velocity_kernel(dim, sc, d), dim=system.shapes[d], device=dev,
                          inputs=[v[d], p, self.tau(d, d), self.tau(d, a), self.tau(d, b) if b >= 0 else dummy,
                                  system.force[d], self.dtau[d], system.cells_v, system.inv_h_v])

    def residual_sum(self) -> wp.array:
        """‖F(x)‖² and ‖D v‖² (for the rounding floor, :meth:`StokesSystem.rounding_floor`) into
        1-element device arrays."""
        system = self.system
        system.residual(self.x, self.r)
        system.norm_device(self.r, out=self.sum_sq)
        nv = system.velocity_size
        wp.launch(K.vector_kernels(system.grid.scalar)[5], dim=nv, device=system.grid.device,
                  inputs=[self.x[:nv], self.inv_diag, self.r[:nv]])
        wp.launch(K.vector_kernels(system.grid.scalar)[0], dim=nv, device=system.grid.device,
                  inputs=[self.r[:nv], self.r[:nv]])
        wp.utils.array_sum(self.r[:nv], out=self.floor_sq)
        return self.sum_sq


def solve_pseudo_transient(system: StokesSystem, x: wp.array, *, r0: float, rtol: float,
                           max_iterations: int | None = None, check_every: int | None = None,
                           stagnation_checks: int = 50, use_cuda_graph: bool = True, **parameters) -> tuple[int, list[float], str | None]:
    """Iterate until ‖F(x)‖ ≤ rtol r0; returns (iterations, relative residual history at the checks,
    why it stopped early or None).

    Stops without convergence (the caller raises) at ``max_iterations`` (default 400 · max cells),
    on a non-finite residual, on growth beyond 1e3 r0, or when ``stagnation_checks`` checks in a row
    bring no new minimum below 0.99 × the best so far.
    """
    grid = system.grid
    n_max = max(grid.cells)
    max_iterations = 400 * n_max if max_iterations is None else int(max_iterations)
    check_every = max(10, n_max) if check_every is None else int(check_every)
    pt = PseudoTransient(system, x, **parameters)

    def block():
        pt.iterate(check_every)
        pt.residual_sum()

    graph = None
    iterations = 0
    if grid.device.is_cuda and use_cuda_graph:
        pt.iterate(1)  # load every module outside the capture
        pt.residual_sum()
        iterations = 1
        try:
            with wp.ScopedCapture(device=grid.device) as capture:
                block()
            graph = capture.graph
        except Exception as error:  # capture is an optimisation: fall back to plain launches
            warnings.warn(f"pseudo_transient: CUDA graph capture failed ({error}); launching kernels one by one")

    history = [1.0]
    best, since_best = 1.0, 0
    while iterations < max_iterations:
        if graph is not None:
            wp.capture_launch(graph)
        else:
            block()
        iterations += check_every
        res = math.sqrt(float(pt.sum_sq.numpy()[0])) / r0
        history.append(res)
        if not math.isfinite(res):
            return iterations, history, "the residual became NaN or infinite"
        if res > 1.0e3:
            return iterations, history, f"diverged (residual {res:.1e} of the initial one)"
        floor = 16.0 * float(np.finfo(grid.dtype).eps) * math.sqrt(float(pt.floor_sq.numpy()[0])) / r0
        if res <= max(rtol, floor):
            return iterations, history, None
        if res < 0.99 * best:
            best, since_best = res, 0
        else:
            since_best += 1
            if since_best >= stagnation_checks:
                return iterations, history, (f"stagnated: no 1 % improvement in {stagnation_checks} checks "
                                             f"({stagnation_checks * check_every} iterations)")
    return iterations, history, f"reached max_iterations = {max_iterations}"
