"""The discrete Stokes operator K of :class:`~warpmic.stokes.system.StokesSystem` as a scipy.sparse matrix.

Written independently of the kernels, from the same stencils (:mod:`warpmic._kernels.stokes_kernels`):
each term of F(x) contributes coefficients to its row, Dirichlet wall values drop out (they are part
of b), ghost nodes fold into the inside node with their sign; then K = −∂F/∂x. Used by the direct
solver and to test the matrix-free operator.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from .._kernels.stokes_kernels import tangential_axes
from .system import StokesSystem, shear_location

__all__ = ["assemble", "velocity_block"]


def assemble(system: StokesSystem) -> sp.csr_matrix:
    """K (size × size, float64) such that F(x) = b − K x; rows and columns in the flat layout."""
    dim, grid = system.dim, system.grid
    cells = np.array(grid.cells)
    inv_h = 1.0 / np.array(grid.spacing)
    eta_c = system.eta_np["centers"]
    fssa = system.fssa_host()
    rows, cols, vals = [], [], []

    def unit(axis: int) -> np.ndarray:
        e = np.zeros(dim, dtype=int)
        e[axis] = 1
        return e

    def index(block: int, m: np.ndarray) -> np.ndarray:
        return system.offsets[block] + np.ravel_multi_index(tuple(m.T), system.shapes[block])

    def add(row, col, coef):
        coef = np.broadcast_to(coef, row.shape)
        keep = coef != 0.0
        rows.append(row[keep])
        cols.append(col[keep])
        vals.append(coef[keep])

    open_axis = system.open_axis

    def add_own(row, d: int, m: np.ndarray, coef):
        """F += coef * v_d(m): Dirichlet along d drops out (not a free surface's unknowns), ghosts fold
        onto the inside node."""
        m = m.copy()
        coef = np.broadcast_to(np.asarray(coef, dtype=np.float64), row.shape).copy()
        coef[(m[:, d] == 0) | ((m[:, d] == cells[d]) & (d != open_axis))] = 0.0
        for t, axis in enumerate(tangential_axes(dim, d)):
            if axis < 0:
                continue
            lo, hi = m[:, axis] < 0, m[:, axis] == cells[axis]
            coef[lo] *= system.sign_np[d][2 * t]
            coef[hi] *= system.sign_np[d][2 * t + 1]
            m[lo, axis] = 0
            m[hi, axis] = cells[axis] - 1
        add(row, index(d, m), coef)

    def add_other(row, j: int, m: np.ndarray, coef, *, open_wall: bool = False):
        """F += coef * v_j(m); wall nodes drop out, but a free surface's with ``open_wall`` (continuity;
        the shear stencils read them as 0: no shear stress on the surface)."""
        coef = np.broadcast_to(np.asarray(coef, dtype=np.float64), row.shape).copy()
        keep_top = open_wall and j == open_axis
        coef[(m[:, j] == 0) | ((m[:, j] == cells[j]) & (not keep_top))] = 0.0
        add(row, index(j, m), coef)

    def at(values: np.ndarray, m: np.ndarray) -> np.ndarray:
        return values[tuple(m.T)]

    for d in range(dim):
        n = np.stack(np.meshgrid(*[np.arange(s) for s in system.shapes[d]], indexing="ij"), -1).reshape(-1, dim)
        row = index(d, n)
        if d == open_axis:  # free surface: F = −[σ'_dd(c) − P(c)] / h_d + f, c the top cell
            top = n[:, d] == cells[d]
            c = n[top] - unit(d)
            k = 2.0 * at(eta_c, c) * inv_h[d] ** 2
            add(row[top], row[top], -k)
            add(row[top], index(d, c), k)
            add(row[top], index(dim, c), np.full(c.shape[0], inv_h[d]))
            if fssa is not None and fssa[1][d] is not None:  # the traction of the surface moved by θΔt v
                add(row[top], row[top], fssa[0] * fssa[2][d] * at(fssa[1][d], n[top]) * inv_h[d])
            n, row = n[~top], row[~top]
        wall = (n[:, d] == 0) | (n[:, d] == cells[d])
        # Dirichlet rows: F = s (w g − v), so K = s on the diagonal (entered as −s, negated below)
        c = n[wall].copy()
        c[c[:, d] == cells[d], d] = cells[d] - 1
        add(row[wall], row[wall], -2.0 * at(eta_c, c) * np.sum(inv_h**2))
        n, row = n[~wall], row[~wall]
        ed = unit(d)
        # normal stress: [σ'_dd(n) − σ'_dd(n − e_d)] / h_d
        for cc, sgn in ((n, 1.0), (n - ed, -1.0)):
            k = sgn * inv_h[d] * 2.0 * at(eta_c, cc) * inv_h[d]
            add_own(row, d, cc + ed, k)
            add_own(row, d, cc, -k)
        # shear stresses: [σ'_dj(n + e_j) − σ'_dj(n)] / h_j
        for j in tangential_axes(dim, d):
            if j < 0:
                continue
            ej = unit(j)
            eta_s = system.eta_np[shear_location(dim, d, j)]
            for e, sgn in ((n + ej, 1.0), (n, -1.0)):
                k = sgn * inv_h[j] * at(eta_s, e)
                add_own(row, d, e, k * inv_h[j])
                add_own(row, d, e - ej, -k * inv_h[j])
                add_other(row, j, e, k * inv_h[d])
                add_other(row, j, e - ed, -k * inv_h[d])
        # pressure gradient: −[P(n) − P(n − e_d)] / h_d
        add(row, index(dim, n), -inv_h[d])
        add(row, index(dim, n - ed), inv_h[d])
        # FSSA: −θΔt g_d (v_d ∂ρ_d/∂x_d + Σ_k v̄_k ∂ρ_d/∂x_k), v̄_k the mean of the 4 v_k around n
        if fssa is not None and fssa[1][d] is not None:
            theta_dt, rho, g = fssa
            c = theta_dt * g[d]
            rho = rho[d]
            add(row, row, -c * (at(rho, n + ed) - at(rho, n - ed)) * 0.5 * inv_h[d])
            for k in tangential_axes(dim, d):
                if k < 0:
                    continue
                ek = unit(k)
                lo = n.copy()
                lo[:, k] = np.maximum(n[:, k] - 1, 0)
                hi = n.copy()
                hi[:, k] = np.minimum(n[:, k] + 1, cells[k] - 1)
                span = hi[:, k] - lo[:, k]
                grad = np.where(span > 0, (at(rho, hi) - at(rho, lo)) * inv_h[k] / np.maximum(span, 1), 0.0)
                for m in (n, n - ed, n + ek, n + ek - ed):
                    add_other(row, k, m, -0.25 * c * grad)

    # continuity: (η_n / h_min) Σ_d [v_d(c + e_d) − v_d(c)] / h_d
    c = np.stack(np.meshgrid(*[np.arange(s) for s in system.shapes[dim]], indexing="ij"), -1).reshape(-1, dim)
    row = index(dim, c)
    scale = at(eta_c, c) / min(grid.spacing)
    for d in range(dim):
        add_other(row, d, c + unit(d), scale * inv_h[d], open_wall=True)
        add_other(row, d, c, -scale * inv_h[d])
    beta = system.compressibility_host()
    if beta is not None:  # compressibility: (η_n / h_min) β P (the β P_old forcing is part of b)
        add(row, row, scale * at(beta, c))

    F = sp.coo_matrix(
        (np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(system.size, system.size)
    ).tocsr()
    F.sum_duplicates()
    return (-F).tocsr()


def velocity_block(system: StokesSystem, K: sp.csr_matrix | None = None, *, augmentation: float = 0.0) -> sp.csr_matrix:
    """The velocity-velocity block A of K (symmetric positive definite); with ``augmentation`` γ the augmented
    Lagrangian's A_γ = A + γ h_min G D = A + γ G diag(η_n) Gᵀ (K = [[A, G], [D, 0]], D = diag(η_n / h_min) Gᵀ
    the scaled continuity rows): the velocity block of L K, L = [[I, γ h_min G], [0, I]]
    (:mod:`warpmic._kernels.stokes_kernels`, "Augmented Lagrangian")."""
    K = (assemble(system) if K is None else K).tocsr()
    nv = system.velocity_size
    A = K[:nv, :nv].tocsr()
    if augmentation == 0.0:
        return A
    return (A + (float(augmentation) / float(system.inv_hmin)) * (K[:nv, nv:] @ K[nv:, :nv])).tocsr()
