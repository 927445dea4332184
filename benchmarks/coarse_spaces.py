"""Coarse spaces for the 3D multi-sinker velocity block, studied on the assembled matrix (issue 16, session 12).

Session 11 found that what grows with the grid is the velocity solve: CG preconditioned by the library's RT0
Galerkin V-cycle needs 16 / 22 / 31 / 46 iterations at 16³ / 32³ / 64³ / 128³ on the 8-sinker scene at Δη = 1e6.
This harness asks why, and what removes it, before anything is built on the device. A is the library's own velocity
block (probed off the matrix-free operator) and f the sinkers' buoyancy; the hierarchy is the library's (same levels,
Galerkin PᵀAP), the cycle a numpy V(4,4) with the library's Chebyshev-Jacobi smoother on [0.05, 1.15] λ_max(D⁻¹A) and
an exact coarsest solve, and every variant is CG (flexible, Polak-Ribière) on A u = f preconditioned by one cycle.
A variant is ``base+extra+...``:

- base, the prolongation: ``rt0`` (the Raviart-Thomas P of ``coarse="galerkin_rt0"``,
  :func:`~warpmic.stokes.galerkin.rt0_transfer_matrix`); ``rt0_smoothed`` (one damped-Jacobi sweep on it,
  (I − ω D⁻¹A) P, ω = 4 / (3 ρ(D⁻¹A)): smoothed aggregation's prolongation smoother on the geometric P);
  ``rt0_energy[N]`` (pyamg's energy-minimising smoother on it, N CG steps, with the bodies' rigid motions and the
  translations kept exact); ``sa`` / ``sa_energy`` (pyamg's smoothed aggregation on A with the six rigid-body modes,
  Jacobi / energy-minimising prolongation smoothing: its own aggregates and levels);
- ``d``: the library's deflation of the fine level by the interior bodies' rigid motions; ``e``: its stiff-edge
  blocks (``d+e`` reproduces the library's velocity solve: 16 / 22 at 16³ / 32³);
- ``2grid`` / ``3grid``: only the first one / two coarse levels, the last solved exactly; ``kN``: a K-cycle (N
  flexible-CG steps for each coarse correction); ``sN``: N Chebyshev steps on the coarse levels;
- ``band[N]`` / ``body[N]``: an exact solve on the interface rows (off-diagonals spanning > 100) / on every stiff
  row, grown by N layers, around the cycle (a diagnosis lever, not a method);
- ``dl`` / ``el``: every coarse level's own stiff bodies (rigid motions of the matrix's connected stiff rows, or
  with ``carry`` the fine bodies carried down through the pattern of Pᵀ, the library's rule:
  :mod:`warpmic.stokes.level_corrections`) / strong pairs, around that level's cycle.

Reported: CG iterations to 1e-6 / 1e-8, the operator complexity and the coarse rows' entries, set-up and solve
seconds. Needs pyamg for the ``sa`` and ``energy`` variants (a study dependency only: ``pip install pyamg``).

    python benchmarks/coarse_spaces.py --sizes 16,32,48 --variants rt0+d+e,rt0+d+e+2grid,rt0+d+e+el+dl+carry
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as sla
import warp as wp

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from warpmic.stokes import level_corrections as LC  # noqa: E402
from warpmic.stokes.galerkin import rt0_transfer_matrix  # noqa: E402
from warpmic.stokes.multigrid import MultigridPreconditioner  # noqa: E402
from _common import device_tag, metadata, write_table  # noqa: E402
from velocity_block import build_system  # noqa: E402

RESULTS = ROOT / "benchmarks" / "results"


def library_block(n: int, device, **scene):
    """(A, f, Ps, mg): the library's velocity block and buoyancy, and its RT0 hierarchy's prolongations."""
    system = build_system(n, device, **scene)
    nv = system.velocity_size
    b = system.zeros()
    system.residual(system.initial_guess(), b)
    f = b.numpy()[:nv].astype(np.float64)
    mg = MultigridPreconditioner(system, use_cuda_graph=False, coarse="galerkin_rt0")
    A = mg._galerkin.fine.scipy()
    Ps = [rt0_transfer_matrix(a, c) for a, c in zip(mg.levels[:-1], mg.levels[1:])]
    return A.tocsr(), f, Ps, mg


def rigid_modes(system) -> np.ndarray:
    """The six rigid-body motions of the whole box sampled at the staggered velocity nodes (columns, about the box
    centre): pyamg's near-null space for the aggregation variants."""
    grid = system.grid
    coords = []
    for d, at in enumerate(("vx", "vy", "vz")):
        axes = [grid.origin[k] + (np.arange(system.shapes[d][k]) + grid.offset(at)[k]) * grid.spacing[k] for k in range(3)]
        X = np.meshgrid(*axes, indexing="ij")
        coords.append([x.ravel() for x in X])
    rows = sum(c[0].size for c in coords)
    B = np.zeros((rows, 6))
    start = 0
    for d in range(3):
        x, y, z = coords[d]
        m = x.size
        B[start:start + m, d] = 1.0
        r = np.stack([x - 0.5, y - 0.5, z - 0.5])
        for j, (a, c) in enumerate(((0, 1), (1, 2), (2, 0))):  # rotations in the (a, c) plane
            if d == a:
                B[start:start + m, 3 + j] = -r[c]
            elif d == c:
                B[start:start + m, 3 + j] = r[a]
        start += m
    return B


def spectral_radius(M: sp.csr_matrix, iterations: int = 30) -> float:
    """λ_max of M (similar to a symmetric matrix: D⁻¹A) by power iterations from a fixed random start."""
    x = np.random.default_rng(1).standard_normal(M.shape[0])
    lam = 0.0
    for _ in range(iterations):
        y = M @ x
        lam = float(np.linalg.norm(y) / np.linalg.norm(x))
        x = y / np.linalg.norm(y)
    return lam


def smoothed(A: sp.csr_matrix, P: sp.csr_matrix) -> sp.csr_matrix:
    """(I − ω D⁻¹A) P with ω = 4 / (3 ρ(D⁻¹A))."""
    d = A.diagonal()
    Dinv = sp.diags(np.where(d != 0.0, 1.0 / np.where(d != 0.0, d, 1.0), 0.0))
    DA = (Dinv @ A).tocsr()
    rho = spectral_radius(DA)
    out = (P - (4.0 / (3.0 * rho)) * (DA @ P)).tocsr()
    out.eliminate_zeros()
    return out


class VCycle:
    """A V-cycle on given prolongations with Galerkin coarse operators PᵀAP: Chebyshev–Jacobi smoothing
    (``steps`` a side on D⁻¹A over [0.05, 1.15] λ_max, the library's interval), an exact coarsest solve."""

    def __init__(self, A: sp.csr_matrix, Ps: list, *, steps: int = 4, levels: int | None = None, kcycle: int = 0,
                 coarse_steps: int | None = None) -> None:
        if levels is not None:  # a two- or three-grid method: the coarse level ``levels - 1`` solved exactly
            Ps = Ps[: levels - 1]
        self.kcycle = kcycle
        self.coarse_steps = coarse_steps or steps

        self.steps = steps
        self.A, self.P, self.Dinv, self.lam = [A], [], [], []
        for P in Ps:
            Al = self.A[-1]
            self.P.append(P.tocsr())
            Ac = (P.T @ Al @ P).tocsr()
            Ac.eliminate_zeros()
            self.A.append(Ac)
        for Al in self.A[:-1]:
            d = Al.diagonal()
            dinv = np.where(d != 0.0, 1.0 / np.where(d != 0.0, d, 1.0), 0.0)
            self.Dinv.append(dinv)
            self.lam.append(spectral_radius((sp.diags(dinv) @ Al).tocsr()))
        if self.A[-1].shape[0] <= 6000:
            self.coarsest = np.linalg.pinv(self.A[-1].toarray()).__matmul__
        else:
            Ac = self.A[-1].tocsr()
            Ac = Ac + sp.diags((Ac.diagonal() == 0.0).astype(float))
            self.coarsest = sla.splu(Ac.tocsc()).solve

    def smooth(self, l: int, x: np.ndarray, b: np.ndarray) -> np.ndarray:
        """Chebyshev iteration on D⁻¹A x = D⁻¹b (three-term recurrence)."""
        A, dinv = self.A[l], self.Dinv[l]
        hi, lo = 1.15 * self.lam[l], 0.05 * self.lam[l]
        theta, delta = 0.5 * (hi + lo), 0.5 * (hi - lo)
        sigma = theta / delta
        rho = 1.0 / sigma
        r = dinv * (b - A @ x)
        dx = r / theta
        for _ in range(self.steps if l == 0 else self.coarse_steps):
            x = x + dx
            r = r - dinv * (A @ dx)
            rho_new = 1.0 / (2.0 * sigma - rho)
            dx = rho_new * rho * dx + (2.0 * rho_new / delta) * r
            rho = rho_new
        return x

    def correct_levels(self, corrections: dict) -> None:
        """Wrap level l's cycle in corrections (``corrections[l]``: Q's, r ↦ Q r, innermost first), each in the
        library's pattern x₁ = Q b, x₂ = x₁ + cycle(b − A x₁), x = x₂ + Q(b − A x₂)."""
        self.corrections = corrections

    def __call__(self, b: np.ndarray, l: int = 0, depth: int | None = None) -> np.ndarray:
        Qs = getattr(self, "corrections", {}).get(l, [])
        depth = len(Qs) if depth is None else depth
        if depth > 0:
            Q, A = Qs[depth - 1], self.A[l]
            x = Q(b)
            x = x + self(b - A @ x, l, depth - 1)
            return x + Q(b - A @ x)
        if l == len(self.A) - 1:
            return self.coarsest(b)
        A, P = self.A[l], self.P[l]
        x = self.smooth(l, np.zeros_like(b), b)
        rc = P.T @ (b - A @ x)
        if self.kcycle and l + 1 < len(self.A) - 1:  # K-cycle: the coarse correction by FCG steps on the next cycle
            x = x + P @ pcg_solve(self.A[l + 1], rc, lambda r: self(r, l + 1), self.kcycle)
        else:
            x = x + P @ self(rc, l + 1)
        return self.smooth(l, x, b)

    @property
    def complexity(self) -> float:
        return sum(a.nnz for a in self.A) / self.A[0].nnz


class Deflated:
    """The library's deflation around a cycle M (``multigrid`` module doc): x₁ = B b, x₂ = x₁ + M(b − A x₁),
    x = x₂ + B(b − A x₂), B = Z (ZᵀAZ)⁺ Zᵀ with Z the stiff bodies' rigid motions (:func:`rigid_body_basis`)."""

    def __init__(self, A, M, system) -> None:
        from warpmic.stokes.multigrid import rigid_body_basis

        Z = LC.mode_matrix(A.shape[0], *rigid_body_basis(system, interior_only=True))
        self.A, self.M, self.Z = A, M, Z
        self.E = np.linalg.pinv((Z.T @ A @ Z).toarray())
        self.complexity = M.complexity

    def B(self, r):
        return self.Z @ (self.E @ (self.Z.T @ r))

    def __call__(self, b):
        x = self.B(b)
        x = x + self.M(b - self.A @ x)
        return x + self.B(b - self.A @ x)


class EdgeBlocks(Deflated):
    """The library's stiff-edge blocks around a solve M (:func:`stiff_edge_sets`): the same correction pattern
    with B the exact inverse of A on each set of rows."""

    def __init__(self, A, M, system) -> None:
        from warpmic.stokes.multigrid import stiff_edge_sets

        sets = stiff_edge_sets(system)
        self.A, self.M, self.complexity = A, M, M.complexity
        rows, cols, vals = [], [], []
        for s in ([] if sets is None else sets):
            s = s[s >= 0]
            inv = np.linalg.pinv(A[s][:, s].toarray())
            rows.append(np.repeat(s, s.size))
            cols.append(np.tile(s, s.size))
            vals.append(inv.ravel())
        n = A.shape[0]
        self.Binv = (sp.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(n, n))
                     if rows else sp.csr_matrix((n, n)))

    def B(self, r):
        return self.Binv @ r


class InterfaceBand(Deflated):
    """A diagnosis lever: an exact solve on the interface band (the rows whose off-diagonal entries span more
    than ``contrast``: nodes coupled to both stiff and soft coefficients, with ``grow`` layers of neighbours)
    around M, in the same correction pattern."""

    def __init__(self, A, M, system, *, contrast: float = 100.0, grow: int = 0,
                 bodies: bool = False) -> None:
        self.A, self.M, self.complexity = A, M, M.complexity
        C = A.tocoo()
        off = (C.row != C.col) & (C.data != 0.0)
        big = np.zeros(A.shape[0])
        small = np.full(A.shape[0], np.inf)
        np.maximum.at(big, C.row[off], np.abs(C.data[off]))
        np.minimum.at(small, C.row[off], np.abs(C.data[off]))
        band = big > contrast * small
        if bodies:  # every row with a stiff coefficient instead (the bodies and their surfaces)
            band = big > np.sqrt(big.max() * big[big > 0].min())
        pattern = (abs(A) > 0).astype(np.int8)
        for _ in range(grow):
            band = (pattern @ band.astype(np.int8)) > 0
        self.rows = np.flatnonzero(band)
        self.lu = sla.splu(A[self.rows][:, self.rows].tocsc())
        self.fraction = self.rows.size / A.shape[0]

    def B(self, r):
        x = np.zeros_like(r)
        x[self.rows] = self.lu.solve(r[self.rows])
        return x


def matrix_bodies(A: sp.csr_matrix, system, members: list | None = None) -> sp.csr_matrix | None:
    """A level's stiff bodies read off its matrix: the rows whose diagonal exceeds √(d_min d_max), grouped into
    clusters by the matrix graph among them; per cluster the rigid motions (3 translations, 3 rotations about its
    centroid) at its rows' node positions, each column of unit length."""
    from scipy.sparse.csgraph import connected_components

    d = A.diagonal()
    pos = d > 0
    if not pos.any():
        return None
    stiff = d > np.sqrt(d[pos].min() * d.max())
    rows = np.flatnonzero(stiff)
    if rows.size == 0:
        return None
    if members is None:
        count, label = connected_components(A[rows][:, rows], directed=False)
        members = [rows[label == b] for b in range(count)]
    else:  # bodies carried from the finer level: the stiff rows each one's support reaches
        members = [np.intersect1d(m, rows) for m in members]
        members = [m for m in members if m.size]
    count = len(members)
    grid = system.grid
    xyz = np.zeros((A.shape[0], 3))
    comp = np.zeros(A.shape[0], dtype=int)
    for c, at in enumerate(("vx", "vy", "vz")):
        o0, o1 = system.offsets[c], system.offsets[c + 1]
        xyz[o0:o1] = np.stack([m.ravel() for m in grid.mesh(at)], -1)
        comp[o0:o1] = c
    cols, vals, rr = [], [], []
    for b, rows_b in enumerate(members):
        centre = xyz[rows_b].mean(0)
        x = xyz[rows_b] - centre
        cm = comp[rows_b]
        modes = [(cm == c).astype(float) for c in range(3)]
        for a, c in ((0, 1), (0, 2), (1, 2)):
            modes.append(np.where(cm == a, -x[:, c], 0.0) + np.where(cm == c, x[:, a], 0.0))
        for k, m in enumerate(modes):
            norm = np.linalg.norm(m)
            if norm > 0.0:
                rr.append(rows_b); cols.append(np.full(rows_b.size, 6 * b + k)); vals.append(m / norm)
    return sp.csr_matrix((np.concatenate(vals), (np.concatenate(rr), np.concatenate(cols))), shape=(A.shape[0], 6 * count))


def level_corrections(cycle: VCycle, mg, *, bodies: bool = True, pairs: bool = True, strength: float = 0.7,
                      carry: bool = False) -> dict:
    """The corrections of every coarse level below the finest (and above the coarsest): its own stiff bodies' rigid
    motions (:func:`rigid_body_basis` on the level's coarsened viscosity) as a deflation, and the pairs of rows
    coupled with strength |a_ij| / √(a_ii a_jj) ≥ ``strength`` solved exactly as 2×2 blocks (the fine level's
    stiff-edge pairs, found from the matrix)."""
    out = {}
    carried = None
    if carry:  # the fine level's bodies (rigid_body_basis), each carried down as the rows its support reaches
        from warpmic.stokes.multigrid import rigid_body_basis

        index, body, _ = rigid_body_basis(mg.system, interior_only=True)
        carried = [index[body == b] for b in range(int(body.max()) + 1)]
    for l in range(1, len(cycle.A) - 1):
        A = cycle.A[l].tocsr()
        if carried is not None:
            PT = cycle.P[l - 1].T.tocsr()
            carried = [np.unique(PT[:, m].nonzero()[0]) for m in carried]
        Qs = []
        Z = None
        if bodies and carried is not None:  # the library's rule (warpmic.stokes.level_corrections): translations
            modes = LC.level_bodies(A, mg.levels[l].system, carried)
            Z = None if modes is None else LC.mode_matrix(A.shape[0], *modes)
        elif bodies:
            Z = matrix_bodies(A, mg.levels[l].system)
        if Z is not None:
            E = np.linalg.pinv((Z.T @ A @ Z).toarray())
            Qs.append(lambda r, Z=Z, E=E: Z @ (E @ (Z.T @ r)))
            print(f"level {l}: {Z.shape[1]} modes")
        found = LC.strong_pairs(A, strength=strength) if pairs else None
        if found is not None:  # the library's disjoint pairs and their 2×2 inverses
            inv = LC.pair_inverses(A, found)
            rows = np.repeat(found, 2, axis=1).ravel()
            cols = np.tile(found, (1, 2)).ravel()
            Binv = sp.csr_matrix((inv.ravel(), (rows, cols)), shape=A.shape)
            Qs.append(lambda r, Binv=Binv: Binv @ r)
            print(f"level {l}: {found.shape[0]} strong pairs")
        if Qs:
            out[l] = Qs
    return out


def pcg_solve(A, b, M, steps: int) -> np.ndarray:
    """``steps`` flexible CG steps on A x = b from 0 (Notay's K-cycle coarse solve)."""
    x = np.zeros_like(b)
    r = b.copy()
    ps, qs = [], []
    for _ in range(steps):
        z = M(r)
        for p, q in zip(ps, qs):
            z = z - (q @ z) / (q @ p) * p
        q = A @ z
        alpha = (z @ r) / (z @ q)
        x += alpha * z
        r -= alpha * q
        ps.append(z)
        qs.append(q)
    return x


def pcg(A, f, M, *, rtol: float = 1e-8, maxiter: int = 300) -> list[float]:
    """Flexible CG (Polak-Ribière β, for the nonlinear K-cycle) on A u = f from 0 preconditioned by M: the
    relative residual history."""
    u = np.zeros_like(f)
    r = f.copy()
    z = M(r)
    p = z.copy()
    rz = r @ z
    norm = np.linalg.norm(f)
    hist = [1.0]
    for _ in range(maxiter):
        q = A @ p
        alpha = rz / (p @ q)
        u += alpha * p
        r_old = r.copy()
        r -= alpha * q
        hist.append(np.linalg.norm(r) / norm)
        if hist[-1] <= rtol:
            break
        z = M(r)
        beta = (z @ (r - r_old)) / rz
        rz = r @ z
        p = z + beta * p
    return hist


def prolongations(variant: str, A, Ps, system) -> list:
    """The variant's P of each level (pyamg builds the aggregation ones; only their P is kept)."""
    if variant == "rt0":
        return Ps
    if variant == "rt0_smoothed":
        out, Al = [], A
        for P in Ps:
            out.append(smoothed(Al, P))
            Al = (out[-1].T @ Al @ out[-1]).tocsr()
        return out
    if variant.startswith("rt0_energy"):  # energy-minimised RT0: P B_c = B_f kept for the bodies' rigid motions
        from pyamg.aggregation.smooth import energy_prolongation_smoother
        from warpmic.stokes.multigrid import rigid_body_basis

        Z = LC.mode_matrix(A.shape[0], *rigid_body_basis(system, interior_only=True))
        T0 = np.zeros((A.shape[0], 3))  # translations (zero on the Dirichlet rows: P's zero rows)
        for c, (o0, o1) in enumerate(zip(system.offsets[:3], system.offsets[1:4])):
            T0[o0:o1, c] = 1.0
        Bf = np.hstack([Z.toarray(), T0]) * (np.abs(Ps[0]).sum(axis=1).A > 0)
        iters = int(variant[10:] or 4)
        out, Al = [], A
        for P in Ps:
            PtP = (P.T @ P).tocsr()
            PtP = (PtP + sp.diags((PtP.diagonal() == 0.0).astype(float))).tocsc()
            Bc = sla.splu(PtP).solve(np.asarray(P.T @ Bf))
            Pe = energy_prolongation_smoother(Al, P.tocsr(), Al, Bc, Bf, (False, {}), krylov="cg", maxiter=iters,
                                              degree=1, weighting="local")
            out.append(Pe.tocsr())
            Al = (out[-1].T @ Al @ out[-1]).tocsr()
            Bf = Bc
        return out
    if variant in ("sa", "sa_energy"):
        kw = dict(B=rigid_modes(system), max_coarse=1500, keep=False)
        if variant == "sa_energy":
            kw["smooth"] = ("energy", {"krylov": "cg", "maxiter": 4, "degree": 2, "weighting": "local"})
        import pyamg

        ml = pyamg.smoothed_aggregation_solver(A, **kw)
        return [lv.P for lv in ml.levels[:-1]]
    raise ValueError(f"unknown variant {variant!r}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--sizes", default="16,32")
    parser.add_argument("--variants", default="rt0,rt0_smoothed,sa,sa_energy")
    parser.add_argument("--steps", type=int, default=4, help="Chebyshev steps a side")
    parser.add_argument("--suffix", default="")
    args = parser.parse_args()
    wp.init()
    device = wp.get_device("cpu")
    rows = []
    for n in (int(s) for s in args.sizes.split(",")):
        A, f, Ps, mg = library_block(n, device)
        for variant in args.variants.split(","):
            t0 = time.perf_counter()
            base, *extras = variant.split("+")
            grids = next((int(x[:-4]) for x in extras if x.endswith("grid")), None)
            kcycle = next((int(x[1:]) for x in extras if x.startswith("k") and x[1:].isdigit()), 0)
            csteps = next((int(x[1:]) for x in extras if x.startswith("s") and x[1:].isdigit()), None)
            cycle = M = VCycle(A, prolongations(base, A, Ps, mg.system), steps=args.steps, levels=grids, kcycle=kcycle,
                               coarse_steps=csteps)
            if "d" in extras or "dl" in extras:
                M = Deflated(A, M, mg.system)
            if "dl" in extras or "el" in extras:  # the coarse levels' own bodies and stiff pairs (level_corrections)
                cycle.correct_levels(level_corrections(cycle, mg, bodies="dl" in extras, pairs="el" in extras,
                                                       carry="carry" in extras))
            if "e" in extras:
                M = EdgeBlocks(A, M, mg.system)
            for x in extras:
                if x.startswith("band") or x.startswith("body"):
                    M = InterfaceBand(A, M, mg.system, grow=int(x[4:] or 0), bodies=x.startswith("body"))
                    print(f"band fraction {M.fraction:.3f}")
            setup = time.perf_counter() - t0
            t0 = time.perf_counter()
            rel = np.asarray(pcg(A, f, M))
            solve = time.perf_counter() - t0
            first = lambda t: int(np.argmax(rel <= t)) if (rel <= t).any() else -1  # noqa: E731
            coarse_rows = [a.nnz / a.shape[0] for a in cycle.A[1:]]
            row = dict(n=n, variant=variant, levels=len(cycle.A), cg_1e6=first(1e-6), cg_1e8=first(1e-8),
                       complexity=round(M.complexity, 3),
                       coarse_rows="/".join(f"{c:.0f}" for c in coarse_rows), setup_s=round(setup, 2),
                       solve_s=round(solve, 2))
            rows.append(row)
            print(row, flush=True)
    meta = metadata(device)
    write_table(str(RESULTS) + f"/coarse_spaces_{device_tag(meta)}_float64_{meta['date'][:10]}{args.suffix}", rows, meta)


if __name__ == "__main__":
    main()
