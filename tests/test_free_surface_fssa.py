"""Free-surface stabilisation (FSSA): the operator term against hand-computed rows, every solver
against the direct one, the restricted coarse-level term, bad input, and the drunken-sailor
instability (Kaus, Mühlhaus & May 2010) that FSSA removes."""

import numpy as np
import pytest
import warp as wp

import warpmic as wm
from warpmic.stokes.assembly import assemble
from warpmic.stokes.system import StokesSystem

YEAR = 365.25 * 24 * 3600.0


def _row(system, d, index):
    return int(system.offsets[d] + np.ravel_multi_index(index, system.shapes[d]))


def test_fssa_rows_of_the_assembled_operator_by_hand(device):
    # 4 x 3 unit cells, ρ = a x + b y at the v_y nodes, g = (0, g_y), θ = 0.5, Δt = 0.3: the term
    # −θΔt g_y (v̄_x ∂ρ/∂x + v_y ∂ρ/∂y) adds c b to K's diagonal and c a / 4 at each of the four v_x
    # around the v_y node, with c = θΔt g_y = 0.5 · 0.3 · (−2) = −0.3, a = 0.3, b = 2: −0.6 and −0.0225.
    # Next to the left wall the v_x wall nodes are Dirichlet (free slip) and drop out, and ∂ρ/∂x is
    # one-sided (exact for a linear ρ). The v_x rows get nothing (g_x = 0).
    grid = wm.Grid(cells=(4, 3), extent=(4.0, 3.0), device=device)
    rho = lambda x, y: 0.3 * x + 2.0 * y  # noqa: E731
    system = StokesSystem(grid, lambda x, y: 1.0 + x * y, density=rho, gravity=(0.0, -2.0))
    plain = assemble(system)
    system.set_fssa(wm.FSSA(theta=0.5, dt=0.3), density=rho)
    delta = (assemble(system) - plain).tocsr()
    delta.eliminate_zeros()
    expected = {}
    for i, j in ((1, 1), (0, 2), (3, 1)):
        row = _row(system, 1, (i, j))
        expected[(row, row)] = -0.6
        for vx in ((i, j - 1), (i + 1, j - 1), (i, j), (i + 1, j)):
            if 0 < vx[0] < 4:  # v_x on the side walls is Dirichlet
                expected[(row, _row(system, 0, vx))] = -0.0225
    got = delta.todok()
    for key, value in expected.items():
        assert got[key] == pytest.approx(value, rel=1e-12), key
    rows = {_row(system, 1, (i, j)) for i, j in ((1, 1), (0, 2), (3, 1))}
    for (row, col), value in got.items():
        assert row >= system.offsets[1] and row < system.offsets[2], "FSSA term outside the v_y rows"
        if row in rows:
            assert (row, col) in expected, (row, col)
    # every interior v_y row carries the term, no wall row does
    assert len({r for r, _ in got.keys()}) == 4 * 2


@pytest.mark.parametrize("cells", [(6, 5), (4, 3, 5)], ids=["2d", "3d"])
def test_matrix_free_fssa_operator_equals_the_assembled_one(device, cells):
    # both momentum kernels (general and the multigrid's homogeneous one) against the scipy matrix,
    # with a density varying along every axis and gravity along two axes (the term on two components);
    # the diagonal of the smoother adds the stabilising part max(0, θΔt g_d ∂ρ_d/∂x_d) only
    dim = len(cells)
    grid = wm.Grid(cells=cells, extent=(1.0, 0.8, 1.2)[:dim], device=device)
    rho = lambda *x: 1.0 + np.sin(2.0 * x[0]) + np.sin(5.0 * x[-1]) + (x[1] if dim == 3 else 0.0)  # noqa: E731
    gravity = (0.0,) * (dim - 2) + (-0.7, -1.0)
    system = StokesSystem(grid, lambda *x: np.exp(np.sin(3 * sum(x))), density=rho, gravity=gravity,
                          bc={"left": "no_slip", "top": {"velocity": (0.3,) + (0.0,) * (dim - 1)}})
    rng = np.random.default_rng(3)
    x = wp.array(rng.standard_normal(system.size), dtype=grid.scalar, device=device)
    before = system.zeros()
    system.apply(x, before, before, 1.0, 0.0)
    system.set_fssa(wm.FSSA(theta=0.7, dt=0.4), density=rho)
    K = assemble(system)
    z = system.zeros()
    system.apply(x, z, z, 1.0, 0.0)
    expected = K @ x.numpy()
    assert np.abs(z.numpy() - expected).max() <= 1e-13 * np.abs(expected).max()
    assert np.abs(z.numpy() - before.numpy()).max() > 1e-6 * np.abs(expected).max()  # the term is there
    nv = system.velocity_size
    fast, out = wp.zeros(nv, dtype=grid.scalar, device=device), wp.zeros(nv, dtype=grid.scalar, device=device)
    system._launch(x[:nv], 0.0, -1.0, None, 0.0, fast, velocity_only=True)
    np.testing.assert_allclose(fast.numpy(), K[:nv, :nv] @ x.numpy()[:nv], rtol=0, atol=1e-13 * np.abs(expected).max())
    plain_diag = StokesSystem(grid, lambda *x: np.exp(np.sin(3 * sum(x))), density=rho, gravity=gravity,
                              bc={"left": "no_slip", "top": {"velocity": (0.3,) + (0.0,) * (dim - 1)}})
    extra = 1.0 / system.velocity_diagonal_inverse().numpy() - 1.0 / plain_diag.velocity_diagonal_inverse().numpy()
    full = K[:nv, :nv].diagonal() - assemble(plain_diag)[:nv, :nv].diagonal()
    np.testing.assert_allclose(extra, np.maximum(full, 0.0), atol=1e-12 * np.abs(full).max())
    assert (full < 0).any() and (full > 0).any()  # both signs met: the clamp was exercised
    # off again: the operator is bit for bit the one before
    system.clear_fssa()
    system.apply(x, out := system.zeros(), out, 1.0, 0.0)
    assert np.array_equal(out.numpy(), before.numpy())


def _sailor_fields(L=500e3, amplitude=50e3):
    interface = lambda x: 400e3 + amplitude * np.cos(2 * np.pi * x / L)  # noqa: E731
    rho = lambda x, y: np.where(y > 500e3, 0.0, np.where(y > interface(x), 3300.0, 3200.0))  # noqa: E731
    eta = lambda x, y: np.where(y > 500e3, 1e18, np.where(y > interface(x), 1e21, 1e20))  # noqa: E731
    return rho, eta


def test_every_solver_carries_the_fssa_term(device):
    # the drunken-sailor column (sticky air 1e18, lid 1e21, mantle 1e20; a 50 km perturbation, so
    # that it shows on the grid) at 16 x 20: multigrid (coarse
    # levels with the restricted term) and GMRES-pseudo-transient agree with the direct solve of the
    # FSSA system, and the FSSA flow is not the plain one (the surface velocity is damped)
    grid = wm.Grid(cells=(16, 20), extent=(500e3, 600e3), device=device)
    rho, eta = _sailor_fields()
    fssa = wm.FSSA(theta=0.5, dt=wp.full(1, 1e4 * YEAR, dtype=grid.scalar, device=device))
    results = {}
    for method in ("direct", "multigrid", "pseudo_transient"):
        options = {"coarsest_size": 100} if method == "multigrid" else {}  # three levels
        solver = wm.StokesSolver(grid, gravity=(0.0, -10.0), bc={"bottom": "no_slip"}, method=method, rtol=1e-10,
                                 **options)
        results[method] = solver.solve(eta, density=rho, fssa=fssa).velocity.fields[1].numpy()
        if method == "multigrid":
            coarse = solver.preconditioner.levels[1].system
            assert coarse.fssa[1].enabled and not coarse.fssa[0].enabled
            assert coarse.fssa[1].dt.ptr == solver.system.fssa_dt.ptr  # θ, Δt shared with the fine level
            plain = solver.solve(eta, density=rho).velocity.fields[1].numpy()  # fssa=None: switched off again
            assert not coarse.fssa[1].enabled
    scale = np.abs(results["direct"]).max()
    for method in ("multigrid", "pseudo_transient"):
        assert np.abs(results[method] - results["direct"]).max() <= 1e-5 * scale, method
    assert np.abs(plain - results["direct"]).max() > 0.05 * scale


def test_mixed_precision_cycle_carries_the_fssa_term(device):
    # precision="mixed" runs the V-cycle on a float32 copy of the system: it must get the FSSA term
    # (density, θ, Δt cast on the device; off again with fssa=None), or it preconditions the operator
    # without FSSA (the drunken-sailor column at 1e6 contrast, 64², took 102 FGMRES iterations
    # against 27; here, air 1e15 at 32 x 40, the plain float32 cycle loses its smoother's FSSA diagonal)
    grid = wm.Grid(cells=(32, 40), extent=(500e3, 600e3), device=device)
    rho, _ = _sailor_fields(amplitude=5e3)
    eta = lambda x, y: np.where(y > 500e3, 1e15, np.where(y > 400e3 + 5e3 * np.cos(2 * np.pi * x / 500e3), 1e21, 1e20))  # noqa: E731
    fssa = wm.FSSA(theta=0.5, dt=wp.full(1, 1e4 * YEAR, dtype=grid.scalar, device=device))
    solved = {}
    for precision in ("working", "mixed"):
        solver = wm.StokesSolver(grid, gravity=(0.0, -10.0), bc={"bottom": "no_slip"}, method="multigrid", rtol=1e-8,
                                 precision=precision)
        solution = solver.solve(eta, density=rho, fssa=fssa)
        solved[precision] = (solution.iterations, solution.pressure.numpy())
    assert solved["mixed"][0] <= solved["working"][0] + 2, solved["mixed"][0]
    s32 = solver.preconditioner._system32
    assert s32.fssa[1].enabled and not s32.fssa[0].enabled
    np.testing.assert_allclose(s32.fssa_density[1].numpy(), solver.system.fssa_density[1].numpy(), rtol=1e-7)
    assert float(s32.fssa_theta.numpy()[0]) == 0.5
    assert float(s32.fssa_dt.numpy()[0]) == pytest.approx(1e4 * YEAR, rel=1e-7)
    for level in solver.preconditioner._cycle32.levels[1:]:  # the float32 coarse levels: restricted term
        assert level.system.fssa[1].enabled
    # both to rtol 1e-8: the pressures agree to 1e-7 (the flow of this unresolved 5 km interface is at the
    # rounding level of the hydrostatic solve, ~1e-13 m/s against 1e-15 direct, so velocities are not compared)
    scale = np.abs(solved["working"][1]).max()
    assert np.abs(solved["mixed"][1] - solved["working"][1]).max() <= 1e-7 * scale
    solver.solve(eta, density=rho)  # fssa=None: the float32 copy is off again
    assert not s32.fssa[1].enabled


def test_coarse_levels_get_the_restricted_density(device):
    # a linear density is reproduced exactly by the tent-weighted restriction away from the walls (its
    # gradient is the fine one; next to a wall the tent is cut, a bias of under a fine cell's change)
    from warpmic.stokes.multigrid import coarsen_fssa

    fine = StokesSystem(wm.Grid(cells=(16, 12), extent=(2.0, 1.5), device=device), 1.0, density=1.0)
    coarse = StokesSystem(wm.Grid(cells=(8, 6), extent=(2.0, 1.5), device=device), 1.0, density=1.0)
    rho = lambda x, y: 2.0 + 0.5 * x - 3.0 * y  # noqa: E731
    fine.set_fssa(wm.FSSA(theta=1.0, dt=2.0), density=rho)
    coarsen_fssa(fine, coarse)
    X, Y = coarse.grid.mesh("vy")
    got = coarse.fssa_density[1].numpy()
    np.testing.assert_allclose(got[1:-1, 1:-1], rho(X, Y)[1:-1, 1:-1], rtol=1e-12)
    assert np.abs(got - rho(X, Y)).max() <= 3.0 * 1.5 / 12  # |∂ρ/∂y| h_fine


def test_bad_fssa_input(device):
    grid = wm.Grid(cells=(4, 4), extent=(1.0, 1.0), device=device)
    for theta in (-0.1, 1.5, float("nan")):
        with pytest.raises(ValueError, match="theta"):
            wm.FSSA(theta=theta, dt=1.0)
    with pytest.raises(ValueError, match="one element"):
        wm.FSSA(theta=wp.zeros(2, dtype=wp.float64, device=device), dt=1.0)
    solver = wm.StokesSolver(grid, method="pseudo_transient", krylov=False)
    with pytest.raises(ValueError, match="krylov=False"):
        solver.solve(1.0, density=lambda x, y: y, fssa=wm.FSSA(theta=0.5, dt=1.0))
    markers = wm.Markers.fill(grid, per_cell=2)
    materials = wm.Materials([wm.Material("a", density=1.0, viscosity=1.0)])
    for theta in (1.5, -1.0, "half", True):
        with pytest.raises(ValueError, match="fssa must be"):
            wm.Model(grid, markers, materials, fssa=theta)


def _drunken_sailor(device, dt_kyr, theta, steps, cells=(25, 30)):
    """Kaus et al. (2010) with 100 km of sticky air (LaMEM's form): 500 km x 600 km, lid ρ = 3300,
    η = 1e21 over a mantle ρ = 3200, η = 1e20, interface 400 km + 5 km cos(2πx/L), air ρ = 0,
    η = 1e16, g = 10, free slip, no slip at the bottom; a fixed dt. Returns v_rms [cm/yr] per step."""
    grid = wm.Grid(cells=cells, extent=(500e3, 600e3), device=device)
    materials = wm.Materials([wm.Material("mantle", density=3200.0, viscosity=1e20),
                              wm.Material("lid", density=3300.0, viscosity=1e21),
                              wm.Material("air", density=0.0, viscosity=1e16)])
    markers = wm.Markers.fill(grid, per_cell=3, jitter=0.5, seed=0)
    x = markers.positions.numpy()
    interface = 400e3 + 5e3 * np.cos(2 * np.pi * x[:, 0] / 500e3)
    markers.set_material(np.where(x[:, 1] > 500e3, 2, np.where(x[:, 1] > interface, 1, 0)).astype(np.int32))
    model = wm.Model(grid, markers, materials, gravity=(0.0, -10.0), bc={"bottom": "no_slip"},
                     stokes={"method": "direct"}, courant=1e3, max_dt=dt_kyr * 1e3 * YEAR, dt_growth=None,
                     flow_change=None, fssa=theta)
    vrms = []
    for _ in range(steps):
        model.step()
        vrms.append(float(np.sqrt(model.vrms().numpy()[0] / grid.cell_count)) * YEAR * 100.0)
        if not vrms[-1] < 1e3:
            break
    return np.array(vrms)


@pytest.mark.parametrize("dt_kyr, theta, stable", [(10.0, None, False), (2.5, None, True), (10.0, 0.5, True),
                                                   (10.0, 1.0, True)])
def test_drunken_sailor(dt_kyr, theta, stable):
    # CPU only (the direct solver). Without FSSA, dt = 10 kyr sloshes: v_rms grows ~5-10x a step
    # (measured 1.1 → 3.6 → 17 → 120 → 3800 cm/yr at 25 x 30); dt = 2.5 kyr, and dt = 10 kyr with
    # θ = 0.5 or 1, stay below the first step's v_rms (the flow of the initial, unrelaxed surface)
    # for 300 kyr (the full 50² run to 6 Myr is benchmarks/free_surface.py)
    steps = int(round(300.0 / dt_kyr)) if stable else 10
    vrms = _drunken_sailor("cpu", dt_kyr, theta, steps)
    if stable:
        assert len(vrms) == steps and np.all(np.isfinite(vrms))
        assert vrms[2:].max() < vrms[0] and vrms[-1] < 1.0
    else:
        assert vrms.max() > 100.0 * vrms[0]
