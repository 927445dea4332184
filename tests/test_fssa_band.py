"""The FSSA band (issue 13): the sparse FSSA term on the list of the nodes whose density stencil is not
uniform (:func:`warpmic._kernels.stokes_kernels.fssa_band_kernels`, ``StokesSystem.fssa_band``) against
the fused operator and the assembled matrix, the band's node set on a hand-built density, and the
multigrid's coarse levels with it."""

import numpy as np
import pytest
import warp as wp

import warpmic as wm
from warpmic.stokes.assembly import assemble
from warpmic.stokes.system import StokesSystem

YEAR = 365.25 * 24 * 3600.0


def _band(system, d):
    f = system.fssa[d]
    count = int(f.band_count.numpy()[0])
    return {tuple(int(c) for c in n) for n in f.band.numpy()[:count]}


def test_band_of_a_hand_built_density_step(device):
    # 5 x 4 unit cells, the v_y lattice (i 0..4, j 0..4; rows j = 1..3 interior), gravity −y. The density:
    # 3300 at j ≥ 3 (a surface between rows 2 and 3), plus 100 at i ≥ 3 in rows j ≤ 1 (a lateral step).
    # ∂ρ/∂y at (i, j) is ρ(i, j + 1) − ρ(i, j − 1): non-zero on rows 2 and 3 for every i, and on row 1 for
    # i ≥ 3 (0 − 100); ∂ρ/∂x is ρ(min(i + 1, 4), j) − ρ(max(i − 1, 0), j): non-zero on row 1 at i = 2, 3.
    # So the band is rows 2 and 3 (10 nodes) and (2, 1), (3, 1), (4, 1): 13 nodes; v_x (g_x = 0) has none.
    grid = wm.Grid(cells=(5, 4), extent=(5.0, 4.0), device=device)
    i, j = np.meshgrid(np.arange(5), np.arange(5), indexing="ij")
    rho_y = np.where(j >= 3, 3300.0, 0.0) + np.where((i >= 3) & (j <= 1), 100.0, 0.0)
    density = {"vx": 0.0, "vy": rho_y}
    system = StokesSystem(grid, 1.0, density=density, gravity=(0.0, -10.0))
    system.fssa_band = "band"
    system.set_fssa(wm.FSSA(theta=0.5, dt=1.0), density=density)
    expected = {(a, b) for a in range(5) for b in (2, 3)} | {(2, 1), (3, 1), (4, 1)}
    assert _band(system, 1) == expected
    # the same step with the rounding noise of a marker average (Σ w ρ / Σ w: 3300.000000000002): the same
    # band, the noise below the floor (1e-9 of max |ρ|) is no gradient
    noisy = {"vx": 0.0, "vy": rho_y * (1.0 + 4e-16 * np.random.default_rng(1).standard_normal(rho_y.shape))}
    assert np.count_nonzero(noisy["vy"] != rho_y) > 5
    system.set_fssa(wm.FSSA(theta=0.5, dt=1.0), density=noisy)
    assert _band(system, 1) == expected
    assert system.fssa[1].banded == 1 and system.fssa[0].enabled == 0
    # "auto": 13 of 25 nodes is more than the band pays for (FSSA_BAND_FRACTION · 25 − FSSA_BAND_OVERHEAD) → fused
    system.fssa_band = "auto"
    system.update_fssa_band()
    assert system.fssa[1].banded == 0
    # a uniform density: an empty band, and the band operator is the plain one
    system.fssa_band = "band"
    system.set_fssa(wm.FSSA(theta=0.5, dt=1.0), density={"vx": 0.0, "vy": 7.0})
    assert int(system.fssa[1].band_count.numpy()[0]) == 0 and system.fssa[1].banded == 1


def _interface_density(dim):
    """A surface at x_last = 0.62 and a wavy internal interface, sharp (steps), as markers leave them."""
    def rho(*x):
        top = np.where(x[-1] > 0.62, 0.0, 3300.0)
        wave = 0.3 + 0.02 * np.cos(2 * np.pi * x[0]) * (np.cos(2 * np.pi * x[1]) if dim == 3 else 1.0)
        return top + np.where(x[-1] < wave, -100.0, 0.0)
    return rho


@pytest.mark.parametrize("cells", [(12, 10), (6, 5, 12)], ids=["2d", "3d"])
def test_band_operator_equals_the_fused_one_and_the_assembled_matrix(device, cells):
    # the same system with the term fused ("fused") and on its band ("band"): the general kernel (F and
    # K x, boundary values) and the multigrid's homogeneous velocity block, on a random vector, against
    # each other and against the scipy matrix; gravity along the last two axes (the term on two components)
    dim = len(cells)
    grid = wm.Grid(cells=cells, extent=(1.0, 0.8, 1.0)[:dim], device=device)
    rho = _interface_density(dim)
    gravity = (0.0,) * (dim - 2) + (-0.7, -10.0)
    eta = lambda *x: np.exp(np.sin(3 * sum(x)))  # noqa: E731
    bc = {"left": "no_slip", "top": {"velocity": (0.3,) + (0.0,) * (dim - 1)}}
    rng = np.random.default_rng(5)
    x = wp.array(rng.standard_normal(StokesSystem(grid, 1.0).size), dtype=grid.scalar, device=device)
    out = {}
    for mode in ("fused", "band"):
        system = StokesSystem(grid, eta, density=rho, gravity=gravity, bc=bc)
        system.fssa_band = mode
        system.set_fssa(wm.FSSA(theta=0.7, dt=0.4), density=rho)
        nv = system.velocity_size
        k, f, a = system.zeros(), system.zeros(), wp.zeros(nv, dtype=grid.scalar, device=device)
        system.apply(x, k, k, 1.0, 0.0)
        system.residual(x, f)
        system._launch(x[:nv], 0.0, -1.0, None, 0.0, a, velocity_only=True)
        out[mode] = (k.numpy(), f.numpy(), a.numpy())
        if mode == "band":
            for d in range(dim - 2, dim):
                count = len(_band(system, d))
                assert system.fssa[d].banded == 1 and 0 < count < 0.5 * system.sizes[d], count
            K = assemble(system)
    scale = np.abs(out["fused"][0]).max()
    for got, want in zip(out["band"], out["fused"]):
        assert np.abs(got - want).max() <= 1e-12 * scale
    np.testing.assert_allclose(out["band"][0], K @ x.numpy(), rtol=0, atol=1e-12 * scale)
    np.testing.assert_allclose(out["band"][2], K[:nv, :nv] @ x.numpy()[:nv], rtol=0, atol=1e-12 * scale)
    plain = StokesSystem(grid, eta, density=rho, gravity=gravity, bc=bc)
    plain.apply(x, k := plain.zeros(), k, 1.0, 0.0)
    assert np.abs(k.numpy() - out["band"][0]).max() > 1e-6 * scale  # the term is there


def test_auto_chooses_the_band_where_it_pays(device):
    # a surface (one density step, 2 band rows of 129) on a 128 x 64 grid: "auto" takes the band; a density
    # varying everywhere (every interior node in the band): the fused term
    from warpmic.stokes.system import FSSA_BAND_FRACTION, FSSA_BAND_OVERHEAD

    grid = wm.Grid(cells=(128, 64), extent=(2.0, 1.0), device=device)
    for rho, banded in ((lambda x, y: np.where(y > 0.7, 0.0, 1.0), 1), (lambda x, y: 1.0 + y, 0)):
        system = StokesSystem(grid, 1.0, density=rho, gravity=(0.0, -1.0))
        system.set_fssa(wm.FSSA(theta=0.5, dt=1.0), density=rho)
        count = int(system.fssa[1].band_count.numpy()[0])
        assert count == (2 * 128 if banded else 128 * 63)
        assert system.fssa[1].banded == banded
        assert (count <= FSSA_BAND_FRACTION * system.sizes[1] - FSSA_BAND_OVERHEAD) == bool(banded)


def test_multigrid_with_the_band_solves_as_the_fused_term(device):
    # the drunken-sailor column (air 1e15, lid 1e21, mantle 1e20) at 32 x 40: the multigrid with the band
    # on every level (the coarse levels' bands from their restricted density) takes the fused term's
    # iterations and gives its solution to the solve tolerance
    grid = wm.Grid(cells=(32, 40), extent=(500e3, 600e3), device=device)
    interface = lambda x: 400e3 + 5e3 * np.cos(2 * np.pi * x / 500e3)  # noqa: E731
    rho = lambda x, y: np.where(y > 500e3, 0.0, np.where(y > interface(x), 3300.0, 3200.0))  # noqa: E731
    eta = lambda x, y: np.where(y > 500e3, 1e15, np.where(y > interface(x), 1e21, 1e20))  # noqa: E731
    fssa = wm.FSSA(theta=0.5, dt=wp.full(1, 1e4 * YEAR, dtype=grid.scalar, device=device))
    solved = {}
    for mode in ("fused", "band"):
        solver = wm.StokesSolver(grid, gravity=(0.0, -10.0), bc={"bottom": "no_slip"}, method="multigrid", rtol=1e-8)
        solver.solve(eta, density=1.0)  # builds the system (plain), whose fssa_band the FSSA solve then uses
        solver.system.fssa_band = mode
        solution = solver.solve(eta, density=rho, fssa=fssa)
        levels = solver.preconditioner.levels
        assert len(levels) >= 2
        for level in levels:
            assert level.system.fssa[1].banded == (mode == "band")
        solved[mode] = (solution.iterations, solution.velocity.fields[1].numpy())
    assert abs(solved["band"][0] - solved["fused"][0]) <= 1
    scale = np.abs(solved["fused"][1]).max()
    assert np.abs(solved["band"][1] - solved["fused"][1]).max() <= 1e-5 * scale


def test_translation_mode_is_kept_under_reuse_and_recomputed_beyond_the_tolerance(device):
    # refresh(reuse=True) (solve(reuse_setup=True)) keeps z, u and E of the FSSA translation mode while θΔt,
    # the cell density and η moved by at most reuse_tolerance (0.1) since their set-up; beyond it, or without
    # reuse, they are computed again. A kept mode preconditions only: the solution meets the tolerance.
    grid = wm.Grid(cells=(16, 20), extent=(500e3, 600e3), device=device)
    interface = lambda x: 400e3 + 5e3 * np.cos(2 * np.pi * x / 500e3)  # noqa: E731
    rho = lambda x, y: np.where(y > 500e3, 0.0, np.where(y > interface(x), 3300.0, 3200.0))  # noqa: E731
    eta = lambda x, y: np.where(y > 500e3, 1e18, np.where(y > interface(x), 1e21, 1e20))  # noqa: E731
    dt = wp.full(1, 1e4 * YEAR, dtype=grid.scalar, device=device)
    fssa = wm.FSSA(theta=0.5, dt=dt)
    solver = wm.StokesSolver(grid, gravity=(0.0, -10.0), bc={"bottom": "no_slip"}, method="multigrid", rtol=1e-8,
                             coarsest_size=100)
    cold = solver.solve(eta, density=rho, fssa=fssa)
    mode = solver.preconditioner._fssa_mode
    assert mode.setups == 1
    energy = mode.energy
    steps = [  # (what changes, reuse_setup, set-ups after)
        (lambda: None, True, 1),  # nothing: kept
        (lambda: dt.fill_(1.05e4 * YEAR), True, 1),  # θΔt by 5 %: kept
        (lambda: dt.fill_(1.3e4 * YEAR), True, 2),  # by 30 % (against the set-up's): recomputed
        (lambda: None, False, 3),  # no reuse: recomputed
    ]
    for change, reuse, setups in steps:
        change()
        solution = solver.solve(eta, density=rho, fssa=fssa, reuse_setup=reuse)
        assert mode.setups == setups, (setups, mode.setups)
        assert solution.residual <= 1e-8 * 1.01
    assert solution.iterations <= cold.iterations + 2
    assert mode.energy != energy  # computed for the new θΔt
    # the density: the lid 3300 → 3400 kg/m³ (3 % of the largest z) kept, → 4000 (21 %) recomputed
    for lid, setups in ((3400.0, 3), (4000.0, 4)):
        heavier = lambda x, y, lid=lid: np.where(y > 500e3, 0.0, np.where(y > interface(x), lid, 3200.0))  # noqa: E731
        solver.solve(eta, density=heavier, fssa=fssa, reuse_setup=True)
        assert mode.setups == setups, (lid, mode.setups)
    # the viscosity: the mantle 1e20 → 1.05e20 kept, → 2e20 recomputed
    heavier = lambda x, y: np.where(y > 500e3, 0.0, np.where(y > interface(x), 4000.0, 3200.0))  # noqa: E731
    for mantle, setups in ((1.05e20, 4), (2e20, 5)):
        softer = lambda x, y, m=mantle: np.where(y > 500e3, 1e18, np.where(y > interface(x), 1e21, m))  # noqa: E731
        solver.solve(softer, density=heavier, fssa=fssa, reuse_setup=True)
        assert mode.setups == setups, (mantle, mode.setups)


def test_schur_fssa_reuse_keeps_the_mode_across_time_steps(device):
    # schur_fssa="reuse": the mode is kept across refreshes without reuse_setup (a time loop's), within the
    # tolerance; a bad option value is refused
    grid = wm.Grid(cells=(16, 20), extent=(500e3, 600e3), device=device)
    rho = lambda x, y: np.where(y > 500e3, 0.0, np.where(y > 400e3, 3300.0, 3200.0))  # noqa: E731
    eta = lambda x, y: np.where(y > 500e3, 1e18, np.where(y > 400e3, 1e21, 1e20))  # noqa: E731
    dt = wp.full(1, 1e4 * YEAR, dtype=grid.scalar, device=device)
    fssa = wm.FSSA(theta=0.5, dt=dt)
    solver = wm.StokesSolver(grid, gravity=(0.0, -10.0), bc={"bottom": "no_slip"}, method="multigrid", rtol=1e-8,
                             coarsest_size=100, schur_fssa="reuse")
    for value, setups in ((1e4, 1), (1e4, 1), (1.02e4, 1), (2e4, 2)):
        dt.fill_(value * YEAR)
        solution = solver.solve(eta, density=rho, fssa=fssa)
        assert solver.preconditioner._fssa_mode.setups == setups
        assert solution.residual <= 1e-8 * 1.01
    with pytest.raises(ValueError, match="schur_fssa"):
        wm.StokesSolver(grid, method="multigrid", schur_fssa="sometimes").solve(eta, density=rho)
