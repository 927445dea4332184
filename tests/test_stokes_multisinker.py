"""The default multigrid on the multi-sinker family (issue 16), and honest stopping for every method.

Each hard case asserts convergence and the velocity against the direct solve; the plain V-cycle
(the previous default) needed over 500 FGMRES iterations at 2D 128² with 8 sinkers at 1e4 and
failed at 1e6 and in 3D at 32³, so the iteration bounds catch a default that loses the
deflated inner iteration (benchmarks/multisinker.py has the numbers).
"""

import warnings

import numpy as np
import pytest
import scipy.sparse.linalg  # noqa: F401

import warpmic as wm
from warpmic.analytical import MultiSinker
from warpmic.stokes import StokesFloorWarning
from warpmic.stokes.assembly import assemble
from warpmic.stokes.system import StokesSystem


def _velocity_error(sol, ref) -> float:
    return max(float(np.abs(a.numpy() - b.numpy()).max() / np.abs(b.numpy()).max())
               for a, b in zip(sol.velocity.fields, ref.velocity.fields))


@pytest.mark.parametrize("dim, n, count, radius, bound", [(2, 64, 8, 0.05, 80), (3, 16, 4, 0.12, 80)],
                         ids=["2d-64-8x1e6", "3d-16-4x1e6"])
def test_multisinker_default_converges_to_the_direct_solution(dim, n, count, radius, bound):
    scene = MultiSinker(dim, count, contrast=1e6, radius=radius, seed=0)
    grid = wm.Grid((n,) * dim, (1.0,) * dim, device="cpu")
    spec = dict(viscosity=scene.viscosity, density=scene.density, rtol=1e-8)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", StokesFloorWarning)
        direct = wm.solve_stokes(grid, method="direct", **spec)
        mg = wm.solve_stokes(grid, method="multigrid", max_iterations=bound, **spec)
    assert mg.residual <= max(1e-8, mg.floor)
    assert mg.iterations <= bound
    # both meet ‖F‖ ≤ 1e-8 ‖b‖ (or the floor); the velocity error that leaves, measured: 7e-9 (2D, 47
    # iterations), 1e-8 (3D, 55); the plain V-cycle (deflate=False, inner_iterations=1) fails both within 80
    assert _velocity_error(mg, direct) < 1e-6


def test_multisinker_scene_is_reproducible_and_apart():
    a = MultiSinker(2, 32, contrast=1e4, radius=0.05, seed=3)
    b = MultiSinker(2, 32, contrast=1e4, radius=0.05, seed=3)
    np.testing.assert_array_equal(a.centres, b.centres)
    d = np.linalg.norm(a.centres[:, None] - a.centres[None], axis=-1) + np.eye(32)
    assert d.min() >= 2.5 * 0.05 - 1e-12
    assert a.viscosity(*a.centres.T).tolist() == [1e4] * 32 and a.density(0.0, 0.0) == 0.0
    with pytest.raises(ValueError, match="cannot place"):
        MultiSinker(2, 200, contrast=10.0, radius=0.1)


def _independent_residual(sol, spec, grid) -> float:
    """‖b − K x‖ / ‖b‖ with K assembled by scipy (:mod:`warpmic.stokes.assembly`) and b the body
    force on the interior velocity nodes (free slip, zero wall values: the Dirichlet rows and the
    continuity rows have b = 0), all in float64 from the returned fields."""
    system = StokesSystem(wm.Grid(grid.cells, grid.extent, device="cpu"), spec["viscosity"], density=spec["density"])
    K = assemble(system)
    b = []
    for d, f in enumerate(system.force_np):
        f = f.copy()
        idx = [slice(None)] * grid.dim
        for i in (0, -1):
            idx[d] = i
            f[tuple(idx)] = 0.0
        b.append(f.ravel())
    b = np.concatenate(b + [np.zeros(system.sizes[grid.dim])])
    x = np.concatenate([c.numpy().astype(np.float64).ravel() for c in sol.velocity.fields] +
                       [sol.pressure.numpy().astype(np.float64).ravel()])
    return float(np.linalg.norm(b - K @ x) / np.linalg.norm(b))


# the stopping test of every method: the pseudo-transient solver joins through this list (its own tests)
HONEST_METHODS = ["multigrid", "direct", "pseudo_transient"]


@pytest.mark.parametrize("method", HONEST_METHODS)
@pytest.mark.parametrize("dtype, rtol", [(np.float64, 1e-8), (np.float32, 3e-3)], ids=["f64", "f32"])
def test_reported_residual_meets_rtol_independently(method, dtype, rtol):
    # 16² with a 1e2 block: the floors 16 ε ‖D v‖ / ‖b‖ (float64 ~1e-13, float32 ~6e-4; ‖D v‖ / ‖b‖
    # grows as n²) lie below rtol, so the solve must meet rtol itself; a solver stopping on a
    # preconditioned or estimated residual, or accepting rtol with slack, fails the recomputation
    grid = wm.Grid((16, 16), (1.0, 1.0), device="cpu", dtype=dtype)
    inside = lambda x, y: (np.abs(x - 0.5) < 0.2) & (np.abs(y - 0.6) < 0.2)  # noqa: E731
    spec = dict(viscosity=lambda x, y: np.where(inside(x, y), 100.0, 1.0), density=lambda x, y: np.where(inside(x, y), 1.0, 0.0))
    with warnings.catch_warnings():
        warnings.simplefilter("error", StokesFloorWarning)
        sol = wm.solve_stokes(grid, method=method, rtol=rtol, **spec)
    assert not sol.floor_limited and sol.stop_reason == "rtol"
    assert sol.residual <= rtol
    assert _independent_residual(sol, spec, grid) <= rtol


@pytest.mark.parametrize("method", HONEST_METHODS)
def test_rounding_floor_stop_is_reported_and_warns(method):
    # rtol 1e-13 below the float64 floor of a 1e6 block: the result says it stopped at the floor
    grid = wm.Grid((32, 32), (1.0, 1.0), device="cpu")
    inside = lambda x, y: (np.abs(x - 0.5) < 0.25) & (np.abs(y - 0.5) < 0.25)  # noqa: E731
    spec = dict(viscosity=lambda x, y: np.where(inside(x, y), 1e6, 1.0), density=lambda x, y: np.where(inside(x, y), 0.01, 0.0))
    with pytest.warns(StokesFloorWarning, match="rounding floor"):
        sol = wm.solve_stokes(grid, method=method, rtol=1e-13, **spec)
    assert sol.floor_limited and sol.stop_reason == "rounding floor"
    assert 1e-13 < sol.residual <= sol.floor


def test_rtol_below_the_float32_floor_is_refused_by_name_on_request():
    # on_floor="raise": a float32 solve asked for rtol 1e-8 (its floor on this 1e2 block is ~6e-4)
    # raises StokesError naming the float32 floor and the rtol it can meet; "warn" returns the float32
    # fields stopped at the floor, with the warning
    grid = wm.Grid((16, 16), (1.0, 1.0), device="cpu", dtype=np.float32)
    inside = lambda x, y: (np.abs(x - 0.5) < 0.2) & (np.abs(y - 0.6) < 0.2)  # noqa: E731
    spec = dict(viscosity=lambda x, y: np.where(inside(x, y), 100.0, 1.0), density=lambda x, y: np.where(inside(x, y), 1.0, 0.0))
    with pytest.raises(wm.StokesError, match="below the float32 rounding floor .* or solve in float64"):
        wm.solve_stokes(grid, method="multigrid", rtol=1e-8, on_floor="raise", **spec)
    with pytest.warns(StokesFloorWarning):
        sol = wm.solve_stokes(grid, method="multigrid", rtol=1e-8, on_floor="warn", **spec)
    assert sol.floor_limited and 1e-8 < sol.residual <= sol.floor
    assert sol.velocity.fields[0].numpy().dtype == np.float32 and sol.refinements == 0
    with pytest.raises(ValueError, match="on_floor"):
        wm.StokesSolver(grid, on_floor="ignore")


@pytest.mark.parametrize("method, contrast", [("multigrid", 1e2), ("direct", 1e2), ("multigrid", 1e6)],
                         ids=["multigrid-1e2", "direct-1e2", "multigrid-1e6"])
def test_float32_grid_refines_in_float64_to_rtol_by_default(method, contrast):
    # the default on_floor ("auto" = "refine" on float32 grids): the float32 solve stops at its floor
    # (~6e-4 at 1e2; above 1 for the 1e6 block), then float64 residuals with float32 corrections
    # reach rtol 1e-8 (measured 7.5e-12 after 2 steps; direct 4.7e-13 after 1; 1e6: 1.2e-8 at the
    # float64 floor after 3). The residual is recomputed from the returned float64 fields with the
    # assembled operator: a refinement that returned float32 fields, stopped at the float32 floor
    # or added the correction with the wrong sign or scale fails it.
    grid = wm.Grid((16, 16) if contrast < 1e3 else (32, 32), (1.0, 1.0), device="cpu", dtype=np.float32)
    inside = lambda x, y: (np.abs(x - 0.5) < 0.2) & (np.abs(y - 0.6) < 0.2)  # noqa: E731
    spec = dict(viscosity=lambda x, y: np.where(inside(x, y), contrast, 1.0),
                density=lambda x, y: np.where(inside(x, y), 1.0, 0.0))
    with warnings.catch_warnings():
        warnings.simplefilter("error" if contrast < 1e3 else "ignore", StokesFloorWarning)
        try:
            sol = wm.solve_stokes(grid, method=method, rtol=1e-8, **spec)
        except wm.StokesError as error:
            # the 1e6 block's float32 floor is above 1: its corrections may stall (it converged with the
            # LU coarsest inverse and with the Cholesky one after allowing slow steps); then the error
            # must name the float32 floor. The 1e2 cases must converge.
            assert contrast > 1e3 and "float32 rounding floor" in str(error) and "solve in float64" in str(error)
            return
    assert sol.refinements >= 1
    assert sol.velocity.fields[0].numpy().dtype == np.float64 and sol.velocity.grid.cells == grid.cells
    limit = 1e-8 if contrast < 1e3 else max(1e-8, sol.floor)  # 1e6: the float64 floor, 6e-8 here
    assert sol.residual <= limit
    assert _independent_residual(sol, spec, grid) <= 1.01 * limit


def test_float32_refinement_where_it_does_not_apply():
    # pseudo_transient has no float32 correction solve: the default ("auto") keeps its warned floor stop
    # (float32 fields), an explicit on_floor="refine" is refused by name; catches "auto" raising for PT
    grid = wm.Grid((16, 16), (1.0, 1.0), device="cpu", dtype=np.float32)
    inside = lambda x, y: (np.abs(x - 0.5) < 0.2) & (np.abs(y - 0.6) < 0.2)  # noqa: E731
    spec = dict(viscosity=lambda x, y: np.where(inside(x, y), 100.0, 1.0), density=lambda x, y: np.where(inside(x, y), 1.0, 0.0))
    with pytest.warns(StokesFloorWarning):
        sol = wm.solve_stokes(grid, method="pseudo_transient", rtol=1e-5, **spec)
    assert sol.floor_limited and sol.refinements == 0 and sol.velocity.fields[0].numpy().dtype == np.float32
    with pytest.raises(wm.StokesError, match="supports 'multigrid' and 'direct'"):
        wm.solve_stokes(grid, method="pseudo_transient", rtol=1e-5, on_floor="refine", **spec)


def test_3d_multisinker_default_count_with_edge_blocks():
    """3D 16³, 8 staircase sinkers (radius 0.075: 1.2 cells) at Δη = 1e6, benchmarks/multisinker.py's
    3D case: the default (stiff-edge blocks) takes 30 FGMRES iterations, 20 to reach 1e-6; the
    session-7 default (``edge_blocks=False``) takes 105 and 77 (CPU, float64, measured). The bounds
    catch a default that loses the blocks in 3D or a V-cycle change that costs more than a fifth."""
    scene = MultiSinker(3, 8, contrast=1e6, radius=0.075, seed=0)
    grid = wm.Grid((16,) * 3, (1.0,) * 3, device="cpu")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", StokesFloorWarning)
        sol = wm.solve_stokes(grid, viscosity=scene.viscosity, density=scene.density, rtol=1e-8, max_iterations=60)
    history = np.asarray(sol.residuals)
    assert sol.residual <= max(1e-8, sol.floor)
    assert sol.iterations <= 36, sol.iterations
    assert int(np.argmax(history <= 1e-6)) <= 24


def _sinkers_16_against_default(**options):
    """3D 16³, 8 sinkers at Δη = 1e6, rtol 1e-8: (the rediscretised levels' solve, the default until session 12,
    solve with ``options``, spec, grid)."""
    scene = MultiSinker(3, 8, contrast=1e6, radius=0.075, seed=0)
    grid = wm.Grid((16,) * 3, (1.0,) * 3, device="cpu")
    spec = dict(viscosity=scene.viscosity, density=scene.density)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", StokesFloorWarning)
        plain = wm.solve_stokes(grid, rtol=1e-8, max_iterations=60, coarse="rediscretised", **spec)
        sol = wm.solve_stokes(grid, rtol=1e-8, max_iterations=60, **options, **spec)
    return plain, sol, spec, grid


def test_3d_multisinker_augmented_lagrangian_takes_fewer_iterations():
    """The same 3D 16³ case with the augmented-Lagrangian velocity blocks (``augmentation=3``, session 10): 26
    FGMRES iterations and 15 to reach 1e-6 against the default's 30 and 20 (CPU, float64, measured), and the
    residual it reports is the ORIGINAL system's, recomputed here with the assembled K (not the augmented
    system's, which the preconditioner P_γ⁻¹ L never forms). Catches an augmented preconditioner that loses its
    Schur shift Ŝ⁻¹ − γ h_min (with (1 + γ) Ŝ⁻¹ instead: 32 iterations, 27 to 1e-6, in the numpy harness
    ``benchmarks/stokes_levers.py``, whose cycle takes 20 / 15 with the shift), or a solve that stops on the
    augmented residual."""
    plain, sol, spec, grid = _sinkers_16_against_default(augmentation=3.0, coarse="rediscretised")
    history = np.asarray(sol.residuals)
    assert sol.residual <= max(1e-8, sol.floor)
    assert _independent_residual(sol, spec, grid) <= max(1e-8, sol.floor) * 1.01
    assert sol.iterations <= 28 and sol.iterations < plain.iterations, (sol.iterations, plain.iterations)
    reach = int(np.argmax(history <= 1e-6))
    assert reach <= 17 and reach < int(np.argmax(np.asarray(plain.residuals) <= 1e-6)), reach


def test_3d_multisinker_rt0_galerkin_takes_fewer_iterations():
    """The 3D 16³ case (8 sinkers, Δη = 1e6) with Galerkin coarse levels built from the Raviart-Thomas transfers
    (``coarse="galerkin_rt0"``, session 10): 28 FGMRES iterations and 18 to 1e-6 against the default's 30 and 20
    (CPU, float64, measured; the multilinear Galerkin levels take 28 and 19), the residual recomputed with the
    assembled K. Catches a cycle whose transfers are not the products' P (the coarse correction is then no
    Galerkin projection) or a V-cycle that kept the multilinear transfers."""
    plain, sol, spec, grid = _sinkers_16_against_default(coarse="galerkin_rt0")
    assert sol.residual <= max(1e-8, sol.floor)
    assert _independent_residual(sol, spec, grid) <= max(1e-8, sol.floor) * 1.01
    assert sol.iterations <= 28 and sol.iterations < plain.iterations, (sol.iterations, plain.iterations)
    reach = int(np.argmax(np.asarray(sol.residuals) <= 1e-6))
    assert reach <= 18 and reach < int(np.argmax(np.asarray(plain.residuals) <= 1e-6)), reach
