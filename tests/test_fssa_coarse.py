"""The FSSA term on the multigrid's coarse levels (issue 13, session 9b): the coarsest level's dense inverse
inverts that level's own matrix-free operator, FSSA term included (before the fix of
``multigrid.coarsen_fssa`` the coarse systems' own θ and Δt stayed 0, so the assembled coarsest block had no
FSSA term while the operator it stands for had it), and what that did to the drunken sailor's time loop."""

import numpy as np
import pytest
import warp as wp

import warpmic as wm
from warpmic.stokes import multigrid
from warpmic.stokes.assembly import velocity_block

from test_examples import load

KYR = 1e3 * 365.25 * 24 * 3600.0


def _column_solver(device, n):
    grid = wm.Grid(cells=(n, n), extent=(500e3, 600e3), device=device)
    interface = lambda x: 400e3 + 5e3 * np.cos(2 * np.pi * x / 500e3)  # noqa: E731
    viscosity = lambda x, y: np.where(y > 500e3, 1e15, np.where(y > interface(x), 1e21, 1e20))  # noqa: E731
    density = lambda x, y: np.where(y > 500e3, 0.0, np.where(y > interface(x), 3300.0, 3200.0))  # noqa: E731
    eta = {at: wm.GridField.from_function(grid, viscosity, at=at) for at in ("centers", "nodes")}
    rho = {at: wm.GridField.from_function(grid, density, at=at) for at in ("vx", "vy")}
    solver = wm.StokesSolver(grid, gravity=(0.0, -10.0), bc={"bottom": "no_slip"}, method="multigrid", rtol=1e-8)
    solution = solver.solve(eta, density=rho, fssa=wm.FSSA(theta=0.5, dt=10 * KYR))
    return solver, solution


def test_coarsest_inverse_inverts_the_coarse_fssa_operator(device):
    # 32² column: two levels, the 16² one inverted densely. Each coarse level's θΔt (what its assembled block
    # reads) is the fine one's, and the dense inverse times the level's matrix-free operator (FSSA term on) is
    # the identity to rounding. With θ, Δt left at 0 on the coarse systems (the bug) the dense inverse is that
    # of the block without FSSA: ‖D⁻¹_dense A x − x‖ is then ~1e-1 of ‖x‖, not 1e-9.
    solver, _ = _column_solver(device, 32)
    pre = solver.preconditioner
    theta_dt = solver.system.fssa_host()[0]
    assert theta_dt == pytest.approx(0.5 * 10 * KYR, rel=1e-12)
    assert len(pre.levels) >= 2
    for level in pre.levels[1:]:
        host = level.system.fssa_host()
        assert host is not None and host[0] == pytest.approx(theta_dt, rel=1e-12)
    coarsest = pre.levels[-1]
    assert coarsest.dense is not None
    block = velocity_block(coarsest.system).toarray()
    n = coarsest.system.velocity_size
    x = np.random.default_rng(3).standard_normal(n)
    xs = wp.array(x, dtype=wp.float64, device=device)
    ax = wp.zeros_like(xs)
    coarsest.apply_A(xs, ax)
    np.testing.assert_allclose(ax.numpy(), block @ x, rtol=1e-9, atol=1e-9 * np.abs(block @ x).max())
    back = coarsest.dense.numpy() @ ax.numpy()
    assert np.linalg.norm(back - x) <= 1e-8 * np.linalg.norm(x)


def test_sailor_loop_solves_converge_like_the_plain_ones(device):
    # The drunken sailor (examples/drunken_sailor.py: sticky air 1e16, cut cells, multigrid) at 32 × 38, the
    # solve of step 6, warm-started: with the coarsest inverse of the FSSA operator it takes the plain solve's
    # 8 iterations (measured: 8 against 8; benchmarks/free_surface.py --part loop-stall). With the coarsest inverse
    # of the operator without FSSA (the session-9a state, emulated by zeroing the coarse θ after each coarsening)
    # it took 10 (the residual stalling at 9.4e-6, 7.3e-6, 4.3e-6).
    scene = load("drunken_sailor")
    model = scene.build(32, device=device, dt=10 * KYR, fssa=0.5, stokes={"method": "multigrid"})
    for _ in range(5):
        model.step()
    solver, captured = model._stokes_solver, {}
    original = solver.solve

    def capture(viscosity, **kwargs):
        captured.setdefault("call", (viscosity, kwargs))
        return original(viscosity, **kwargs)

    solver.solve = capture
    model.step()
    solver.solve = original
    viscosity, kwargs = captured["call"]
    fixed = original(viscosity, **kwargs)
    plain = wm.StokesSolver(model.grid, gravity=model.gravity, bc=model.bc, method="multigrid")
    reference = plain.solve(viscosity, **{k: v for k, v in kwargs.items() if k != "fssa"})
    assert fixed.warm_started and reference.warm_started
    assert fixed.iterations <= reference.iterations, (fixed.iterations, reference.iterations)
    base = multigrid.coarsen_fssa

    def without(fine, coarse):  # the coarse systems' own θ, Δt at 0: the coarsest inverse without the term
        base(fine, coarse)
        coarse.fssa_theta.zero_()
        coarse.fssa_dt.zero_()

    multigrid.coarsen_fssa = without
    try:
        broken = original(viscosity, **kwargs)
    finally:
        multigrid.coarsen_fssa = base
    assert broken.iterations >= fixed.iterations + 2, (broken.iterations, fixed.iterations)


def test_coarsest_inverse_kept_while_the_fssa_term_moves_within_the_reuse_tolerance(device):
    # refresh(reuse=True) (the Picard solves of a step) keeps the coarsest dense inverse while θΔt and the coarse
    # FSSA densities moved by at most reuse_tolerance (0.1) since it was computed, as for the viscosity, and
    # computes it again beyond (session 9c; before, every refresh with FSSA on inverted again, so the first
    # assertion fails there). Without reuse it is always computed again (restarts bit for bit).
    solver, _ = _column_solver(device, 32)
    pre, system = solver.preconditioner, solver.system
    coarsest = pre.levels[-1]
    d = 1  # gravity along y: the v_y density carries the term
    rho0, theta0 = system.fssa_density[d].numpy().copy(), float(system.fssa_theta.numpy()[0])

    def refresh(scale_rho, scale_theta, reuse=True):
        count, before = pre.inversions, coarsest.dense.numpy().copy()
        system.fssa_density[d].assign(rho0 * scale_rho)
        system.fssa_theta.fill_(theta0 * scale_theta)
        system.update_fssa_band()
        pre.refresh(reuse=reuse)
        kept = pre.inversions == count
        assert not kept or np.array_equal(before, coarsest.dense.numpy())  # kept: the same inverse
        return kept

    assert refresh(1.0, 1.0)  # nothing moved
    assert refresh(1.05, 1.0)  # the density by 5 % of its largest value
    assert refresh(1.0, 1.05)  # θΔt by 5 %
    assert not refresh(1.2, 1.0)  # the density by 20 % of the inverted one: inverted again
    assert refresh(1.25, 1.0)  # 1.25/1.2: 4 % from the new one
    assert not refresh(1.25, 1.5)  # θΔt by 50 %
    assert not refresh(1.25, 1.5, reuse=False)  # no reuse: always (here with the same coefficients)
    # the recomputed inverse is that of the moved operator
    block = velocity_block(coarsest.system).toarray()
    x = np.random.default_rng(4).standard_normal(block.shape[0])
    assert np.linalg.norm(coarsest.dense.numpy() @ (block @ x) - x) <= 1e-8 * np.linalg.norm(x)
    assert not refresh(1.25, 0.0)  # θ = 0: θΔt moved by 100 %
    system.clear_fssa()  # the term switched off: inverted again (the block without it)
    count = pre.inversions
    pre.refresh(reuse=True)
    assert pre.inversions == count + 1
