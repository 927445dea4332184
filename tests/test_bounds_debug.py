"""Boundary markers never read or write out of bounds, checked under Warp's debug mode.

Warp does not check bounds in release mode; in ``wp.config.mode = "debug"`` every array access is
checked and a violation aborts the process. The checks run in a subprocess (debug kernels are
compiled apart from the release ones), with a planted out-of-bounds kernel as the negative control
that proves the check is live.
"""

import os
import subprocess
import sys
import textwrap

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

BOUNDARY_SCRIPT = textwrap.dedent(
    """
    import numpy as np, warp as wp
    wp.config.mode = "debug"
    import warpmic as wm

    for dim, dtype in ((2, np.float32), (2, np.float64), (3, np.float32)):
        L = np.float32(0.7) if dtype == np.float32 else 0.7   # not representable: x = L rounds
        grid = wm.Grid(cells=(3,) * dim, extent=(float(L),) * dim, device="cpu", dtype=dtype)
        corners = np.array(np.meshgrid(*[[0.0, float(L)]] * dim, indexing="ij")).reshape(dim, -1).T
        edges = np.concatenate([corners, np.full((1, dim), float(L) / 2)])
        markers = wm.Markers(grid, edges, strain=True)
        markers.add_field("B", 1.0)
        for at in grid.locations:
            for support in ("full", "nearest"):
                f = wm.scatter(markers, "B", at=at, support=support, fill=0.0)
                assert np.all(np.isfinite(f.numpy()))
            g = wm.gather(wm.GridField.from_function(grid, lambda *x: 1.0 + 0 * x[0], at=at), markers, "B")
            assert np.allclose(g.numpy(), 1.0)
        out = lambda *x: tuple(5.0 * (c - float(L) / 2) for c in x)   # strong outflow everywhere
        v = wm.Velocity.from_function(grid, out)
        for scheme in ("euler", "rk2", "rk4"):
            for policy in ("clamp", "periodic"):
                wm.advect(markers, v, 0.3, scheme=scheme, boundary=policy)
                wm.advect(markers, v, 0.3, scheme=scheme, boundary=policy, markers_per_thread=4)
        wm.courant_dt(v)
        markers.set_material(np.arange(markers.count) % 3)
        image, _ = wm.output.material_raster(markers, 2, pixels_per_cell=3)  # id 2 not in the table: skipped
        assert image.shape == (9, 9)
    for dim in (2, 3):  # population control: over-full, empty and wall cells, inflow at two walls
        grid = wm.Grid(cells=(3,) * dim, extent=(1.0,) * dim, device="cpu")
        rng = np.random.default_rng(0)
        x = rng.random((40, dim)) ** 3
        x[0] = 1.0
        m = wm.Markers(grid, x, material=rng.integers(0, 2, 40), strain=True)
        m.add_field("T", 1.0)
        walls = {"left": 1, "top": 0} if dim == 2 else {"left": 1, "front": 0}
        pc = wm.population.PopulationControl(grid, markers_per_cell=(2, 4), fill_per_cell=3.0, inflow=walls)
        v = wm.Velocity.from_function(grid, lambda *x: tuple(0.5 - c for c in x))
        pc.begin_step()
        pc.apply(m, v, wp.full(1, 0.5, dtype=wp.float64, device="cpu"), 0)
        assert m.counts().numpy().min() >= 2
        m._compact(wp.array(np.arange(m.count) % 2, dtype=wp.int32, device="cpu"))
    print("bounds ok")
    """
)

STOKES_SCRIPT = textwrap.dedent(
    """
    import warp as wp
    wp.config.mode = "debug"
    import warpmic as wm
    from warpmic.stokes.pseudo_transient import PseudoTransient
    from warpmic.stokes.system import StokesSystem

    # odd and even counts: partial Gram-Schmidt tiles, uneven coarsening, clamped parameter stencils
    for cells in ((7, 5), (5, 4, 3)):
        grid = wm.Grid(cells=cells, extent=(1.0,) * len(cells), device="cpu")
        eta = lambda *x: 1.0 + 10.0 * (x[0] > 0.5)
        system = StokesSystem(grid, eta, density=lambda *x: x[-1])
        PseudoTransient(system, system.initial_guess()).iterate(2)
        solver = wm.StokesSolver(grid, method="multigrid", bc={"top": "no_slip"})
        first = solver.solve(eta, density=lambda *x: x[-1])
        solver.solve(lambda *x: 2.0 + x[0], density=lambda *x: x[-1], guess=(first.velocity, first.pressure))
        wm.solve_stokes(grid, viscosity=eta, density=lambda *x: x[-1], method="pseudo_transient", rtol=1e-3)
        wm.solve_stokes(grid, viscosity=eta, density=lambda *x: x[-1], method="pseudo_transient", rtol=1e-3,
                        krylov=False, continuation=1, stage_iterations=2)
        # two stiff interior bodies: the sparse rigid-body modes and the device-side inner CG
        two = lambda *x: 1.0 + 1e4 * ((abs(x[0] - 0.3) < 0.15) | (abs(x[0] - 0.7) < 0.15)) * (abs(x[1] - 0.5) < 0.2)
        wm.solve_stokes(grid, viscosity=two, density=lambda *x: x[-1], method="multigrid", rtol=1e-3, coarsest_size=20)
        # the BFBT Schur options: face weights, the cell-centred pressure multigrid (odd blocks), G and Gᵀ
        for schur in ("wbfbt", "lsc"):
            wm.solve_stokes(grid, viscosity=two, density=lambda *x: x[-1], method="multigrid", rtol=1e-3,
                            coarsest_size=20, schur=schur, schur_cycles=2)
        # FSSA: gradients next to the walls, the four v_k around each node, coarse levels
        wm.StokesSolver(grid, method="multigrid", coarsest_size=20, rtol=1e-3).solve(
            eta, density=lambda *x: x[-1] ** 2, fssa=wm.FSSA(theta=0.5, dt=0.1))
        # the FSSA band (session 9): marked next to every wall, the term added over the list, every level
        import numpy as np
        top = "top" if len(cells) == 2 else "front"
        for walls in ({}, {top: "free_surface"}):
            banded = wm.StokesSolver(grid, method="multigrid", coarsest_size=20, rtol=1e-3, bc=walls)
            banded.solve(eta, density=1.0)
            banded.system.fssa_band = "band"
            banded.solve(eta, density=lambda *x: np.where(x[-1] > 0.6, 0.0, 1.0 + (x[0] > 0.5)),
                         fssa=wm.FSSA(theta=0.5, dt=0.1))
            assert banded.system.fssa[len(cells) - 1].banded == 1
        # the free-surface wall (open rows, transfers, Schur faces) with FSSA, and the surface markers
        free = wm.StokesSolver(grid, method="multigrid", coarsest_size=20, rtol=1e-3, bc={top: "free_surface"})
        flow = free.solve(eta, density=lambda *x: 1.0 + x[0], fssa=wm.FSSA(theta=0.5, dt=0.1))
        wm.StokesSolver(grid, method="multigrid", coarsest_size=20, rtol=1e-3, bc={top: "free_surface"}, fused=True).solve(
            eta, density=lambda *x: 1.0 + x[0], fssa=wm.FSSA(theta=0.5, dt=0.1))  # the fused sweeps (gpustep)
        wm.StokesSolver(grid, method="multigrid", coarsest_size=20, rtol=1e-6, restart=4, check_every=3,
                        use_cuda_graph="solve").solve(eta, density=lambda *x: x[-1])  # blocked FGMRES (gpustep, s7)
        if len(cells) == 3:  # the stiff-edge blocks (session 8): a stiff xy edge with one stiff cell of four
            import numpy as np
            stiff = {at: np.ones(grid.shape(at)) for at in ("centers", "xy", "xz", "yz")}
            stiff["centers"][1:3, 1:3, 1:2] = 1e6
            stiff["xy"][2, 2, 1] = stiff["xy"][3, 3, 1] = 1e6
            wm.solve_stokes(grid, viscosity=stiff, density=lambda *x: x[-1], method="multigrid", rtol=1e-3,
                            coarsest_size=20, edge_blocks=True)
        # Galerkin coarse levels (session 9): stencil probing, R A P windows at the walls, ELL products
        wm.solve_stokes(grid, viscosity=two, density=lambda *x: x[-1], method="multigrid", rtol=1e-3, coarsest_size=20,
                        coarse="galerkin")
        wm.StokesSolver(grid, method="multigrid", coarsest_size=20, rtol=1e-3, bc={top: "free_surface"},
                        coarse="galerkin").solve(eta, density=lambda *x: 1.0 + x[0])
        # the augmented-Lagrangian blocks (session 10): the grad-div term's divergences next to every wall (no-slip
        # and free-slip ghosts), its diagonal, the Schur shift, on rediscretised and Galerkin levels
        for coarse in ("rediscretised", "galerkin"):
            wm.solve_stokes(grid, viscosity=two, density=lambda *x: x[-1], method="multigrid", rtol=1e-3, coarsest_size=20,
                            coarse=coarse, augmentation=2.0, bc={"left": "no_slip"})
        # the Raviart-Thomas transfers (session 10, round 2): nested levels (an axis stopping at 2 cells), the
        # clamped coarse cells and faces at the walls, a free surface's open rows, with and without augmentation
        nested = wm.Grid(cells=(8, 4) if len(cells) == 2 else (8, 4, 2), extent=(1.0,) * len(cells), device="cpu")
        wm.StokesSolver(nested, method="multigrid", coarsest_size=20, rtol=1e-3, bc={top: "free_surface"},
                        coarse="galerkin_rt0").solve(eta, density=lambda *x: 1.0 + x[0])
        wm.solve_stokes(nested, viscosity=two, density=lambda *x: x[-1], method="multigrid", rtol=1e-3, coarsest_size=20,
                        coarse="galerkin_rt0", augmentation=2.0, bc={"left": "no_slip"})
        if len(cells) == 3:  # the coarse levels' own bodies and pairs (session 12): device indices into coarse vectors
            from warpmic.stokes.multigrid import MultigridPreconditioner
            cube = wm.Grid(cells=(8, 8, 8), extent=(1.0,) * 3, device="cpu")
            two3 = lambda *x: 1.0 + 1e5 * (((x[0] - 0.3) ** 2 + (x[1] - 0.5) ** 2 + (x[2] - 0.5) ** 2 < 0.02) |
                                           ((x[0] - 0.7) ** 2 + (x[1] - 0.5) ** 2 + (x[2] - 0.4) ** 2 < 0.02))
            corrected = MultigridPreconditioner(StokesSystem(cube, two3, density=lambda *x: x[-1]), coarsest_size=20,
                                                coarse="galerkin_rt0", coarse_corrections=True)
            assert corrected.levels[1].deflation is not None
            wm.solve_stokes(cube, viscosity=two3, density=lambda *x: x[-1], method="multigrid", rtol=1e-3,
                            coarsest_size=20, coarse="galerkin_rt0", coarse_corrections=True)
        from warpmic.surface import Topography
        for wall in (False, True):
            surface = Topography(grid, 0.9 if not wall else 1.0, wall=wall)
            surface.advance(flow.velocity, 0.05)
            surface.load(1.0, -1.0, wp.zeros(free.system.surface_traction.shape, dtype=grid.scalar, device="cpu"))
            if not wall:  # the cut cells' density from the surface: lattice segments and tents at the walls
                from warpmic.interpolation import scatter
                markers = wm.Markers.fill(grid, per_cell=2)
                markers.set_material((markers.positions.numpy()[:, -1] > 0.9).astype("int32"))
                values = wp.full(markers.count, 1.0, dtype=grid.scalar, device="cpu")
                rho = scatter(markers, values, at=("vx", "vy", "vz")[len(cells) - 1])
                surface.cut_cell_density(markers, rho, values, wp.array([0, 1], dtype=wp.int32, device="cpu"),
                                         rock_density=1.0, air_density=0.0)
        wm.solve_stokes(grid, viscosity=two, density=lambda *x: x[-1], method="pseudo_transient", rtol=1e-3)  # rigid-body correction
        # the multigrid over ranks on one rank: its start vectors, transfers into the whole levels (issue 14)
        wm.parallel.DistributedMultigrid(grid, eta, density=lambda *x: x[-1], coarsest_size=20, agglomerate_size=0).solve(rtol=1e-3)
        from warpmic.parallel.migration import fill_positions  # Markers.fill on a block: its last owned cells (issue 14)
        n = grid.cells
        fill_positions(grid, grid.origin, grid.extent, n, tuple(c - 2 for c in n), (2,) * len(n), (2,) * len(n), jitter=1.0, seed=1)
        from warpmic._kernels.lattice import types  # the Nusselt sums over owned nodes, wall rows included (issue 14)
        from warpmic._kernels.parallel_kernels import nusselt_sums_kernel
        veci, nodes = types(len(n), grid.scalar)[1], tuple(c + 1 for c in n)
        wp.launch(nusselt_sums_kernel(len(n), grid.scalar), dim=nodes, device="cpu",
                  inputs=[wp.zeros(nodes, dtype=grid.scalar, device="cpu"), veci(*([0] * len(n))), veci(*([0] * len(n))),
                          veci(*nodes), wp.zeros(3, dtype=wp.float64, device="cpu")])
    print("bounds ok")
    """
)

PLANTED_SCRIPT = textwrap.dedent(
    """
    import warp as wp
    wp.config.mode = "debug"
    wp.init()

    @wp.kernel
    def past_the_end(a: wp.array(dtype=float)):
        i = wp.tid()
        a[i + 1] = 1.0

    a = wp.zeros(4, dtype=float, device="cpu")
    wp.launch(past_the_end, dim=4, inputs=[a], device="cpu")
    wp.synchronize()
    print("no error")
    """
)


def _run(script, tmp_path):
    path = tmp_path / "check.py"  # Warp reads kernel source from files, not from -c strings
    path.write_text(script)
    env = dict(os.environ, PYTHONPATH=ROOT + os.pathsep + os.environ.get("PYTHONPATH", ""))
    return subprocess.run([sys.executable, str(path)], capture_output=True, text=True, env=env, timeout=900, cwd=ROOT)


def test_debug_mode_catches_a_planted_out_of_bounds_write(tmp_path):
    result = _run(PLANTED_SCRIPT, tmp_path)
    assert result.returncode != 0 and "no error" not in result.stdout
    assert "assertion failed" in (result.stdout + result.stderr).lower(), result.stderr[-2000:]


@pytest.mark.slow
def test_boundary_markers_stay_in_bounds_under_debug_mode(tmp_path):
    result = _run(BOUNDARY_SCRIPT, tmp_path)
    assert result.returncode == 0 and "bounds ok" in result.stdout, result.stdout[-3000:] + result.stderr[-3000:]


@pytest.mark.slow
def test_stokes_kernels_stay_in_bounds_under_debug_mode(tmp_path):
    """The Stokes solvers' kernels (operator, multigrid transfers and coarsening, tiled Gram-Schmidt,
    pseudo-transient steps and their parameters, the solver's in-place update and guess) under debug mode."""
    result = _run(STOKES_SCRIPT, tmp_path)
    assert result.returncode == 0 and "bounds ok" in result.stdout, result.stdout[-3000:] + result.stderr[-3000:]
