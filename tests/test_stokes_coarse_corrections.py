"""Session 12 (issue 16): the coarse Galerkin levels' own body deflation and strong pairs
(``MultigridPreconditioner(coarse_corrections=True)``, :mod:`warpmic.stokes.level_corrections`).

benchmarks/results/README.md, "Session 12, Stokes (issue 16)", has the measurements these guard.
"""

import sys
from pathlib import Path

import numpy as np
import pytest
import scipy.sparse as sp
import warp as wp

import warpmic as wm
from warpmic.analytical import MultiSinker
from warpmic.stokes import level_corrections as LC
from warpmic.stokes.multigrid import MultigridPreconditioner, solve_multigrid
from warpmic.stokes.system import StokesSystem

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))


def _sinkers(n: int, device) -> StokesSystem:
    scene = MultiSinker(3, 8, contrast=1e6, radius=0.075, seed=0)
    grid = wm.Grid((n,) * 3, (1.0,) * 3, device=device, dtype=np.float64)
    return StokesSystem(grid, scene.viscosity, density=scene.density, gravity=(0.0, 0.0, -1.0))


def test_strong_pairs_by_hand():
    """Rows (0, 1) coupled at strength 0.95 and (1, 2) at 0.8 share row 1: only the stronger pair is kept (a block
    sweep corrects each row once); (3, 4) at 0.75 is kept, (4, 5) at 0.5 is below 0.7. Catches a strength measured
    without the √(a_ii a_jj) scaling (row 5's diagonal is 100), a threshold on the wrong side, or overlapping pairs."""
    d = np.array([1.0, 1.0, 1.0, 4.0, 1.0, 100.0])
    A = sp.lil_matrix((6, 6))
    A.setdiag(d)
    for i, j, s in ((0, 1, 0.95), (1, 2, 0.8), (3, 4, 0.75), (4, 5, 0.5)):
        A[i, j] = A[j, i] = -s * np.sqrt(d[i] * d[j])
    pairs = LC.strong_pairs(A.tocsr())
    assert pairs.tolist() == [[0, 1], [3, 4]]
    inv = LC.pair_inverses(A.tocsr(), pairs)
    assert np.allclose(inv[1], np.linalg.inv([[4.0, -1.5], [-1.5, 1.0]]), rtol=1e-14)
    assert LC.strong_pairs(sp.identity(4, format="csr")) is None


def test_carried_supports_follow_the_pattern_of_P():
    """A fine body on rows {0, 1} of a 1D linear P (fine 5 rows, coarse 3) reaches coarse rows {0, 1}; one on row 4
    reaches coarse row 2 only; zero entries of P do not carry."""
    P = sp.csr_matrix(np.array([[1.0, 0, 0], [0.5, 0.5, 0], [0, 1.0, 0], [0, 0.5, 0.5], [0, 0.0, 1.0]]))
    out = LC.carried_supports([np.array([0, 1]), np.array([4])], P)
    assert out[0].tolist() == [0, 1] and out[1].tolist() == [2]


def test_level_bodies_are_near_null_translations_of_the_coarse_stiff_rows(device):
    """On the 16³ 8-sinker case's first coarse level (its Galerkin matrix) each body's modes are its translations:
    equal values on the stiff rows of their component (1/√count), zero elsewhere, on stiff rows only; and they
    are near-null: for at least half of them zᵀAz / zᵀz is below 1e-4 of the stiff rows' mean diagonal (16 of 24
    measured, at 4e-6: only the fluid around resists; the other 8, 0.01–0.26, are bodies whose coarse outline
    reaches a wall or another body), where a shear of the same rows
    (v_x = z − c_z) strains the body (above 1e-2). Catches modes on the wrong rows (the fine level's indices, rows
    outside the support: they strain the body) or the wrong component."""
    system = _sinkers(16, device)
    mg = MultigridPreconditioner(system, coarse="galerkin_rt0", coarse_corrections=True)
    level = mg.levels[1]
    A = level.matrix.scipy()
    df = level.deflation
    assert df is not None and df["bodies"] == 8
    index, body, values = df["index"].numpy(), df["body"].numpy(), df["values"].numpy()
    assert values.shape[1] == 3
    stiff = LC.stiff_rows(A)
    assert stiff[index].all()
    component = np.searchsorted(level.system.offsets, index, side="right") - 1
    for b in range(8):
        for c in range(3):
            on = (body == b) & (component == c)
            assert np.allclose(values[on, c], 1.0 / np.sqrt(on.sum())) and np.all(values[(body == b) & ~on, c] == 0.0)
    Z = LC.mode_matrix(A.shape[0], index, body, values).toarray()
    scale = A.diagonal()[stiff].mean()
    quotient = np.einsum("ij,ij->j", Z, A @ Z) / np.einsum("ij,ij->j", Z, Z)
    assert np.mean(quotient < 1e-4 * scale) >= 0.5, np.sort(quotient / scale)
    rows = index[(body == 0) & (component == 0)]
    z = np.concatenate([np.stack([m.ravel() for m in level.system.grid.mesh("vx")], -1)])[rows - level.system.offsets[0], 2]
    shear = np.zeros(A.shape[0])
    shear[rows] = z - z.mean()
    assert shear @ (A @ shear) / (shear @ shear) > 1e-2 * scale


def test_coarse_corrections_shorten_the_velocity_solve(device):
    """CG on the velocity block A u = f (the sinkers' buoyancy) preconditioned by the library's velocity solve, 16³,
    8 sinkers, Δη = 1e6: 16 iterations to 1e-6 with the RT0 levels alone, 12 with the coarse levels' own bodies and
    pairs (measured). Catches corrections that are built but not applied in the cycle (16 again) or that do not
    remove the coarse levels' own modes (the counts between, 13-15)."""
    from velocity_block import pcg

    system = _sinkers(16, device)
    nv = system.velocity_size
    b = system.zeros()
    system.residual(system.initial_guess(), b)
    f = wp.clone(b[:nv])
    counts = {}
    for cc in (False, True):
        mg = MultigridPreconditioner(system, use_cuda_graph=False, coarse="galerkin_rt0", coarse_corrections=cc)
        _, history = pcg(mg, f, wp.zeros_like(f), rtol=1e-6)
        counts[cc] = len(history) - 1
    assert counts[False] >= 15 and counts[True] <= 13, counts


def test_outer_solve_meets_rtol_with_the_assembled_operator():
    """The whole Stokes solve with the option (16³, 8 sinkers, Δη = 1e6) reports a residual ≤ rtol 1e-8 that the
    assembled K confirms (honest stopping), in at most 28 FGMRES iterations and 17 to 1e-6 (27 and 17 measured;
    the RT0 levels alone 28 and 18)."""
    from test_stokes_multisinker import _independent_residual, _sinkers_16_against_default

    _, sol, spec, grid = _sinkers_16_against_default(coarse="galerkin_rt0", coarse_corrections=True)
    assert sol.residual <= max(1e-8, sol.floor)
    assert _independent_residual(sol, spec, grid) <= max(1e-8, sol.floor) * 1.01
    assert sol.iterations <= 28, sol.iterations
    assert int(np.argmax(np.asarray(sol.residuals) <= 1e-6)) <= 17


def test_bad_options_are_refused(device):
    system = _sinkers(8, device)
    with pytest.raises(ValueError, match="has none"):
        MultigridPreconditioner(system, coarse="rediscretised", coarse_corrections=True)
    with pytest.raises(ValueError, match="mixed"):
        MultigridPreconditioner(system, coarse="galerkin_rt0", coarse_corrections=True, precision="mixed")
    with pytest.raises(ValueError, match="True, False or None"):
        MultigridPreconditioner(system, coarse="galerkin_rt0", coarse_corrections="yes")


def test_auto_levels_follow_the_body_count(device):
    """``coarse="auto"`` (the default) takes the Galerkin RT0 levels with their corrections for the 8 sinkers (16³)
    and keeps the rediscretised ones, launch for launch, for one body (the residual history equal bit for bit to
    ``coarse="rediscretised"``'s) and on levels that do not nest (18³: 18 → 9 → 5). A refresh with one body after
    one with eight switches back. Catches a default that ignores the rule either way."""
    many = MultigridPreconditioner(_sinkers(16, device))
    assert many._galerkin is not None and many.levels[1].deflation is not None and many.levels[1].rt0
    bare = MultigridPreconditioner(_sinkers(16, device), coarse_corrections=False)  # the RT0 levels alone
    assert bare._galerkin is not None and bare.levels[1].deflation is None and bare.levels[1].pairs is None
    assert MultigridPreconditioner(_sinkers(18, device))._galerkin is None
    grid = wm.Grid((16,) * 3, (1.0,) * 3, device=device, dtype=np.float64)
    sphere = lambda x, y, z: np.where((x - 0.5) ** 2 + (y - 0.5) ** 2 + (z - 0.5) ** 2 < 0.04, 1e6, 1.0)  # noqa: E731
    histories = []
    for coarse in ("auto", "rediscretised"):
        system = StokesSystem(grid, sphere, density=lambda x, y, z: 1.0 + (z < 0.5), gravity=(0.0, 0.0, -1.0))
        x = system.initial_guess()
        r = system.zeros()
        system.residual(x, r)
        _, history, _ = solve_multigrid(system, x, r0=float(np.linalg.norm(r.numpy())), rtol=1e-8, coarse=coarse)
        histories.append(history)
    assert histories[0] == histories[1]
    system = many.system
    system.update(sphere)
    many.refresh()
    assert many._galerkin is None and many.levels[1].matrix is None and not many.levels[1].rt0


def test_default_many_body_solve_checks_the_gap():
    """With two or more bodies the default (``coarse="auto"``) also runs FGMRES's gap checks (``gap_checks=None``):
    16³, 8 sinkers, Δη = 1e6, rtol 1e-8: 25 iterations against 27 with ``gap_checks=False`` (measured), the residual
    recomputed with the assembled K. Catches a default that leaves them off, or one whose restarts stop early."""
    from test_stokes_multisinker import _independent_residual, _sinkers_16_against_default

    off, sol, spec, grid = _sinkers_16_against_default()
    _, without, _, _ = _sinkers_16_against_default(gap_checks=False)
    assert _independent_residual(sol, spec, grid) <= max(1e-8, sol.floor) * 1.01
    assert sol.iterations <= 26 and without.iterations >= 27, (sol.iterations, without.iterations)
