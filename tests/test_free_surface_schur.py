"""The FSSA translation mode of the multigrid's Schur scaling (warpmic.stokes.fssa_schur, issue 13):
its kernels by hand, E against the assembled Schur complement, the iteration bound it exists for,
FSSA off bit for bit, and the deflated multigrid with the nonsymmetric FSSA block."""

import numpy as np
import pytest
import scipy.sparse.linalg as spla
import warp as wp

import warpmic as wm
from warpmic._kernels.surface_kernels import translation_mode_kernels
from warpmic.stokes import fssa_schur
from warpmic.stokes.assembly import assemble

KYR = 1e3 * 365.25 * 24 * 3600.0


def _column(n, *, amplitude=5e3, block=False):
    """The drunken-sailor column of benchmarks/free_surface.py (air 1e15, lid 1e21, mantle 1e20: 1e6 contrast),
    optionally with a stiff block (1e24) inside the mantle."""
    interface = lambda x: 400e3 + amplitude * np.cos(2 * np.pi * x / 500e3)  # noqa: E731

    def viscosity(x, y):
        eta = np.where(y > 500e3, 1e15, np.where(y > interface(x), 1e21, 1e20))
        if block:
            eta = np.where((np.abs(x - 250e3) < 60e3) & (np.abs(y - 200e3) < 60e3), 1e24, eta)
        return eta

    density = lambda x, y: np.where(y > 500e3, 0.0, np.where(y > interface(x), 3300.0, 3200.0))  # noqa: E731
    return viscosity, density


def _solver(device, n, *, theta=0.5, dt_kyr=10.0, block=False, amplitude=5e3, **options):
    grid = wm.Grid(cells=(n, n), extent=(500e3, 600e3), device=device)
    viscosity, density = _column(n, amplitude=amplitude, block=block)
    eta = {at: wm.GridField.from_function(grid, viscosity, at=at) for at in ("centers", "nodes")}
    rho = {at: wm.GridField.from_function(grid, density, at=at) for at in ("vx", "vy")}
    fssa = None if theta is None else wm.FSSA(theta=theta, dt=dt_kyr * KYR)
    solver = wm.StokesSolver(grid, gravity=(0.0, -10.0), bc={"bottom": "no_slip"}, method="multigrid", rtol=1e-8, **options)
    return solver, solver.solve(eta, density=rho, fssa=fssa)


def _exact_mode(solver, mode):
    """A, G, z, the exact u = −A⁻¹Gz and E = zᵀ(Cz + Du) from the assembled operator (scipy)."""
    K = assemble(solver.system).tocsc()
    nv = solver.system.velocity_size
    A, G, D, C = K[:nv, :nv], K[:nv, nv:], K[nv:, :nv], K[nv:, nv:]
    z = mode.z.numpy().ravel()
    u = -spla.spsolve(A, G @ z)
    return A, G, z, u, z @ (C @ z + D @ u)


@pytest.mark.parametrize("dim, d", [(2, 1), (2, 0), (3, 2), (3, 1)])
def test_translation_mode_kernels_by_hand(device, dim, d):
    # z(c) = ½ (ρ_d(c) + ρ_d(c + e_d)): the density between the cell's two faces along d (a kernel reading
    # ρ_d(c − e_d), or the faces of another axis, fails); add: out += z c e_inv
    cells = (3, 4, 2)[:dim]
    shape = tuple(n + (k == d) for k, n in enumerate(cells))
    rho = np.random.default_rng(dim + d).standard_normal(shape)
    lo = tuple(slice(0, n) for n in cells)
    hi = tuple(slice(1, n + 1) if k == d else slice(0, n) for k, n in enumerate(cells))
    expected = 0.5 * (rho[lo] + rho[hi])
    kernels = translation_mode_kernels(dim, wp.float64)
    out = wp.zeros(cells, dtype=wp.float64, device=device)
    wp.launch(kernels.mode, dim=cells, inputs=[wp.array(rho, dtype=wp.float64, device=device), d, out], device=device)
    np.testing.assert_allclose(out.numpy(), expected, rtol=1e-15)
    z = wp.array([1.0, -2.0, 4.0], dtype=wp.float64, device=device)
    target = wp.array([0.5, 0.5, 0.5], dtype=wp.float64, device=device)
    c, e_inv = (wp.array([v], dtype=wp.float64, device=device) for v in (3.0, 0.25))
    wp.launch(kernels.add, dim=3, inputs=[z, c, e_inv, target], device=device)
    np.testing.assert_allclose(target.numpy(), [1.25, -1.0, 3.5], rtol=1e-15)


def test_energy_is_the_assembled_schur_complement_along_the_mode(device):
    # E = zᵀ (C − D A⁻¹ G) z and u = −A⁻¹ G z from the assembled operator (scipy) against the refresh's
    # V-cycle-preconditioned CG (2 steps: within 2 %; 12 steps: to 1e-8); and z is the slow direction of
    # the lumped diagonal: zᵀ S z / zᵀ Ŝ z ≈ 0.07, the outlying eigenvalue of Ŝ⁻¹ S (module doc). A wrong
    # sign of G z, a missing C z or D u, or an inaccurate u fails the first two.
    solver, _ = _solver(device, 32)
    mode = solver.preconditioner._fssa_mode
    assert mode is not None and mode.steps == fssa_schur.STEPS and mode.method == fssa_schur.SETUP
    mode.method = "cg"  # the CG set-up (the default coarse one: test_coarse_setup_of_the_mode)
    mode.setup()
    A, G, z, u, energy = _exact_mode(solver, mode)
    assert energy < 0.0
    assert mode.energy == pytest.approx(energy, rel=2e-2)
    lumped = z @ (z / solver.preconditioner.schur_inv.numpy().ravel())
    assert 0.03 < energy / lumped < 0.15
    mode.steps = 12
    mode.setup()
    assert mode.energy == pytest.approx(energy, rel=1e-8)
    assert np.linalg.norm(mode._u.numpy() - u) <= 1e-6 * np.linalg.norm(u)
    assert float(mode.e_inv.numpy()[0]) == pytest.approx(1.0 / energy, rel=1e-8)


def test_coarse_setup_of_the_mode(device):
    # the default set-up (fssa_schur.SETUP "coarse", level 1): G z restricted to the 16² level, its dense inverse,
    # prolonged, scaled to its Galerkin amplitude by one CG step. At 32² u is within 7 % of −A⁻¹Gz (scipy) and E
    # within 7 % of zᵀSz (measured 6.8 % both); without the Galerkin scaling, or with the coarse inverse of the
    # operator without FSSA (session 9a), E was off by a factor 5-12. The solve takes the CG set-up's iterations ±1.
    # (Without the Galerkin scaling the 32² case is within the same 7 %: its amplitude is checked directly.)
    solver, solution = _solver(device, 32)
    mode = solver.preconditioner._fssa_mode
    assert mode.method == "coarse" and mode.level == 1 and len(solver.preconditioner.levels) == 2
    A, G, z, u, energy = _exact_mode(solver, mode)
    assert mode.energy == pytest.approx(energy, rel=0.1)
    assert np.linalg.norm(mode._u.numpy() - u) <= 0.1 * np.linalg.norm(u)
    # the Galerkin amplitude: uᵀ (b − A u) = 0 for b = −G z (an unscaled prolongation misses it by ~1e-2)
    u_mode, b = mode._u.numpy(), -(G @ z)
    assert abs(u_mode @ (b - A @ u_mode)) <= 1e-9 * abs(u_mode @ b)
    fssa_schur.SETUP = "cg"  # against the CG set-up's iterations
    try:
        _, with_cg = _solver(device, 32)
    finally:
        fssa_schur.SETUP = "coarse"
    assert abs(solution.iterations - with_cg.iterations) <= 1, (solution.iterations, with_cg.iterations)


def test_fssa_iteration_increase_within_20_percent(device):
    # issue 13: FSSA must not raise the multigrid's FGMRES iterations by more than 20 % at 1e6 contrast.
    # 32², 19 plain. θ = 0.5, Δt = 10 kyr: 22 with the lumped Schur diagonal alone (+16 %; 24 before session 9b,
    # whose coarsest inverse lacked the FSSA term), 20 with the translation mode (+5 %). θ = 1, Δt = 100 kyr:
    # lumped alone 24 (+26 %), with the mode 22 (+16 %). Both pressures agree (the flow of this 5 km interface,
    # unresolved at 32², is at the rounding level of the hydrostatic solve).
    _, plain = _solver(device, 32, theta=None)
    _, lumped = _solver(device, 32, schur_fssa=False)
    _, mode = _solver(device, 32)
    assert mode.iterations < lumped.iterations
    assert mode.iterations <= 1.2 * plain.iterations, (plain.iterations, mode.iterations)
    p_mode, p_lumped = mode.pressure.numpy(), lumped.pressure.numpy()
    assert np.abs(p_mode - p_lumped).max() <= 1e-7 * np.abs(p_lumped).max()
    _, lumped = _solver(device, 32, theta=1.0, dt_kyr=100.0, schur_fssa=False)
    _, mode = _solver(device, 32, theta=1.0, dt_kyr=100.0)
    assert lumped.iterations > 1.2 * plain.iterations  # what the mode guards against
    assert mode.iterations <= 1.2 * plain.iterations, (plain.iterations, mode.iterations)


def test_without_fssa_the_option_changes_nothing(device):
    # schur_fssa on (default) or off, without FSSA: the same iterations and velocities bit for bit; after a
    # solve with FSSA, one without switches the mode off again
    solver, on = _solver(device, 16, theta=None)
    _, off = _solver(device, 16, theta=None, schur_fssa=False)
    assert on.iterations == off.iterations
    for a, b in zip(on.velocity.fields, off.velocity.fields):
        assert np.array_equal(a.numpy(), b.numpy())
    assert solver.preconditioner._fssa_mode is None
    grid = solver.grid
    viscosity, density = _column(16)
    eta = {at: wm.GridField.from_function(grid, viscosity, at=at) for at in ("centers", "nodes")}
    rho = {at: wm.GridField.from_function(grid, density, at=at) for at in ("vx", "vy")}
    solver.solve(eta, density=rho, fssa=wm.FSSA(theta=0.5, dt=10 * KYR))
    assert solver.preconditioner._fssa_mode is not None
    again = solver.solve(eta, density=rho)
    assert solver.preconditioner._fssa_mode is None
    assert again.iterations == on.iterations
    for a, b in zip(again.velocity.fields, on.velocity.fields):
        assert np.array_equal(a.numpy(), b.numpy())


@pytest.mark.parametrize("schur_fssa", [True, False])
def test_deflated_multigrid_with_the_nonsymmetric_fssa_block(device, schur_fssa):
    # a stiff block (1e24) inside the mantle, deflated (deflate=True: its rigid-body modes, E = Zᵀ A Z made
    # symmetric) while FSSA makes A nonsymmetric (a 30 km cosine interface crosses the v_y rows: ∂ρ/∂x ≠ 0);
    # the solve meets rtol with the residual recomputed from the assembled operator, b = F(0)
    solver, solution = _solver(device, 32, block=True, amplitude=30e3, deflate=True, schur_fssa=schur_fssa)
    pre, system = solver.preconditioner, solver.system
    assert pre._deflation is not None and (pre._fssa_mode is not None) == schur_fssa
    K = assemble(system).tocsr()
    nv = system.velocity_size
    A = K[:nv, :nv]
    assert spla.norm(A - A.T) > 1e-8 * spla.norm(A)  # nonsymmetric
    b = system.zeros()
    system.residual(system.zeros(), b)  # F(0) = b
    b = b.numpy()
    x = solver._x.numpy()
    x0 = solver._x0.numpy()
    relative = np.linalg.norm(b - K @ x) / np.linalg.norm(b - K @ x0)
    assert relative <= 1.01e-8, relative
    assert solution.iterations < 100
