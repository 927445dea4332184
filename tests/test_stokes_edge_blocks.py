"""Stiff-edge blocks of the velocity solve (``edge_blocks``, issue 16, session 8).

The configuration: a stiff cube (η = 1e6 at the centres of cells 5..10 along every axis and at the
edges whose four cells are all stiff) in a 16³ box, plus stiff xy edges along one of its convex
vertical edge lines (x node 11, y node 11, z cells 5..10): each of those edges has one stiff cell of
four, so its v_x(11, 11, k) and v_y(11, 11, k) lie on no stiff cell's face -- the dangling pairs of
:func:`warpmic.stokes.multigrid.stiff_edge_sets` that a staircase sphere has at 40³ and 64³.
"""

from __future__ import annotations

import numpy as np
import pytest
import warp as wp

import warpmic as wm
from warpmic._kernels import multigrid_kernels as MK
from warpmic.stokes.assembly import velocity_block
from warpmic.stokes.multigrid import MultigridPreconditioner, stiff_edge_sets
from warpmic.stokes.system import StokesSystem

N, LO, HI, ETA = 16, 5, 11, 1.0e6


def cube(grid: wm.Grid, *, dangling: bool = True):
    eta = {"centers": np.ones(grid.shape("centers"))}
    eta["centers"][LO:HI, LO:HI, LO:HI] = ETA
    for loc, (a, b) in {"xy": (0, 1), "xz": (0, 2), "yz": (1, 2)}.items():
        e = np.ones(grid.shape(loc))
        box = [slice(LO, HI)] * 3
        box[a] = box[b] = slice(LO + 1, HI)  # node indices strictly inside: all four cells stiff
        e[tuple(box)] = ETA
        eta[loc] = e
    if dangling:
        eta["xy"][HI, HI, LO:HI] = ETA
    rho_z = np.zeros(grid.shape("vz"))
    rho_z[LO:HI, LO:HI, LO:HI] = 1.0
    return eta, {"vx": 0.0, "vy": 0.0, "vz": rho_z}


@pytest.fixture(scope="module")
def system():
    grid = wm.Grid((N,) * 3, (1.0,) * 3, device="cpu")
    eta, rho = cube(grid)
    return StokesSystem(grid, eta, density=rho, gravity=(0.0, 0.0, -1.0))


def test_block_kernel_matches_numpy(device):
    """x += Σ_b inverse[c, a, b] r[index[c, b]] per set, −1 slots skipped (catches a wrong slot
    loop, a pad read as row 0, or an overwrite instead of an add)."""
    rng = np.random.default_rng(3)
    n = 40
    index = np.array([[3, 7, -1], [10, 11, 12], [0, -1, -1], [30, 2, 25]], dtype=np.int32)
    inverse = rng.standard_normal((4, 3, 3))
    r, x = rng.standard_normal(n), rng.standard_normal(n)
    expected = x.copy()
    for c in range(4):
        rows = index[c][index[c] >= 0]
        expected[rows] += inverse[c][: rows.size, : rows.size] @ r[rows]
    xs = wp.array(x, dtype=wp.float64, device=device)
    wp.launch(MK.block_kernel(wp.float64), dim=4, device=device,
              inputs=[wp.array(index, dtype=wp.int32, device=device), wp.array(inverse, dtype=wp.float64, device=device),
                      wp.array(r, dtype=wp.float64, device=device), xs])
    np.testing.assert_allclose(xs.numpy(), expected, rtol=1e-14, atol=1e-14)


def test_stiff_edge_sets_are_the_corner_pairs(system):
    """Exactly the pairs {v_x(11, 11, k), v_y(11, 11, k)}, k = 5..10 (hand-indexed); none without the
    dangling edges or without a contrast (catches a held test that misses the stiff faces, wall rows
    let in, or the pairing of an edge's nodes)."""
    sets = stiff_edge_sets(system)
    vx = system.offsets[0] + np.ravel_multi_index((HI, HI, np.arange(LO, HI)), system.shapes[0])
    vy = system.offsets[1] + np.ravel_multi_index((HI, HI, np.arange(LO, HI)), system.shapes[1])
    assert sets is not None
    assert sorted(map(tuple, np.sort(sets, axis=1))) == sorted(zip(vx, vy))
    grid = system.grid
    eta, rho = cube(grid, dangling=False)
    assert stiff_edge_sets(StokesSystem(grid, eta, density=rho)) is None
    assert stiff_edge_sets(StokesSystem(grid, 1.0, density=rho)) is None


def test_edge_blocks_are_the_assembled_blocks(system):
    """The probed block inverses equal inv(A[rows, rows]) of the scipy-assembled velocity block
    (catches a probe read from a neighbouring set of the same colour, a transposed block)."""
    pre = MultigridPreconditioner(system, edge_blocks=True)
    A = velocity_block(system).tocsr()
    index, inverse = pre._edge["index"].numpy(), pre._edge["inverse"].numpy()
    for rows, got in zip(index, inverse):
        rows = rows[rows >= 0]
        want = np.linalg.inv(A[rows][:, rows].toarray())
        np.testing.assert_allclose(got[: rows.size, : rows.size], want, rtol=1e-9, atol=1e-9 * np.abs(want).max())


def test_edge_blocks_remove_the_dangling_mode(system):
    """The soft mode of each pair (v_x = 1, v_y = −1: the stiff edge's shear rate stays zero; Rayleigh
    quotient vᵀAv / vᵀDv ≈ 5e-6) passes the plain velocity solve unreduced (error 1.29 of it after
    one application) and is removed by the blocks (0.26)."""
    A = velocity_block(system).tocsr()
    sets = stiff_edge_sets(system)
    v = np.zeros(system.velocity_size)
    v[sets[:, 0]], v[sets[:, 1]] = 1.0, -1.0
    assert v @ (A @ v) / (v @ (A.diagonal() * v)) < 1e-5
    left = {}
    for option in (False, True):
        pre = MultigridPreconditioner(system, edge_blocks=option)
        top = pre.levels[0]
        top.b.assign(A @ v)
        pre._velocity_solve()
        left[option] = np.linalg.norm(v - top.x.numpy()) / np.linalg.norm(v)
    assert left[False] > 0.9
    assert left[True] < 0.5


def test_edge_blocks_without_sets_change_nothing():
    """Where no set exists (a smooth contrast), the option's solve is the default's bit for bit."""
    grid = wm.Grid((8, 8, 8), (1.0,) * 3, device="cpu")
    eta = lambda x, y, z: 1.0 + 1e3 * np.exp(-40.0 * ((x - 0.5) ** 2 + (y - 0.5) ** 2 + (z - 0.5) ** 2))  # noqa: E731
    runs = [wm.solve_stokes(grid, viscosity=eta, density=lambda x, y, z: np.sin(3 * x), **opt)
            for opt in ({}, {"edge_blocks": True})]
    assert runs[0].iterations == runs[1].iterations
    for a, b in zip(runs[0].velocity.fields, runs[1].velocity.fields):
        assert np.array_equal(a.numpy(), b.numpy())


def test_edge_blocks_option_is_checked():
    grid = wm.Grid((8, 8, 8), (1.0,) * 3, device="cpu")
    with pytest.raises(ValueError, match="edge_blocks"):
        wm.solve_stokes(grid, viscosity=1.0, density=1.0, edge_blocks="yes")


def test_default_edge_blocks_cut_the_multisinker_count():
    """2D 64², 8 staircase sinkers at Δη = 1e6 (benchmarks/multisinker.py's case): 46 iterations
    without the blocks, 27 with them, the default since session 8 (catches a default that loses
    them, or blocks that stop reaching the velocity solve)."""
    import warnings

    from warpmic.analytical import MultiSinker

    scene = MultiSinker(2, 8, contrast=1e6, radius=0.05, seed=0)
    grid = wm.Grid((64, 64), (1.0, 1.0), device="cpu")
    counts = {}
    for option in ({}, {"edge_blocks": False}):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", wm.stokes.StokesFloorWarning)
            sol = wm.solve_stokes(grid, viscosity=scene.viscosity, density=scene.density, rtol=1e-8, **option)
        assert sol.residual <= max(1e-8, sol.floor)
        counts[bool(option)] = sol.iterations
    assert counts[False] <= 32
    assert counts[True] >= 40
