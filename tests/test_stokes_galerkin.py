"""Galerkin coarse levels of the velocity V-cycle (``coarse="galerkin"``, issue 16, session 9).

The references are scipy matrices written apart from the kernels: the prolongation P of
:func:`warpmic.stokes.galerkin.transfer_matrix` (Kronecker products of 1D lattice weights; checked
against the prolongation kernel first), the velocity block of :mod:`warpmic.stokes.assembly` and
the product s Pᵀ A P, s = Π h_f / h_c.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

import warpmic as wm
from warpmic.stokes import galerkin as G
from warpmic.stokes.assembly import assemble, velocity_block
from warpmic.stokes.multigrid import MultigridPreconditioner, transfer
from warpmic.stokes.system import StokesSystem, viscosity_locations

# odd and even counts (uneven coarsening), the three wall kinds (ghost signs, a free surface's open rows)
CASES = [
    ((8, 8, 8), "free_slip"),
    ((9, 7, 10), "no_slip"),
    ((13, 10), {"top": "free_surface", "left": "no_slip"}),
]


def _system(cells, bc, device, *, seed: int = 0) -> StokesSystem:
    dim = len(cells)
    grid = wm.Grid(cells, (1.0,) * dim, device=device)
    rng = np.random.default_rng(seed)
    eta = {at: 10.0 ** rng.uniform(0.0, 4.0, grid.shape(at)) for at in viscosity_locations(dim)}
    return StokesSystem(grid, eta, density=lambda *x: x[-1], bc=bc)


def _scale(fine, coarse) -> float:
    return float(np.prod([a / b for a, b in zip(fine.system.grid.spacing, coarse.system.grid.spacing)]))


def _prolong(fine, coarse, x: np.ndarray) -> np.ndarray:
    """The V-cycle's prolongation kernel on x (zero fine start)."""
    coarse.x.assign(x.astype(coarse.x.numpy().dtype))
    fine.x.zero_()
    transfer(fine, coarse, restrict=False)
    return fine.x.numpy().astype(np.float64)


@pytest.mark.parametrize("cells,bc", CASES, ids=["8^3", "9x7x10-noslip", "13x10-free-surface"])
def test_transfer_matrix_is_the_prolongation_kernel(device, cells, bc):
    """P x equals the kernel's prolongation of x to rounding (catches a wrong reference P: ghost
    rule, Dirichlet mask, non-dyadic spacing), so the products below are tested against the right R, P."""
    mg = MultigridPreconditioner(_system(cells, bc, device), coarsest_size=50)
    assert len(mg.levels) >= 3
    rng = np.random.default_rng(1)
    for fine, coarse in zip(mg.levels[:-1], mg.levels[1:]):
        P = G.transfer_matrix(fine, coarse)
        x = rng.standard_normal(coarse.system.velocity_size)
        y = _prolong(fine, coarse, x)
        assert np.abs(P @ x - y).max() <= 1e-14 * np.abs(y).max()


@pytest.mark.parametrize("cells,bc", CASES, ids=["8^3", "9x7x10-noslip", "13x10-free-surface"])
def test_galerkin_levels_equal_scipy_rap(device, cells, bc, monkeypatch):
    """The probed fine matrix equals the assembled velocity block, and every coarse matrix equals
    s Pᵀ A P of the level above to 1e-12 (a colour collision, a missing stencil slot, a wrong weight,
    index, offset box or bisection breaks it); coarse Dirichlet rows are the identity. The symbolic
    pass runs in chunks of a few rows here (a chunk offset off by one breaks it). After a viscosity
    change, refresh() recomputes them (a stale matrix fails the second round)."""
    monkeypatch.setattr(G, "_TABLE_ENTRIES", 5000)
    system = _system(cells, bc, device)
    mg = MultigridPreconditioner(system, coarsest_size=50, coarse="galerkin")
    for round_ in range(2):
        if round_:
            grid = system.grid
            rng = np.random.default_rng(7)
            system.update({at: 10.0 ** rng.uniform(0.0, 6.0, grid.shape(at)) for at in viscosity_locations(grid.dim)},
                          density=lambda *x: x[-1])
            mg.refresh()
        A = velocity_block(system).tocsr()
        P0 = G.transfer_matrix(mg.levels[0], mg.levels[1])
        live = np.asarray(abs(P0).sum(axis=1)).ravel() > 0  # the fine unknowns (Dirichlet rows: P's zero rows)
        F = mg._galerkin.fine.scipy()
        assert abs(F[live][:, live] - A[live][:, live]).max() <= 1e-12 * abs(A).max()
        for index, (fine, coarse) in enumerate(zip(mg.levels[:-1], mg.levels[1:])):
            P = G.transfer_matrix(fine, coarse)
            reference = (_scale(fine, coarse) * (P.T @ A @ P)).tocsr()
            C = mg._galerkin.matrices[index + 1].scipy()
            live_c = np.asarray(abs(P).sum(axis=0)).ravel() > 0
            assert abs(C[live_c][:, live_c] - reference[live_c][:, live_c]).max() <= 1e-12 * abs(reference).max()
            dirichlet = C[~live_c]
            assert np.allclose(dirichlet.toarray(), np.eye(C.shape[0])[~live_c])
            np.testing.assert_allclose(coarse.inv_diag.numpy(), 1.0 / C.diagonal(), rtol=1e-12)
            A = C


def test_galerkin_sphere_converges_in_fewer_iterations(device):
    """A hard 3D case: the staircase sphere at Δη = 1e6 (benchmarks/sphere_reference.py), 16³. Measured
    (CPU, float64): 18 FGMRES iterations with the rediscretised coarse levels, 16 with Galerkin ones
    (a hierarchy that fell back to the rediscretised levels takes 18); the solution agrees with the
    default's and its residual, recomputed with the assembled K, is ≤ rtol."""
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
    from sphere_reference import sphere_fields

    grid = wm.Grid((16,) * 3, (1.0,) * 3, device=device)
    viscosity, density, _ = sphere_fields(grid, "staircase")
    rtol = 1e-8
    solutions = {}
    for coarse in ("rediscretised", "galerkin"):
        solver = wm.StokesSolver(grid, gravity=(0.0, 0.0, -1.0), rtol=rtol, coarse=coarse)
        solutions[coarse] = solver.solve(viscosity, density=density)
        system = solver.system
        K = assemble(system)
        x = np.concatenate([f.numpy().ravel() for f in solutions[coarse].velocity.fields]
                           + [solutions[coarse].pressure.numpy().ravel()])
        r = system.zeros()
        system.residual(system.zeros(), r)  # F(0) = b (the assembled K is the rest: F(x) = b − K x)
        b = r.numpy()
        assert np.linalg.norm(b - K @ x) <= rtol * np.linalg.norm(b)
    assert solutions["galerkin"].iterations < solutions["rediscretised"].iterations
    assert solutions["galerkin"].iterations <= 17
    for a, b in zip(solutions["galerkin"].velocity.fields, solutions["rediscretised"].velocity.fields):
        assert np.abs(a.numpy() - b.numpy()).max() <= 1e-6 * np.abs(b.numpy()).max()


def test_galerkin_with_fused_sweeps_and_device_coefficients_is_the_same_cycle(device):
    """The fused sweeps and the device-side Chebyshev coefficients (use_cuda_graph="solve") are the
    stencil's: on Galerkin levels the matrix is applied instead (a level that kept the stencil would
    change the iterates), so the iterations match the plain Galerkin cycle (measured 21, CPU); the
    float32 cycle of precision="mixed" builds its own Galerkin levels (measured 22)."""
    grid = wm.Grid((12, 10, 8), (1.0,) * 3, device=device)
    eta = lambda *x: 1.0 + 1e4 * ((x[0] - 0.5) ** 2 + (x[1] - 0.5) ** 2 + (x[2] - 0.5) ** 2 < 0.06)  # noqa: E731
    counts = []
    for options in (dict(), dict(fused=True), dict(use_cuda_graph="solve", check_every=4), dict(precision="mixed")):
        sol = wm.solve_stokes(grid, viscosity=eta, density=lambda *x: x[-1], rtol=1e-8, coarse="galerkin",
                              coarsest_size=100, **options)
        assert sol.residual <= 1e-8
        counts.append(sol.iterations)
    assert counts[1] == counts[0] and abs(counts[2] - counts[0]) <= 1 and abs(counts[3] - counts[0]) <= 2, counts


def test_bad_coarse_option_raises(device, monkeypatch):
    grid = wm.Grid((8, 8), (1.0, 1.0), device=device)
    system = StokesSystem(grid, 1.0, density=lambda *x: x[-1])
    with pytest.raises(ValueError, match="coarse must be one of"):
        MultigridPreconditioner(system, coarse="algebraic")
    with pytest.raises(ValueError, match="coarse"):
        wm.solve_stokes(grid, viscosity=1.0, density=lambda *x: x[-1], coarse="Galerkin")
    # a level whose arrays would pass int32 indexing is refused by name, not overrun
    monkeypatch.setattr(G, "_INDEX_LIMIT", 100)
    with pytest.raises(ValueError, match="int32"):
        MultigridPreconditioner(system, coarse="galerkin", coarsest_size=20)


def test_model_with_galerkin_levels_restarts_bit_for_bit(assert_restarts_bit_for_bit):
    """A time loop with ``stokes={"coarse": "galerkin"}`` (a dense layer over a light one, 2D 16², a
    viscosity jump of 1e3): 4 steps straight equal 2, state(), restore, 2 more, bit for bit. The
    Galerkin matrices are rebuilt from the restored viscosities at each refresh (no hidden state)."""

    def build():
        grid = wm.Grid(cells=(16, 16), extent=(1.0, 1.0), device="cpu")
        materials = wm.Materials([wm.Material("light", density=1000.0, viscosity=1.0),
                                  wm.Material("dense", density=1010.0, viscosity=1.0e3)])
        markers = wm.Markers.fill(grid, per_cell=3, jitter=0.5, seed=1)
        x = markers.positions.numpy()
        markers.set_material(np.where(x[:, 1] > 0.5 + 0.05 * np.cos(np.pi * x[:, 0]), 1, 0))
        return wm.Model(grid, markers, materials, gravity=(0.0, -10.0),
                        stokes={"method": "multigrid", "rtol": 1e-8, "coarse": "galerkin", "coarsest_size": 100})

    straight, _ = assert_restarts_bit_for_bit(build)
    assert straight._stokes_solver.preconditioner._galerkin is not None
