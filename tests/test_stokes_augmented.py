"""The augmented-Lagrangian velocity blocks of the multigrid (``augmentation`` γ; issue 16, session 10).

A_γ = A + γ G diag(η_n) Gᵀ (G the pressure-gradient block of K, η_n the cell-centre viscosity: a bulk viscosity
γ η_n), applied by the momentum kernels' grad-div term on every level; the preconditioner P_γ⁻¹ L
(L = [[I, γ h_min G], [0, I]]) with the Schur diagonal Ŝ⁻¹ − γ h_min, the outer FGMRES on the original K."""

import math
import warnings

import numpy as np
import pytest
import warp as wp

import warpmic as wm
from warpmic.stokes import StokesFloorWarning
from warpmic.stokes.assembly import assemble, velocity_block
from warpmic.stokes.multigrid import MultigridPreconditioner
from warpmic.stokes.system import StokesSystem, viscosity_locations


def _system(cells, device, dtype=np.float64, *, bc=None, seed=0):
    """Random log-uniform viscosities (1e-3 … 1e3) at every location, mixed walls."""
    grid = wm.Grid(cells, (1.0,) * len(cells), device=device, dtype=dtype)
    rng = np.random.default_rng(seed)
    eta = {at: np.exp(rng.uniform(-3.0 * math.log(10), 3.0 * math.log(10), grid.shape(at)))
           for at in viscosity_locations(len(cells))}
    bc = bc or {"left": "no_slip", "right": "free_slip", "bottom": "no_slip"}
    return StokesSystem(grid, eta, density=1.0, bc=bc), rng


@pytest.mark.parametrize("cells", [(7, 6), (5, 6, 4)], ids=["2d", "3d"])
def test_augmented_operator_is_the_assembled_grad_div(device, cells, dtype):
    """Every level's apply_A and diagonal with γ = 2.5 against scipy's A + γ G diag(η_n) Gᵀ, built here from
    the assembled K's gradient block and the cell viscosities (not from its continuity rows): 1e-12 in float64,
    1e-5 in float32. A wrong weight (η at the node, or η_n h_min from the scaled rows), a wrong sign or a term
    on the wall rows fails it; so does a coarse level that is not augmented."""
    gamma = 2.5
    system, rng = _system(cells, device, dtype)
    mg = MultigridPreconditioner(system, augmentation=gamma, coarsest_size=40)
    assert len(mg.levels) >= 2
    tol = 1e-12 if dtype == np.float64 else 1e-5
    for level in mg.levels:
        s = level.system
        K = assemble(s).tocsr()
        nv = s.velocity_size
        G = K[:nv, nv:]
        eta = s.eta_np["centers"].ravel()
        A = (K[:nv, :nv] + gamma * (G @ (eta[:, None] * G.T.toarray()))).astype(np.float64)
        x = rng.standard_normal(nv)
        out = wp.zeros(nv, dtype=s.grid.scalar, device=device)
        level.apply_A(wp.array(x.astype(s.grid.dtype), dtype=s.grid.scalar, device=device), out)
        expected = A @ x
        assert np.abs(out.numpy() - expected).max() <= tol * np.abs(expected).max()
        diagonal = 1.0 / level.inv_diag.numpy().astype(np.float64)
        assert np.abs(diagonal - np.diag(A)).max() <= tol * np.abs(np.diag(A)).max()
        assert np.allclose(velocity_block(s, augmentation=gamma).toarray(), A, rtol=0.0, atol=1e-12 * np.abs(A).max())
    # the system's own operator and diagonal stay the plain ones (the outer FGMRES, the rounding floor)
    plain = 1.0 / system.velocity_diagonal_inverse().numpy().astype(np.float64)
    assert np.abs(plain - velocity_block(system).diagonal()).max() <= tol * plain.max()


def test_augmented_schur_identity_and_shift():
    """S_γ = −D A_γ⁻¹ G satisfies S_γ − S = γ h_min S_γ S exactly (Woodbury; S_γ⁻¹ = S⁻¹ − γ h_min off the
    constants), which is why the preconditioner's Schur diagonal is Ŝ⁻¹ − γ h_min: checked to 1e-10 on a
    1e4 two-phase field, and the preconditioner's diagonal is the plain one shifted by −γ h_min."""
    grid = wm.Grid((6, 5, 6), (1.0, 1.0, 1.0), device="cpu")
    eta = lambda x, y, z: np.where((x - 0.5) ** 2 + (y - 0.5) ** 2 + (z - 0.5) ** 2 < 0.09, 1e4, 1.0)  # noqa: E731
    system = StokesSystem(grid, eta, density=1.0)
    K = assemble(system).tocsc()
    nv = system.velocity_size
    A, G, D = K[:nv, :nv], K[:nv, nv:].toarray(), K[nv:, :nv]
    h = 1.0 / float(system.inv_hmin)
    for gamma in (1.0, 10.0):
        Ag = velocity_block(system, K.tocsr(), augmentation=gamma).tocsc()
        import scipy.sparse.linalg as spla

        S = -(D @ spla.splu(A).solve(G))
        Sg = -(D @ spla.splu(Ag).solve(G))
        assert np.abs(Sg - S - gamma * h * Sg @ S).max() <= 1e-10 * np.abs(S).max()
        plain = MultigridPreconditioner(system).schur_inv.numpy()
        shifted = MultigridPreconditioner(system, augmentation=gamma).schur_inv.numpy()
        assert np.allclose(shifted, plain - gamma * h, rtol=1e-14, atol=0.0)


def test_augmentation_zero_is_the_default_bit_for_bit():
    """augmentation=0 (the default) gives the same iterates as not passing it, bit for bit."""
    grid = wm.Grid((24, 20), (1.0, 1.0), device="cpu")
    spec = dict(viscosity=lambda x, y: np.where((x - 0.5) ** 2 + (y - 0.4) ** 2 < 0.02, 1e4, 1.0), density=1.0, rtol=1e-8)
    a = wm.solve_stokes(grid, **spec)
    b = wm.solve_stokes(grid, augmentation=0.0, **spec)
    assert a.iterations == b.iterations and a.residuals == b.residuals
    for u, v in zip(a.velocity.fields + [a.pressure], b.velocity.fields + [b.pressure]):
        assert np.array_equal(u.numpy(), v.numpy())


@pytest.mark.parametrize("options", [{}, {"coarse": "galerkin"}, {"precision": "mixed"}, {"use_cuda_graph": "solve"}],
                         ids=["rediscretised", "galerkin", "mixed", "device-coefficients"])
def test_augmented_solve_converges_to_the_plain_solution(options):
    """2D 48², 4 sinkers at 1e4, γ = 1 with each hierarchy variant: converges (true residual ≤ rtol) to the
    plain solve's fields within the tolerance, in no more iterations than the plain solve plus 2 (measured: fewer)."""
    from warpmic.analytical import MultiSinker

    scene = MultiSinker(2, 4, contrast=1e4, radius=0.08, seed=1)
    grid = wm.Grid((48, 48), (1.0, 1.0), device="cpu")
    spec = dict(viscosity=scene.viscosity, density=scene.density, rtol=1e-8, **options)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", StokesFloorWarning)
        plain = wm.solve_stokes(grid, **spec)
        augmented = wm.solve_stokes(grid, augmentation=1.0, **spec)
    assert augmented.residual <= max(1e-8, augmented.floor)
    assert augmented.iterations <= plain.iterations + 2, (augmented.iterations, plain.iterations)
    for u, v in zip(augmented.velocity.fields, plain.velocity.fields):
        assert np.abs(u.numpy() - v.numpy()).max() <= 1e-6 * np.abs(v.numpy()).max()


@pytest.mark.parametrize("value", [-1.0, float("nan"), float("inf"), "large"])
def test_bad_augmentation_raises_by_name(value):
    grid = wm.Grid((8, 8), (1.0, 1.0), device="cpu")
    with pytest.raises(ValueError, match="augmentation"):
        wm.solve_stokes(grid, viscosity=1.0, density=1.0, augmentation=value)


@pytest.mark.parametrize("case", ["free_surface", "fused", "wbfbt", "compressible", "fssa"])
def test_augmentation_refuses_what_it_does_not_support(case):
    """A free surface, compressibility, FSSA, the fused sweeps and the BFBT Schur options raise, naming the
    option and the reason (their continuity rows / Schur approximations are not the closed-box lumped ones)."""
    grid = wm.Grid((8, 8), (1.0, 1.0), device="cpu")
    bc = {"top": "free_surface"} if case == "free_surface" else "free_slip"
    system = StokesSystem(grid, 1.0, density=1.0, bc=bc, compressible=case == "compressible")
    options = {"fused": dict(fused=True), "wbfbt": dict(schur="wbfbt")}.get(case, {})
    if case == "compressible":
        system.set_compressibility(wm.stokes.system.Compressibility(beta=1e-2))
    if case == "fssa":
        system.set_fssa(wm.stokes.system.FSSA(dt=1.0), density=lambda x, y: np.where(y > 0.5, 0.0, 1.0))
    with pytest.raises(ValueError, match=r"augmentation=1\.0 does not support"):
        MultigridPreconditioner(system, augmentation=1.0, **options)


def test_model_passes_augmentation_through_its_stokes_options():
    """``wm.Model(stokes={"augmentation": γ})`` reaches the multigrid (contract 2: new options through the stokes
    dict) and a step's flow matches the plain multigrid's to the solve tolerance (falling block, 24²)."""
    from test_model import block_scene

    plain = block_scene("cpu", cells=24, stokes={"method": "multigrid", "rtol": 1e-9})
    augmented = block_scene("cpu", cells=24, stokes={"method": "multigrid", "rtol": 1e-9, "augmentation": 1.0})
    plain.step()
    augmented.step()
    assert augmented._stokes_solver.preconditioner.augmentation == 1.0
    assert plain._stokes_solver.preconditioner.augmentation == 0.0
    for u, v in zip(augmented.velocity.fields, plain.velocity.fields):
        assert np.abs(u.numpy() - v.numpy()).max() <= 1e-6 * np.abs(v.numpy()).max()
