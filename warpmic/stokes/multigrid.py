"""Geometric multigrid for the staggered Stokes system, as the preconditioner of FGMRES.

Outer iteration: right-preconditioned GMRES (flexible when the preconditioner is not a fixed
linear map) on the whole system K x = F(x₀), written here because Warp's ``gmres`` always runs
full restart cycles, each costing a V-cycle per iteration. The restart length is what the memory
allows (:func:`default_restart`): stiff inclusions need long Krylov memory (16³, 1e6 block: 91
iterations with restart 100; GMRES(30) stagnates). Preconditioner: the block upper-triangular approximation of K

    P = [[Â, G], [0, Ŝ]],   Â⁻¹ = one V-cycle on the velocity block A,   Ŝ = lumped SIMPLE,

Ŝ the diagonal of D diag(A)⁻¹ G (:func:`~warpmic._kernels.multigrid_kernels.schur_kernel`), in the
continuity scaling η_n/h_min of :mod:`.system`. For constant η it is the viscosity-weighted
pressure mass matrix −diag(1/η) of May & Moresi (2008) up to a constant; next to a jump it
weights each cell by the velocity rows on its faces (SolCx 64²: 35 → 29 outer iterations, the
1e6 blocks unchanged).

V-cycle: levels from halving the cells along every axis that still has more than two (ceil(n/2):
any counts, 151 → 76 → 38 …), down to a coarsest velocity block of at most ``coarsest_size``
unknowns, solved by its dense inverse on the device. Each level rediscretises A with viscosities
averaged from the level above (arithmetic mean over the coarse node's tent, see
:func:`coarsen_viscosity`),
and smooths with ``smoothing_steps`` Chebyshev iterations of D⁻¹A (D = diagonal) on
[0.05, 1.15] λ_max, λ_max estimated by 20 power iterations (which underestimate it by 5-10 %).
The wide interval damps more of the smooth error each step: against [0.2, 1.15] it takes 13-25 %
fewer outer iterations at 1e3-1e6 contrasts at the same cost per cycle (2D block 128²: 38 → 29;
SolCx 128²: 33 → 29; 3D block 32³: 36 → 30; 3D sphere 48³: 32 → 24), one more (13 → 14) when the
viscosity is uniform; [0.03, 1.15] is no better.
Stiff inclusions (default ``deflate="auto"``): the rigid-body motions of every stiff body that
touches no wall (:func:`rigid_body_modes`) deflate the V-cycle, and the velocity block is solved
by ``inner_iterations`` = 4 steps of CG preconditioned by that deflated cycle (flexible outer
GMRES) when there are two bodies or more (one body: the deflated cycle alone, which costs
about the plain one: 3D sphere at 1e6, 32³, 23 iterations against 24 plain; 2D one sinker 26
against 29). The plain V-cycle resolves those near-null modes worst, and with several bodies it
stalls: the multi-sinker family (issue 16, ``benchmarks/multisinker.py``), 2D 128² with 8
sinkers at Δη = 1e4 took 489 FGMRES iterations, failed after 500 at 1e6 and in 3D at 32³;
deflation alone gives 123, the inner CG alone 92, both 36 (1e6: 50, 1e8: 95 stopping at the
rounding floor; 32 sinkers at 1e6: 94; 3D 32³, 8 sinkers 1e6: 89). With an exact velocity solve
the lumped Schur approximation needs 25-43 iterations on these cases (scipy, 16 sinkers up to
1e8), so the remaining growth is the velocity block's; Galerkin coarse operators R A P with the
same linear interpolation (a scipy prototype, not kept) gave only 175 at 1e4, w-BFBT with
an exact velocity solve 44-91 (worse than the lumped Schur), W-cycles 211, 8 smoothing steps 350,
geometric viscosity means 255. Bodies along a wall (SolCx's half-space, SolKz's layers) are not
deflated by "auto" and keep the plain single cycle, which is best there; ``deflate=True`` deflates
them too, ``deflate=False`` and ``inner_iterations=1`` give the plain cycle everywhere. All of it is Warp kernels, captured in one
CUDA graph on GPU.

Growth with the grid at Δη = 1e6 (issue 16 asks ≤ 2 iterations more per doubling in 3D): not
met. The sinking sphere takes 18 / 23 / 24 / 43 iterations at 16³ / 32³ / 48³ / 64³ as a staircase
and 16 / 24 / 24 / 29 smoothed by volume fractions. A nearly exact velocity solve (8 inner CG
steps) still doubles the staircase count from 32³ to 40³ (15 → 30), so the growth is the Schur
approximation's; the diagonal alternatives tried (inverse-viscosity mass, neighbourhood maxima,
centre-only face weights) and the geometric / harmonic / maximum coarse viscosities were all worse
(benchmarks/results/README.md, session 6). The non-diagonal BFBT approximations (option
``schur``, below) do not change that either.

Session 8 separated the two levers (``benchmarks/stokes_levers.py``: the assembled K, scipy, the
staircase / smoothed sphere at 1e6): with the velocity block solved exactly (sparse LU, or CG with
this cycle to 1e-10) and the lumped Schur diagonal the outer counts are 11 / 12 / 14 / 16 at 16³ /
24³ / 32³ / 40³ (staircase; smoothed 10 / 13 / 14 / 16) against the default's 18 / 18 / 23 / 34 (16 /
19 / 24 / 22), and the lumped-preconditioned Schur complement has condition number 2.6 / 3.2 at
16³ / 24³ with no isolated outliers, so the excess and the spikes are the velocity solve's. The
40³ spike is five error modes that the cycle contracts by 0.9999 only: pairs of velocity nodes on
no stiff cell's face that one convex-corner stiff edge couples (:func:`stiff_edge_sets`; the
staircase sphere has them at 40³, 64³ and 96³ only). ``edge_blocks=True`` solves those 2 × 2 blocks
exactly before and after the deflated cycle (x₁ = B b, x₂ = x₁ + M(b − A x₁), x = x₂ + B(b − A x₂);
:meth:`MultigridPreconditioner._setup_edge_blocks`): staircase sphere 40³ 34 → 23, 64³ 43 → 30;
multi-sinkers (8, Δη = 1e6) 2D 64² 46 → 27, 128² 50 → 32, 3D 16³ 105 → 30, 32³ 89 → 24; identical
iterates where there are no such pairs. On by default since session 8 (``edge_blocks=False``: the previous velocity solve).
The growth without the pairs (23 at 32³ against 36 at 128³ on the GPU, where the staircase has
none) is not theirs, so the bound is still not met.

Galerkin coarse levels (option ``coarse="galerkin"``, session 9; :mod:`.galerkin`): every coarse
velocity operator is A_{l+1} = R A_l P with this cycle's own transfers (R = (Π h_f/h_c) Pᵀ) instead
of the rediscretisation with tent-averaged viscosities, the fine level staying matrix-free (its
matrix, for the first product, probed from the operator). Same smoother, Chebyshev bounds (power
iterations on D⁻¹A_c, D the diagonal of A_c), coarsest dense inverse, deflation and stiff-edge
blocks (those two live on the fine level); the fused sweeps apply to the fine level only. Measured
(staircase sphere at 1e6, rtol 1e-8, CPU): 16³ / 24³ / 32³ / 48³ / 64³ 16 / 17 / 19 / 21 / 25 iterations
against 18 / 18 / 23 / 24 / 30 rediscretised (smoothed sphere 32³ / 48³ 24 → 19 / 24 → 21; multi-sinkers
at 1e6, 8 bodies: 2D 64² 27 → 24, 2D 128² 32 → 28, 3D 16³ 30 → 28, 3D 32³ 24 → 24): fewer
iterations on one body, the growth from 32³ to 64³ +6 against +7, still above the issue's 2 per
doubling; a coarse matrix holds 115-170 entries a row (3D), so each cycle costs about twice the
rediscretised one on the CPU (64³: 185 s against 111 s) and the option is not the default
(benchmarks/results/README.md, "Session 9, Stokes").

Augmented Lagrangian (option ``augmentation`` γ ≥ 0, session 10; default 0: the preconditioner above, launch for
launch): every level's velocity block becomes A_γ = A + γ G diag(η_n) Gᵀ (the grad-div term of a bulk viscosity
γ η_n at the cell centres, in the momentum kernels: :mod:`warpmic._kernels.stokes_kernels`), with its own diagonal
and Chebyshev bounds (rediscretised levels from their coarse η_n; Galerkin levels by probing the augmented fine
operator; the coarsest inverse, deflation and stiff-edge blocks of A_γ). The outer FGMRES still runs on the original
K, so it stops on, and reports, the original system's true residual: with L = [[I, γ h_min G], [0, I]] the
augmented system is L K (the scaled continuity rows are D = diag(η_n / h_min) Gᵀ, so γ h_min G D = γ G diag(η_n) Gᵀ),
and the preconditioner is P_γ⁻¹ L, P_γ = [[Â_γ, G], [0, Ŝ_γ]]: K P_γ⁻¹ L = L⁻¹ (L K P_γ⁻¹) L has the augmented
system's spectrum, and applying it costs one more cell vector operation (v = Â_γ⁻¹ (r_u − G (p̂ − γ h_min r_p))).
The Schur diagonal is shifted, Ŝ_γ⁻¹ = Ŝ⁻¹ − γ h_min, from the exact identity S_γ⁻¹ = S⁻¹ − γ h_min (off the
constants; S_γ = S (I − γ h_min S)⁻¹ by Woodbury), which squeezes the preconditioned Schur spectrum toward 1
(staircase sphere 12³, dense: κ(Ŝ_γ⁻¹ S_γ) 2.57 / 1.89 / 1.48 / 1.19 at γ = 0 / 1 / 3 / 10; the (1 + γ) Ŝ⁻¹
scaling instead gives 2.34 / 2.20 / 2.67).
Measured (CPU, float64, rtol 1e-8; benchmarks/results/README.md, "Session 10, Stokes"): with exact velocity solves
the outer counts drop (sphere 32³ 14 → 10 at γ = 3, 8 sinkers 16³ 21 → 11 at γ = 10), but the Chebyshev-Jacobi
V-cycle contracts A_γ worse as γ grows (grad-div near-kernel; 16³ sphere factor 0.81 / 0.83 / 0.87 / 0.93 at γ =
0 / 1 / 3 / 10), so the library's counts move little: 3D 8 sinkers at 1e6 16³ 30 → 26 (γ = 3), 32³ 24 → 21
(γ = 1), 64³ 28 → 27 (γ = 1), the staircase sphere 32³ / 48³ 23 / 24 unchanged, each application ~20-30 % dearer.
Not the default. Closed boxes only: a free surface, compressibility, FSSA, ``fused=True`` and the BFBT ``schur``
options raise. The numpy harness (``benchmarks/stokes_levers.py``) names the next lever: Galerkin coarse levels built
with the divergence-preserving lowest-order Raviart-Thomas prolongation instead of the multilinear one (coarse rows of
~20 entries): 8 sinkers 22 / 22 / 24 iterations at 16³ / 32³ / 64³ (16 at 32³ with γ = 3) against 30 / 24 / 28.

Raviart-Thomas Galerkin levels (option ``coarse="galerkin_rt0"``, session 10, round 2; :mod:`.galerkin`): the
Galerkin products and the V-cycle's own transfers use the lowest-order Raviart-Thomas prolongation (v_d linear
along d between coarse faces, constant across d over each coarse cell;
:func:`~warpmic._kernels.multigrid_kernels.rt0_weights`) and R = (Π h_f/h_c) Pᵀ, so a coarse field's fine
divergence is its coarse divergence on each fine cell and the coarse rows hold only what RT0 couples (10-20
entries in 3D, against 115-170 multilinear). Nested levels only (even cell counts down to the coarsest level;
refused by name). Measured (CPU, float64, rtol 1e-8, 8 sinkers at 1e6; benchmarks/results/README.md, "Session 10,
Stokes round 2"): 3D 16³ / 32³ / 64³ 28 / 23 / 25 iterations (18 / 17 / 19 to 1e-6) against the default's
30 / 24 / 28 (20 / 18 / 21), +2 from 32³ to 64³; with ``augmentation=3`` 23 / 17 / 22 (14 / 13 / 17).

Many bodies (``coarse="auto"``, the default since session 12; ``coarse_corrections``; :mod:`.level_corrections`): a
Galerkin coarse level has near-null modes of its own that its cycle does not reach, the coarse analogue of the
finest level's: its outline of each stiff body moving rigidly (an RT0 coarse cell that a body partly covers is stiff
throughout), and pairs of rows coupled at strength 0.9999. With an exact next level the two-grid cycle of levels 1
and 2 needed 28-31 CG iterations at 32³ (8 sinkers, 1e6) against 7 on the finest level, with 99 % of the slow
error's energy on 1 % of the rows; each extra level of the hierarchy added ~5 iterations to the velocity solve.
``coarse_corrections=True`` wraps every level between the finest and the coarsest in the finest level's two
corrections, built from that level's matrix at each refresh: the deflation by the fine bodies carried down through
the pattern of Pᵀ (their translations on the rows stiff there: rotations strain an RT0 coarse body and were measured
useless) and the exact 2×2 blocks of its strong pairs. CG on the velocity block alone (to 1e-6, the library's
velocity solve as preconditioner): 12 / 16 / 21 at 16³ / 32³ / 64³ against 16 / 22 / 32 with the RT0 levels alone
(the assembled-matrix study ``benchmarks/coarse_spaces.py``). ``coarse="auto"`` takes these levels where a refresh
finds two or more deflated stiff bodies on nested levels and keeps the rediscretised ones otherwise (one body or
none: launch for launch the previous default), since for a single body they lose on time (staircase sphere 48³: 25
iterations, 18.0 s, against 24, 13.2 s). Measured (CPU, float64, rtol 1e-8, 8 sinkers at 1e6; benchmarks/results/
README.md, "Session 12, Stokes"): 3D 32³ / 64³ / 128³ 22 / 23 / 26 iterations (17 / 18 / 20 to 1e-6), 807 s at
128³, against the rediscretised levels' 24 / 28 / 37 (18 / 21 / 28) and RT0 alone 23 / 25 / 32; with the gap checks
that :func:`solve_multigrid` then turns on by default, 22 / 23 / 25 (+1 / +2 per doubling); 2D 256², 8 sinkers at
1e6 / 16 at 1e4 / 32 at 1e8: 28 / 33 / 47 against 40 / 48 / 69, 15-37 % less time.

Schur options (``schur``, session 7): ``"lumped"`` (default) is the diagonal above; ``"wbfbt"`` and
``"lsc"`` are the BFBT approximation (Elman et al. 2006; Rudi, Stadler & Ghattas 2017)

    (Gᵀ A⁻¹ G)⁻¹ ≈ L⁻¹ (Gᵀ S A S G) L⁻¹,   L = Gᵀ S G,   S = diag(1/w) at the velocity nodes,

w = √η_eff with η_eff the viscosity the node's stencil sees (√ of A's diagonal; w-BFBT) or w = diag A
("lsc", PETSc's PCLSC with diagonal scaling), each L⁻¹ by ``schur_cycles`` (default 4) V-cycles of the
cell-centred pressure multigrid (:mod:`.pressure_multigrid`; one application costs two of those, one
product with A and a few cell sweeps). Closed boxes only (a free surface or a compressible
continuity row raise). Measured on the staircase sphere at 1e6 (CPU, float64, rtol 1e-8; exact L
solves by scipy first): 16³ / 24³ / 32³ / 40³ took 18 / 18 / 23 / 34 iterations with the lumped
diagonal, 17 / 17 / 23 / 37 with "lsc" and 22 / 22 / 41 / 77 with "wbfbt" (w from the centres'
√η alone: 69 / 24 / 189); with the pressure multigrid, "lsc" needs ``schur_cycles=4`` to reproduce
the exact counts (17 / 17 / 23; one cycle: 25 / 42). A stiff staircase body with sharp jumps is
what w-BFBT's √η weighting was not made for (Rudi et al. smooth their viscosities), so neither
beats the lumped diagonal here and the default stays.

FSSA (option ``schur_fssa``, default True; issue 13, :mod:`.fssa_schur`): with the FSSA term on, the lumped diagonal
gets a rank-one correction along the pressure of a rigid translation (z = the cell density), which the diagonal
overestimates ~15-fold, with the mode's exact velocity; FSSA off, the preconditioner is bit for bit the plain one.
``schur_fssa="reuse"`` keeps the mode across every refresh while the coefficients stay within ``reuse_tolerance``
(as ``refresh(reuse=True)`` does for it; a time loop then skips its set-up, and a restart repeats a run only to
the solve tolerance).

Refresh in a Picard loop: ``refresh(reuse=True)`` (``StokesSolver.solve(reuse_setup=True)``) keeps
the coarsest inverse and the deflation while the viscosity moved by at most ``reuse_tolerance``
(default 0.1, relative) since they were computed, and warm-starts the power iterations: 0.01-0.05 s
against 0.5-2 s per refresh at 32²-64² (CPU, 8 sinkers), the same iteration counts.

Mixed precision (``precision="mixed"``, float64 grids; issue 17): the V-cycle runs on a float32
copy of the problem (viscosities cast on the device at each refresh, the input residual cast in
and the correction cast out), while the outer FGMRES, the inner CG, the rigid-body deflation and
the Schur scaling stay float64, and the outer iteration is then always flexible (plain GMRES's
final M (V y) does not reproduce the rounded M v_j: a 1e2 block at 32² took 41 iterations instead
of 25). Same iteration counts as float64 where it works (CPU, rtol 1e-8: SolCx 64² 26/26, 8
sinkers at 64² 1e2 / 1e4 / 1e6 23/23, 32/32, 47/46, sphere 16³ at 1e6 18/19) and float64
accuracy (the stopping test is float64's); it fails where float32 cannot resolve the stiff
bodies' rigid motion (ε₃₂ Δη ≳ 0.1 with bodies of a few cells: 8 sinkers at 1e8, and at 1e6
with 1.6-cell sinkers at 32²), so it is an option, not the default. It halves the bytes of every
smoothing sweep, which is what bounds a GPU cycle; on the CPU it saves nothing measurable.

Fused sweeps (``fused=True``, e.g. ``solve_stokes(..., fused=True)`` or a model's
``stokes={"fused": True}``; issue 17): each residual b − A v and each Chebyshev step runs as one
launch over all velocity components (:mod:`.fused`), reading every viscosity array and velocity
component once per sweep instead of once per component, and the Chebyshev update in the same
pass. Same values as the default sweeps (bit for bit on the CPU), so the same iterations; off by
default until measured on the GPU (``benchmarks/vcycle_bytes.py``).
"""

from __future__ import annotations

import functools
import math
import warnings

import numpy as np
import warp as wp

from .._kernels import multigrid_kernels as MK
from .._kernels import stokes_kernels as K
from .._kernels.krylov_kernels import normalise_kernel
from ..grid import Grid, lattice
from . import _tape as tape
from .krylov import combine, correct, givens
from .graph import chebyshev_coefficients, chebyshev_smooth
from . import fused as fused_sweeps
from . import fssa_schur
from .assembly import velocity_block
from .system import StokesSystem, shear_location

__all__ = ["MultigridPreconditioner", "solve_multigrid", "fgmres"]

_COMPONENTS = ("vx", "vy", "vz")


_MEANS = ("arithmetic", "geometric", "harmonic", "maximum")  # the coarsen_kernel's mode numbers
# Schur-complement approximations: the lumped SIMPLE diagonal (default), BFBT with w = √η_eff
# (w-BFBT, Rudi et al. 2017) or w = diag A (scaled BFBT / LSC), at the velocity nodes
SCHUR = ("lumped", "wbfbt", "lsc")
# coarse velocity operators: rediscretised with coarsened viscosities, or Galerkin R A P (.galerkin)
COARSE = ("auto", "rediscretised", "galerkin", "galerkin_rt0")  # galerkin_rt0: with the Raviart-Thomas transfers (session 10)
# auto (the default, session 12): rediscretised, or galerkin_rt0 with coarse_corrections where a refresh finds two or
# more deflated stiff bodies on nested levels (module doc, "Many bodies")


def coarsen_viscosity(fine: StokesSystem, coarse: StokesSystem, *, mean: str = "arithmetic") -> None:
    """Viscosity at each location of the coarse grid, written into ``coarse.eta`` on the device:
    the tent-weighted mean of the fine values there (:func:`~warpmic._kernels.multigrid_kernels.coarsen_kernel`).

    ``"arithmetic"`` (default) keeps a stiff inclusion stiff on the coarse levels, which measured
    best for stiff blocks and SolCx at 1e6 contrast (fewer outer iterations by 2-6x than the
    geometric mean); ``"geometric"`` averages log η, ``"harmonic"`` 1/η, ``"maximum"`` takes the
    largest value under the tent. On the staircase sphere at 1e6, 40³ (arithmetic: 34 iterations)
    the geometric and harmonic means stagnate (residual 0.98 after 60) and the maximum takes 60
    to 1.3e-6 (session 6, benchmarks/results/README.md).
    """
    if mean not in _MEANS:
        raise ValueError(f"viscosity mean must be one of {_MEANS}, got {mean!r}")
    fg, cg = fine.grid, coarse.grid
    veci = wp.types.vector(fg.dim, wp.int32)
    kernel = MK.coarsen_kernel(fg.dim, fg.scalar)
    for at, values in fine.eta.items():
        x0 = fg.vec(*(float(c[0]) for c in fg.coordinates(at)))
        X0 = cg.vec(*(float(c[0]) for c in cg.coordinates(at)))
        wp.launch(kernel, dim=cg.shape(at), device=fg.device,
                  inputs=[values, x0, fg.vec(*fg.spacing), veci(*fg.shape(at)), X0, cg.vec(*cg.spacing),
                          _MEANS.index(mean), coarse.eta[at]])
    coarse._eta_host = None


def fssa_target(source: StokesSystem, target: StokesSystem, d: int) -> wp.array | None:
    """``target``'s FSSA density at the v_d nodes (allocated on first use) where ``source`` has the
    FSSA term on v_d; None, and ``target``'s term on v_d switched off, where it has not."""
    if not source.fssa[d].enabled:
        target.fssa[d].enabled = 0
        return None
    if target.fssa_density[d] is None:
        target.fssa_density[d] = target.grid.zeros(_COMPONENTS[d])
    return target.fssa_density[d]


def coarsen_fssa(fine: StokesSystem, coarse: StokesSystem) -> None:
    """The restricted FSSA term on a coarse level: the density at each v_d location coarsened like
    the viscosity (tent-weighted arithmetic mean, on the device), the same θ, Δt (the fine level's
    device arrays, shared by the operator, and copied into the coarse system's own for its assembled
    block, :meth:`StokesSystem.fssa_host`) and gravity; off where the fine level has it off. Its FSSA band
    (:meth:`StokesSystem.update_fssa_band`) from the coarse density, with the fine level's ``fssa_band`` choice."""
    fg, cg = fine.grid, coarse.grid
    veci = wp.types.vector(fg.dim, wp.int32)
    kernel = MK.coarsen_kernel(fg.dim, fg.scalar)
    for d, at in enumerate(_COMPONENTS[: fg.dim]):
        f, c = fine.fssa[d], coarse.fssa[d]
        if fssa_target(fine, coarse, d) is None:
            continue
        x0 = fg.vec(*(float(v[0]) for v in fg.coordinates(at)))
        X0 = cg.vec(*(float(v[0]) for v in cg.coordinates(at)))
        wp.launch(kernel, dim=cg.shape(at), device=fg.device,
                  inputs=[fine.fssa_density[d], x0, fg.vec(*fg.spacing), veci(*fg.shape(at)), X0, cg.vec(*cg.spacing),
                          0, coarse.fssa_density[d]])
        c.density, c.theta, c.dt, c.gravity, c.enabled = coarse.fssa_density[d], f.theta, f.dt, f.gravity, 1
    if coarse.fssa_enabled:  # θ and Δt into the coarse system's own arrays too (device copies): what its
        # fssa_host() reads, so the coarsest level's assembled dense inverse carries the term (before
        # session 9b they stayed 0 there, and the dense coarse solve was that of the operator without FSSA)
        wp.copy(coarse.fssa_theta, fine.fssa_theta)
        wp.copy(coarse.fssa_dt, fine.fssa_dt)
    coarse.fssa_band = fine.fssa_band  # the band of the coarse density, or the fused term, as on the fine level
    coarse.update_fssa_band()


def homogeneous_bc(system: StokesSystem) -> dict[str, str]:
    """The same ghost signs with zero boundary values (coarse levels carry corrections only)."""
    from ..velocity import SIDES

    bc = {}
    for (lo, hi), pair in zip(SIDES, system.sides):
        for name, side in zip((lo, hi), pair):
            bc[name] = "free_surface" if side.kind == "free_surface" else "no_slip" if side.tangential_fixed else "free_slip"
    return bc


class _Level:
    def __init__(self, system: StokesSystem) -> None:
        self.system = system
        grid = system.grid
        n = system.velocity_size
        self.x = wp.zeros(n, dtype=grid.scalar, device=grid.device)
        self.b = wp.zeros(n, dtype=grid.scalar, device=grid.device)
        self.r = wp.zeros(n, dtype=grid.scalar, device=grid.device)
        self.d = wp.zeros(n, dtype=grid.scalar, device=grid.device)
        self.inv_diag = system.velocity_diagonal_inverse()
        dim = grid.dim
        self.lattices = []  # of this level's v_d, with the wall ghost rules, for transfers from it
        for d in range(dim):
            ghost = np.tile(np.array([2.0, -1.0, 2.0, -1.0]), (dim, 1))
            for t, axis in enumerate(K.tangential_axes(dim, d)):
                if axis >= 0:
                    s = system.sign_np[d][2 * t: 2 * t + 2]
                    ghost[axis] = (s[0], 0.0, s[1], 0.0)
            self.lattices.append(lattice(grid, _COMPONENTS[d], ghost))
        self.dense = None
        self.fused = False  # residuals b − A x by the fused sweep (MultigridPreconditioner's ``fused``)
        self.matrix = None  # a Galerkin level's operator (.galerkin.SparseMatrix), applied instead of the stencil
        self.augmentation = 0.0  # γ of this level's augmented velocity block A + γ G diag(η_n) Gᵀ (``augmentation``)
        self.rt0 = False  # transfers between this level and the finer one by the Raviart-Thomas weights (galerkin_rt0)
        self.deflation = None  # a coarse level's own body deflation and strong pairs (``coarse_corrections``)
        self.pairs = None

    def augment(self, gamma: float) -> None:
        """Make this level's velocity block the augmented one (γ > 0), with its own diagonal (the system's
        cached one stays the plain block's: the rounding floor and the lumped Schur read it)."""
        self.augmentation = float(gamma)
        if gamma != 0.0:
            self.inv_diag = wp.zeros_like(self.inv_diag)
            self.fill_diagonal()

    def fill_diagonal(self) -> None:
        """inv_diag = 1 / diagonal of this level's velocity block (a stencil level's, augmented or not)."""
        self.system._fill_inv_diag(self.inv_diag, augmentation=self.augmentation)

    def apply_A(self, x: wp.array, out: wp.array, *, alpha: float = 1.0, y: wp.array | None = None, beta: float = 0.0) -> None:
        """out = α A x + β y (A = velocity block)."""
        if self.matrix is not None:
            self.matrix.apply(x, out, alpha=alpha, y=y, beta=beta)
            return
        if self.fused and alpha == -1.0 and beta == 1.0 and y is not None:
            fused_sweeps.residual(self.system, x, y, out)
            return
        self.system._launch(x, 0.0, -alpha, y, beta, out, velocity_only=True, augmentation=self.augmentation)


def transfer(fine: _Level, coarse: _Level, *, restrict: bool, source: wp.array | None = None,
             target: wp.array | None = None) -> None:
    """``restrict``: coarse.b += R fine.r, R = (Π h_f/h_c) Pᵀ; else fine.x += P coarse.x, P the
    multilinear prolongation (:func:`~warpmic._kernels.multigrid_kernels.transfer_kernels`; device only: capturable),
    or the Raviart-Thomas one where ``coarse.rt0`` (``coarse="galerkin_rt0"``).
    ``source`` / ``target``: other flat velocity vectors of the two levels in place of those (the FSSA mode's
    coarse set-up, :mod:`.fssa_schur`)."""
    grid, sc = fine.system.grid, fine.system.grid.scalar
    prolong, restriction = MK.transfer_kernels(grid.dim, sc, True) if coarse.rt0 else MK.transfer_kernels(grid.dim, sc)
    h = grid.vec(*grid.spacing)
    if restrict:
        fine_r = fine.system._velocity_views(fine.r if source is None else source)
        coarse_b = coarse.system._velocity_views(coarse.b if target is None else target)
        scale = float(np.prod([hf / hc for hf, hc in zip(grid.spacing, coarse.system.grid.spacing)]))
    else:
        fine_x = fine.system._velocity_views(fine.x if target is None else target)
        coarse_x = coarse.system._velocity_views(coarse.x if source is None else source)
    for d in range(grid.dim):
        at = _COMPONENTS[d]
        origin = grid.vec(*(o + f * hd for o, f, hd in zip(grid.origin, grid.offset(at), grid.spacing)))
        open_hi = int(d == fine.system.open_axis)
        if restrict:
            tape.launch(restriction, dim=fine.system.shapes[d], device=grid.device,
                        inputs=[fine_r[d], origin, h, d, fine.system.cells_v, sc(scale), coarse.lattices[d],
                                coarse.system.cells_v, coarse_b[d], open_hi])
        else:
            tape.launch(prolong, dim=fine.system.shapes[d], device=grid.device,
                        inputs=[coarse_x[d], coarse.lattices[d], coarse.system.cells_v, fine_x[d], origin, h, d,
                                fine.system.cells_v, open_hi])


def dense_inverse(A: np.ndarray) -> np.ndarray:
    """A⁻¹ of the coarsest velocity block: by Cholesky (LAPACK potrf + potri, about half the work of
    an LU inverse; 544 unknowns, one thread: 0.03 s against 0.07 s) where A is symmetric positive
    definite, which it is without FSSA; by LU otherwise."""
    scale = float(np.abs(A).max()) if A.size else 0.0
    if scale > 0.0 and np.allclose(A, A.T, rtol=0.0, atol=1e-13 * scale):
        from scipy.linalg import lapack

        factor, info = lapack.dpotrf(np.asarray(A, dtype=np.float64), lower=1)
        if info == 0:
            inverse, info = lapack.dpotri(factor, lower=1)
            if info == 0:
                return np.tril(inverse) + np.tril(inverse, -1).T
    return np.linalg.inv(A)


def _log_change(old: dict | None, new: dict) -> float:
    """max |log(η_new / η_old)| over every location (inf when there is no old copy or the shapes differ)."""
    if old is None or set(old) != set(new) or any(old[at].shape != new[at].shape for at in new):
        return math.inf
    return max(float(np.max(np.abs(np.log(new[at] / old[at])))) for at in new)


def _nested(levels: list) -> bool:
    """Whether every step of the hierarchy is nested (:func:`.galerkin.check_nested`: the RT0 levels need it)."""
    from .galerkin import check_nested

    try:
        check_nested(levels)
    except ValueError:
        return False
    return True


def rigid_body_modes(system: StokesSystem, **options) -> np.ndarray | None:
    """The modes of :func:`rigid_body_basis` as dense rows (m × n_v; for tests and small grids)."""
    basis = rigid_body_basis(system, **options)
    if basis is None:
        return None
    index, body, values = basis
    k = values.shape[1]
    dense = np.zeros(((int(body.max()) + 1) * k, system.velocity_size))
    for j in range(k):
        np.add.at(dense, (body * k + j, index), values[:, j])
    return dense[np.any(dense != 0.0, axis=1)]


def rigid_body_basis(system: StokesSystem, *, contrast: float = 100.0, max_bodies: int = 64,
                     max_bytes: float = 4.0e9, interior_only: bool = False):
    """Rigid motions of the stiff bodies, as deflation vectors over the velocity rows (m × n_v).

    Bodies are the connected sets of cells whose η_n exceeds √(η_min η_max), when η_max/η_min ≥
    ``contrast``. For each, the translations along every axis and the rotations about its centroid
    (1 in 2D, 3 in 3D), on the velocity nodes of its cells' faces (so no stiff cell is strained;
    wall nodes are Dirichlet and stay zero). These are the near-null modes of A that a geometric V-cycle resolves
    worst: a stiff body moves almost rigidly, resisted only by the weak fluid around it (the
    deflation of Tang & Vuik for bubbly flow, with rigid-body modes for the vector problem).
    Returns ``(index, body, values)``: for each entry of the bodies' supports the velocity row, the
    body number and the k = dim + rotations values of its modes there (each mode of unit length),
    as :func:`~warpmic._kernels.multigrid_kernels.mode_kernels` reads them; None when there is
    nothing to deflate, or when the entries would take more than ``max_bytes``. ``interior_only``: only bodies
    that touch no wall (inclusions; a stiff layer or half-space along a wall, SolCx or SolKz, gains
    nothing from its modes and would pay the inner iterations).
    """
    from scipy.ndimage import find_objects, label

    eta = system.eta_np["centers"]
    lo, hi = float(eta.min()), float(eta.max())
    if hi < contrast * lo:
        return None
    bodies, count = label(eta > math.sqrt(lo * hi))
    if count == 0 or count > max_bodies:
        return None
    chosen = range(1, count + 1)
    if interior_only:  # from the bounding boxes, before any full-grid work (a wall layer costs nothing)
        chosen = [b + 1 for b, box in enumerate(find_objects(bodies))
                  if all(sl.start > 0 and sl.stop < n for sl, n in zip(box, eta.shape))]
        if not chosen:
            return None
    grid, dim = system.grid, system.dim
    threshold = math.sqrt(lo * hi)
    centres = grid.mesh("centers")

    def pairs_or(mask: np.ndarray, axis: int) -> np.ndarray:
        """OR of neighbours along ``axis`` (padded with False): n + 1 entries from n."""
        pad = [(0, 0)] * dim
        pad[axis] = (1, 1)
        padded = np.pad(mask, pad)
        n = padded.shape[axis]
        return np.take(padded, range(n - 1), axis) | np.take(padded, range(1, n), axis)

    modes = []
    for body in chosen:
        cells = bodies == body
        centroid = [float(c[cells].mean()) for c in centres]
        inside = []
        for d in range(dim):
            support = pairs_or(cells, d)  # v_d nodes on the faces of the body's cells
            for j in range(dim):
                if j == d:
                    continue
                # stiff shear nodes that touch the body also must not strain (staircase
                # boundaries sample η_s and η_n on slightly different sets)
                touches = pairs_or(pairs_or(cells, d), j)
                edge = (system.eta_np[shear_location(dim, d, j)] > threshold) & touches
                support |= np.take(edge, range(edge.shape[j] - 1), j) | np.take(edge, range(1, edge.shape[j]), j)
            inside.append(support)
        rows = np.concatenate([np.flatnonzero(inside[d].ravel()) + system.offsets[d] for d in range(dim)])
        pos = [np.concatenate([grid.mesh(("vx", "vy", "vz")[d])[a][inside[d]] for d in range(dim)]) for a in range(dim)]
        comp = np.concatenate([np.full(int(inside[d].sum()), d) for d in range(dim)])
        vals = [(comp == d).astype(float) for d in range(dim)]  # translations
        pairs = [(0, 1)] if dim == 2 else [(0, 1), (0, 2), (1, 2)]
        for a, b in pairs:  # rotation in the (a, b) plane: v_a = −(x_b − c_b), v_b = x_a − c_a
            vals.append(np.where(comp == a, -(pos[b] - centroid[b]), 0.0) + np.where(comp == b, pos[a] - centroid[a], 0.0))
        vals = np.stack(vals, -1)
        norms = np.linalg.norm(vals, axis=0)
        vals = vals / np.where(norms > 0.0, norms, 1.0)  # a zero mode stays zero (E's pseudo-inverse drops it)
        modes.append((rows, np.full(rows.size, len(modes)), vals))
    if not modes:
        return None
    index = np.concatenate([m[0] for m in modes]).astype(np.int32)
    body = np.concatenate([m[1] for m in modes]).astype(np.int32)
    values = np.concatenate([m[2] for m in modes])
    if values.size * np.dtype(grid.dtype).itemsize + 8 * index.size > max_bytes:
        return None
    # modes that are (nearly) dependent, e.g. rotations of a body one cell thick, are left to the
    # pseudo-inverse of E
    return index, body, values


def stiff_edge_sets(system: StokesSystem, *, contrast: float = 100.0, max_size: int = 8) -> np.ndarray | None:
    """The velocity rows that stiff shear nodes couple but no stiff cell holds, grouped by the stiff
    edges they share: an int32 array (sets × s), each row one set (−1 pads), or None when there are none.

    A staircase body (every coefficient location inside or out: ``benchmarks/stokes.py``'s sphere)
    samples η_s on the edges and η_n at the centres separately, so at its convex corners a stiff
    edge (η_s > √(η_min η_max), as :func:`rigid_body_basis` splits) can have velocity nodes on no
    stiff cell's face. Such a node's diagonal is the stiff edge's (~Δη/h²), but the combinations of
    two such nodes that leave the edge's shear rate ε̇_dj = ½(∂v_d/∂x_j + ∂v_j/∂x_d) zero are resisted
    only by the weak fluid: near-null modes of D⁻¹A that are neither a body's rigid motions (the
    deflation) nor smooth (the coarse levels), so the V-cycle leaves them almost untouched (3D
    staircase sphere at 40³, Δη = 1e6: five error modes with contraction 0.9999, on the 8 diagonal
    corners; ``benchmarks/stokes_levers.py``). Sets: the connected groups of such nodes, two nodes
    joined when one stiff edge touches both; single nodes are left out (their block is the
    diagonal, which the smoother already has: measured no gain), and so are sets larger than
    ``max_size`` and Dirichlet wall rows.
    """
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    dim = system.dim
    eta = system.eta_np["centers"]
    lo, hi = float(eta.min()), float(eta.max())
    if hi < contrast * lo:
        return None
    threshold = math.sqrt(lo * hi)
    cells = eta > threshold
    nv = system.velocity_size
    held = np.zeros(nv, dtype=bool)  # on a stiff cell's face, or a Dirichlet wall row
    for d in range(dim):
        pad = [(0, 0)] * dim
        pad[d] = (1, 1)
        padded = np.pad(cells, pad)
        m = padded.shape[d]
        face = np.take(padded, range(m - 1), d) | np.take(padded, range(1, m), d)
        wall = np.zeros(system.shapes[d], dtype=bool)
        wall[(slice(None),) * d + (0,)] = True
        if d != system.open_axis:
            wall[(slice(None),) * d + (-1,)] = True
        held[system.offsets[d]: system.offsets[d + 1]] = (face | wall).ravel()
    unit = np.eye(dim, dtype=int)

    def rows(d: int, m: np.ndarray) -> np.ndarray:
        shape = np.array(system.shapes[d])
        ok = np.all((m >= 0) & (m < shape), axis=1)
        out = np.full(m.shape[0], -1, dtype=np.int64)
        out[ok] = system.offsets[d] + np.ravel_multi_index(tuple(m[ok].T), system.shapes[d])
        return out

    links = []
    for d in range(dim):
        for j in range(d + 1, dim):
            e = np.argwhere(system.eta_np[shear_location(dim, d, j)] > threshold)
            if e.size == 0:
                continue
            # the four nodes of the edge e's shear stress σ_dj (assembly.py): v_d at e, e − e_j; v_j at e, e − e_d
            nodes = np.stack([rows(d, e), rows(d, e - unit[j]), rows(j, e), rows(j, e - unit[d])], 1)
            free = (nodes >= 0) & ~held[np.maximum(nodes, 0)]
            for a in range(4):
                for b in range(a + 1, 4):
                    both = free[:, a] & free[:, b]
                    links.append(nodes[both][:, [a, b]])
    if not links:
        return None
    links = np.concatenate(links)
    if links.shape[0] == 0:
        return None
    graph = coo_matrix((np.ones(links.shape[0]), (links[:, 0], links[:, 1])), shape=(nv, nv))
    _, label = connected_components(graph, directed=False)
    members = np.unique(links)
    order = np.argsort(label[members], kind="stable")
    members = members[order]
    groups = np.split(members, np.flatnonzero(np.diff(label[members])) + 1)
    groups = [g for g in groups if 2 <= g.size <= max_size]
    if not groups:
        return None
    size = max(g.size for g in groups)
    out = np.full((len(groups), size), -1, dtype=np.int32)
    for c, g in enumerate(groups):
        out[c, : g.size] = g
    return out


def _check_augmentation(gamma, system: StokesSystem, *, fused: bool, schur: str) -> float:
    """``augmentation`` checked (a finite γ ≥ 0) against what the augmented preconditioner supports."""
    try:
        value = float(gamma)
    except (TypeError, ValueError):
        raise ValueError(f"augmentation must be a finite number ≥ 0, got {gamma!r}") from None
    if not (math.isfinite(value) and value >= 0.0):
        raise ValueError(f"augmentation must be a finite number ≥ 0, got {gamma!r}")
    if value == 0.0:
        return 0.0
    why = ("a free surface (its continuity rows read the surface velocity)" if system.open_axis >= 0 else
           "compressibility (a pressure term in the continuity rows)" if system.compressible else
           "FSSA (its Schur mode is the plain block's)" if system.fssa_enabled else
           "fused=True (the fused sweeps are the plain stencil's)" if fused else
           f"schur={schur!r} (the augmented Schur diagonal is the lumped one's)" if schur != "lumped" else None)
    if why is not None:
        raise ValueError(f"augmentation={value!r} does not support {why}; use augmentation=0")
    return value


class MultigridPreconditioner:
    """V-cycle on the velocity block plus the Schur-complement pressure scaling (module doc).

    ``reuse_tolerance``: the relative viscosity change up to which ``refresh(reuse=True)`` keeps the
    coarsest inverse and the deflation (:meth:`refresh`). ``coarse``: the coarse velocity operators, ``"auto"``
    (default: ``"galerkin_rt0"`` with ``coarse_corrections`` where a refresh finds two or more deflated stiff bodies
    on nested levels, else ``"rediscretised"``; module doc, "Many bodies"), ``"rediscretised"`` (each level's stencil
    with the coarsened viscosities) or
    ``"galerkin"`` (R A P of the level above, :mod:`.galerkin`; module doc) or ``"galerkin_rt0"`` (the same with
    the divergence-preserving Raviart-Thomas prolongation and its restriction, in the products and the cycle's
    transfers; nested levels only: even cell counts down to the coarsest level). ``augmentation``: γ ≥ 0 of the
    augmented-Lagrangian velocity blocks A + γ G diag(η_n) Gᵀ and the shifted Schur diagonal Ŝ⁻¹ − γ h_min
    (module doc; 0, the default: the plain preconditioner). ``inner_tolerance`` τ (default None: a fixed count):
    the inner CG on the velocity block runs in every application until ‖b − A x‖_{D⁻¹} ≤ τ ‖b‖_{D⁻¹} (D the block's
    diagonal: ‖r‖²_{D⁻¹} = Σ r_i² / D_ii, so the rows of a stiff body, D ∝ η, do not outweigh the fluid's), at most
    ``inner_iterations`` steps (default 50 with τ), each one velocity solve (the deflated, edge-corrected V-cycle,
    replayed from its own tape / CUDA graph); a host read of ‖r‖² per step, so the application itself is not
    captured. ``velocity_solves`` counts the velocity solves applied (either mode), the honest cost measure when
    the count per application varies. ``coarse_corrections`` (Galerkin levels; default None: on where
    ``coarse="auto"`` picks them, off for an explicit ``coarse=``): each coarse level's own body deflation and strong
    pairs around its cycle (:mod:`.level_corrections`)."""

    schur = "lumped"  # class defaults, for subclasses that build their levels without this __init__
    schur_cycles = 4  # (the distributed preconditioner of warpmic.parallel)
    _bfbt = None
    schur_fssa = False  # the FSSA translation mode (.fssa_schur; issue 13): set by __init__, None until a refresh
    _fssa_mode = None
    edge_blocks = False  # (the distributed preconditioner keeps the plain velocity solve)
    _edge = None
    _edge_eta = None  # the viscosities of the last stiff-edge set-up (``reuse``)
    edge_setups = 0  # stiff-edge set-ups that found blocks (graphs holding none survive a refresh)
    coarse = "rediscretised"
    augmentation = 0.0  # the augmented-Lagrangian γ (module doc; the distributed preconditioner keeps 0)
    _inverted_fssa = None  # the coarsest level's FSSA term when its inverse was computed (fssa_schur.coarse_term)
    _galerkin = None  # the Galerkin coarse matrices (.galerkin.GalerkinHierarchy) with coarse="galerkin"
    inner_tolerance = None  # the inner CG's relative tolerance (None: a fixed count; the distributed one keeps None)
    velocity_solves = 0  # velocity solves (V-cycles with their corrections) applied so far, every application's
    coarse_corrections = False  # the coarse Galerkin levels' own bodies and pairs (.level_corrections)
    level_setups = 0  # set-ups of those corrections (graphs holding them are captured again)
    _corrected_eta = None  # the finest level's η when they were set up (``reuse``)
    _auto_galerkin = False  # coarse="auto" may switch the Galerkin RT0 levels in (nested levels)
    _galerkin_built = None  # those levels once built (kept while switched out)
    _level_transfers = None  # the hierarchy's P as scipy matrices (_setup_level_corrections; built once)
    _fine_basis = None  # the rigid_body_basis of the finest level's deflation (the coarse levels' bodies start from it)

    def __init__(self, system: StokesSystem, *, smoothing_steps: int = 4, coarsest_size: int = 1500,
                 max_levels: int = 20, eigen_iterations: int = 20, viscosity_mean: str = "arithmetic",
                 cycle: str = "V", chebyshev_interval: tuple[float, float] = (0.05, 1.15),
                 inner_iterations: int | None = None, smoothing_growth: int = 1, deflate: bool | str = "auto",
                 use_cuda_graph: bool = True, precision: str = "working", fused: bool = False,
                 reuse_tolerance: float = 0.1, schur: str = "lumped", schur_cycles: int = 4,
                 schur_fssa: bool | str = True, edge_blocks: bool = True, coarse: str = "auto",
                 augmentation: float = 0.0, inner_tolerance: float | None = None,
                 coarse_corrections: bool | None = None) -> None:
        if inner_tolerance is not None:
            inner_tolerance = float(inner_tolerance)
            if not (0.0 < inner_tolerance < 1.0):
                raise ValueError(f"inner_tolerance must be in (0, 1) or None, got {inner_tolerance!r}")
            if use_cuda_graph == "solve":
                raise ValueError("inner_tolerance reads the inner residual on the host each step, which a captured FGMRES "
                                 "block (use_cuda_graph='solve') cannot; use use_cuda_graph=True")
        self.inner_tolerance = inner_tolerance
        self.velocity_solves = 0
        self._velocity_tape = self._velocity_graph = None
        self.augmentation = _check_augmentation(augmentation, system, fused=fused, schur=schur)
        if coarse not in COARSE:
            raise ValueError(f"coarse must be one of {COARSE}, got {coarse!r}")
        self.coarse = coarse
        if coarse_corrections not in (True, False, None):
            raise ValueError(f"coarse_corrections must be True, False or None, got {coarse_corrections!r}")
        if coarse_corrections and coarse == "rediscretised":
            raise ValueError("coarse_corrections=True corrects the coarse levels' Galerkin matrices, which "
                             "coarse='rediscretised' has none of; use coarse='auto' or 'galerkin_rt0' (or 'galerkin')")
        if coarse_corrections and precision == "mixed":
            raise ValueError("coarse_corrections=True is not built for precision='mixed' (its float32 cycle has its "
                             "own levels); use precision='working'")
        # None: on where coarse="auto" picks the Galerkin levels, off for an explicit coarse=
        self.coarse_corrections = coarse == "auto" if coarse_corrections is None else bool(coarse_corrections)
        if schur_fssa not in (True, False, "reuse"):
            raise ValueError(f"schur_fssa must be True, False or 'reuse', got {schur_fssa!r}")
        # with FSSA on: the lumped Ŝ⁻¹ plus its translation mode (.fssa_schur); "reuse": kept across every refresh
        self.schur_fssa = schur_fssa if schur_fssa == "reuse" else bool(schur_fssa)
        if edge_blocks not in (True, False):
            raise ValueError(f"edge_blocks must be True or False, got {edge_blocks!r}")
        self.edge_blocks = bool(edge_blocks)
        self._edge = None  # the stiff-edge blocks (:meth:`_setup_edge_blocks`)
        if schur not in SCHUR:
            raise ValueError(f"schur must be one of {SCHUR}, got {schur!r}")
        self.schur = schur
        self.schur_cycles = int(schur_cycles)
        if self.schur_cycles < 1:
            raise ValueError(f"schur_cycles must be positive, got {schur_cycles!r}")
        if precision not in ("working", "mixed"):
            raise ValueError(f"precision must be 'working' or 'mixed', got {precision!r}")
        if precision == "mixed" and np.dtype(system.grid.dtype) != np.float64:
            raise ValueError("precision='mixed' needs a float64 grid (its V-cycle runs in float32), "
                             f"got {np.dtype(system.grid.dtype).name}")
        self.system = system
        self.precision = precision
        self.rounded = precision == "mixed"  # solve_multigrid: keep the applied vectors (flexible GMRES)
        self._cycle32 = None
        if precision == "mixed":
            # the V-cycle on a float32 copy of the problem (same grid, wall signs; viscosities cast
            # at each refresh); this preconditioner keeps only the fine level, in float64
            grid64 = system.grid
            grid32 = Grid(grid64.cells, grid64.extent, grid64.origin, device=grid64.device, dtype=np.float32)
            forces = [np.zeros(grid32.shape(at)) for at in _COMPONENTS[: grid64.dim]]
            self._system32 = StokesSystem(grid32, 1.0, bc=homogeneous_bc(system), forces=forces)
            self._cast_viscosity()
            self._cycle32 = MultigridPreconditioner(
                self._system32, smoothing_steps=smoothing_steps, coarsest_size=coarsest_size, max_levels=max_levels,
                eigen_iterations=eigen_iterations, viscosity_mean=viscosity_mean, cycle=cycle,
                chebyshev_interval=chebyshev_interval, inner_iterations=1, smoothing_growth=smoothing_growth,
                deflate=False, use_cuda_graph=False, fused=fused, schur_fssa=False, edge_blocks=False, coarse=coarse,
                augmentation=augmentation)
            max_levels = 1
        self.system = system
        self.reuse_tolerance = float(reuse_tolerance)
        if not (self.reuse_tolerance >= 0.0):
            raise ValueError(f"reuse_tolerance must be non-negative, got {reuse_tolerance!r}")
        self.inversions = 0  # how often refresh() inverted the coarsest block / set the deflation up
        self.deflation_setups = 0
        self._inverted_eta = None  # the coarsest level's η when its inverse was computed
        self._deflated_eta = None  # the finest level's η when the deflation was set up
        self.smoothing_growth = int(smoothing_growth)
        self._inner_option = None if inner_iterations is None else int(inner_iterations)
        if self._inner_option is not None and self._inner_option < 1:
            raise ValueError(f"inner_iterations must be positive, got {inner_iterations!r}")
        if cycle not in ("V", "W"):
            raise ValueError(f"cycle must be 'V' or 'W', got {cycle!r}")
        self.cycle_index = 1 if cycle == "V" else 2
        self.chebyshev_interval = tuple(float(c) for c in chebyshev_interval)
        self.smoothing_steps = int(smoothing_steps)
        self.viscosity_mean = viscosity_mean
        self.eigen_iterations = int(eigen_iterations)
        self.coarsest_size = int(coarsest_size)
        if deflate not in (True, False, "auto"):
            raise ValueError(f"deflate must be True, False or 'auto', got {deflate!r}")
        self.deflate = deflate
        self._deflation = None
        if viscosity_mean not in _MEANS:
            raise ValueError(f"viscosity mean must be one of {_MEANS}, got {viscosity_mean!r}")
        grid = system.grid
        self.levels = [_Level(system)]
        bc = homogeneous_bc(system)
        while len(self.levels) < max_levels and self.levels[-1].system.velocity_size > coarsest_size:
            fine = self.levels[-1].system.grid
            cells = tuple((n + 1) // 2 if n > 2 else n for n in fine.cells)
            if cells == fine.cells:
                break
            coarse = Grid(cells, fine.extent, fine.origin, device=grid.device, dtype=grid.dtype)
            forces = [np.zeros(coarse.shape(at)) for at in _COMPONENTS[: grid.dim]]
            # viscosity placeholder: refresh() coarsens the fine values on the device
            self.levels.append(_Level(StokesSystem(coarse, 1.0, bc=bc, forces=forces)))
        self.fused = bool(fused)  # fused sweeps (:mod:`.fused`): same values, fewer bytes per sweep
        for level in self.levels:
            level.fused = self.fused
            if self.augmentation != 0.0:  # every level's velocity block augmented with the same γ (module doc)
                level.augment(self.augmentation)
        self._galerkin = self._galerkin_built = None
        # coarse="auto": whether the Galerkin RT0 levels may be switched on (nested levels, not the mixed cycle)
        self._auto_galerkin = self.coarse == "auto" and precision == "working" and len(self.levels) > 1 and _nested(self.levels)
        if self.coarse in ("galerkin", "galerkin_rt0") and len(self.levels) > 1:
            self._use_galerkin(True)
        self.schur_inv = grid.zeros("centers")  # Ŝ⁻¹ at the cells (scaled continuity rows)
        self._bfbt = None  # w-BFBT (``schur``): the pressure multigrid and its buffers (:meth:`_bfbt_setup`)
        self.input = system.zeros()
        self.output = system.zeros()
        self.workspace: dict[str, wp.array] = {}  # the outer Krylov solver's vectors, kept across solves
        self._graph = None
        # the inner CG reads dot products on the host, so only the plain cycle is captured (a CUDA
        # graph on the GPU, a tape of recorded launches on the CPU)
        self._use_graph = use_cuda_graph and grid.device.is_cuda
        self._use_tape = use_cuda_graph and grid.device.is_cpu
        self._tape = None
        # use_cuda_graph="solve" (issue 17): Chebyshev coefficients in device arrays, so that graphs of
        # whole FGMRES blocks (.krylov.fgmres_blocked) survive a refresh
        self._device_coefficients = use_cuda_graph == "solve" and not self.fused and precision == "working"
        self._baked = None  # what the captured launches hold besides device arrays (deflation set-ups)
        self.refresh()

    def _use_galerkin(self, on: bool) -> None:
        """Put the Galerkin coarse levels in (built once, their patterns; :meth:`refresh` computes the values) or take
        them out again (the rediscretised stencils; ``coarse="auto"``)."""
        rt0 = self.coarse in ("galerkin_rt0", "auto")  # "auto" switches the RT0 levels in
        if on and self._galerkin_built is None:
            from .galerkin import GalerkinHierarchy

            self._galerkin_built = GalerkinHierarchy(self.levels, prolongation="rt0" if rt0 else "multilinear")
        self._galerkin = self._galerkin_built if on else None
        for level, matrix in zip(self.levels[1:], self._galerkin_built.matrices[1:] if on else [None] * len(self.levels)):
            level.rt0 = on and rt0  # the V-cycle's transfers are the products' P
            level.matrix = matrix
            level.fused = self.fused and not on  # (the fused sweeps are the stencil's)
            if not on:
                level.deflation = level.pairs = None

    def _choose_levels(self, reuse: bool):
        """``coarse="auto"``: the Galerkin RT0 levels with their corrections where the finest level has two or more
        deflated stiff bodies (:func:`rigid_body_basis`, as the deflation finds them), else the rediscretised ones;
        kept as they are under ``reuse`` (the Picard solves of one step). Returns the basis it computed, for the
        deflation of the same refresh (None when it computed none)."""
        if not self._auto_galerkin or (reuse and self._deflated_eta is not None):
            return None
        basis = rigid_body_basis(self.system, interior_only=self.deflate == "auto") if self.deflate else None
        many = basis is not None and int(basis[1].max()) + 1 >= 2
        if many != (self._galerkin is not None):
            self._use_galerkin(many)
        return basis

    def _cast_viscosity(self) -> None:
        """The float32 copy's viscosities, FSSA term (density, θ, Δt, gravity; off where the float64
        system has it off) and diagonal from the float64 system's, on the device. Without the FSSA
        copy the float32 V-cycle preconditioned the operator without FSSA: 64² drunken-sailor column
        at 1e6, θ = 0.5, 102 FGMRES iterations against 27 in working precision."""
        down = MK.cast_kernel(wp.float64)
        s64, s32 = self.system, self._system32
        for at, values in s64.eta.items():
            wp.launch(down, dim=values.size, inputs=[values.flatten(), s32.eta[at].flatten()], device=values.device)
        s32._eta_host = None
        for d in range(s64.dim):
            target = fssa_target(s64, s32, d)
            if target is not None:
                rho = s64.fssa_density[d]
                wp.launch(down, dim=rho.size, inputs=[rho.flatten(), target.flatten()], device=rho.device)
                c = s32.fssa[d]
                c.density, c.gravity, c.enabled = target, wp.float32(float(s64.fssa[d].gravity)), 1
        if s64.fssa_enabled:  # θ and Δt: 1-element device arrays, no host read
            for a, b in ((s64.fssa_theta, s32.fssa_theta), (s64.fssa_dt, s32.fssa_dt)):
                wp.launch(down, dim=1, inputs=[a, b], device=a.device)
        if hasattr(s32, "_inv_diag"):
            s32._fill_inv_diag(s32._inv_diag)

    def _cycle(self) -> None:
        """levels[0].x ≈ A⁻¹ levels[0].b by one V-cycle: this hierarchy's, or (``precision="mixed"``)
        the float32 hierarchy's, b cast in and x cast out."""
        if self._cycle32 is None:
            self._vcycle(0)
            return
        top, low = self.levels[0], self._cycle32.levels[0]
        dev = self.system.grid.device
        n = top.b.shape[0]
        tape.launch(MK.cast_kernel(wp.float64), dim=n, inputs=[top.b, low.b], device=dev)
        self._cycle32._vcycle(0)
        tape.launch(MK.cast_kernel(wp.float32), dim=n, inputs=[low.x, top.x], device=dev)

    def refresh(self, *, reuse: bool = False) -> None:
        """Recompute every level's coefficients from the finest system's viscosity, in place.

        Call after :meth:`StokesSystem.update` (and :meth:`StokesSystem.set_fssa`): the coarse
        viscosities (tent-weighted means, on the device) and FSSA densities (:func:`coarsen_fssa`), the diagonals, the coarsest level's dense inverse (small: assembled on the
        host), the Chebyshev bounds (power iterations), the Schur scaling and, with
        ``deflate``, the rigid-body modes. The V-cycle's arrays keep their addresses; the CUDA
        graph is captured again on the next application (the Chebyshev bounds are launch scalars).

        ``reuse`` (the Picard iterations of one time step: :meth:`StokesSolver.solve`'s
        ``reuse_setup``): keep the coarsest inverse and the deflation (its modes and E⁻¹) while
        no viscosity of their level changed by more than ``reuse_tolerance`` (relative, default
        10 %) since they were computed, and start the power iterations from the last vectors
        (a quarter of ``eigen_iterations``, at least 4). Measured on the CPU, 8 sinkers at 1e4 with
        2 %-steps of the viscosity: 32² 0.36 → 0.01 s per refresh where reused, 64² 0.79 → 0.014 s,
        iteration counts unchanged (27, 32). Without it (default) the refresh depends on the current
        coefficients alone, so a restarted run repeats an uninterrupted one bit for bit.
        """
        system, grid = self.system, self.system.grid
        if self.augmentation != 0.0:
            _check_augmentation(self.augmentation, system, fused=self.fused, schur=self.schur)  # FSSA / β set since
            self.levels[0].fill_diagonal()  # the fine level's own augmented diagonal (the system's is refilled by update)
        if self._cycle32 is not None:
            self._cast_viscosity()
            self._cycle32.refresh(reuse=reuse)
        basis = self._choose_levels(reuse)  # coarse="auto"
        for fine, coarse in zip(self.levels[:-1], self.levels[1:]):
            coarsen_viscosity(fine.system, coarse.system, mean=self.viscosity_mean)
            coarsen_fssa(fine.system, coarse.system)
            if coarse.matrix is None:  # a Galerkin level's diagonal comes from its matrix (below)
                coarse.fill_diagonal()
        if self._galerkin is not None:  # R A P on every coarse level, from the fine operator as it is now
            self._galerkin.update()
            for level in self.levels[1:]:
                level.matrix.diagonal_inverse(level.inv_diag)
        coarsest = self.levels[-1]
        if self._cycle32 is None and coarsest.system.velocity_size <= 4 * self.coarsest_size:
            eta = {at: v.copy() for at, v in coarsest.system.eta_np.items()}  # a few thousand values
            term = fssa_schur.coarse_term(coarsest.system)  # its FSSA term (issue 13): kept within reuse_tolerance too
            if (coarsest.dense is None or self._stale(self._inverted_eta, eta, reuse)
                    or fssa_schur.coarse_term_moved(self._inverted_fssa, term, self.reuse_tolerance, reuse)):
                block = (velocity_block(coarsest.system, augmentation=coarsest.augmentation) if coarsest.matrix is None
                         else coarsest.matrix.scipy())
                A_inv = dense_inverse(block.toarray()).astype(grid.dtype)
                if coarsest.dense is None:
                    coarsest.dense = wp.array(A_inv, dtype=grid.scalar, device=grid.device)
                else:
                    coarsest.dense.assign(A_inv)
                self._inverted_eta = eta
                self._inverted_fssa = term
                self.inversions += 1
        if self._cycle32 is None:
            # from the last refresh's vectors: a viscosity update moves λ_max little (measured below)
            warm = reuse and all(hasattr(level, "power_vector") for level in self.levels)
            self._chebyshev_bounds(max(4, self.eigen_iterations // 4) if warm else self.eigen_iterations, warm=warm)
            if self._device_coefficients:
                chebyshev_coefficients(self.levels, 8 * self.smoothing_steps)
        self._schur_scaling()
        if self.deflate:
            eta = system.eta_np  # rigid_body_basis reads it on the host anyway
            if self._stale(self._deflated_eta, eta, reuse):
                self._deflation = None
                if basis is None:
                    basis = rigid_body_basis(system, interior_only=self.deflate == "auto")
                self._fine_basis = basis  # the coarse levels' bodies start from it (_setup_level_corrections)
                if basis is not None:
                    self._setup_deflation(*basis)
                self._deflated_eta = {at: v.copy() for at, v in eta.items()}
                self.deflation_setups += 1
        else:
            self._deflation = None
        if self.edge_blocks:  # kept under ``reuse`` as the deflation is (a fixed map either way)
            eta = system.eta_np
            if self._stale(self._edge_eta, eta, reuse):
                self._setup_edge_blocks()
                self._edge_eta = {at: v.copy() for at, v in eta.items()}
        if self.coarse_corrections and self._galerkin is not None:  # kept under ``reuse`` as the deflation is
            eta = system.eta_np
            if self._stale(self._corrected_eta, eta, reuse):
                self._setup_level_corrections()
                self._corrected_eta = {at: v.copy() for at, v in eta.items()}
        self._tape = None  # the recorded launches carry this refresh's Chebyshev coefficients
        self._velocity_tape = self._velocity_graph = None  # (inner_tolerance's velocity solve: the same)
        baked = (self.deflation_setups, self._deflation is None, not fssa_schur.applies(self),
                 tuple(level.system.fssa_band_key() for level in self.levels),  # FSSA band lists (their launch sizes)
                 self.edge_setups, self._edge is None, self.level_setups, self._galerkin is None)
        if not self._device_coefficients or baked != self._baked:  # graphs holding these launches: captured again
            self._graph = None
            self.generation = getattr(self, "generation", 0) + 1
            self._baked = baked
        self._fssa_mode = None
        self._fssa_mode = fssa_schur.refresh_mode(self, reuse=reuse)  # None without FSSA (issue 13); last: its set-up
        # applies this refreshed preconditioner (edge blocks, deflation), recorded or captured as the FGMRES replays it

    # ------------------------------------------------------------------ setup
    def _schur_scaling(self) -> None:
        """Ŝ⁻¹ at the cells (``schur="lumped"``), or the w-BFBT weights and pressure hierarchy
        (:meth:`_bfbt_setup`)."""
        if self.schur != "lumped":
            self._bfbt_setup()
            return
        self._lumped_schur()

    def _lumped_schur(self) -> None:
        """Ŝ⁻¹ at the cells from the velocity diagonal and η_n (:func:`~warpmic._kernels.multigrid_kernels.schur_kernel`)."""
        system, grid = self.system, self.system.grid
        dim = grid.dim
        dv = system._velocity_views(system.velocity_diagonal_inverse())
        wp.launch(MK.schur_kernel(dim, grid.scalar), dim=system.shapes[dim], device=grid.device,
                  inputs=[dv[0], dv[1], dv[2] if dim == 3 else system.dummy, system.eta["centers"], system.cells_v,
                          system.inv_h_v, system.inv_hmin, self.schur_inv, system.open_axis, system.compressibility])
        if self.augmentation != 0.0:  # Ŝ_γ⁻¹ = Ŝ⁻¹ − γ h_min, from the exact S_γ⁻¹ = S⁻¹ − γ h_min (module doc)
            wp.launch(MK.add_constant_kernel(grid.scalar), dim=self.schur_inv.size, device=grid.device,
                      inputs=[self.schur_inv.flatten(), grid.scalar(-self.augmentation / float(system.inv_hmin))])

    def _bfbt_setup(self) -> None:
        """w-BFBT weights s = 1/w at the velocity nodes from the velocity diagonal (:data:`SCHUR`), the
        face coefficients of L = Gᵀ S G and its pressure hierarchy (:mod:`.pressure_multigrid`)."""
        from .._kernels import pressure_kernels as PK
        from .pressure_multigrid import PressureMultigrid

        system, grid = self.system, self.system.grid
        if system.open_axis >= 0 or system.compressible:
            raise ValueError(f"schur={self.schur!r} needs a closed box without compressibility (a free surface or "
                             "a compressible continuity row fixes the pressure differently); use schur='lumped'")
        dim, sc, dev = grid.dim, grid.scalar, grid.device
        if self._bfbt is None:
            # coarsest pressure level about as many cells as the coarsest velocity block has rows per component
            self._bfbt = dict(pmg=PressureMultigrid(grid.cells, scalar=sc, device=dev, coarsest_cells=max(4, self.coarsest_size // dim)),
                              s=[grid.zeros(at) for at in _COMPONENTS[:dim]],
                              t=grid.zeros("centers"), q=grid.zeros("centers"),
                              u=wp.zeros(system.velocity_size, dtype=sc, device=dev),
                              v=wp.zeros(system.velocity_size, dtype=sc, device=dev))
        bf = self._bfbt
        pmg = bf["pmg"]
        inv_diag = system._velocity_views(system.velocity_diagonal_inverse())
        mode = 0 if self.schur == "wbfbt" else 1
        for d in range(dim):
            wp.launch(PK.face_scale_kernel(dim, sc), dim=system.shapes[d], device=dev,
                      inputs=[inv_diag[d], d, system.cells_v, system.inv_h_v, mode, bf["s"][d], pmg.levels[0].faces[d]])
        pmg.update()

    def _bfbt_apply(self, p_in: wp.array, p_out: wp.array) -> None:
        """p_out = Ŝ⁻¹ p_in by BFBT (Rudi, Stadler & Ghattas 2017; Elman et al. 2006):

            (Gᵀ A⁻¹ G)⁻¹ ≈ L⁻¹ (Gᵀ S A S G) L⁻¹,   L = Gᵀ S G,   S = diag(1/w),

        Ŝ⁻¹ = −(Gᵀ A⁻¹ G)⁻¹ diag(h_min/η_n) in the scaled continuity rows (K = [[A, G], [diag(η_n/h_min) Gᵀ, 0]]),
        each L⁻¹ ``schur_cycles`` pressure V-cycles, means removed (the constants are L's null space)."""
        from .._kernels import pressure_kernels as PK

        system, grid = self.system, self.system.grid
        dim, sc, dev = grid.dim, grid.scalar, grid.device
        bf = self._bfbt
        pmg, s, t, q, u, v = bf["pmg"], bf["s"], bf["t"], bf["q"], bf["u"], bf["v"]
        vk = K.vector_kernels(sc)
        n = t.size
        tape.launch(vk.divide_into, dim=n, inputs=[p_in, system.eta["centers"].flatten(), t.flatten()], device=dev)
        pmg.solve(t, q, cycles=self.schur_cycles)  # q = L⁻¹ r / η_n
        uv, vv = system._velocity_views(u), system._velocity_views(v)
        for d in range(dim):
            tape.launch(PK.scaled_gradient_kernel(dim, sc), dim=system.shapes[d], device=dev,
                        inputs=[q, s[d], d, system.cells_v, system.inv_h_v, uv[d]])
        self.levels[0].apply_A(u, v)
        tape.launch(PK.scaled_divergence_kernel(dim, sc), dim=system.shapes[dim], device=dev,
                    inputs=[vv[0], vv[1], vv[2] if dim == 3 else vv[0], s[0], s[1], s[2] if dim == 3 else s[0],
                            system.inv_h_v, t])
        pmg.solve(t, q, cycles=self.schur_cycles)
        hmin = 1.0 / float(system.inv_hmin)
        tape.launch(vk.axpby, dim=n, inputs=[sc(-hmin), q.flatten(), sc(0.0), q.flatten(), p_out], device=dev)

    def _chebyshev_bounds(self, iterations: int, *, warm: bool = False) -> None:
        """λ_max of D⁻¹A per level by power iterations, from a fixed random vector, or (``warm``) from
        the last refresh's vector (kept per level), which needs fewer iterations."""
        sc, dev = self.system.grid.scalar, self.system.grid.device
        norms = wp.zeros(2 * len(self.levels), dtype=sc, device=dev)  # ‖w‖², ‖v‖² per level: one host read (issue 17)
        for index, level in enumerate(self.levels):
            if not hasattr(level, "power_vector"):
                level.power_vector = wp.empty(level.system.velocity_size, dtype=sc, device=dev)
            if not warm:
                wp.launch(MK.random_kernel(sc), dim=level.power_vector.shape[0], inputs=[index, level.power_vector],
                          device=dev)  # fixed seeds: reproducible
            v = level.power_vector
            w = wp.zeros_like(v)
            scale_into = K.vector_kernels(sc).scale_into
            for _ in range(iterations):
                level.apply_A(v, w)
                wp.launch(scale_into, dim=v.shape[0], inputs=[w, level.inv_diag, w], device=v.device)
                wp.utils.array_inner(w, w, out=norms[2 * index: 2 * index + 1])
                wp.utils.array_inner(v, v, out=norms[2 * index + 1: 2 * index + 2])
                wp.launch(normalise_kernel(sc), dim=v.shape[0], inputs=[norms, 2 * index, w, v], device=v.device)
        squares = norms.numpy().astype(np.float64) if iterations > 0 else np.ones(2 * len(self.levels))
        for index, level in enumerate(self.levels):
            lam = math.sqrt(squares[2 * index]) / math.sqrt(squares[2 * index + 1])  # the last ‖D⁻¹A v‖ / ‖v‖
            level.lam_max = self.chebyshev_interval[1] * lam
            level.lam_min = self.chebyshev_interval[0] * lam

    def _setup_deflation(self, index: np.ndarray, body: np.ndarray, values: np.ndarray) -> None:
        """The sparse modes on the device (:func:`rigid_body_basis`), E⁻¹ = (Zᵀ A Z)⁻¹ (one
        matvec per mode), and the buffers of the correction."""
        top = self.levels[0]
        grid = self.system.grid
        sc, dev = grid.scalar, grid.device
        n = self.system.velocity_size
        k = values.shape[1]
        m = (int(body.max()) + 1) * k
        dots, add = MK.mode_kernels(sc)
        df = self._deflation_arrays(n, index, body, values)
        zm, azm = wp.zeros(n, dtype=sc, device=dev), wp.zeros(n, dtype=sc, device=dev)
        unit = np.zeros(m, dtype=grid.dtype)
        E = np.zeros((m, m))
        entries = index.shape[0]
        for j in range(m):
            unit[:] = 0.0
            unit[j] = 1.0
            df["y"].assign(unit)
            zm.zero_()
            wp.launch(add, dim=entries, inputs=[df["index"], df["body"], df["values"], df["y"], zm], device=dev)
            top.apply_A(zm, azm)
            df["c"].zero_()
            wp.launch(dots, dim=entries, inputs=[df["index"], df["body"], df["values"], azm, df["c"]], device=dev)
            E[:, j] = df["c"].numpy()
        E = 0.5 * (E + E.T)
        df["E_inv"] = wp.array(np.linalg.pinv(E, rcond=1e-10, hermitian=True).astype(grid.dtype), dtype=sc, device=dev)
        self._deflation = df

    def _setup_level_corrections(self) -> None:
        """Every coarse level's own body deflation and strong pairs (:mod:`.level_corrections`), from host copies
        of the Galerkin matrices: the fine bodies (the finest level's deflation's :func:`rigid_body_basis`) carried
        down level by level through the pattern of Pᵀ; E = Zᵀ A_l Z and the 2×2 inverses on the host."""
        from . import level_corrections as LC
        from .galerkin import rt0_transfer_matrix, transfer_matrix

        if self._level_transfers is None:  # the hierarchy's P (fixed maps: built at the first set-up only)
            self._level_transfers = [rt0_transfer_matrix(fine, level) if level.rt0 else transfer_matrix(fine, level)
                                     for fine, level in zip(self.levels[:-1], self.levels[1:])]
        grid = self.system.grid
        sc, dev = grid.scalar, grid.device
        basis = self._fine_basis if self.deflate else None  # the finest level's deflation's, of this refresh or kept
        supports = None if basis is None else [basis[0][basis[1] == b] for b in range(int(basis[1].max()) + 1)]
        self.level_setups += 1
        last = len(self.levels) - 1
        for l, (level, P) in enumerate(zip(self.levels[1:], self._level_transfers), start=1):
            level.deflation = level.pairs = None
            if supports is not None:
                supports = LC.carried_supports(supports, P)
            if l == last and level.dense is not None:  # solved exactly
                continue
            A = level.matrix.scipy()
            n = level.system.velocity_size
            modes = None if supports is None else LC.level_bodies(A, level.system, supports)
            if modes is not None:
                Z = LC.mode_matrix(n, *modes)
                E = (Z.T @ (A @ Z)).toarray()
                E = 0.5 * (E + E.T)
                level.deflation = self._deflation_arrays(n, *modes, np.linalg.pinv(E, rcond=1e-10, hermitian=True))
            pairs = LC.strong_pairs(A)
            if pairs is not None:
                level.pairs = dict(index=wp.array(pairs, dtype=wp.int32, device=dev),
                                   inverse=wp.array(LC.pair_inverses(A, pairs).astype(grid.dtype), dtype=sc, device=dev),
                                   b=wp.zeros(n, dtype=sc, device=dev), x=wp.zeros(n, dtype=sc, device=dev),
                                   sets=pairs.shape[0])

    def _deflation_arrays(self, n: int, index: np.ndarray, body: np.ndarray, values: np.ndarray,
                          E_inv: np.ndarray | None = None) -> dict:
        """The device arrays of a deflation by the modes ``(index, body, values)`` over n rows, E⁻¹ (m × m) given
        or left zero, and the correction's buffers."""
        grid = self.system.grid
        sc, dev = grid.scalar, grid.device
        m = (int(body.max()) + 1) * values.shape[1]
        df = dict(index=wp.array(index, dtype=wp.int32, device=dev), body=wp.array(body, dtype=wp.int32, device=dev),
                  values=wp.array(values.astype(grid.dtype), dtype=sc, device=dev),
                  c=wp.zeros(m, dtype=sc, device=dev), y=wp.zeros(m, dtype=sc, device=dev),
                  b=wp.zeros(n, dtype=sc, device=dev), x=wp.zeros(n, dtype=sc, device=dev),
                  bodies=m // values.shape[1])
        df["E_inv"] = (wp.zeros((m, m), dtype=sc, device=dev) if E_inv is None
                       else wp.array(E_inv.astype(grid.dtype), dtype=sc, device=dev))
        return df

    def _stale(self, saved: dict | None, eta: dict, reuse: bool) -> bool:
        """Whether a set-up computed from the viscosities ``saved`` must be redone for ``eta``: always
        without ``reuse``, else when some viscosity changed by more than ``reuse_tolerance`` (relative)."""
        return not reuse or _log_change(saved, eta) > math.log1p(self.reuse_tolerance)

    def _setup_edge_blocks(self) -> None:
        """The stiff-edge sets (:func:`stiff_edge_sets`) and the inverses of their blocks of A, read
        off the matrix-free operator by probing: the sets of one colour class (their nodes at least 2
        cells from every other set's of the class; the stencil reaches one) share one product A e
        per slot, e the sum of the unit vectors of that slot's rows."""
        self._edge = None
        sets = stiff_edge_sets(self.system)
        if sets is None:
            return
        # counted only where there are blocks: captured graphs that hold none survive the refresh
        self.edge_setups += 1
        system, grid = self.system, self.system.grid
        sc, dev = grid.scalar, grid.device
        top = self.levels[0]
        used = sets >= 0
        rows = np.where(used, sets, sets[:, :1]).ravel()  # pads at the set's first node
        members = np.zeros((rows.size, system.dim))  # the nodes' positions in cells, for the colouring
        component = np.searchsorted(system.offsets, rows, side="right") - 1
        for d in range(system.dim):
            at = component == d
            index = np.unravel_index(rows[at] - system.offsets[d], system.shapes[d])
            members[at] = np.stack(index, -1) + np.array(grid.offset(_COMPONENTS[d]))
        members = members.reshape(sets.shape + (system.dim,))
        corner = np.floor(members.min(axis=1)).astype(int)
        # a compact set lies in [corner, corner + 2) cells; two whose corners differ by 4 along an
        # axis are 2 cells apart there, beyond the stencil's one
        extent = (members.max(axis=1) - members.min(axis=1)).max(axis=1)
        # greedy classes: a set joins the first class none of whose sets has its corner within 3 cells
        # along every axis (wider sets: a class each)
        colour = np.full(sets.shape[0], -1)
        classes: list[list[int]] = []
        for c in range(sets.shape[0]):
            if extent[c] <= 1.0:
                for k, members_k in enumerate(classes):
                    if members_k[0] >= 0 and np.all(np.abs(corner[members_k] - corner[c]).max(axis=1) >= 4):
                        members_k.append(c)
                        colour[c] = k
                        break
            if colour[c] < 0:
                classes.append([c] if extent[c] <= 1.0 else [-1])
                colour[c] = len(classes) - 1
        size = sets.shape[1]
        blocks = np.zeros((sets.shape[0], size, size))
        probe, product = wp.zeros_like(top.x), wp.zeros_like(top.x)
        for c in np.unique(colour):
            chosen = np.flatnonzero(colour == c)
            for k in range(size):
                rows = sets[chosen, k]
                live = rows >= 0
                if not live.any():
                    continue
                e = np.zeros(system.velocity_size, dtype=grid.dtype)
                e[rows[live]] = 1.0
                probe.assign(e)
                top.apply_A(probe, product)
                y = product.numpy().astype(np.float64)
                blocks[chosen[live], :, k] = np.where(used[chosen[live]], y[sets[chosen[live]]], 0.0)
        pad = ~used[:, :, None] | ~used[:, None, :]
        eye = np.broadcast_to(np.eye(size), blocks.shape)
        blocks = np.where(pad, eye, 0.5 * (blocks + blocks.transpose(0, 2, 1)))
        inverse = np.where(pad, 0.0, np.linalg.inv(blocks))
        n = system.velocity_size
        self._edge = dict(index=wp.array(sets, dtype=wp.int32, device=dev),
                          inverse=wp.array(inverse.astype(grid.dtype), dtype=sc, device=dev),
                          b=wp.zeros(n, dtype=sc, device=dev), x=wp.zeros(n, dtype=sc, device=dev),
                          sets=sets.shape[0])

    def _edge_solve(self, r: wp.array, x: wp.array, eb: dict | None = None) -> None:
        """x += B r, B the stiff-edge blocks' inverses, or ``eb``'s (a coarse level's pairs; device only: capturable)."""
        eb = self._edge if eb is None else eb
        tape.launch(MK.block_kernel(self.system.grid.scalar), dim=eb["sets"], inputs=[eb["index"], eb["inverse"], r, x],
                    device=self.system.grid.device)

    def _deflate(self, r: wp.array, x: wp.array, df: dict | None = None) -> None:
        """x += Z E⁻¹ Zᵀ r, Z the finest level's modes or ``df``'s (a coarse level's; device only: capturable)."""
        df = self._deflation if df is None else df
        sc, dev = self.system.grid.scalar, self.system.grid.device
        dense_matvec = MK.chebyshev_kernels(sc).dense_matvec
        dots, add = MK.mode_kernels(sc)
        entries = df["index"].shape[0]
        m = df["y"].shape[0]
        tape.run(df["c"].zero_)
        tape.launch(dots, dim=entries, inputs=[df["index"], df["body"], df["values"], r, df["c"]], device=dev)
        tape.launch(dense_matvec, dim=m, inputs=[df["E_inv"], df["c"], df["y"]], device=dev)  # y = E⁻¹ c
        tape.launch(add, dim=entries, inputs=[df["index"], df["body"], df["values"], df["y"], x], device=dev)

    def _velocity_solve(self) -> None:
        """levels[0].x ≈ A⁻¹ levels[0].b: one V-cycle between the deflation corrections when the problem has stiff
        bodies (Q = Z E⁻¹ Zᵀ), and those between the stiff-edge block corrections with ``edge_blocks``
        (:meth:`_wrapped`)."""
        self._wrapped(self.levels[0], self._deflation, self._edge, self._cycle)

    def _wrapped(self, level: _Level, deflation: dict | None, blocks: dict | None, inner) -> None:
        """level.x ≈ A⁻¹ level.b by ``inner`` between two deflation corrections by ``deflation``'s modes, and that
        between two block corrections by ``blocks``' inverses (each in :meth:`_corrected`'s pattern x₁ = Q b,
        x₂ = x₁ + M(b − A x₁), x = x₂ + Q(b − A x₂); either None: left out). The finest level's velocity solve and
        a coarse level's own corrections (``coarse_corrections``) alike (device only: capturable)."""
        def deflated() -> None:
            if deflation is None:
                inner()
            else:
                self._corrected(deflation, lambda r, x: self._deflate(r, x, deflation), inner, level)

        if blocks is None:
            deflated()
        else:
            self._corrected(blocks, lambda r, x: self._edge_solve(r, x, blocks), deflated, level)

    def _corrected(self, work: dict, correction, inner, level: _Level | None = None) -> None:
        """level.x ≈ A⁻¹ level.b (default levels[0]) by ``inner`` (a solve of that level) between two applications of
        ``correction`` (r, x: x += Q r): x₁ = Q b, x₂ = x₁ + inner(b − A x₁), x = x₂ + Q (b − A x₂); ``work``'s
        "b" and "x" hold b and the sum, level.b is b again on return (device only: capturable)."""
        top = self.levels[0] if level is None else level
        sc = self.system.grid.scalar
        b, x = work["b"], work["x"]
        tape.run(lambda: wp.copy(b, top.b))
        tape.run(x.zero_)
        correction(b, x)
        top.apply_A(x, top.b, alpha=-1.0, y=b, beta=1.0)
        inner()
        tape.launch(K.vector_kernels(sc).axpby, dim=top.x.shape[0], inputs=[sc(1.0), top.x, sc(1.0), x, x], device=top.x.device)
        top.apply_A(x, top.r, alpha=-1.0, y=b, beta=1.0)
        correction(top.r, x)
        tape.run(lambda: wp.copy(top.x, x))
        tape.run(lambda: wp.copy(top.b, b))

    # ------------------------------------------------------------------ cycle
    def _smooth(self, level: _Level, steps: int, zero_start: bool) -> None:
        """``steps`` Chebyshev iterations on A x = b, updating level.x."""
        if getattr(level, "coef", None) is not None:  # coefficients on the device (use_cuda_graph="solve")
            chebyshev_smooth(level, steps, zero_start)
            return
        sc = level.system.grid.scalar
        cheb = MK.chebyshev_kernels(sc)
        start, step = cheb.start, cheb.step
        dev = level.system.grid.device
        n = level.system.velocity_size
        theta = 0.5 * (level.lam_max + level.lam_min)
        delta = 0.5 * (level.lam_max - level.lam_min)
        sigma = theta / delta
        rho = 1.0 / sigma
        if zero_start:
            tape.run(lambda: wp.copy(level.r, level.b))
        else:
            level.apply_A(level.x, level.r, alpha=-1.0, y=level.b, beta=1.0)
        tape.launch(start, dim=n, inputs=[level.r, level.inv_diag, sc(1.0 / theta), level.d], device=dev)
        for _ in range(steps):
            rho_new = 1.0 / (2.0 * sigma - rho)
            if level.fused:  # the two launches below in one (:mod:`.fused`; not on a Galerkin level)
                fused_sweeps.chebyshev_step(level, rho_new * rho, 2.0 * rho_new / delta)
                rho = rho_new
                continue
            level.apply_A(level.d, level.r, alpha=-1.0, y=level.r, beta=1.0)  # r of x + d
            tape.launch(step, dim=n, inputs=[level.x, level.d, level.r, level.inv_diag, sc(rho_new * rho), sc(2.0 * rho_new / delta)], device=dev)
            rho = rho_new

    def _vcycle(self, index: int, zero_start: bool = True) -> None:
        """One cycle on level ``index`` for A x = b (from x = 0, or from the current x). A coarse level with its own
        corrections (``coarse_corrections``; from x = 0 only: a W-cycle's repeats are plain) runs its cycle
        between them as the finest level's velocity solve does: the pairs outside, the deflation inside."""
        level = self.levels[index]
        if index > 0 and zero_start and (level.deflation is not None or level.pairs is not None):
            self._wrapped(level, level.deflation, level.pairs, lambda: self._plain_vcycle(index))
            return
        self._plain_vcycle(index, zero_start)

    def _plain_vcycle(self, index: int, zero_start: bool = True) -> None:
        """:meth:`_vcycle` without the level's own corrections."""
        level = self.levels[index]
        grid = level.system.grid
        sc = grid.scalar
        if level.dense is not None and index == len(self.levels) - 1:
            tape.launch(MK.chebyshev_kernels(sc).dense_matvec, dim=level.system.velocity_size, inputs=[level.dense, level.b, level.x], device=grid.device)
            return
        if zero_start:
            tape.run(level.x.zero_)
        if index == len(self.levels) - 1:
            self._smooth(level, 8 * self.smoothing_steps, zero_start)
            return
        steps = min(self.smoothing_steps * self.smoothing_growth**index, 8 * self.smoothing_steps)
        self._smooth(level, steps, zero_start)
        level.apply_A(level.x, level.r, alpha=-1.0, y=level.b, beta=1.0)
        coarse = self.levels[index + 1]
        tape.run(coarse.b.zero_)
        transfer(level, coarse, restrict=True)
        self._vcycle(index + 1)
        for _ in range(self.cycle_index - 1):  # W-cycle: more coarse cycles from the current correction
            self._vcycle(index + 1, zero_start=False)
        transfer(level, coarse, restrict=False)
        self._smooth(level, steps, False)

    def _apply_fixed(self) -> None:
        """output = P⁻¹ input, on the fixed buffers (the part that is graph-captured)."""
        system = self.system
        dim, sc = system.dim, system.grid.scalar
        top = self.levels[0]
        nv = system.velocity_size
        p_in = self.input[nv:]
        p_out = self.output[nv:]
        if self._bfbt is not None:
            self._bfbt_apply(p_in, p_out)
        else:
            tape.launch(K.vector_kernels(sc).scale_into, dim=p_in.shape[0], inputs=[p_in, self.schur_inv.flatten(), p_out],
                        device=system.grid.device)
            if self._fssa_mode is not None:  # FSSA: c = zᵀ r_p, added below (.fssa_schur)
                self._fssa_mode.measure(p_in)
        # b = r_u − G p̂: the momentum rows of F_0 at zero velocity are −G p̂
        pressure = system.views(self.output)[dim]
        if self.augmentation != 0.0:  # L r = [r_u + γ h_min G r_p, r_p] first: b = r_u − G (p̂ − γ h_min r_p) (module doc)
            pressure = self._augmented_pressure(p_in, p_out)
        system._launch(self._zero_velocity(), 0.0, 1.0, self.input[:nv], 1.0, top.b, velocity_only=True, pressure=pressure)
        if self.inner_iterations <= 1:
            self._velocity_solve()
            out_v = self.output[:nv]
            tape.run(lambda: wp.copy(out_v, top.x))
        else:
            self._inner_cg(self.output[:nv])
        if self._fssa_mode is not None:  # FSSA's translation mode: p̂ += z c / E, v += u c / E (.fssa_schur)
            self._fssa_mode.add(p_out, self.output[:nv])

    def _inner_cg(self, x: wp.array, steps: int | None = None) -> None:
        """``steps`` (default ``inner_iterations``) steps of conjugate gradients on A x = b (b = levels[0].b), V-cycle
        preconditioned. Robust where single V-cycles are not (stiff inclusions, 3D jumps: the few
        slow modes of the cycle are what CG removes first); it is not a fixed linear map, which the
        flexible outer GMRES allows. The coefficients stay on the device
        (:func:`~warpmic._kernels.multigrid_kernels.cg_kernels`), so this is part of the captured
        application; ρ_new is computed into ρ's other buffer and the two swap roles each step."""
        top = self.levels[0]
        sc = self.system.grid.scalar
        dev = self.system.grid.device
        n = self.system.velocity_size
        step, direction = MK.cg_kernels(sc)
        if not hasattr(self, "_cg"):
            self._cg = [wp.zeros(n, dtype=sc, device=dev) for _ in range(4)]
            self._cg_scalars = [wp.zeros(1, dtype=sc, device=dev) for _ in range(3)]
        r, z, p, q = self._cg
        rho, rho_new, pq = self._cg_scalars
        inner = lambda a, b, out: tape.run(lambda: wp.utils.array_inner(a, b, out=out))  # noqa: E731
        tolerance = self.inner_tolerance  # None: the fixed, recordable count; else host reads of ‖r‖² each step
        solve = self._velocity_solve if tolerance is None else self._velocity_replayed
        tape.run(lambda: wp.copy(r, top.b))
        tape.run(x.zero_)
        if tolerance is not None:
            target = tolerance**2 * self._scaled_square(r, z, pq)
        solve()
        tape.run(lambda: wp.copy(p, top.x))
        inner(r, p, rho)
        steps = self.inner_iterations if steps is None else steps
        for k in range(steps):
            top.apply_A(p, q)
            inner(p, q, pq)
            tape.launch(step, dim=n, inputs=[rho, pq, p, q, x, r], device=dev)
            if k == steps - 1:
                break
            if tolerance is not None and not self._scaled_square(r, z, pq) > target:  # (NaN stops too: FGMRES sees it)
                break
            tape.run(lambda: wp.copy(top.b, r))
            solve()
            tape.run(lambda: wp.copy(z, top.x))
            inner(r, z, rho_new)
            tape.launch(direction, dim=n, inputs=[rho_new, rho, z, p], device=dev)
            rho, rho_new = rho_new, rho

    def _augmented_pressure(self, p_in: wp.array, p_out: wp.array) -> wp.array:
        """p̂ − γ h_min r_p at the cells (grid-shaped; device only: capturable)."""
        system = self.system
        if not hasattr(self, "_p_augmented"):
            self._p_augmented = system.grid.zeros("centers")
        sc = system.grid.scalar
        tape.launch(K.vector_kernels(sc).axpby, dim=p_in.shape[0], device=system.grid.device,
                    inputs=[sc(-self.augmentation / float(system.inv_hmin)), p_in, sc(1.0), p_out, self._p_augmented.flatten()])
        return self._p_augmented

    def _zero_velocity(self) -> wp.array:
        if not hasattr(self, "_zv"):
            self._zv = wp.zeros(self.system.velocity_size, dtype=self.system.grid.scalar, device=self.system.grid.device)
        return self._zv

    def _scaled_square(self, r: wp.array, work: wp.array, out: wp.array) -> float:
        """rᵀ D⁻¹ r on the fine level (D: the velocity block's diagonal; ``work`` and ``out`` scratch): the inner
        CG's stopping norm, in which a stiff body's rows (D ∝ η) weigh as much as the fluid's."""
        sc = self.system.grid.scalar
        top = self.levels[0]
        wp.launch(K.vector_kernels(sc).scale_into, dim=r.shape[0], inputs=[r, top.inv_diag, work], device=r.device)
        wp.utils.array_inner(r, work, out=out)
        return float(out.numpy()[0])

    def _velocity_replayed(self) -> None:
        """:meth:`_velocity_solve`, replayed from its own recording (CPU tape / CUDA graph; ``inner_tolerance``,
        whose CG loop reads the host between solves) and counted in ``velocity_solves``."""
        self.velocity_solves += 1
        self._recorded(self._velocity_solve, "_velocity_tape", "_velocity_graph")

    def _recorded(self, operation, tape_name: str, graph_name: str) -> None:
        """``operation()`` (a fixed launch sequence) recorded at its first call and replayed after: on the CPU
        as a tape (attribute ``tape_name``), on the GPU as a CUDA graph (``graph_name``; plain launches inside an
        outer capture or where capture failed). Refresh drops both recordings."""
        if self._use_tape:  # CPU: replay the recorded launches (module doc of ._tape)
            commands = getattr(self, tape_name)
            if commands is None:
                commands = []
                with tape.recording(commands):
                    operation()
                setattr(self, tape_name, commands)
            else:
                for command in commands:
                    command()
        elif self._use_graph and not self.system.grid.device.is_capturing:  # else: part of an outer capture
            if getattr(self, graph_name) is None:
                operation()  # load modules outside the capture
                try:
                    with wp.ScopedCapture(device=self.system.grid.device) as capture:
                        operation()
                    setattr(self, graph_name, capture.graph)
                except Exception as error:  # capture is an optimisation: fall back to plain launches
                    warnings.warn(f"multigrid: CUDA graph capture failed ({error}); launching kernels one by one")
                    self._use_graph = False
            if getattr(self, graph_name) is not None:
                wp.capture_launch(getattr(self, graph_name))
            else:
                operation()
        else:
            operation()

    @property
    def inner_iterations(self) -> int:
        """Velocity-block iterations per application: the option, or by default 4 when two or more
        stiff bodies are deflated (the deflated cycle inside CG; measured, module doc) and 1
        otherwise (one body: the deflated cycle alone is cheaper, sphere 32³ at 1e6: 23 iterations
        against 18 with CG at 5.5 times the cost per iteration). With ``inner_tolerance``: the cap of
        the inner CG (the option, default 50, at least 2: the application is not a fixed map)."""
        if self.inner_tolerance is not None:
            return max(2, 50 if self._inner_option is None else self._inner_option)
        if self._inner_option is not None:
            return self._inner_option
        return 4 if self._deflation is not None and self._deflation["bodies"] >= 2 else 1

    def apply(self, src: wp.array, dst: wp.array) -> None:
        """dst = P⁻¹ src."""
        wp.copy(self.input, src)
        if self.inner_tolerance is not None:  # host reads inside: plain launches around the replayed velocity solves
            self._apply_fixed()  # (counts its velocity solves itself)
        else:
            self._recorded(self._apply_fixed, "_tape", "_graph")
            self.velocity_solves += self.inner_iterations
        wp.copy(dst, self.output)


def fgmres(apply_K, apply_M, b: wp.array, x: wp.array, *, atol: float, restart: int, max_iterations: int,
           r0: float, history: list[float], flexible: bool = True, floor=None, workspace: dict | None = None,
           first_direction: wp.array | None = None, allreduce=None, gap_checks: bool = False) -> int:
    """Right-preconditioned GMRES(restart) for K x = b from x = 0 (x is overwritten).

    ``apply_K(src, dst)``: dst = K src; ``apply_M(src, dst)``: dst ≈ K⁻¹ src. ``flexible`` (FGMRES,
    Saad 1993) keeps the preconditioned vectors, so M may change between iterations; otherwise M
    must be a fixed linear map and the update is M (V y), one more application per restart, half the
    memory. Stops when the residual estimate (the true residual for right preconditioning) is
    ≤ ``atol``; appends ‖r‖/r0 per iteration. Returns the number of iterations.

    ``floor(x)``: the rounding floor of the residual near x. A cycle whose estimate improves by
    less than 1 % in 10 iterations restarts early, and a true residual at the floor ends the solve;
    the cycle after an early restart that was not at the floor runs its full length.

    ``first_direction`` (flexible only): the first search direction z₀ of the first cycle instead
    of M v₀, e.g. the previous time step's solution minus the start (an augmented warm start:
    the iterate minimises the residual over span{z₀, M v₁, ...}, so the old flow is used as far
    as it helps and never makes the start worse, unlike starting from it).

    ``allreduce(values)``: sums a numpy array of partial dot products over MPI ranks (the domain
    decomposition of :mod:`warpmic.parallel`, whose vectors hold zeros in their halos); None: one rank.

    ``gap_checks`` (flexible only): measure the true residual ‖b − K x_j‖ of the cycle's iterate each time the
    estimate falls a further factor √10 below 1e-2 of the cycle's start, and restart from that iterate once the true
    residual exceeds 1.5 × the estimate. In exact arithmetic the two are equal; in floating point they part where
    the products K z_j lose ε ‖|K| |z_j|‖ to cancellation, and stiff bodies make the preconditioned vectors large
    (Δη = 1e6: ‖z_j‖ ~ 1e3 from the Schur diagonal's η-scaled pressure, whose gradient the velocity part cancels), so
    the true residual of a cycle stops near 1e-6 while its estimate runs on to rtol (3D 16³, 8 sinkers: estimate
    4.8e-9, true 5e-7 after 21 iterations). Iterations past that point are lost; the restart's new basis, of vectors
    scaled to the small residual, carries the rest. A check costs one K product and x + Z y (no preconditioner
    application); the history's entry of a gap restart is the true residual.
    """
    if first_direction is not None and not flexible:
        raise ValueError("fgmres: first_direction needs the flexible variant")
    sc = b.dtype
    dev = b.device
    axpby = K.vector_kernels(sc).axpby
    dots, subtract = MK.gram_schmidt_kernels(sc)
    n = b.shape[0]
    chunk = MK.gs_chunk(sc)
    blocks = MK.gs_blocks(n, chunk)
    workspace = {} if workspace is None else workspace

    def buffer(name: str, shape) -> wp.array:  # kept across calls in ``workspace`` (a time loop's solves)
        a = workspace.get(name)
        if a is None or tuple(a.shape) != tuple(shape if isinstance(shape, tuple) else (shape,)) or a.dtype != sc:
            a = workspace[name] = wp.zeros(shape, dtype=sc, device=dev)  # zeros: 0·y terms must not meet NaN garbage
        return a

    gap_checks = bool(gap_checks) and flexible
    V = buffer("V", (restart + 1, n))  # the basis, one row per vector
    Z = buffer("Z", (restart if flexible else 1, n))
    w = buffer("w", n)
    sums = buffer("sums", restart + 2)  # h, ‖w‖² before, ‖w‖² after (read back after each pass)

    def orthogonalise(count: int) -> tuple[np.ndarray, float]:
        """w ⟂ V[:count] by classical Gram-Schmidt (one read of V and w for all dot products,
        one for the update), repeated once when w lost more than 1 − 1/√2 of its norm
        (Daniel et al. 1976: the second pass restores orthogonality to rounding). Returns the
        coefficients and ‖w‖ after; one host read per pass."""
        h = np.zeros(count)
        for _ in range(2):
            sums.zero_()
            wp.launch_tiled(dots, dim=[blocks], inputs=[V, w, count, chunk, sums], block_dim=MK.GS_TILE, device=dev)
            if allreduce is not None:  # the coefficients summed over the ranks before the update uses them
                sums.assign(allreduce(sums.numpy()))
            wp.launch(subtract, dim=n, inputs=[V, sums, count, w], device=dev)
            wp.utils.array_inner(w, w, out=sums[count + 1: count + 2])
            values = sums.numpy().astype(np.float64)
            if allreduce is not None:
                values[count + 1] = allreduce(values[count + 1: count + 2])[0]
            h += values[:count]
            before, after = values[count], values[count + 1]
            if not (after < 0.5 * before):
                break
        return h, math.sqrt(max(after, 0.0))

    def dot(a: wp.array) -> float:
        value = float(wp.utils.array_inner(a, a))
        return value if allreduce is None else float(allreduce(np.array([value]))[0])

    x.zero_()
    r = V[0]
    wp.copy(r, b)
    beta = math.sqrt(dot(r))
    total = 0
    early_restarts = floor is not None
    while beta > atol and total < max_iterations:
        wp.launch(axpby, dim=n, inputs=[sc(1.0 / beta), r, sc(0.0), r, V[0]], device=dev)
        H = np.zeros((restart + 1, restart))
        cs, sn = np.zeros(restart), np.zeros(restart)
        g = np.zeros(restart + 1)
        g[0] = beta
        g_hist = [beta]
        k = 0
        check_below = 1.0e-2 * beta  # gap_checks: the estimate at which the true residual is measured next
        gap = False
        for j in range(restart):
            z = Z[j] if flexible else Z[0]
            if j == 0 and first_direction is not None:
                wp.copy(z, first_direction)
                first_direction = None  # the first cycle only
            else:
                apply_M(V[j], z)
            apply_K(z, w)
            h, norm = orthogonalise(j + 1)
            H[: j + 1, j] = h
            H[j + 1, j] = norm
            if H[j + 1, j] > 0.0:
                wp.launch(axpby, dim=n, inputs=[sc(1.0 / H[j + 1, j]), w, sc(0.0), w, V[j + 1]], device=dev)
            givens(H, cs, sn, g, j)  # the previous rotations on the new column, and its own
            k = j + 1
            total += 1
            res = abs(g[j + 1])
            history.append(res / r0)
            if not math.isfinite(res) or res <= atol or total >= max_iterations or H[j + 1, j] == 0.0:
                break
            if early_restarts and j >= 10 and res > 0.99 * g_hist[j - 10]:
                break  # stagnating: look at the true residual, which may be at the rounding floor
            g_hist.append(res)
            if gap_checks and res <= check_below and j + 1 < restart:
                check_below = res / math.sqrt(10.0)
                true = _trial_residual(x, H, g, k, Z, w, b, apply_K, buffer("trial", n), dot, axpby)
                if true > 1.5 * res:  # rounding has parted the estimate from the iterate: restart from it
                    wp.copy(x, workspace["trial"])
                    wp.copy(V[0], w)
                    beta, gap = true, True
                    history[-1] = true / r0
                    break
        if gap:
            r = V[0]
        else:
            y = np.linalg.solve(np.triu(H[:k, :k]), g[:k]) if k > 0 else np.zeros(0)
            if not np.all(np.isfinite(y)):
                break
            correct(x, y, V, Z, w, apply_M, flexible)  # x += Z y, or M (V y)
            apply_K(x, w)  # restart from the true residual
            r = V[0]
            wp.launch(axpby, dim=n, inputs=[sc(1.0), b, sc(-1.0), w, r], device=dev)
            beta = math.sqrt(dot(r))
        if not math.isfinite(beta):
            break
        if floor is not None and beta <= floor(x):
            break
        # after a stagnation restart that was not at the floor, give the next cycle its full length
        # (GMRES plateaus before stiff-inclusion modes are resolved); a gap restart keeps the setting
        if not gap:
            early_restarts = floor is not None and not (k < restart and res > atol and total < max_iterations and early_restarts)
    return total


def _trial_residual(x: wp.array, H: np.ndarray, g: np.ndarray, k: int, Z: wp.array, w: wp.array, b: wp.array,
                    apply_K, trial: wp.array, dot, axpby) -> float:
    """fgmres' gap check: trial = x + Z[:k] y_k (the cycle's current iterate), w = b − K trial; returns ‖w‖."""
    sc = b.dtype
    y = np.linalg.solve(np.triu(H[:k, :k]), g[:k])
    wp.copy(trial, x)
    combine(Z, y, trial)
    apply_K(trial, w)
    wp.launch(axpby, dim=b.shape[0], inputs=[sc(1.0), b, sc(-1.0), w, w], device=b.device)
    return math.sqrt(dot(w))


def default_restart(size: int, itemsize: int, *, flexible: bool = False, budget_bytes: float = 24.0e9) -> int:
    """The restart length whose Krylov vectors fit ``budget_bytes`` (24 GB: under a third of an
    H100; flexible GMRES keeps two vectors per iteration), between 20 and 100."""
    per_iteration = size * itemsize * (2 if flexible else 1)
    return int(min(100, max(20, budget_bytes // per_iteration)))


_PRECONDITIONER_OPTIONS = ("smoothing_steps", "coarsest_size", "viscosity_mean", "cycle", "chebyshev_interval",
                           "eigen_iterations", "inner_iterations", "smoothing_growth", "deflate", "use_cuda_graph",
                           "precision", "fused", "reuse_tolerance", "schur", "schur_cycles", "schur_fssa", "edge_blocks",
                           "coarse", "augmentation", "inner_tolerance", "coarse_corrections")


def preconditioner_options(options: dict) -> dict:
    """The entries of ``options`` (solve_stokes' keyword options) that configure the V-cycle."""
    return {k: options[k] for k in _PRECONDITIONER_OPTIONS if k in options}


def solve_multigrid(system: StokesSystem, x: wp.array, *, r0: float, rtol: float, max_iterations: int | None = None,
                    restart: int | None = None, preconditioner: MultigridPreconditioner | None = None,
                    gram_schmidt: str = "classical", check_every: int = 1, gap_checks: bool | None = None,
                    **options) -> tuple[int, list[float], str | None]:
    """FGMRES + V-cycle (module doc) from x: x ← x + δ, K δ = F(x). ``options``: those of
    :class:`MultigridPreconditioner` (ignored when a built ``preconditioner`` is passed).
    A vector left in ``preconditioner.workspace["direction"]`` is this solve's first search
    direction (:func:`fgmres`' ``first_direction``; the outer iteration is then flexible), taken
    out of the workspace by this call. ``gram_schmidt``: ``"classical"`` (:func:`fgmres`) or
    ``"delayed"`` (DCGS2, :func:`.krylov.fgmres`: two passes over the basis per iteration).
    ``check_every`` > 1 (classical only): the FGMRES scalars stay on the device and the host checks
    convergence once per block of that many iterations (:func:`.krylov.fgmres_blocked`: the same
    iterates bit for bit on the CPU); with ``use_cuda_graph="solve"`` each block is one CUDA graph
    (default 10 iterations a block). ``gap_checks`` (classical, ``check_every=1``, flexible outer iterations):
    restart a cycle whose true residual has parted from its estimate (:func:`fgmres`; refused elsewhere by name); the
    default None turns them on where ``coarse="auto"`` runs its Galerkin levels (two or more stiff bodies) and the
    FGMRES is the host-checked classical one (8 sinkers 128³: 26 → 25 iterations at the rounding floor, the tail
    that rounding slows), off elsewhere."""
    from . import krylov

    if gram_schmidt not in krylov.GRAM_SCHMIDT:
        raise ValueError(f"gram_schmidt must be one of {krylov.GRAM_SCHMIDT}, got {gram_schmidt!r}")
    unknown = set(options) - set(_PRECONDITIONER_OPTIONS)
    if unknown:
        raise TypeError(f"unknown multigrid option(s) {sorted(unknown)}; expected {_PRECONDITIONER_OPTIONS + ('restart',)}")
    # stiff 3D inclusions take a few hundred (32³, 1e6 block: 292), smooth problems 10-40
    max_iterations = 500 if max_iterations is None else int(max_iterations)
    if preconditioner is None:
        preconditioner = MultigridPreconditioner(system, **options)
    inner_iterations = preconditioner.inner_iterations
    work = preconditioner.workspace
    if "b" not in work or work["b"].shape[0] != system.size:
        work.update(b=system.zeros(), delta=system.zeros(), full=system.zeros())
    b, delta, full = work["b"], work["delta"], work["full"]
    direction = work.pop("direction", None)
    system.residual(x, b)
    history = [1.0]
    apply_K = lambda src, dst: system.apply(src, dst, dst, 1.0, 0.0)  # noqa: E731
    # flexible: a nonlinear preconditioner (inner CG), a given first direction, or one rounded to
    # float32 (GMRES's final M (V y) would not reproduce the M v_j of the Arnoldi steps below ~1e-7)
    flexible = inner_iterations > 1 or direction is not None or getattr(preconditioner, "rounded", False)
    if restart is None:
        restart = default_restart(system.size, np.dtype(system.grid.dtype).itemsize, flexible=flexible)
    axpby = K.vector_kernels(system.grid.scalar).axpby
    one = system.grid.scalar(1.0)

    def floor(d: wp.array) -> float:
        wp.launch(axpby, dim=system.size, inputs=[one, d, one, x, full], device=system.grid.device)
        return system.rounding_floor(full)

    outer = fgmres if gram_schmidt == "classical" else krylov.fgmres
    blocked = krylov.blocked_options(system, preconditioner, gram_schmidt, check_every, options.get("use_cuda_graph", True))
    if gap_checks not in (True, False, None):
        raise ValueError(f"gap_checks must be True, False or None, got {gap_checks!r}")
    if gap_checks is None:  # the many-body default's (coarse="auto" with its Galerkin levels), where it can run
        gap_checks = (preconditioner.coarse == "auto" and preconditioner._galerkin is not None and not blocked
                      and gram_schmidt == "classical")
    if gap_checks and (blocked or gram_schmidt != "classical"):
        raise ValueError("gap_checks needs gram_schmidt='classical' and check_every=1 (the host-checked FGMRES)")
    if gap_checks:
        outer = functools.partial(fgmres, gap_checks=True)
    if blocked:
        outer = functools.partial(krylov.fgmres_blocked, **blocked)
    iterations = outer(apply_K, preconditioner.apply, b, delta, atol=0.5 * rtol * r0, restart=min(restart, max_iterations),
                        max_iterations=max_iterations, r0=r0, history=history, flexible=flexible, floor=floor,
                        workspace=work, first_direction=direction)
    sc = system.grid.scalar
    wp.launch(K.vector_kernels(sc).axpby, dim=system.size, inputs=[sc(1.0), delta, sc(1.0), x, x], device=system.grid.device)
    reason = None
    if not all(math.isfinite(h) for h in history):
        reason = "the residual became NaN or infinite"
    elif history[-1] > 0.5 * rtol and iterations >= max_iterations:
        reason = f"reached max_iterations = {max_iterations}"
    elif history[-1] > 0.5 * rtol:
        reason = "stagnated (restarts stopped improving the true residual)"
    return iterations, history, reason
