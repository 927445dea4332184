"""The coarse Galerkin levels' own stiff bodies and stiff pairs (``MultigridPreconditioner(coarse_corrections=True)``;
issue 16, session 12).

On the finest level the velocity solve already wraps the V-cycle in two corrections (:mod:`.multigrid` module doc):
the deflation by the interior stiff bodies' rigid motions and the exact 2×2 blocks of the stiff-edge pairs. A
Galerkin coarse level A_l = R A_{l−1} P has the same two kinds of near-null modes of its own, which its cycle (a
smoother and the next coarser level) does not reach either. Measured on the 3D 8-sinker scene at Δη = 1e6 with the
assembled matrices (``benchmarks/coarse_spaces.py``): with an exact solve on level l + 1, level l's two-grid cycle
needs 28–31 CG iterations at 32³ (levels 1 and 2) against 7 on the finest level, and 99 % of its slow error's
energy sits on 1 % of the rows, in two patterns:

- a stiff cluster moving rigidly (equal values on rows whose diagonal is ~1e10, where the fluid's is ~1e4): a
  body as the coarse level sees it, larger than its coarsened-viscosity outline because an RT0 coarse cell that a
  stiff body only partly covers is stiff throughout;
- two rows coupled with strength |a_ij| / √(a_ii a_jj) = 0.9999: the coarse analogue of the stiff-edge pairs.

So each coarse level between the finest and the coarsest gets both corrections, in the finest level's pattern
(x₁ = Q b, x₂ = x₁ + cycle(b − A x₁), x = x₂ + Q (b − A x₂); the pairs outside, the deflation inside):

- **the bodies carried down** (:func:`carried_supports`, :func:`level_bodies`): each fine body's support
  (:func:`~warpmic.stokes.multigrid.rigid_body_basis`) is carried to the next level as the rows its support reaches
  through the pattern of Pᵀ, and on each level the body's modes are its translations (one per axis) on those of
  its rows that are stiff there (diagonal above √(d_min d_max)). Carrying keeps two bodies that touch on a coarse
  level apart; clustering the stiff rows of the matrix instead merges them (8³ level at 64³: one cluster for eight
  bodies, CG 22 against 21 carried). Rotations are left out: a coarse space that is constant across each coarse
  cell (RT0) cannot rotate a body without straining it, so their Rayleigh quotients zᵀAz / zᵀz are 0.1–0.65 of
  the stiff rows' mean diagonal, against 4e-6 for a translation away from the walls, and the counts with or
  without them are the same (16³ / 32³: 12 / 16 CG iterations to 1e-6);
- **the strong pairs** (:func:`strong_pairs`): every pair of rows with strength ≥ ``strength`` (0.7: the measured
  pairs sit at 0.9999, the next couplings below 0.37), inverted exactly as a 2×2 block.

Everything here runs on the host at a refresh, from a host copy of each level's matrix (scipy); the corrections
themselves are the device kernels of the finest level's (``mode_kernels``, ``block_kernel``), replayed in the tape /
CUDA graph of the cycle.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

__all__ = ["carried_supports", "level_bodies", "strong_pairs", "pair_inverses", "mode_matrix"]


def carried_supports(supports: list[np.ndarray], P: sp.csr_matrix) -> list[np.ndarray]:
    """Each body's rows on the coarser level: the coarse columns of P that its fine rows reach (P: fine × coarse)."""
    P = P.tocsr()
    out = []
    for rows in supports:
        sub = P[rows]
        out.append(np.unique(sub.indices[sub.data != 0.0]).astype(np.int64))
    return out


def stiff_rows(A: sp.csr_matrix) -> np.ndarray:
    """The rows whose diagonal exceeds √(d_min d_max) over the positive diagonal (a mask)."""
    d = A.diagonal()
    positive = d > 0.0
    if not positive.any():
        return np.zeros(d.shape, dtype=bool)
    return d > np.sqrt(d[positive].min() * d.max())


def level_bodies(A: sp.csr_matrix, system, supports: list[np.ndarray], *, contrast: float = 100.0):
    """The deflation modes of one level, in :func:`~warpmic.stokes.multigrid.rigid_body_basis`'s format
    ``(index, body, values)`` (None when no body keeps a stiff row, or when the level's diagonal spans less than
    ``contrast``): for body b, its translations along each axis on ``supports[b]`` ∩ the stiff rows (module doc:
    no rotations), each mode of unit length (a zero mode, a body without rows of that component, stays zero;
    E's pseudo-inverse drops it)."""
    d = A.diagonal()
    positive = d > 0.0
    if not positive.any() or d.max() < contrast * d[positive].min():
        return None
    stiff = stiff_rows(A)
    dim = system.dim
    component = np.searchsorted(np.asarray(system.offsets[: dim + 1]), np.arange(A.shape[0]), side="right") - 1
    index, body, values = [], [], []
    for rows in supports:
        rows = rows[stiff[rows]]
        if rows.size == 0:
            continue
        modes = np.stack([(component[rows] == c).astype(np.float64) for c in range(dim)], -1)
        norms = np.linalg.norm(modes, axis=0)
        index.append(rows)
        body.append(np.full(rows.size, len(body)))
        values.append(modes / np.where(norms > 0.0, norms, 1.0))
    if not index:
        return None
    return (np.concatenate(index).astype(np.int32), np.concatenate(body).astype(np.int32), np.concatenate(values))


def mode_matrix(n: int, index: np.ndarray, body: np.ndarray, values: np.ndarray) -> sp.csr_matrix:
    """Z (n × bodies·k) from the ``(index, body, values)`` format."""
    k = values.shape[1]
    columns = body[:, None].astype(np.int64) * k + np.arange(k)[None, :]
    return sp.csr_matrix((values.ravel(), (np.repeat(index.astype(np.int64), k), columns.ravel())),
                         shape=(n, (int(body.max()) + 1) * k))


def strong_pairs(A: sp.csr_matrix, *, strength: float = 0.7) -> np.ndarray | None:
    """The pairs of rows i < j with |a_ij| ≥ ``strength`` · √(a_ii a_jj) (an int32 array, pairs × 2), or None."""
    C = sp.triu(A, k=1).tocoo()
    d = A.diagonal()
    live = (d[C.row] > 0.0) & (d[C.col] > 0.0)
    ratio = np.zeros(C.data.shape)
    ratio[live] = np.abs(C.data[live]) / np.sqrt(d[C.row[live]] * d[C.col[live]])
    chosen = ratio >= strength
    if not chosen.any():
        return None
    pairs = np.stack([C.row[chosen], C.col[chosen]], -1).astype(np.int32)
    # a row in two pairs would be corrected twice by one block sweep: keep the stronger pair
    order = np.argsort(-ratio[chosen], kind="stable")
    seen, keep = set(), []
    for p in order:
        i, j = int(pairs[p, 0]), int(pairs[p, 1])
        if i not in seen and j not in seen:
            seen.update((i, j))
            keep.append(p)
    return pairs[np.sort(np.asarray(keep))]


def pair_inverses(A: sp.csr_matrix, pairs: np.ndarray) -> np.ndarray:
    """The inverses of A's 2×2 blocks on ``pairs`` (pairs × 2 × 2; the symmetric part, as the fine level's)."""
    A = A.tocsr()
    i, j = pairs[:, 0], pairs[:, 1]
    a = np.asarray(A[i, i]).ravel()
    b = 0.5 * (np.asarray(A[i, j]).ravel() + np.asarray(A[j, i]).ravel())
    c = np.asarray(A[j, j]).ravel()
    blocks = np.stack([np.stack([a, b], -1), np.stack([b, c], -1)], -2)
    return np.linalg.inv(blocks)
