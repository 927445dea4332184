"""Which lever bounds the 3D iteration growth at Δη = 1e6: the velocity solve or the Schur approximation?
(issue 16, session 8)

The sinking sphere of :mod:`sphere_reference` (staircase, or smoothed by volume fractions with the
harmonic mean), Δη = 1e6, free slip, rtol 1e-8. The discrete operator K = [[A, G], [D, 0]] is
assembled (:func:`warpmic.stokes.assembly.assemble`) and solved by a right-preconditioned FGMRES
written here in numpy (restart 300, stopping on ‖b − K x‖ ≤ rtol ‖b‖, checked on the true residual
at the end), with the block upper-triangular preconditioner of the production solver
P = [[Â, G], [0, Ŝ]] (p = Ŝ⁻¹ r_p, v = Â⁻¹ (r_u − G p)), for

- ``exact_lumped``: Â⁻¹ = the sparse LU of A (scipy splu), Ŝ⁻¹ = the production lumped diagonal
  (:attr:`MultigridPreconditioner.schur_inv`);
- ``exact_exact``: Â⁻¹ by LU and Ŝ⁻¹ by an inner GMRES on S = −D A⁻¹ G (LU inside, the lumped
  diagonal as its preconditioner, to 1e-11): a sanity check, 2 iterations in exact arithmetic;
- ``mg_exact``: Â⁻¹ = the production velocity solve (the deflated V-cycle of
  :class:`MultigridPreconditioner`, applied through numpy), Ŝ⁻¹ the inner exact Schur solve;
- ``mg_lumped``: the production preconditioner driven by this FGMRES (a check that this driver
  reproduces ``default``);
- ``default``: ``wm.solve_stokes`` with the default options (its own FGMRES);
- ``velocity_cg``: the velocity block alone, CG on A v = b_u preconditioned by the production
  velocity solve, to rtol (the V-cycle's quality, without the Schur complement).

Session 9 (Galerkin coarse levels): ``<coarse>_lumped`` / ``<coarse>_exact`` / ``<coarse>_cg`` with ``<coarse>``
one of ``redisc`` / ``galerkin`` / ``galerkin1`` (:class:`NumpyCycle`: the production velocity solve in numpy with
rediscretised, Galerkin R A P, or first-level-only Galerkin coarse operators), with the lumped Schur, the exact
Schur, or as CG on the velocity block alone; ``--means sinkers8``: the 3D multi-sinker family at 1e6.

    nice -n 10 python benchmarks/stokes_levers.py --sizes 16,24,32,40,48 --means staircase --levers redisc_lumped,galerkin_lumped,galerkin1_lumped
    nice -n 10 python benchmarks/stokes_levers.py --sizes 64 --means staircase --levers galerkin_lumped,redisc_lumped --max-iterations 60

A⁻¹ is the sparse LU (minimum degree on A + Aᵀ) up to ``--lu-max`` cells a side (24³: 5e7 factor
entries, 34 s), above it CG with the production velocity solve to 1e-10 (``a_solve_cg``: its mean
iterations).

``--spectrum``: the eigenvalues of Ŝ⁻¹ S (exact A⁻¹; real and positive: S = W M with M = Gᵀ A⁻¹ G
symmetric and W, Ŝ diagonal), all of them by a dense eigensolve where n_p ≤ ``--dense-max``, else
the ``--k`` largest and smallest by ARPACK on the symmetrised operator (the constant null vector
lifted out). The outliers are counted against the bulk (eigenvalues above 2 × the 90 % quantile or
below 1/2 × the 10 % one), and each extreme eigenvector's pressure energy is split into the inside
(r < R − h), the interface band (|r − R| ≤ h) and the outside; ``corner`` is the share of the
interface energy in cells with stiff neighbours along 2 or 3 axes on one side only (staircase
edges and corners of the sampled sphere).

    nice -n 10 python benchmarks/stokes_levers.py --sizes 16,24,32 --means staircase,harmonic
    nice -n 10 python benchmarks/stokes_levers.py --sizes 16,24 --spectrum --levers none
    nice -n 10 python benchmarks/stokes_levers.py --sizes 40 --means staircase --levers none --vcycle-modes off,on --k 8

``--vcycle-modes``: the slowest error modes of the production velocity solve (:func:`vcycle_modes`).

Session 9: ``--diagonals`` (with ``--spectrum``) and the levers ``exact_<variant>``: the lumped Schur diagonal with
another cell viscosity than the cell's own (:data:`DIAGONALS`: the maximum or arithmetic mean over the cell and its
face neighbours, or over its 12 edges), its spectrum and its FGMRES count with exact A⁻¹.

    nice -n 10 python benchmarks/stokes_levers.py --sizes 16 --means staircase,harmonic --spectrum --k 6 \
        --levers exact_lumped,exact_edge_max,exact_edge_mean,exact_face_mean --diagonals lumped,edge_max,edge_mean,face_mean

Session 10 (the augmented Lagrangian, :func:`augmented_block`): ``--gammas`` with ``--al-identity`` (the exact identity
S_γ − S = γ h_min S_γ S and κ(Ŝ_γ⁻¹ S_γ) for the shifted and the scaled Schur diagonal, dense: up to 12³),
``--al-levers`` (:data:`AL_LEVERS`, :func:`al_row`: FGMRES on the original K with P_γ⁻¹ L; ``exact`` / ``redisc`` /
``galerkin`` velocity solves on A_γ, dash-suffixed ``-star`` (vertex-star additive Schwarz, :func:`star_smoother`) and
``-rt0`` (the Raviart-Thomas prolongation, :func:`rt0_transfer`, Galerkin, even sizes); ``_shift`` / ``_scale`` the
Schur diagonal, ``_cg`` the velocity block alone) and ``--al-factor`` (the cycle's convergence factor on A_γ):

    nice -n 10 python benchmarks/stokes_levers.py --sizes 8,12 --means staircase,sinkers8 --levers none --gammas 0,0.3,1,3,10 --al-identity
    nice -n 10 python benchmarks/stokes_levers.py --sizes 16,24,32 --means staircase --levers none --gammas 0,0.3,1,3,10 \
        --al-levers exact_shift,galerkin_shift,redisc_shift,galerkin_cg,redisc_cg
    nice -n 10 python benchmarks/stokes_levers.py --sizes 16 --means staircase,sinkers8 --levers none --gammas 0,1,3,10 --al-factor redisc,galerkin
    nice -n 10 python benchmarks/stokes_levers.py --sizes 32,64 --means sinkers8 --levers none --gammas 0,3 \
        --al-levers galerkin-rt0_shift --max-iterations 60

Results: ``benchmarks/results/stokes_levers_<device>_float64_<date><suffix>.{csv,json}`` (and
``_spectrum.json``, ``_vcycle_modes.json``, ``_al.json``).
"""

from __future__ import annotations

import argparse
import datetime
import sys
import time
import warnings
from pathlib import Path

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla
import warp as wp

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

import warpmic as wm  # noqa: E402
from warpmic.stokes.assembly import assemble, velocity_block  # noqa: E402
from warpmic.stokes.krylov import givens  # noqa: E402
from warpmic.stokes.galerkin import kronecker_transfer, transfer_matrix  # noqa: E402
from warpmic.stokes.multigrid import MultigridPreconditioner, rigid_body_modes, stiff_edge_sets, transfer  # noqa: E402
from warpmic.stokes.system import StokesSystem  # noqa: E402
from _common import metadata, write_json, write_table  # noqa: E402
from sphere_reference import CENTRE, R, sphere_fields  # noqa: E402

RESULTS = ROOT / "benchmarks" / "results"
# the numpy cycle's coarse operators (:class:`NumpyCycle`), as lever prefixes: "<prefix>_lumped" (FGMRES with
# the lumped Schur), "<prefix>_exact" (the exact Schur), "<prefix>_cg" (the velocity block alone, CG)
COARSE = {"redisc": "rediscretised", "galerkin": "galerkin", "galerkin1": "galerkin1"}
LEVERS = ("exact_lumped", "exact_exact", "mg_exact", "mg_lumped", "default", "velocity_cg")


def fgmres(matvec, precondition, b: np.ndarray, *, rtol: float, max_iterations: int = 300):
    """Right-preconditioned flexible GMRES from x = 0 (no restart): (x, iterations, history)."""
    beta = float(np.linalg.norm(b))
    n = b.shape[0]
    V = np.zeros((max_iterations + 1, n))
    Z = np.zeros((max_iterations, n))
    H = np.zeros((max_iterations + 1, max_iterations))
    V[0] = b / beta
    history = [1.0]
    cs, sn = np.zeros(max_iterations), np.zeros(max_iterations)
    g = np.zeros(max_iterations + 1)
    g[0] = beta
    k = 0
    for k in range(max_iterations):
        Z[k] = precondition(V[k])
        w = matvec(Z[k])
        for _ in range(2):  # classical Gram-Schmidt, twice
            h = V[: k + 1] @ w
            w -= V[: k + 1].T @ h
            H[: k + 1, k] += h
        H[k + 1, k] = np.linalg.norm(w)
        V[k + 1] = w / H[k + 1, k] if H[k + 1, k] > 0 else 0.0
        givens(H, cs, sn, g, k)  # the library's least-squares update (warpmic.stokes.krylov)
        H[k + 1, k] = 0.0
        history.append(abs(g[k + 1]) / beta)
        if history[-1] <= rtol:
            break
    m = k + 1
    y = np.linalg.solve(np.triu(H[:m, :m]), g[:m])
    x = Z[:m].T @ y
    return x, m, history


class Problem:
    """The assembled sphere problem at n³ and the pieces the preconditioners need."""

    def __init__(self, n: int, mean: str, device) -> None:
        grid = wm.Grid((n,) * 3, (1.0,) * 3, device=device)
        if mean.startswith("sinkers"):  # "sinkers8": benchmarks/multisinker.py's 3D family at Δη = 1e6
            from multisinker import RADIUS
            from warpmic.analytical import MultiSinker

            scene = MultiSinker(3, int(mean[7:]), contrast=1e6, radius=RADIUS[3], seed=0)
            viscosity, density = scene.viscosity, scene.density
        else:
            viscosity, density, _ = sphere_fields(grid, mean)
        self.grid, self.n, self.mean = grid, n, mean
        self.viscosity, self.density = viscosity, density
        self.system = StokesSystem(grid, viscosity, density=density, gravity=(0.0, 0.0, -1.0))
        r = self.system.zeros()
        self.system.residual(self.system.initial_guess(), r)
        self.b = r.numpy().astype(np.float64)
        self.K = assemble(self.system)
        nv = self.system.velocity_size
        self.nv = nv
        self.A = self.K[:nv, :nv].tocsc()
        self.G = self.K[:nv, nv:].tocsr()
        self.D = self.K[nv:, :nv].tocsr()
        self.mg = None
        self._lu = None
        self.a_solves = 0
        self.lu_max, self.cg_rtol = 24, 1e-10
        self.max_iterations = 300  # the numpy FGMRES's basis (two vectors of K's size per iteration)
        self.cg_iterations: list[int] = []

    @property
    def lu(self):
        if self._lu is None:
            t0 = time.perf_counter()
            self._lu = spla.splu(self.A, permc_spec="MMD_AT_PLUS_A", options=dict(SymmetricMode=True))
            self.factor_seconds = time.perf_counter() - t0
            self.factor_nnz = int(self._lu.L.nnz + self._lu.U.nnz)
        return self._lu

    def a_solve(self, r: np.ndarray) -> np.ndarray:
        """A⁻¹ r: the sparse LU up to ``lu_max`` cells a side, else CG preconditioned by the production
        velocity solve to ``cg_rtol`` (a near-exact solve where the LU does not fit)."""
        self.a_solves += 1
        if self.n <= self.lu_max:
            return self.lu.solve(r)
        x, k = self.velocity_cg(r, rtol=self.cg_rtol)
        self.cg_iterations.append(k)
        return x

    def velocity_cg(self, f: np.ndarray, *, rtol: float, max_iterations: int = 400) -> tuple[np.ndarray, int]:
        """CG on A v = f preconditioned by :meth:`mg_velocity`: (v, iterations)."""
        x = np.zeros_like(f)
        r = f.copy()
        norm = np.linalg.norm(f)
        if norm == 0.0:
            return x, 0
        z = self.mg_velocity(r)
        p = z.copy()
        rz = r @ z
        for k in range(1, max_iterations + 1):
            q = self.A @ p
            alpha = rz / (p @ q)
            x += alpha * p
            r -= alpha * q
            if np.linalg.norm(r) <= rtol * norm:
                return x, k
            z = self.mg_velocity(r)
            rz, rz_old = r @ z, rz
            p = z + (rz / rz_old) * p
        return x, max_iterations

    def preconditioner(self) -> MultigridPreconditioner:
        if self.mg is None:
            self.mg = MultigridPreconditioner(self.system)
            self.lumped = self.mg.schur_inv.numpy().astype(np.float64).ravel()
        return self.mg

    def diagonal(self, variant: str) -> np.ndarray:
        """The lumped Ŝ⁻¹ with the cell viscosity of :func:`cell_viscosity` (``lumped``: the production's)."""
        self.preconditioner()
        if variant == "lumped":
            return self.lumped
        return self.lumped * cell_viscosity(self.system, "lumped") / cell_viscosity(self.system, variant)

    def mg_velocity(self, r: np.ndarray) -> np.ndarray:
        """The production velocity solve (deflated V-cycle, or the inner CG where it would run) on r."""
        mg = self.preconditioner()
        top = mg.levels[0]
        top.b.assign(r.astype(top.b.numpy().dtype))
        if mg.inner_iterations <= 1:
            mg._velocity_solve()
            return top.x.numpy().astype(np.float64)
        out = wp.zeros_like(top.x)
        mg._inner_cg(out)
        return out.numpy().astype(np.float64)

    def schur(self, p: np.ndarray) -> np.ndarray:
        """S p = −D A⁻¹ G p (one LU solve)."""
        return -(self.D @ self.a_solve(self.G @ p))

    def schur_solve(self, r: np.ndarray, *, rtol: float = 1e-11) -> np.ndarray:
        self.preconditioner()
        # r lies in S's range already (the pressure part of K z: the scaled divergence sums to zero
        # against W⁻¹ 1); the constants are S's null space
        if not np.any(r):
            return r
        x, _, _ = fgmres(self.schur, lambda q: self.lumped * q, r, rtol=rtol, max_iterations=400)
        return x - x.mean()

    def block(self, velocity, pressure):
        nv = self.nv

        def apply(r):
            p = pressure(r[nv:])
            v = velocity(r[:nv] - self.G @ p)
            return np.concatenate([v, p])

        return apply


def check_transfer(mg: MultigridPreconditioner, P: list, *, seed: int = 0) -> float:
    """max |P x − prolong(x)| / max |prolong(x)| over the levels (x random): the kernel against the matrix."""
    rng = np.random.default_rng(seed)
    worst = 0.0
    for index, M in enumerate(P):
        fine, coarse = mg.levels[index], mg.levels[index + 1]
        x = rng.standard_normal(coarse.system.velocity_size)
        coarse.x.assign(x)
        fine.x.zero_()
        transfer(fine, coarse, restrict=False)
        y = fine.x.numpy().astype(np.float64)
        worst = max(worst, float(np.abs(M @ x - y).max() / np.abs(y).max()))
    return worst


class NumpyCycle:
    """The production velocity solve in numpy, with the coarse operators chosen by ``coarse``:

    - ``"rediscretised"``: the library's (each level's StokesSystem with the coarsened viscosity,
      assembled), with the library's Chebyshev bounds: reproduces :meth:`Problem.mg_velocity` (a check);
    - ``"galerkin"``: A_{l+1} = R A_l P on every coarse level (R = (h_f/h_c)^dim Pᵀ, the kernels' pair);
    - ``"galerkin1"``: the first coarse level R A_0 P, the ones below rediscretised.

    The same smoother (``smoothing_steps`` Chebyshev iterations of D⁻¹A on [0.05, 1.15] λ_max, λ_max by
    20 power iterations, D the diagonal of the level's matrix), the coarsest level by a sparse LU, the
    fine level's rigid-body deflation and stiff-edge blocks around the cycle, and the inner CG of the
    production rule (4 steps with two bodies or more)."""

    def __init__(self, problem: Problem, coarse: str, *, gamma: float = 0.0, inner: int | None = None,
                 smoother: str = "jacobi", transfer: str = "multilinear") -> None:
        mg = problem.preconditioner()
        self.problem, self.coarse, self.mg = problem, coarse, mg
        levels = mg.levels
        if transfer == "rt0" and coarse != "galerkin":
            raise ValueError("the rt0 prolongation is built for Galerkin coarse levels")
        self.P = [transfer_matrix(f, c) if transfer == "multilinear" else rt0_transfer(f.system, c.system)
                  for f, c in zip(levels[:-1], levels[1:])]
        self.scale = [float(np.prod([a / b for a, b in zip(f.system.grid.spacing, c.system.grid.spacing)]))
                      for f, c in zip(levels[:-1], levels[1:])]
        t0 = time.perf_counter()
        # session 10: the augmented-Lagrangian velocity block A_γ = A + γ h_min G D (:func:`augmented_block`)
        A = [(problem.A if gamma == 0.0 else augmented_block(problem.K, problem.nv, problem.system, gamma)).tocsr()]
        for index, (P, scale) in enumerate(zip(self.P, self.scale)):
            if coarse == "galerkin" or (coarse == "galerkin1" and index == 0):
                Ac = (scale * (P.T @ A[-1] @ P)).tocsr()
                diag = Ac.diagonal()
                empty = diag == 0.0  # the coarse Dirichlet rows (no column of P): any positive diagonal
                Ac = (Ac + sp.diags(np.where(empty, float(np.median(diag[~empty])), 0.0))).tocsr()
            elif gamma == 0.0:
                Ac = velocity_block(levels[index + 1].system).tocsr()
            else:  # rediscretised with the same γ: the coarse system's own A + γ h G D
                coarse_system = levels[index + 1].system
                Ac = augmented_block(assemble(coarse_system), coarse_system.velocity_size, coarse_system, gamma).tocsr()
            Ac.eliminate_zeros()
            A.append(Ac)
        self.A = A
        self.setup_seconds = time.perf_counter() - t0
        self.nnz_per_row = [a.nnz / a.shape[0] for a in A]
        # session 10: "star": additive Schwarz over vertex stars in place of the diagonal (:func:`star_smoother`)
        self.inv_diag = [1.0 / a.diagonal() if smoother == "jacobi" else star_smoother(a, level.system)
                         for a, level in zip(A[:-1], levels[:-1])] + [1.0 / A[-1].diagonal()]
        self.lam = []
        rng = np.random.default_rng(1)
        for index, (a, dinv) in enumerate(zip(A, self.inv_diag)):
            if coarse == "rediscretised" and gamma == 0.0 and smoother == "jacobi":  # the library's own bounds
                self.lam.append((levels[index].lam_min, levels[index].lam_max))
                continue
            v = rng.standard_normal(a.shape[0])
            for _ in range(mg.eigen_iterations):
                w = _scaled(dinv, a @ v)
                lam = np.linalg.norm(w) / np.linalg.norm(v)
                v = w / np.linalg.norm(w)
            lo, hi = mg.chebyshev_interval
            self.lam.append((lo * lam, hi * lam))
        self.lu = spla.splu(A[-1].tocsc())
        self.steps = mg.smoothing_steps
        system = problem.system
        modes = rigid_body_modes(system, interior_only=mg.deflate == "auto") if mg.deflate else None
        self.Z = None
        if modes is not None:
            self.Z = sp.csr_matrix(modes)
            E = (self.Z @ (A[0] @ self.Z.T)).toarray()
            self.E_inv = np.linalg.pinv(0.5 * (E + E.T), rcond=1e-10, hermitian=True)
        self.edges = stiff_edge_sets(system) if mg.edge_blocks else None
        if self.edges is not None:
            sets = self.edges
            used = sets >= 0
            inv = []
            for row in sets:
                idx = row[row >= 0]
                inv.append((idx, np.linalg.inv(A[0][idx][:, idx].toarray())))
            self.edge_inv = inv
        self.inner = 4 if self.Z is not None and self.Z.shape[0] // 6 >= 2 else 1
        if inner is not None:
            self.inner = inner

    def smooth(self, index: int, x: np.ndarray, b: np.ndarray, steps: int, zero_start: bool) -> np.ndarray:
        a, dinv = self.A[index], self.inv_diag[index]
        lo, hi = self.lam[index]
        theta, delta = 0.5 * (hi + lo), 0.5 * (hi - lo)
        sigma = theta / delta
        rho = 1.0 / sigma
        r = b.copy() if zero_start else b - a @ x
        d = _scaled(dinv, r) / theta
        for _ in range(steps):
            rho_new = 1.0 / (2.0 * sigma - rho)
            r = r - a @ d
            x = x + d
            d = rho_new * rho * d + 2.0 * rho_new / delta * _scaled(dinv, r)
            rho = rho_new
        return x

    def vcycle(self, index: int, b: np.ndarray) -> np.ndarray:
        if index == len(self.A) - 1:
            return self.lu.solve(b)
        x = self.smooth(index, np.zeros_like(b), b, self.steps, True)
        r = b - self.A[index] @ x
        xc = self.vcycle(index + 1, self.scale[index] * (self.P[index].T @ r))
        x = x + self.P[index] @ xc
        return self.smooth(index, x, b, self.steps, False)

    def corrected(self, b, correction, inner):
        A = self.A[0]
        x = correction(b)
        x = x + inner(b - A @ x)
        return x + correction(b - A @ x)

    def deflation(self, r):
        return self.Z.T @ (self.E_inv @ (self.Z @ r))

    def edge(self, r):
        x = np.zeros_like(r)
        for idx, inv in self.edge_inv:
            x[idx] += inv @ r[idx]
        return x

    def velocity(self, b: np.ndarray) -> np.ndarray:
        cycle = lambda r: self.vcycle(0, r)  # noqa: E731
        deflated = cycle if self.Z is None else (lambda r: self.corrected(r, self.deflation, cycle))
        solve = deflated if self.edges is None else (lambda r: self.corrected(r, self.edge, deflated))
        if self.inner <= 1:
            return solve(b)
        A = self.A[0]
        x, r = np.zeros_like(b), b.copy()
        z = solve(r)
        p, rz = z.copy(), r @ z
        for k in range(self.inner):
            q = A @ p
            alpha = rz / (p @ q)
            x, r = x + alpha * p, r - alpha * q
            if k == self.inner - 1:
                break
            z = solve(r)
            rz, rz_old = r @ z, rz
            p = z + (rz / rz_old) * p
        return x


def _scaled(smoother, r: np.ndarray) -> np.ndarray:
    """The smoother's preconditioner on r: a diagonal inverse (array) or an additive-Schwarz matrix."""
    return smoother * r if isinstance(smoother, np.ndarray) else smoother @ r


def star_patches(system: StokesSystem) -> np.ndarray:
    """The vertex stars of the staggered velocity (session 10): for each grid vertex, the (up to 4 in 2D, 12 in 3D)
    velocity nodes on the faces that contain it, as flat velocity indices (−1 padded). A star holds the discrete
    curl of the vertex's edge functions (the 4 faces around each edge at the vertex), so additive Schwarz over
    stars resolves the divergence-free near-kernel of A + γ G diag(η) Gᵀ (Schöberl 1999; Farrell et al. 2019)."""
    grid, dim = system.grid, system.dim
    cells = np.array(grid.cells)
    vertices = np.stack(np.meshgrid(*[np.arange(c + 1) for c in cells], indexing="ij"), -1).reshape(-1, dim)
    columns = []
    for d in range(dim):
        shape = np.array(system.shapes[d])
        others = [j for j in range(dim) if j != d]
        for offsets in np.ndindex(*(2,) * (dim - 1)):
            m = vertices.copy()
            for j, o in zip(others, offsets):
                m[:, j] -= o
            ok = np.all((m >= 0) & (m < shape), axis=1)
            flat = system.offsets[d] + np.ravel_multi_index(tuple(np.clip(m, 0, shape - 1).T), tuple(shape))
            columns.append(np.where(ok, flat, -1))
    return np.stack(columns, -1)


def star_smoother(A: sp.csr_matrix, system: StokesSystem) -> sp.csr_matrix:
    """B = Σ_v R_vᵀ A_v⁻¹ R_v over the vertex stars (:func:`star_patches`), A_v the star's block of A."""
    patches = star_patches(system)
    A = A.tocsr()
    size = patches.shape[1]
    used = patches >= 0
    safe = np.where(used, patches, 0)
    # A_v[k, l] = A[patch[k], patch[l]]: the rows of every patch stacked, read at the patch's columns
    rows = A[safe.ravel()].tocoo()
    patch = rows.row // size
    blocks = np.zeros((patches.shape[0], size, size))
    for l in range(size):
        hit = rows.col == safe[patch, l]
        blocks[patch[hit], rows.row[hit] % size, l] += rows.data[hit]
    mask = used[:, :, None] & used[:, None, :]
    eye = np.broadcast_to(np.eye(size), blocks.shape)
    blocks = np.where(mask, blocks, eye)
    inverse = np.where(mask, np.linalg.inv(blocks), 0.0)
    rows = np.broadcast_to(safe[:, :, None], blocks.shape)
    cols = np.broadcast_to(safe[:, None, :], blocks.shape)
    B = sp.coo_matrix((inverse[mask], (rows[mask], cols[mask])), shape=A.shape).tocsr()
    B.sum_duplicates()
    return B


def cg(A, precondition, f: np.ndarray, *, rtol: float, max_iterations: int = 400) -> tuple[np.ndarray, int]:
    """Preconditioned CG on A v = f from 0: (v, iterations)."""
    x, r = np.zeros_like(f), f.copy()
    norm = np.linalg.norm(f)
    z = precondition(r)
    p, rz = z.copy(), r @ z
    for k in range(1, max_iterations + 1):
        q = A @ p
        alpha = rz / (p @ q)
        x, r = x + alpha * p, r - alpha * q
        if np.linalg.norm(r) <= rtol * norm:
            return x, k
        z = precondition(r)
        rz, rz_old = r @ z, rz
        p = z + (rz / rz_old) * p
    return x, max_iterations


def lever_row(problem: Problem, lever: str, rtol: float) -> dict:
    t0 = time.perf_counter()
    problem.a_solves = 0
    if lever == "default":
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", wm.stokes.StokesFloorWarning)
            sol = wm.solve_stokes(problem.grid, viscosity=problem.viscosity, density=problem.density,
                                  gravity=(0.0, 0.0, -1.0), rtol=rtol)
        return dict(iterations=sol.iterations, residual=sol.residual, seconds=time.perf_counter() - t0, a_solves=0)
    if lever == "velocity_cg":  # the velocity block alone: CG + the production velocity solve on A v = b_u
        _, k = problem.velocity_cg(problem.b[: problem.nv], rtol=rtol)
        return dict(iterations=k, residual=float("nan"), seconds=time.perf_counter() - t0, a_solves=0)
    problem.cg_iterations = []
    problem.preconditioner()
    extra = {}
    if lever.split("_")[0] in COARSE:  # the numpy V-cycle with rediscretised / Galerkin coarse levels
        cycle = NumpyCycle(problem, COARSE[lever.split("_")[0]])
        extra = dict(setup_seconds=cycle.setup_seconds, nnz_per_row=",".join(f"{v:.0f}" for v in cycle.nnz_per_row),
                     levels=len(cycle.A), inner=cycle.inner)
        if lever.startswith("redisc"):
            extra["transfer_error"] = check_transfer(problem.mg, cycle.P)
        velocity = cycle.velocity
        pressure = (lambda q: problem.lumped * q) if lever.endswith("lumped") else problem.schur_solve
        if lever.endswith("cg"):  # the velocity block alone, CG with this cycle
            _, k = cg(problem.A, velocity, problem.b[: problem.nv], rtol=rtol)
            return dict(iterations=k, residual=float("nan"), seconds=time.perf_counter() - t0, a_solves=0, **extra)
        x, iterations, history = fgmres(lambda v: problem.K @ v, problem.block(velocity, pressure), problem.b, rtol=rtol,
                                        max_iterations=problem.max_iterations)
        residual = float(np.linalg.norm(problem.b - problem.K @ x) / np.linalg.norm(problem.b))
        return dict(iterations=iterations, residual=residual, seconds=time.perf_counter() - t0, a_solves=0, **extra)
    if lever.startswith("exact_") and lever[6:] in DIAGONALS[1:]:  # exact A⁻¹, a variant of the lumped diagonal
        s = problem.diagonal(lever[6:])
        x, iterations, history = fgmres(lambda v: problem.K @ v, problem.block(problem.a_solve, lambda q: s * q),
                                        problem.b, rtol=rtol, max_iterations=problem.max_iterations)
        residual = float(np.linalg.norm(problem.b - problem.K @ x) / np.linalg.norm(problem.b))
        return dict(iterations=iterations, residual=residual, seconds=time.perf_counter() - t0, a_solves=problem.a_solves)
    lumped = lambda q: problem.lumped * q  # noqa: E731
    exact_p = problem.schur_solve
    velocity, pressure = {
        "exact_lumped": (problem.a_solve, lumped),
        "exact_exact": (problem.a_solve, exact_p),
        "mg_exact": (problem.mg_velocity, exact_p),
        "mg_lumped": (problem.mg_velocity, lumped),
    }[lever]
    x, iterations, history = fgmres(lambda v: problem.K @ v, problem.block(velocity, pressure), problem.b, rtol=rtol,
                                    max_iterations=problem.max_iterations)
    residual = float(np.linalg.norm(problem.b - problem.K @ x) / np.linalg.norm(problem.b))
    inner = float(np.mean(problem.cg_iterations)) if problem.cg_iterations else float("nan")
    return dict(iterations=iterations, residual=residual, seconds=time.perf_counter() - t0, a_solves=problem.a_solves,
                a_solve_cg=inner)


# ------------------------------------------------------------------ session 10: augmented Lagrangian
def augmented_block(K: sp.csr_matrix, nv: int, system: StokesSystem, gamma: float) -> sp.csr_matrix:
    """A_γ = A + γ h_min G D = A + γ G diag(η_n) Gᵀ, the augmented-Lagrangian velocity block of the library
    (:func:`warpmic.stokes.assembly.velocity_block` with ``augmentation``; K = [[A, G], [D, 0]])."""
    return velocity_block(system, K, augmentation=gamma)


AL_LEVERS = ("exact_shift", "exact_scale", "galerkin_shift", "galerkin_scale", "redisc_shift", "redisc_scale", "galerkin_cg",
             "redisc_cg", "redisc-star_shift", "galerkin-star_shift", "redisc-star_cg", "galerkin-star_cg", "galerkin-rt0_shift",
             "galerkin-star-rt0_shift", "galerkin-star-rt0_cg", "galerkin-rt0_cg")


def al_identity(problem: Problem, gamma: float) -> dict:
    """The exact identity of the augmented Schur complement, dense, small grids:

        S_γ = −D A_γ⁻¹ G = S (I − γ h_min S)⁻¹,  i.e.  S_γ − S = γ h_min S_γ S  (and S_γ⁻¹ = S⁻¹ − γ h_min on the
        complement of the constants), S = −D A⁻¹ G;

    returns the relative residual of that identity, and the eigenvalue range of Ŝ_γ⁻¹ S_γ for both augmented
    diagonals (shift: Ŝ⁻¹ − γ h_min; scale: (1 + γ) Ŝ⁻¹)."""
    problem.preconditioner()
    nv, h = problem.nv, 1.0 / float(problem.system.inv_hmin)
    Ag = augmented_block(problem.K, nv, problem.system, gamma).tocsc()
    G = problem.G.toarray()
    lu, lug = spla.splu(problem.A), spla.splu(Ag)
    S = -(problem.D @ lu.solve(G))
    Sg = -(problem.D @ lug.solve(G))
    identity = float(np.abs(Sg - S - gamma * h * Sg @ S).max() / np.abs(S).max())
    row = dict(n=problem.n, mean=problem.mean, gamma=gamma, identity_error=identity)
    for name, diag in (("shift", problem.lumped - gamma * h), ("scale", (1.0 + gamma) * problem.lumped)):
        mu = np.sort(np.real(np.linalg.eigvals(diag[:, None] * Sg)))
        mu = mu[np.abs(mu) > 1e-8 * np.abs(mu).max()]  # the constant pressure (S_γ's null space)
        row.update({f"{name}_min": float(mu.min()), f"{name}_max": float(mu.max()), f"{name}_condition": float(mu.max() / mu.min())})
    return row


def al_row(problem: Problem, lever: str, gamma: float, rtol: float) -> dict:
    """FGMRES on the ORIGINAL K (its true residual) with the right preconditioner P_γ⁻¹ L, L = [[I, γ h_min G], [0, I]]
    (K P_γ⁻¹ L = L⁻¹ (K_γ P_γ⁻¹) L: the augmented system's spectrum), P_γ = [[Â_γ, G], [0, Ŝ_γ]]:
    ``exact``: Â_γ⁻¹ by LU (or CG with the Galerkin cycle to 1e-10 above ``lu_max``), ``galerkin`` / ``redisc``: the
    numpy V-cycle on A_γ (:class:`NumpyCycle`); Ŝ_γ⁻¹ ``shift`` Ŝ⁻¹ − γ h_min (the exact identity's shift) or
    ``scale`` (1 + γ) Ŝ⁻¹. ``<coarse>_cg``: CG on A_γ v = b_u with that cycle (the cycle's quality on A_γ)."""
    t0 = time.perf_counter()
    problem.preconditioner()
    nv, h = problem.nv, 1.0 / float(problem.system.inv_hmin)
    kind, pressure_kind = lever.split("_")
    extra = {}
    Ag = augmented_block(problem.K, nv, problem.system, gamma)
    if kind == "exact":
        if problem.n <= problem.lu_max:
            lu = spla.splu(Ag.tocsc(), permc_spec="MMD_AT_PLUS_A", options=dict(SymmetricMode=True))
            velocity = lu.solve
        else:
            cycle = NumpyCycle(problem, "galerkin", gamma=gamma)
            counts = []

            def velocity(r):
                x, k = cg(cycle.A[0], cycle.velocity, r, rtol=problem.cg_rtol)
                counts.append(k)
                return x
            extra["a_solve_cg"] = counts
    else:
        cycle = _al_cycle(problem, kind, gamma)
        extra = dict(setup_seconds=cycle.setup_seconds, nnz_per_row=",".join(f"{v:.0f}" for v in cycle.nnz_per_row),
                     levels=len(cycle.A), inner=cycle.inner)
        velocity = cycle.velocity
        if pressure_kind == "cg":
            _, k = cg(cycle.A[0], velocity, problem.b[:nv], rtol=rtol)
            return dict(iterations=k, residual=float("nan"), seconds=time.perf_counter() - t0, **extra)
    diag = problem.lumped - gamma * h if pressure_kind == "shift" else (1.0 + gamma) * problem.lumped

    def apply(r):
        p = diag * r[nv:]
        v = velocity(r[:nv] - problem.G @ (p - gamma * h * r[nv:]))  # r_u + γ h G r_p − G p
        return np.concatenate([v, p])

    x, iterations, history = fgmres(lambda v: problem.K @ v, apply, problem.b, rtol=rtol, max_iterations=problem.max_iterations)
    residual = float(np.linalg.norm(problem.b - problem.K @ x) / np.linalg.norm(problem.b))
    to_1e6 = next((k for k, value in enumerate(history) if value <= 1e-6), None)
    if "a_solve_cg" in extra:
        extra["a_solve_cg"] = float(np.mean(extra["a_solve_cg"])) if extra["a_solve_cg"] else float("nan")
    return dict(iterations=iterations, to_1e6=to_1e6, residual=residual, seconds=time.perf_counter() - t0, **extra)


def _al_cycle(problem: Problem, kind: str, gamma: float, **options) -> NumpyCycle:
    """The numpy cycle of an AL lever's kind: ``redisc`` / ``galerkin``, then (dash-separated) ``star``: the
    vertex-star additive-Schwarz smoother (:func:`star_smoother`) in place of the diagonal, ``rt0``: the
    divergence-preserving prolongation (:func:`rt0_transfer`; Galerkin, even sizes)."""
    tokens = kind.replace("star", "-star").replace("--", "-").split("-")
    return NumpyCycle(problem, COARSE[tokens[0]], gamma=gamma, smoother="star" if "star" in tokens else "jacobi",
                      transfer="rt0" if "rt0" in tokens else "multilinear", **options)


def rt0_transfer(fine: StokesSystem, coarse: StokesSystem) -> sp.csr_matrix:
    """The lowest-order Raviart-Thomas prolongation of the staggered velocity (session 10): v_d linear along d
    (a fine face on a coarse face takes its value, one between two takes their mean) and constant across d
    within the coarse cell, so a coarse field's fine divergence is its coarse divergence on each fine cell and
    divergence-free fields stay divergence-free (the grad-div term's kernel is preserved). Nested (even) cell
    counts only; Dirichlet rows and columns (the walls normal to d) dropped, as :func:`transfer_matrix` does."""
    blocks = []
    for d in range(fine.dim):
        factors = []
        for k in range(fine.dim):
            nf, nc = fine.grid.cells[k], coarse.grid.cells[k]
            if nf != 2 * nc:
                raise ValueError(f"rt0_transfer needs nested levels (even cell counts), got {nf} → {nc}")
            if k == d:  # faces 0..nf: even ones on a coarse face, odd ones midway
                i = np.arange(nf + 1)
                rows = np.concatenate([i, i[1::2]])
                cols = np.concatenate([np.where(i % 2 == 0, i // 2, (i - 1) // 2), (i[1::2] + 1) // 2])
                vals = np.concatenate([np.where(i % 2 == 0, 1.0, 0.5), np.full(i[1::2].size, 0.5)])
                M = sp.coo_matrix((vals, (rows, cols)), shape=(nf + 1, nc + 1)).tocsr()
                keep_f, keep_c = np.ones(nf + 1), np.ones(nc + 1)
                keep_f[[0, -1]] = keep_c[[0, -1]] = 0.0
                M = sp.diags(keep_f) @ M @ sp.diags(keep_c)
            else:  # cell-centred along k: the coarse cell's value
                M = sp.coo_matrix((np.ones(nf), (np.arange(nf), np.arange(nf) // 2)), shape=(nf, nc)).tocsr()
            factors.append(M)
        blocks.append(factors)
    return kronecker_transfer(blocks)


def al_cycle_factor(problem: Problem, coarse: str, gamma: float, *, k: int = 3) -> dict:
    """The largest |eigenvalues| of the error propagator I − M⁻¹A_γ of one deflated, edge-block V-cycle on A_γ (no inner
    CG; ARPACK): the cycle's convergence factor on the augmented block."""
    cycle = _al_cycle(problem, coarse, gamma, inner=1)
    A0 = cycle.A[0]
    op = spla.LinearOperator(A0.shape, matvec=lambda x: x - cycle.velocity(A0 @ x), dtype=np.float64)
    values = spla.eigs(op, k=k, which="LM", tol=1e-3, return_eigenvectors=False)
    return dict(n=problem.n, mean=problem.mean, coarse=coarse, gamma=gamma, factor=[float(v) for v in np.sort(np.abs(values))[::-1]])


# the cell viscosity in the lumped Schur diagonal (:func:`cell_viscosity`): the production's own cell value, or the
# maximum / arithmetic mean over the cell and its 2·dim face neighbours, or over its 12 edges (the corner viscosities)
DIAGONALS = ("lumped", "face_max", "face_mean", "edge_max", "edge_mean")


def cell_viscosity(system: StokesSystem, variant: str) -> np.ndarray:
    """η at the cells (flattened like the pressure) for the lumped-diagonal variant ``variant`` of
    :data:`DIAGONALS`: ``lumped`` η_c; ``face_max`` / ``face_mean`` the maximum / arithmetic mean of
    η_c and its face neighbours' (walls: the cell itself); ``edge_max`` / ``edge_mean`` over the 12
    edge viscosities around the cell (η_xy at (i..i+1, j..j+1, k), η_xz, η_yz alike; 3D)."""
    eta = {at: a.numpy().astype(np.float64) for at, a in system.eta.items()}
    centre = eta["centers"]
    if variant == "lumped":
        return centre.ravel()
    kind, how = variant.split("_")
    reduce = np.maximum if how == "max" else np.add
    if kind == "face":
        padded = np.pad(centre, 1, mode="edge")
        out, count = centre.copy(), 1
        for axis in range(centre.ndim):
            for step in (0, 2):
                idx = [slice(1, -1)] * centre.ndim
                idx[axis] = slice(step, step + centre.shape[axis])
                out, count = reduce(out, padded[tuple(idx)]), count + 1
    elif kind == "edge" and centre.ndim == 3:
        out, count = None, 0
        for at, (a, b) in {"xy": (0, 1), "xz": (0, 2), "yz": (1, 2)}.items():
            for da in (0, 1):
                for db in (0, 1):
                    idx = [slice(0, c) for c in centre.shape]
                    idx[a] = slice(da, da + centre.shape[a])
                    idx[b] = slice(db, db + centre.shape[b])
                    piece = eta[at][tuple(idx)]
                    out, count = (piece.copy() if out is None else reduce(out, piece)), count + 1
    else:
        raise ValueError(f"unknown lumped-diagonal variant {variant!r} (3D only for edge_*): one of {DIAGONALS}")
    return (out if how == "max" else out / count).ravel()


def spectrum(problem: Problem, *, k: int, dense_max: int, diagonal: str = "lumped") -> tuple[dict, np.ndarray]:
    """Eigenvalues of Ŝ⁻¹ S (module doc) and where the extreme eigenvectors live; ``diagonal``: the lumped
    Schur with the cell viscosity of :func:`cell_viscosity` (the production's Ŝ⁻¹ scaled by η_c / η_variant)."""
    problem.preconditioner()
    grid, n = problem.grid, problem.n
    s = problem.diagonal(diagonal)
    # S = −D A⁻¹ G = W M with M = Gᵀ A⁻¹ G, W = diag(−D / Gᵀ) (the continuity scaling)
    Gt = problem.G.T.tocsr()
    ratio = np.asarray((-problem.D.multiply(Gt)).sum(axis=1)).ravel() / np.asarray(Gt.multiply(Gt).sum(axis=1)).ravel()
    t = np.sqrt(s * ratio)  # Ŝ⁻¹ S ~ T^{1/2} M T^{1/2}, T = Ŝ⁻¹ W
    u = 1.0 / t
    u /= np.linalg.norm(u)
    n_p = s.shape[0]

    def symmetric(q):
        y = t * (Gt @ problem.a_solve(problem.G @ (t * q)))
        return y

    t0 = time.perf_counter()
    if n_p <= dense_max:
        M = np.empty((n_p, n_p))
        for j in range(n_p):
            e = np.zeros(n_p)
            e[j] = 1.0
            M[:, j] = symmetric(e)
        M = 0.5 * (M + M.T)
        values, vectors = np.linalg.eigh(M)
        keep = np.ones(n_p, bool)
        keep[np.argmax(np.abs(vectors.T @ u))] = False
        values, vectors = values[keep], vectors[:, keep]
        low_vals, low_vecs = values[:k], vectors[:, :k]
        high_vals, high_vecs = values[-k:], vectors[:, -k:]
        bulk = values
    else:
        op = spla.LinearOperator((n_p, n_p), matvec=symmetric, dtype=np.float64)
        high_vals, high_vecs = spla.eigsh(op, k=k, which="LA", tol=1e-6)
        lift = 2.0 * float(high_vals.max())
        lifted = spla.LinearOperator((n_p, n_p), matvec=lambda q: symmetric(q) + lift * u * (u @ q), dtype=np.float64)
        low_vals, low_vecs = spla.eigsh(lifted, k=k, which="SA", tol=1e-6)
        bulk = None
    seconds = time.perf_counter() - t0
    # where the vectors live: inside / interface band / outside, staircase corners
    x = grid.mesh("centers")
    radius = np.sqrt(sum((xi - c) ** 2 for xi, c in zip(x, CENTRE))).ravel()
    h = grid.spacing[0]
    inside, band = radius < R - h, np.abs(radius - R) <= h
    stiff = (radius < R).reshape((n,) * 3)
    one_sided = np.zeros((n,) * 3, int)
    for axis in range(3):
        lo = np.roll(stiff, 1, axis)
        hi = np.roll(stiff, -1, axis)
        one_sided += (lo != hi).astype(int)
    corner = (one_sided >= 2).ravel() & band

    def where(vecs):
        energy = (vecs / t[:, None]) ** 2  # the pressure, back from the symmetrised basis
        energy /= energy.sum(axis=0)
        return dict(inside=energy[inside].sum(0).round(3).tolist(), interface=energy[band].sum(0).round(3).tolist(),
                    outside=energy[~inside & ~band].sum(0).round(3).tolist(),
                    corner=energy[corner].sum(0).round(3).tolist())

    row = dict(n=n, mean=problem.mean, diagonal=diagonal, n_p=n_p, method="dense" if bulk is not None else "arpack", seconds=seconds,
               high=np.sort(high_vals)[::-1].tolist(), low=np.sort(low_vals).tolist(),
               where_high=where(high_vecs[:, np.argsort(high_vals)[::-1]]), where_low=where(low_vecs[:, np.argsort(low_vals)]))
    if bulk is not None:
        q10, q90 = np.quantile(bulk, [0.1, 0.9])
        row.update(q10=float(q10), q90=float(q90), outliers_high=int(np.sum(bulk > 2 * q90)),
                   outliers_low=int(np.sum(bulk < 0.5 * q10)), condition=float(bulk.max() / bulk.min()))
    else:
        row.update(condition=float(max(high_vals) / min(low_vals)))
    return row, bulk


def vcycle_modes(problem: Problem, *, k: int, edge_blocks: bool) -> dict:
    """The ``k`` largest eigenvalues of the velocity solve's error operator I − M⁻¹A (ARPACK; M⁻¹ the
    production deflated V-cycle, with or without the stiff-edge blocks) and where their vectors
    live: energy inside (r < R − h), on the interface band and outside, the participation (nodes
    carrying the mode) and r / R of the largest entry."""
    problem.mg = MultigridPreconditioner(problem.system, edge_blocks=edge_blocks)
    problem.lumped = problem.mg.schur_inv.numpy().astype(np.float64).ravel()
    nv, grid = problem.nv, problem.grid
    op = spla.LinearOperator((nv, nv), matvec=lambda x: x - problem.mg_velocity(problem.A @ x), dtype=np.float64)
    t0 = time.perf_counter()
    values, vectors = spla.eigs(op, k=k, which="LM", tol=1e-4)
    seconds = time.perf_counter() - t0
    radius = np.concatenate([np.sqrt(sum((xi - c) ** 2 for xi, c in zip(grid.mesh(at), CENTRE))).ravel()
                             for at in ("vx", "vy", "vz")])
    h = grid.spacing[0]
    modes = []
    for i in np.argsort(-np.abs(values)):
        e = np.real(vectors[:, i]) ** 2
        e /= e.sum()
        modes.append(dict(value=float(np.real(values[i])), inside=float(e[radius < R - h].sum()),
                          interface=float(e[np.abs(radius - R) <= h].sum()), outside=float(e[radius > R + h].sum()),
                          participation=float(1.0 / np.sum(e**2)), peak_r_over_R=float(radius[np.argmax(e)] / R)))
    return dict(n=problem.n, mean=problem.mean, edge_blocks=edge_blocks, seconds=seconds, modes=modes)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--sizes", default="16,24,32")
    parser.add_argument("--means", default="staircase,harmonic")
    parser.add_argument("--levers", default="exact_lumped,mg_exact,default")
    parser.add_argument("--sanity-max", type=int, default=16, help="exact_exact only up to this n")
    parser.add_argument("--rtol", type=float, default=1e-8)
    parser.add_argument("--lu-max", type=int, default=24)
    parser.add_argument("--max-iterations", type=int, default=300, help="the numpy FGMRES's basis length (memory)")
    parser.add_argument("--spectrum", action="store_true")
    parser.add_argument("--k", type=int, default=12)
    parser.add_argument("--diagonals", default="lumped", help=f"with --spectrum: the lumped-diagonal variants, of {DIAGONALS}")
    parser.add_argument("--dense-max", type=int, default=4096)
    parser.add_argument("--suffix", default="")
    parser.add_argument("--gammas", default="", help="session 10: augmentation factors γ for --al-levers / --al-identity / --al-factor")
    parser.add_argument("--al-levers", default="", help=f"session 10: augmented-Lagrangian levers, of {AL_LEVERS}")
    parser.add_argument("--al-identity", action="store_true", help="session 10: check S_γ − S = γ h S_γ S (dense; small grids)")
    parser.add_argument("--al-factor", default="", help="session 10: 'galerkin' and/or 'redisc': the V-cycle's factor on A_γ")
    parser.add_argument("--vcycle-modes", default="", help="'off', 'on' or 'off,on': the V-cycle's slowest error "
                        "modes without / with the stiff-edge blocks (--k of them)")
    args = parser.parse_args()
    wp.init()
    device = wp.get_device(args.device)
    levers = [] if args.levers == "none" else args.levers.split(",")
    rows, spectra, modes, identities, factors = [], [], [], [], []
    for mean in args.means.split(","):
        for n in (int(v) for v in args.sizes.split(",")):
            problem = Problem(n, mean, device)
            problem.lu_max = args.lu_max
            problem.max_iterations = args.max_iterations
            for lever in levers:
                if lever == "exact_exact" and n > args.sanity_max:
                    continue
                row = dict(n=n, mean=mean, lever=lever, **lever_row(problem, lever, args.rtol))
                if problem._lu is not None:
                    row.update(factor_seconds=problem.factor_seconds, factor_nnz=problem.factor_nnz)
                rows.append(row)
                print({k: (f"{v:.3g}" if isinstance(v, float) else v) for k, v in row.items()}, flush=True)
            gammas = [float(g) for g in args.gammas.split(",") if g]
            for gamma in gammas if args.al_identity else ():
                row = al_identity(problem, gamma)
                identities.append(row)
                print({k: (f"{v:.4g}" if isinstance(v, float) else v) for k, v in row.items()}, flush=True)
            for coarse in (v for v in args.al_factor.split(",") if v):
                for gamma in gammas:
                    row = al_cycle_factor(problem, coarse, gamma)
                    factors.append(row)
                    print(row, flush=True)
            for lever in (v for v in args.al_levers.split(",") if v):
                for gamma in gammas:
                    row = dict(n=n, mean=mean, lever="al_" + lever, gamma=gamma, **al_row(problem, lever, gamma, args.rtol))
                    rows.append(row)
                    print({k: (f"{v:.3g}" if isinstance(v, float) else v) for k, v in row.items()}, flush=True)
            for blocks in (v for v in args.vcycle_modes.split(",") if v):
                row = vcycle_modes(problem, k=args.k, edge_blocks=blocks == "on")
                modes.append(row)
                print(f"V-cycle modes n={n} {mean} edge_blocks={blocks}:", flush=True)
                for mode in row["modes"]:
                    print("   ", {key: round(v, 4) for key, v in mode.items()}, flush=True)
                problem.mg = None
            for diagonal in args.diagonals.split(",") if args.spectrum else ():
                row, _ = spectrum(problem, k=args.k, dense_max=args.dense_max, diagonal=diagonal)
                spectra.append(row)
                print({k: row[k] for k in ("n", "mean", "diagonal", "method", "condition")}, "high", np.round(row["high"], 3),
                      "low", np.round(row["low"], 4), flush=True)
                print("   where_high", row["where_high"], "\n   where_low", row["where_low"],
                      {k: row.get(k) for k in ("q10", "q90", "outliers_high", "outliers_low")}, flush=True)
    date = datetime.date.today().isoformat()
    stem = f"stokes_levers_{device.alias.split(':')[0]}_float64_{date}{args.suffix}"
    meta = dict(metadata(device), dtype="float64", rtol=args.rtol, contrast=1e6, solver_date=date)
    if rows:
        fields = list(dict.fromkeys(k for row in rows for k in row))
        write_table(str(RESULTS / stem), rows, meta, fieldnames=fields)
    if spectra:
        write_json(str(RESULTS / f"{stem}_spectrum.json"), dict(meta=meta, spectra=spectra))
    if modes:
        write_json(str(RESULTS / f"{stem}_vcycle_modes.json"), dict(meta=meta, vcycle_modes=modes))
    if identities or factors:
        write_json(str(RESULTS / f"{stem}_al.json"), dict(meta=meta, identities=identities, cycle_factors=factors))


if __name__ == "__main__":
    main()
