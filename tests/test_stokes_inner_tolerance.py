"""Session 11 (issue 16): the inner CG to a relative tolerance (``inner_tolerance``) and FGMRES's gap checks
(``gap_checks``: a cycle restarted where rounding parts the true residual from its estimate).

benchmarks/results/README.md, "Session 11, Stokes (issue 16)", has the measurements these guard.
"""

import math
import warnings

import numpy as np
import pytest
import warp as wp

import warpmic as wm
from warpmic.analytical import MultiSinker
from warpmic.stokes import StokesFloorWarning
from warpmic.stokes.multigrid import MultigridPreconditioner, _trial_residual, solve_multigrid
from warpmic.stokes.system import StokesSystem


def _sinkers(n: int, device) -> StokesSystem:
    scene = MultiSinker(3, 8, contrast=1e6, radius=0.075, seed=0)
    grid = wm.Grid((n,) * 3, (1.0,) * 3, device=device)
    return StokesSystem(grid, scene.viscosity, density=scene.density, gravity=(0.0, 0.0, -1.0))


def _velocity_residual(system: StokesSystem, tolerance: float | None, cap: int | None, f: np.ndarray) -> tuple:
    """One application of a preconditioner with ``inner_tolerance`` / cap on [f, 0] (zero pressure input: the
    velocity right-hand side is f itself): (‖f − A u‖/‖f‖, velocity solves)."""
    other = MultigridPreconditioner(system, coarse="galerkin_rt0", inner_tolerance=tolerance, inner_iterations=cap)
    nv = system.velocity_size
    src = np.zeros(system.size)
    src[:nv] = f
    src_w, dst = system.zeros(), system.zeros()
    src_w.assign(src.astype(np.float64))
    other.apply(src_w, dst)
    u = wp.clone(dst[:nv])
    top = other.levels[0]
    r = wp.zeros_like(u)
    f_w = wp.array(f, dtype=wp.float64, device=system.grid.device)
    top.apply_A(u, r, alpha=-1.0, y=f_w, beta=1.0)
    d = system.velocity_diagonal_inverse().numpy()  # the stopping norm: ‖r‖²_{D⁻¹} = Σ r_i² / D_ii
    return float(np.sqrt(np.sum(r.numpy() ** 2 * d) / np.sum(f**2 * d))), other.velocity_solves


def test_inner_tolerance_stops_at_the_first_step_that_meets_it(device):
    """With τ = 1e-6 the application's velocity solves A u = f to ‖f − A u‖_{D⁻¹} ≤ τ‖f‖_{D⁻¹} (recomputed here
    with the operator and the diagonal), and one step fewer (the cap one below the count it used) does not: it
    stops at the first step that meets τ. Catches a tolerance that is ignored (4 fixed steps leave far more), a
    squared norm compared with τ instead of τ² (far fewer steps: the residual stays above τ), the unscaled norm
    (stiff rows dominate: a different count), or a stop one step late or early."""
    system = _sinkers(12, device)
    b = system.zeros()
    system.residual(system.initial_guess(), b)
    f = b.numpy()[: system.velocity_size].astype(np.float64)  # the sinkers' buoyancy
    tau = 1e-6
    rel, solves = _velocity_residual(system, tau, None, f)
    assert rel <= tau * 1.05, rel  # the CG residual recurrence against the recomputed one
    assert 2 <= solves < 50, solves
    short, used = _velocity_residual(system, tau, solves - 1, f)
    assert used == solves - 1 and short > tau, (short, used)
    fixed, fixed_solves = _velocity_residual(system, None, 4, f)
    assert fixed > 100 * tau and fixed_solves == 4, (fixed, fixed_solves)


def test_inner_tolerance_and_gap_checks_refuse_bad_values(device):
    system = _sinkers(8, device)
    for bad in (0.0, 1.0, -1e-3, math.nan):
        with pytest.raises(ValueError, match="inner_tolerance"):
            MultigridPreconditioner(system, inner_tolerance=bad)
    with pytest.raises(ValueError, match="inner_tolerance"):
        MultigridPreconditioner(system, inner_tolerance=1e-2, use_cuda_graph="solve")
    x = system.initial_guess()
    with pytest.raises(ValueError, match="gap_checks"):
        solve_multigrid(system, x, r0=1.0, rtol=1e-8, gap_checks="yes")
    with pytest.raises(ValueError, match="gap_checks"):
        solve_multigrid(system, x, r0=1.0, rtol=1e-8, gap_checks=True, gram_schmidt="delayed")


def test_trial_residual_is_b_minus_K_of_x_plus_Z_y(device):
    """fgmres' gap check against numpy: trial = x + Z[:k] y with y from the k × k upper triangle of H and g, and
    w = b − K trial. Catches a check of the wrong iterate (x without the cycle's correction, a sign, k ± 1 rows)."""
    rng = np.random.default_rng(1)
    n, k, m = 40, 5, 8
    Kd = rng.standard_normal((n, n)) + n * np.eye(n)
    H = np.triu(rng.standard_normal((m + 1, m)), -1) + 3 * np.eye(m + 1, m)
    g = rng.standard_normal(m + 1)
    Z = rng.standard_normal((m, n))
    x, b = rng.standard_normal(n), rng.standard_normal(n)
    arr = lambda a: wp.array(a, dtype=wp.float64, device=device)  # noqa: E731
    Zw, xw, bw, w, trial = arr(Z), arr(x), arr(b), arr(np.zeros(n)), arr(np.zeros(n))

    def apply_K(src, dst):
        dst.assign(Kd @ src.numpy())

    from warpmic._kernels import stokes_kernels as K

    dot = lambda a: float(np.dot(a.numpy(), a.numpy()))  # noqa: E731
    norm = _trial_residual(xw, H, g, k, Zw, w, bw, apply_K, trial, dot, K.vector_kernels(wp.float64).axpby)
    y = np.linalg.solve(np.triu(H[:k, :k]), g[:k])
    expect_x = x + Z[:k].T @ y
    np.testing.assert_allclose(trial.numpy(), expect_x, rtol=1e-13, atol=1e-13)
    np.testing.assert_allclose(w.numpy(), b - Kd @ expect_x, rtol=1e-12, atol=1e-12)
    assert norm == pytest.approx(np.linalg.norm(b - Kd @ expect_x), rel=1e-12)
    np.testing.assert_allclose(xw.numpy(), x)  # x itself untouched


def _solve16(**options):
    """3D 16³, 8 sinkers at Δη = 1e6, RT0 Galerkin levels, rtol 1e-8: (solution, solver, spec, grid)."""
    scene = MultiSinker(3, 8, contrast=1e6, radius=0.075, seed=0)
    grid = wm.Grid((16,) * 3, (1.0,) * 3, device="cpu")
    solver = wm.StokesSolver(grid, rtol=1e-8, max_iterations=60, coarse="galerkin_rt0", **options)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", StokesFloorWarning)
        sol = solver.solve(scene.viscosity, density=scene.density)
    return sol, solver, dict(viscosity=scene.viscosity, density=scene.density), grid


def _independent(sol, spec, grid) -> float:
    from test_stokes_multisinker import _independent_residual

    return _independent_residual(sol, spec, grid)


def test_gap_checks_restart_where_the_estimate_leaves_the_true_residual():
    """3D 16³, 8 sinkers at Δη = 1e6, Raviart-Thomas Galerkin levels, rtol 1e-8 (CPU, float64). Without gap
    checks the first FGMRES cycle's estimate runs to 2.3e-9 while its true residual is 1.2e-6 (the history's jump
    at the restart: 28 iterations); with them the cycle restarts where the two part (27; the restart's history
    entry is the true residual, so no estimate lies 100 times below a later entry), the residual recomputed with
    the assembled K (tests/test_stokes_multisinker.py). Catches a gap check that never fires (28 and the jump),
    one that restarts from a stale iterate (its residual, or its count)."""
    rt0, _, spec, grid = _solve16()
    gap, _, _, _ = _solve16(gap_checks=True)
    rt0_history, history = np.asarray(rt0.residuals), np.asarray(gap.residuals)
    low = int(np.argmax(rt0_history <= 5e-9))  # the plain FGMRES's signature
    assert rt0_history[low] <= 5e-9 and rt0_history[low + 1:].max() > 100 * rt0_history[low]
    assert all(history[i] * 100 > history[i + 1:].max() for i in range(len(history) - 1))
    assert gap.residual <= max(1e-8, gap.floor)
    assert _independent(gap, spec, grid) <= max(1e-8, gap.floor) * 1.01
    assert gap.iterations < rt0.iterations, (gap.iterations, rt0.iterations)


def test_3d_multisinker_inner_tolerance_count():
    """The same case with the inner CG to τ = 1e-2 (capped at 50) and gap checks: 28 FGMRES iterations with 223
    velocity solves, 8.0 an application (measured; 4 fixed steps: 28 and 112, and τ = 1e-6: 25 and 446), the
    residual recomputed with the assembled K. At 16³ the fixed 4 steps are as good (the velocity block degrades
    only from 32³ on: benchmarks/velocity_block.py), so this guards the lever's logic on the whole solve: it
    catches a tolerance that is ignored (the cap: 50 an application), compared on the unsquared norm (τ = 0.1
    in effect: about 4 an application) or stopping a step late, and an outer count that the inexact inner solve
    spoils (more than 30)."""
    sol, solver, spec, grid = _solve16(gap_checks=True, inner_tolerance=1e-2)
    assert sol.residual <= max(1e-8, sol.floor)
    assert _independent(sol, spec, grid) <= max(1e-8, sol.floor) * 1.01
    assert sol.iterations <= 30, sol.iterations
    per_application = solver.preconditioner.velocity_solves / sol.iterations
    assert 6.5 <= per_application <= 9.5, per_application
