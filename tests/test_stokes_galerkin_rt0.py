"""Galerkin coarse levels with the Raviart-Thomas prolongation (``coarse="galerkin_rt0"``, issue 16, session 10).

References written apart from the kernels: the RT0 matrix of :func:`warpmic.stokes.galerkin.rt0_transfer_matrix`
(Kronecker products of 1D factors: linear between coarse faces along d, piecewise constant across), the velocity
block of :mod:`warpmic.stokes.assembly` and the product s Pᵀ A P, s = Π h_f / h_c.
"""

from __future__ import annotations

import numpy as np
import pytest

import warpmic as wm
from warpmic.stokes import galerkin as G
from warpmic.stokes.assembly import velocity_block
from warpmic.stokes.multigrid import MultigridPreconditioner, transfer
from warpmic.stokes.system import StokesSystem, viscosity_locations

# nested counts (an axis that stops at 2 cells: ratio 1), the three wall kinds (a free surface's open rows)
CASES = [
    ((8, 8, 8), "free_slip"),
    ((16, 8, 4), "no_slip"),
    ((16, 12), {"top": "free_surface", "left": "no_slip"}),
]
IDS = ["8^3", "16x8x4-noslip", "16x12-free-surface"]


def _system(cells, bc, device, *, dtype=np.float64, seed: int = 0) -> StokesSystem:
    dim = len(cells)
    grid = wm.Grid(cells, (1.0,) * dim, device=device, dtype=dtype)
    rng = np.random.default_rng(seed)
    eta = {at: 10.0 ** rng.uniform(0.0, 4.0, grid.shape(at)) for at in viscosity_locations(dim)}
    return StokesSystem(grid, eta, density=lambda *x: x[-1], bc=bc)


def _scale(fine, coarse) -> float:
    return float(np.prod([a / b for a, b in zip(fine.system.grid.spacing, coarse.system.grid.spacing)]))


@pytest.mark.parametrize("cells,bc", CASES, ids=IDS)
@pytest.mark.parametrize("dtype,tol", [(np.float64, 1e-14), (np.float32, 1e-6)], ids=["f64", "f32"])
def test_rt0_transfers_are_the_scipy_rt0_matrix(device, cells, bc, dtype, tol):
    """The cycle's prolongation of a random coarse vector is P x and its restriction of a random fine vector is
    s Pᵀ r, P the scipy RT0 matrix, on every level pair (a wrong axis, offset, weight or Dirichlet mask fails)."""
    mg = MultigridPreconditioner(_system(cells, bc, device, dtype=dtype), coarsest_size=50, coarse="galerkin_rt0")
    assert len(mg.levels) >= 3 and all(level.rt0 for level in mg.levels[1:])
    rng = np.random.default_rng(1)
    for fine, coarse in zip(mg.levels[:-1], mg.levels[1:]):
        P = G.rt0_transfer_matrix(fine, coarse)
        x = rng.standard_normal(coarse.system.velocity_size).astype(dtype)
        coarse.x.assign(x)
        fine.x.zero_()
        transfer(fine, coarse, restrict=False)
        y = fine.x.numpy().astype(np.float64)
        assert np.abs(P @ x - y).max() <= tol * np.abs(y).max()
        r = rng.standard_normal(fine.system.velocity_size).astype(dtype)
        fine.r.assign(r)
        coarse.b.zero_()
        transfer(fine, coarse, restrict=True)
        live = np.asarray(abs(P).sum(axis=0)).ravel() > 0  # (the Dirichlet entries are the caller's)
        expected = _scale(fine, coarse) * (P.T @ r.astype(np.float64))
        assert np.abs(expected - coarse.b.numpy())[live].max() <= tol * np.abs(expected).max()


def _divergence(system: StokesSystem, v: np.ndarray) -> np.ndarray:
    """Σ_d ∂_d v_d on each cell (numpy, from the flat velocity vector)."""
    div = np.zeros(system.grid.cells)
    for d in range(system.dim):
        vd = v[system.offsets[d]: system.offsets[d + 1]].reshape(system.shapes[d])
        div += np.diff(vd, axis=d) / system.grid.spacing[d]
    return div


@pytest.mark.parametrize("cells,bc", CASES, ids=IDS)
def test_rt0_prolongation_preserves_the_divergence(device, cells, bc):
    """The fine divergence of P u_c equals the coarse divergence of u_c on the coarse cell holding each fine cell,
    to 1e-12 (RT0: the flux through each coarse face is split evenly over its fine faces); the multilinear P of
    the plain Galerkin levels does not keep it (its error here is O(1))."""
    mg = MultigridPreconditioner(_system(cells, bc, device), coarsest_size=50, coarse="galerkin_rt0")
    rng = np.random.default_rng(2)
    for fine, coarse in zip(mg.levels[:-1], mg.levels[1:]):
        fs, cs = fine.system, coarse.system
        ratio = tuple(f // c for f, c in zip(fs.grid.cells, cs.grid.cells))
        for P, expect_exact in ((G.rt0_transfer_matrix(fine, coarse), True), (G.transfer_matrix(fine, coarse), False)):
            live = np.asarray(abs(P).sum(axis=0)).ravel() > 0
            x = np.where(live, rng.standard_normal(cs.velocity_size), 0.0)  # the Dirichlet walls at zero
            coarse_div = _divergence(cs, x)
            for axis, k in enumerate(ratio):
                coarse_div = np.repeat(coarse_div, k, axis=axis)
            error = np.abs(_divergence(fs, P @ x) - coarse_div).max() / np.abs(coarse_div).max()
            if expect_exact:
                assert error <= 1e-12
            else:
                assert error >= 1e-2


@pytest.mark.parametrize("cells,bc", CASES, ids=IDS)
def test_rt0_galerkin_levels_equal_scipy_rap(device, cells, bc, monkeypatch):
    """Every coarse matrix equals s Pᵀ A P of the level above with the RT0 P, to 1e-12, coarse Dirichlet rows the
    identity, the diagonals the matrices'; the ELL rows shrink to what RT0 couples (the structural pattern of the
    product, fewer slots than the multilinear products'). Chunks of a few rows in the symbolic pass."""
    monkeypatch.setattr(G, "_TABLE_ENTRIES", 5000)
    system = _system(cells, bc, device)
    mg = MultigridPreconditioner(system, coarsest_size=50, coarse="galerkin_rt0")
    plain = MultigridPreconditioner(system, coarsest_size=50, coarse="galerkin")
    A = velocity_block(system).tocsr()
    for index, (fine, coarse) in enumerate(zip(mg.levels[:-1], mg.levels[1:])):
        P = G.rt0_transfer_matrix(fine, coarse)
        reference = (_scale(fine, coarse) * (P.T @ A @ P)).tocsr()
        matrix = mg._galerkin.matrices[index + 1]
        C = matrix.scipy()
        live = np.asarray(abs(P).sum(axis=0)).ravel() > 0
        assert abs(C[live][:, live] - reference[live][:, live]).max() <= 1e-12 * abs(reference).max()
        assert np.allclose(C[~live].toarray(), np.eye(C.shape[0])[~live])
        np.testing.assert_allclose(coarse.inv_diag.numpy(), 1.0 / C.diagonal(), rtol=1e-12)
        # the pattern is exactly the structural one of |P|ᵀ |A| |P| (A's ELL slots) on the unknowns, plus the
        # Dirichlet diagonals: no slot for a zero weight of RT0
        above = mg._galerkin.matrices[index]
        slots = above.scipy().copy()
        slots.data[:] = 1.0
        structural = (abs(P).T @ slots @ abs(P)).tocsr()[live][:, live]
        pattern = int((matrix.columns.numpy() >= 0).sum())
        assert pattern == structural.nnz + int((~live).sum())
        assert pattern < (plain._galerkin.matrices[index + 1].columns.numpy() >= 0).sum()
        A = C


def test_rt0_refuses_non_nested_levels_by_name(device):
    """Odd counts coarsen unevenly (9 → 5): RT0 is not defined there, so the option raises naming the levels."""
    system = _system((12, 9), "free_slip", device)
    with pytest.raises(ValueError, match="galerkin_rt0.*nested.*12, 9"):
        MultigridPreconditioner(system, coarsest_size=20, coarse="galerkin_rt0")
    with pytest.raises(ValueError, match="prolongation must be one of"):
        G.GalerkinHierarchy(MultigridPreconditioner(system, coarsest_size=20).levels, prolongation="linear")
    with pytest.raises(ValueError, match="coarse must be one of"):
        MultigridPreconditioner(system, coarse="galerkin_RT0")
