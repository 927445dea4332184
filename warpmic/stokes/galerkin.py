"""Galerkin coarse levels for the velocity V-cycle (``MultigridPreconditioner(coarse="galerkin")``; issue 16).

Instead of rediscretising the velocity block on each coarse grid with averaged viscosities
(:func:`~warpmic.stokes.multigrid.coarsen_viscosity`), each coarse operator is the Galerkin product

    A_{l+1} = R_l A_l P_l,   R_l = (Π_k h_l,k / h_{l+1},k) P_lᵀ,

P_l the V-cycle's own prolongation (:func:`~warpmic._kernels.multigrid_kernels.transfer_kernels`), so
the coarse-grid correction P A_c⁻¹ R is the A-orthogonal projection onto the coarse space whatever
the viscosity field: the interface operator of a stiff body is what the coarse levels see (the
pTatin3D / LaMEM choice for large viscosity jumps). The finest level stays matrix-free for the
smoother and the residuals; its matrix (for the first product only) is read off the matrix-free
operator by probing with 3^dim colours per component (:func:`~warpmic._kernels.galerkin_kernels.fine_kernels`:
81 operator applications in 3D, FSSA and free-surface rows included as they are). Every product,
pattern and matrix lives on the device (:mod:`warpmic._kernels.galerkin_kernels`); the patterns are
built once per hierarchy, the values at each refresh. Coarse matrices hold ~130-170 entries a row
in 3D (against 13-15 for the stencil), so a coarse sweep costs several times a rediscretised one.

``prolongation="rt0"`` (``MultigridPreconditioner(coarse="galerkin_rt0")``, session 10) builds the products, and
the V-cycle transfers, with the lowest-order Raviart-Thomas prolongation instead (:func:`rt0_transfer_matrix`;
:func:`~warpmic._kernels.multigrid_kernels.rt0_weights`): v_d linear along d between the coarse faces, constant
across d over each coarse cell, so the fine divergence of a prolonged field is its coarse divergence on every
fine cell (divergence-free coarse fields stay divergence-free) and its zero weights drop out of the pattern:
~10-20 entries a coarse row in 3D. Nested levels only (even cell counts down to the coarsest level; refused by
name otherwise, :func:`check_nested`).
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
import warp as wp

from .._kernels import galerkin_kernels as GK
from .._kernels.lattice import types
from . import _tape as tape

__all__ = ["SparseMatrix", "GalerkinHierarchy", "transfer_matrix", "rt0_transfer_matrix", "kronecker_transfer",
           "check_nested"]

_COMPONENTS = ("vx", "vy", "vz")
PROLONGATIONS = ("multilinear", "rt0")  # P of the Galerkin products (GalerkinHierarchy)
_INDEX_LIMIT = 2**31 - 1  # entries of one array the int32 kernel indices reach
_TABLE_ENTRIES = 2**26  # flags of one chunk of rows in the symbolic pass (256 MB)


def _check_index(entries: int, level) -> None:
    """Refuse, by name, an array the kernels' int32 indices would not reach."""
    if entries >= _INDEX_LIMIT:
        raise ValueError(f"coarse='galerkin': an array of the {level.system.grid.cells} level would have {entries:.3g} "
                         "entries, beyond int32 indexing (2^31); use coarse='rediscretised' on grids this large")


class SparseMatrix:
    """A sparse matrix on the device over the flat velocity rows, ELL layout: ``width`` slots a row,
    slot k of row i at k · rows + i of ``columns`` (int32, −1 an empty slot) and ``values`` (the
    grid's scalar)."""

    def __init__(self, rows: int, width: int, columns: wp.array, values: wp.array) -> None:
        self.rows, self.width, self.columns, self.values = int(rows), int(width), columns, values

    def apply(self, x: wp.array, out: wp.array, *, alpha: float = 1.0, y: wp.array | None = None, beta: float = 0.0) -> None:
        """out = α A x + β y (device only: capturable)."""
        sc = self.values.dtype
        tape.launch(GK.sparse_kernels(sc).apply, dim=self.rows, device=self.values.device,
                    inputs=[self.width, self.columns, self.values, x, sc(alpha), out if y is None else y,
                            sc(beta if y is not None else 0.0), out])

    def diagonal_inverse(self, out: wp.array) -> None:
        """out = 1 / diag(A)."""
        wp.launch(GK.sparse_kernels(self.values.dtype).diagonal_inverse, dim=self.rows, device=self.values.device,
                  inputs=[self.width, self.columns, self.values, out])

    def scipy(self) -> sp.csr_matrix:
        """A host copy (float64; empty slots dropped)."""
        cols = self.columns.numpy().astype(np.int64)
        vals = self.values.numpy().astype(np.float64)
        rows = np.tile(np.arange(self.rows), self.width)
        keep = cols >= 0
        return sp.csr_matrix((vals[keep], (rows[keep], cols[keep])), shape=(self.rows, self.rows))


def _layout(system):
    """The kernels' :class:`Layout` of a level's velocity rows."""
    dim, grid = system.dim, system.grid
    L = GK.layout_type(dim, grid.scalar)()
    veci = types(dim, grid.scalar)[1]
    start = [int(v) for v in system.offsets[: dim + 1]]
    start += [start[-1]] * (4 - len(start))
    L.start = wp.vec4i(*start)
    shapes = [veci(*system.shapes[d]) for d in range(dim)]
    L.shape0, L.shape1 = shapes[0], shapes[1]
    L.shape2 = shapes[2] if dim == 3 else shapes[1]
    L.cells = veci(*grid.cells)
    L.open_axis = int(system.open_axis)
    return L


def _transfer(fine, coarse):
    """The kernels' :class:`Transfer` from the fine level to the coarse one (the V-cycle's lattices)."""
    fg, cg = fine.system.grid, coarse.system.grid
    dim = fg.dim
    T = GK.transfer_type(dim, fg.scalar)()
    lats = [coarse.lattices[d] for d in range(dim)]
    origins = [fg.vec(*(o + f * h for o, f, h in zip(fg.origin, fg.offset(at), fg.spacing))) for at in _COMPONENTS[:dim]]
    T.lat0, T.lat1 = lats[0], lats[1]
    T.lat2 = lats[2] if dim == 3 else lats[1]
    T.origin0, T.origin1 = origins[0], origins[1]
    T.origin2 = origins[2] if dim == 3 else origins[1]
    T.h = fg.vec(*fg.spacing)
    T.scale = fg.scalar(float(np.prod([a / b for a, b in zip(fg.spacing, cg.spacing)])))
    return T


def fine_matrix(level) -> SparseMatrix:
    """The fine level's velocity block with its stencil pattern (values zero until :func:`probe`)."""
    system = level.system
    dim, dev, sc = system.dim, system.grid.device, system.grid.scalar
    n = system.velocity_size
    width = GK.stencil_width(dim)
    cols = wp.empty(n * width, dtype=wp.int32, device=dev)
    wp.launch(GK.fine_kernels(dim, sc).pattern, dim=n, inputs=[_layout(system), cols], device=dev)
    return SparseMatrix(n, width, cols, wp.zeros(n * width, dtype=sc, device=dev))


def probe(level, matrix: SparseMatrix, colours: wp.array, e: wp.array, y: wp.array) -> None:
    """matrix.values = the entries of the level's matrix-free velocity block at its pattern: one
    application per colour (3^dim per component; ``colours``: each row's), each entry read where its
    column has the colour; ``e``, ``y``: work vectors of the velocity size (y finite: β = 0 still reads it)."""
    system = level.system
    dim, dev, sc = system.dim, system.grid.device, system.grid.scalar
    kernels = GK.fine_kernels(dim, sc)
    n = system.velocity_size
    for c in range(dim * 3**dim):
        wp.launch(kernels.probe_vector, dim=n, inputs=[colours, c, e], device=dev)
        level.apply_A(e, y)  # y = A e (augmented where the level is: ``augmentation``)
        wp.launch(kernels.probe_scatter, dim=(matrix.width, n), inputs=[colours, matrix.columns, y, c, matrix.values],
                  device=dev)


class GalerkinHierarchy:
    """The coarse matrices of a list of :class:`~warpmic.stokes.multigrid._Level`: patterns at
    construction, values by :meth:`update` (after the fine viscosity changed). ``prolongation``: P of the
    products, ``"multilinear"`` (the V-cycle's default transfer) or ``"rt0"`` (the Raviart-Thomas one,
    :func:`rt0_transfer_matrix`; nested levels only, :func:`check_nested`) — the V-cycle must use the same."""

    def __init__(self, levels: list, *, prolongation: str = "multilinear") -> None:
        if prolongation not in PROLONGATIONS:
            raise ValueError(f"prolongation must be one of {PROLONGATIONS}, got {prolongation!r}")
        self.rt0 = prolongation == "rt0"
        if self.rt0:
            check_nested(levels)
        self.levels = levels
        top = levels[0]
        dim, sc, dev = top.system.dim, top.system.grid.scalar, top.system.grid.device
        self.fine = fine_matrix(top)
        self.colours = wp.empty(top.system.velocity_size, dtype=wp.int32, device=dev)
        self._work = (wp.zeros_like(top.x), wp.zeros_like(top.x))  # the probe's e and A e
        wp.launch(GK.fine_kernels(dim, sc).colours, dim=self.colours.shape[0], inputs=[_layout(top.system), self.colours],
                  device=dev)
        self.matrices = [self.fine]
        self.products = []
        kernels = GK.galerkin_kernels(dim, sc, self.rt0)
        for fine, coarse in zip(levels[:-1], levels[1:]):
            A = self.matrices[-1]
            T, Lf, Lc = _transfer(fine, coarse), _layout(fine.system), _layout(coarse.system)
            n, n_f = coarse.system.velocity_size, fine.system.velocity_size
            # R (P's columns as ELL rows) and P (its rows with their coarse columns, below): fixed maps
            counts = wp.empty(n, dtype=wp.int32, device=dev)
            empty_i, empty_s = wp.zeros(1, dtype=wp.int32, device=dev), wp.zeros(1, dtype=sc, device=dev)
            wp.launch(kernels.restriction_rows, dim=n, inputs=[T, Lf, Lc, 0, empty_i, empty_s, counts], device=dev)
            r_width = int(counts.numpy().max())
            _check_index(n * r_width, coarse)
            r_rows = wp.empty(n * r_width, dtype=wp.int32, device=dev)
            r_vals = wp.empty(n * r_width, dtype=sc, device=dev)
            wp.launch(kernels.restriction_rows, dim=n, inputs=[T, Lf, Lc, r_width, r_rows, r_vals, counts], device=dev)
            radius = 2 if A is self.fine else 3  # the reach of R A P (module doc of galerkin_kernels), grown on overflow
            overflow = wp.zeros(1, dtype=wp.int32, device=dev)
            while True:  # the row lengths, chunk by chunk (a table of chunk × slots flags)
                slots = dim * (2 * radius + 1) ** dim
                chunk = max(1, min(n, _TABLE_ENTRIES // slots))
                table = wp.empty(chunk * slots, dtype=wp.int32, device=dev)
                overflow.zero_()
                for row0 in range(0, n, chunk):
                    rows = min(chunk, n - row0)
                    table.zero_()
                    wp.launch(kernels.product, dim=rows, device=dev, inputs=[T, Lf, Lc, r_width, r_rows, A.width,
                                                                             A.columns, radius, slots, row0, table, overflow])
                    wp.launch(kernels.count, dim=rows, inputs=[table, slots, row0, counts], device=dev)
                if int(overflow.numpy()[0]) == 0:
                    break
                radius += 1
            width = int(counts.numpy().max())  # once per hierarchy
            _check_index(n * width, coarse)
            cols = wp.empty(n * width, dtype=wp.int32, device=dev)
            for row0 in range(0, n, chunk):  # the columns, in ascending order, from the flags again
                rows = min(chunk, n - row0)
                table.zero_()
                wp.launch(kernels.product, dim=rows, device=dev,
                          inputs=[T, Lf, Lc, r_width, r_rows, A.width, A.columns, radius, slots, row0, table, overflow])
                wp.launch(kernels.fill, dim=rows, inputs=[Lc, radius, slots, table, row0, width, cols], device=dev)
            del table
            self.matrices.append(SparseMatrix(n, width, cols, wp.zeros(n * width, dtype=sc, device=dev)))
            _check_index(n_f * 2**dim, fine)
            keys = wp.empty(n_f * 2**dim, dtype=wp.int32, device=dev)
            p_vals = wp.empty(n_f * 2**dim, dtype=sc, device=dev)
            wp.launch(kernels.prolongation_keys, dim=n_f, inputs=[T, Lf, Lc, keys, p_vals], device=dev)
            self.products.append(dict(Lf=Lf, Lc=Lc, r_width=r_width, r_rows=r_rows, r_vals=r_vals, keys=keys,
                                      p_vals=p_vals, scale=T.scale))

    def update(self) -> None:
        """Every matrix from the fine level's current operator: probe it, then R A P level by level."""
        top = self.levels[0]
        dim, sc, dev = top.system.dim, top.system.grid.scalar, top.system.grid.device
        probe(top, self.fine, self.colours, *self._work)
        kernels = GK.galerkin_kernels(dim, sc, self.rt0)
        for A, C, pr, coarse in zip(self.matrices[:-1], self.matrices[1:], self.products, self.levels[1:]):
            wp.launch(kernels.numeric, dim=C.rows, device=dev,
                      inputs=[pr["Lf"], pr["Lc"], A.width, A.columns, A.values, pr["r_width"], pr["r_rows"], pr["r_vals"],
                              pr["keys"], pr["p_vals"], C.width, C.columns, C.values, pr["scale"]])

    @property
    def entries_per_row(self) -> list[float]:
        """Entries per row of each level's matrix (the finest: its stencil slots), without the ELL pads."""
        return [float((m.columns.numpy() >= 0).sum()) / m.rows for m in self.matrices]


def transfer_matrix(fine, coarse) -> sp.csr_matrix:
    """P of the V-cycle between two levels as a scipy matrix, written independently of the kernels
    from the lattice weights (:mod:`warpmic._kernels.lattice`): per component the Kronecker product
    of the 1D weights along each axis (the coarse lattice's ghost rules in the wall strips), the
    Dirichlet rows and columns along the component's own axis dropped. The reference of the tests."""
    fs, cs = fine.system, coarse.system
    fg, cg = fs.grid, cs.grid
    blocks = []
    for d in range(fg.dim):
        at = _COMPONENTS[d]
        ghost = np.array(coarse.lattices[d].ghost, dtype=np.float64).reshape(fg.dim, 4)
        factors = []
        for k in range(fg.dim):
            nf, nc = fg.shape(at)[k], cg.shape(at)[k]
            x = fg.origin[k] + (np.arange(nf) + fg.offset(at)[k]) * fg.spacing[k]
            s = (x - (cg.origin[k] + cg.offset(at)[k] * cg.spacing[k])) / cg.spacing[k]
            a_lo, b_lo, a_hi, b_hi = ghost[k]
            i0 = np.clip(np.floor(s).astype(int), 0, nc - 2)
            f = s - i0
            w0, w1 = 1.0 - f, f.copy()
            lo, hi = s < 0.0, s > nc - 1
            w0[lo], w1[lo] = 1.0 + s[lo] - s[lo] * a_lo, -s[lo] * b_lo
            t = s[hi] - (nc - 1)
            w0[hi], w1[hi] = t * b_hi, 1.0 - t + t * a_hi
            M = sp.coo_matrix((np.concatenate([w0, w1]), (np.tile(np.arange(nf), 2), np.concatenate([i0, i0 + 1]))),
                              shape=(nf, nc)).tocsr()
            if k == d:  # the wall nodes of the own axis are Dirichlet (a free surface's upper ones are unknowns)
                keep_f, keep_c = np.ones(nf), np.ones(nc)
                keep_f[0] = keep_c[0] = 0.0
                if d != fs.open_axis:
                    keep_f[-1] = keep_c[-1] = 0.0
                M = sp.diags(keep_f) @ M @ sp.diags(keep_c)
            factors.append(M)
        blocks.append(factors)
    return kronecker_transfer(blocks)


def check_nested(levels: list) -> None:
    """Refuse, by name, a hierarchy with a non-nested step (the RT0 prolongation needs each coarse cell to be
    two fine cells, or one, along every axis: even cell counts down to the coarsest level)."""
    for fine, coarse in zip(levels[:-1], levels[1:]):
        nf, nc = fine.system.grid.cells, coarse.system.grid.cells
        if any(f not in (c, 2 * c) for f, c in zip(nf, nc)):
            raise ValueError(f"coarse='galerkin_rt0' needs nested levels (each cell count even down to the coarsest "
                             f"level), got {nf} → {nc}; pick cell counts with more factors of 2, a larger "
                             "coarsest_size, or coarse='galerkin'")


def rt0_transfer_matrix(fine, coarse) -> sp.csr_matrix:
    """The lowest-order Raviart-Thomas prolongation between two nested levels as a scipy matrix, written apart
    from the kernels (the tests' reference): per component d the Kronecker product of, along d, the linear
    interpolation between coarse faces (fine face 2I on coarse face I: weight 1; fine face 2I + 1: 1/2 from faces
    I and I + 1; an axis not coarsened: the identity) and, across d, the piecewise-constant injection (fine cell
    i takes coarse cell i // 2), the Dirichlet rows and columns along d dropped as :func:`transfer_matrix` does."""
    fs, cs = fine.system, coarse.system
    check_nested([fine, coarse])
    blocks = []
    for d in range(fs.dim):
        factors = []
        for k in range(fs.dim):
            nf, nc = fs.grid.cells[k], cs.grid.cells[k]
            ratio = nf // nc
            if k == d:  # faces 0..nf
                i = np.arange(nf + 1)
                lo = i // ratio
                frac = (i % ratio) / ratio
                hi = np.minimum(lo + 1, nc)
                M = sp.coo_matrix((np.concatenate([1.0 - frac, frac]), (np.tile(i, 2), np.concatenate([lo, hi]))),
                                  shape=(nf + 1, nc + 1)).tocsr()
                keep_f, keep_c = np.ones(nf + 1), np.ones(nc + 1)
                keep_f[0] = keep_c[0] = 0.0
                if d != fs.open_axis:
                    keep_f[-1] = keep_c[-1] = 0.0
                M = sp.diags(keep_f) @ M @ sp.diags(keep_c)
            else:  # cell centres: the coarse cell holding the fine one
                M = sp.coo_matrix((np.ones(nf), (np.arange(nf), np.arange(nf) // ratio)), shape=(nf, nc)).tocsr()
            factors.append(M)
        blocks.append(factors)
    return kronecker_transfer(blocks)


def kronecker_transfer(factors: list[list[sp.csr_matrix]]) -> sp.csr_matrix:
    """The block-diagonal transfer over the velocity components whose component d is the Kronecker product of its
    1D factors along each axis (``factors[d][k]``: fine × coarse along axis k)."""
    blocks = []
    for per_axis in factors:
        block = per_axis[0]
        for M in per_axis[1:]:
            block = sp.kron(block, M)
        blocks.append(block)
    P = sp.block_diag(blocks).tocsr()
    P.eliminate_zeros()
    return P
