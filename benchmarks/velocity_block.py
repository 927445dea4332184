"""The velocity block of the 3D multi-sinker Stokes problem alone (issue 16, session 11 diagnosis).

For the 8-sinker scene of ``benchmarks/multisinker.py`` (Δη = 1e6, radius 0.075, seed 0) at each n³ it
builds the library's ``MultigridPreconditioner`` (``--coarse``, default ``galerkin_rt0``; the deflation
and stiff-edge blocks as the solver builds them) and reports, with f the momentum part of the system's
right-hand side (the sinkers' buoyancy; A the velocity block):

- ``levels`` / ``coarsest``: the hierarchy's cells per level and the coarsest velocity size (dense or smoothed);
- ``cg_1e-6`` / ``cg_1e-8``: CG iterations on A u = f preconditioned by one application of the
  library's velocity solve M (``_velocity_solve``: edge blocks around the deflated V-cycle), to a relative
  residual ‖f − A u‖/‖f‖ of 1e-6 / 1e-8 (one M per iteration);
- ``rho_first`` / ``rho_asym``: the stationary iteration u ← u + M (f − A u): the residual ratio of its first
  application and the geometric mean over applications 6-12 (the asymptotic contraction per V-cycle);
- ``vcycle_s``: seconds per application of M (median of the stationary iterations);
- ``lam``: each level's λ_max(D⁻¹A) estimate (``eigen_iterations`` power iterations), which the Chebyshev
  smoother's interval scales.

``--modes``: where the error of 25 stationary applications lies (:func:`error_classes`: far from the bodies, near,
on their faces, inside; shares of ‖e‖² and of the energy).

``--outer``: also the outer FGMRES count of the whole Stokes solve when each preconditioner application solves
the velocity block by this CG to ``--inner-rtol`` (default 1e-8: near exact), against the library's configuration
(4 fixed CG steps) on the same system, with the V-cycles each took. That splits the velocity part of the outer
count's growth from the Schur part.

    python benchmarks/velocity_block.py --sizes 32,64 [--coarse galerkin_rt0] [--outer] [--suffix _s11_x]
    python benchmarks/velocity_block.py --sizes 32 --cycle W --smoothing-growth 2   # other cycles
    python benchmarks/velocity_block.py --sizes 64 --eigen-iterations 60 --chebyshev-interval 0.05,1.3

Results: ``benchmarks/results/velocity_block_<device>_<dtype>_<date><suffix>.csv/.json``.
"""

from __future__ import annotations

import argparse
import datetime
import os
import sys
import time
from pathlib import Path

import numpy as np
import warp as wp

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

import warpmic as wm  # noqa: E402
from warpmic.analytical import MultiSinker  # noqa: E402
from warpmic.stokes.multigrid import MultigridPreconditioner, solve_multigrid  # noqa: E402
from warpmic.stokes.system import StokesSystem  # noqa: E402
from _common import device_tag, metadata, write_table  # noqa: E402
from multisinker import RADIUS, reach_counts  # noqa: E402

RESULTS = ROOT / "benchmarks" / "results"


def build_system(n: int, device, *, count: int = 8, contrast: float = 1e6, seed: int = 0) -> StokesSystem:
    scene = MultiSinker(3, count, contrast=contrast, radius=RADIUS[3], seed=seed)
    grid = wm.Grid((n,) * 3, (1.0,) * 3, device=device, dtype=np.float64)
    return StokesSystem(grid, scene.viscosity, density=scene.density, gravity=(0.0, 0.0, -1.0))


class _Vectors:
    """Host-driven vector algebra on one device (diagnosis only: a host read per dot product)."""

    def __init__(self, system: StokesSystem) -> None:
        from warpmic._kernels import stokes_kernels as K

        self.sc, self.dev = system.grid.scalar, system.grid.device
        self.axpby = K.vector_kernels(self.sc).axpby
        self.out = wp.zeros(1, dtype=self.sc, device=self.dev)

    def dot(self, a: wp.array, b: wp.array) -> float:
        wp.utils.array_inner(a, b, out=self.out)
        return float(self.out.numpy()[0])

    def lin(self, alpha: float, x: wp.array, beta: float, y: wp.array, out: wp.array) -> None:
        """out = α x + β y."""
        wp.launch(self.axpby, dim=x.shape[0], inputs=[self.sc(alpha), x, self.sc(beta), y, out], device=self.dev)


def apply_m(mg: MultigridPreconditioner, r: wp.array, z: wp.array) -> None:
    """z = M r, M the library's velocity solve (one edge-block / deflated V-cycle)."""
    top = mg.levels[0]
    wp.copy(top.b, r)
    mg._velocity_solve()
    wp.copy(z, top.x)


def pcg(mg: MultigridPreconditioner, f: wp.array, u: wp.array, *, rtol: float, max_iterations: int = 200,
        ops: _Vectors | None = None) -> tuple[int, list[float]]:
    """CG on A u = f from u = 0, preconditioned by :func:`apply_m`: (iterations, ‖r_k‖/‖f‖ history)."""
    ops = ops or _Vectors(mg.system)
    top = mg.levels[0]
    r, z, p, q = (wp.zeros_like(f) for _ in range(4))
    u.zero_()
    wp.copy(r, f)
    norm = np.sqrt(ops.dot(f, f))
    history = [1.0]
    if norm == 0.0:
        return 0, history
    apply_m(mg, r, z)
    wp.copy(p, z)
    rz = ops.dot(r, z)
    for k in range(1, max_iterations + 1):
        top.apply_A(p, q)
        alpha = rz / ops.dot(p, q)
        ops.lin(alpha, p, 1.0, u, u)
        ops.lin(-alpha, q, 1.0, r, r)
        history.append(np.sqrt(ops.dot(r, r)) / norm)
        if history[-1] <= rtol:
            return k, history
        apply_m(mg, r, z)
        rz, rz_old = ops.dot(r, z), rz
        ops.lin(1.0, z, rz / rz_old, p, p)
    return max_iterations, history


def stationary(mg: MultigridPreconditioner, f: wp.array, *, steps: int = 12) -> tuple[list[float], list[float]]:
    """u ← u + M (f − A u) from u = 0: (residual ratios per application, seconds per application)."""
    ops = _Vectors(mg.system)
    top = mg.levels[0]
    u, r, z = (wp.zeros_like(f) for _ in range(3))
    wp.copy(r, f)
    last = np.sqrt(ops.dot(r, r))
    ratios, seconds = [], []
    for _ in range(steps):
        t0 = time.perf_counter()
        apply_m(mg, r, z)
        wp.synchronize_device(ops.dev)
        seconds.append(time.perf_counter() - t0)
        ops.lin(1.0, z, 1.0, u, u)
        top.apply_A(u, r, alpha=-1.0, y=f, beta=1.0)
        now = np.sqrt(ops.dot(r, r))
        ratios.append(now / last)
        last = now
    return ratios, seconds


class ToleranceInner(MultigridPreconditioner):
    """The library's preconditioner with its velocity block solved by :func:`pcg` to ``inner_rtol`` in each
    application (host-driven: no tape, no graph)."""

    def __init__(self, system, *, inner_rtol: float, **options) -> None:
        self.inner_rtol = float(inner_rtol)
        self.vcycles = 0
        super().__init__(system, use_cuda_graph=False, inner_iterations=2, **options)

    def _inner_cg(self, x: wp.array, steps: int | None = None) -> None:
        if not hasattr(self, "_f"):
            self._f = wp.zeros_like(x)
            self._ops = _Vectors(self.system)
        wp.copy(self._f, self.levels[0].b)
        k, _ = pcg(self, self._f, x, rtol=self.inner_rtol, ops=self._ops)
        self.vcycles += k + 1


def outer_solve(system: StokesSystem, preconditioner: MultigridPreconditioner, *, rtol: float = 1e-8,
                restart: int = 48) -> tuple[int, list[float], float]:
    x = system.initial_guess()
    r = system.zeros()
    system.residual(x, r)
    r0 = system.norm(r)
    t0 = time.perf_counter()
    iterations, history, _ = solve_multigrid(system, x, r0=r0, rtol=rtol, max_iterations=300, restart=restart,
                                             preconditioner=preconditioner)
    return iterations, history, time.perf_counter() - t0


def error_classes(mg: MultigridPreconditioner, f: wp.array, *, steps: int = 25) -> list[dict]:
    """Where the error of ``steps`` stationary applications (:func:`stationary`'s iteration) lies: against u* (CG to
    1e-12), per class of velocity node (far from the stiff cells, within 3 cells, within 1, on a face between a stiff
    and a soft cell, inside): the node count, the share of ‖e‖² and of eᵀAe (summed e_i (Ae)_i), and the rms e."""
    from scipy.ndimage import binary_dilation

    system, top = mg.system, mg.levels[0]
    ops = _Vectors(system)
    exact = wp.zeros_like(f)
    pcg(mg, f, exact, rtol=1e-12, max_iterations=400, ops=ops)
    u, r, z = (wp.zeros_like(f) for _ in range(3))
    wp.copy(r, f)
    for _ in range(steps):
        apply_m(mg, r, z)
        ops.lin(1.0, z, 1.0, u, u)
        top.apply_A(u, r, alpha=-1.0, y=f, beta=1.0)
    error = wp.zeros_like(f)
    ops.lin(1.0, exact, -1.0, u, error)
    action = wp.zeros_like(f)
    top.apply_A(error, action)
    e, ae = error.numpy(), action.numpy()
    eta = system.eta_np["centers"]
    stiff = eta > np.sqrt(eta.min() * eta.max())
    marks = [(binary_dilation(stiff, iterations=3), 1), (binary_dilation(stiff, iterations=1), 2)]
    classes = []
    for d in range(3):
        shape = system.shapes[d]

        def faces(mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:  # the cells on either side of each d-face
            padded = np.pad(mask, [(1, 1) if a == d else (0, 0) for a in range(3)])
            return np.take(padded, range(shape[d]), axis=d), np.take(padded, range(1, shape[d] + 1), axis=d)

        c = np.zeros(shape, dtype=int)
        for mask, value in marks:
            lo, hi = faces(mask)
            c[lo | hi] = value
        lo, hi = faces(stiff)
        c[lo ^ hi], c[lo & hi] = 3, 4
        classes.append(c.ravel())
    classes = np.concatenate(classes)
    names = ("far", "within 3 cells", "within 1 cell", "stiff-soft face", "inside")
    return [dict(cls=name, nodes=int((classes == k).sum()), e2=float((e[classes == k] ** 2).sum() / (e**2).sum()),
                 energy=float((e * ae)[classes == k].sum() / (e * ae).sum()),
                 rms=float(np.sqrt((e[classes == k] ** 2).mean()))) for k, name in enumerate(names)]


def first_reach(history, threshold: float) -> int:
    """The first iteration at or below ``threshold`` (-1: never): multisinker.py's :func:`reach_counts`."""
    return reach_counts(history, (threshold,))[f"it_{threshold:.0e}"]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--sizes", default="32,64")
    parser.add_argument("--coarse", default="galerkin_rt0")
    parser.add_argument("--cycle", default="V")
    parser.add_argument("--smoothing-steps", type=int, default=4)
    parser.add_argument("--smoothing-growth", type=int, default=1)
    parser.add_argument("--coarsest-size", type=int, default=1500)
    parser.add_argument("--eigen-iterations", type=int, default=20)
    parser.add_argument("--chebyshev-interval", default="0.05,1.15")
    parser.add_argument("--outer", action="store_true", help="the outer count with a near-exact velocity solve")
    parser.add_argument("--inner-rtol", type=float, default=1e-8)
    parser.add_argument("--library-outer", action="store_true", help="with --outer: also the library's 4-step inner CG")
    parser.add_argument("--modes", action="store_true", help="where the error of 25 stationary applications lies")
    parser.add_argument("--suffix", default="")
    args = parser.parse_args()
    wp.init()
    device = wp.get_device(args.device)
    options = dict(coarse=args.coarse, cycle=args.cycle, smoothing_steps=args.smoothing_steps,
                   smoothing_growth=args.smoothing_growth, coarsest_size=args.coarsest_size,
                   eigen_iterations=args.eigen_iterations,
                   chebyshev_interval=tuple(float(c) for c in args.chebyshev_interval.split(",")))
    rows = []
    for n in (int(s) for s in args.sizes.split(",")):
        system = build_system(n, device)
        nv = system.velocity_size
        b = system.zeros()
        system.residual(system.initial_guess(), b)
        f = wp.clone(b[:nv])
        t0 = time.perf_counter()
        mg = MultigridPreconditioner(system, use_cuda_graph=False, **options)
        setup = time.perf_counter() - t0
        levels = "/".join("x".join(str(c) for c in level.system.grid.cells) for level in mg.levels)
        coarsest = mg.levels[-1]
        u = wp.zeros_like(f)
        t0 = time.perf_counter()
        its, history = pcg(mg, f, u, rtol=1e-8)
        cg_seconds = time.perf_counter() - t0
        ratios, seconds = stationary(mg, f)
        row = dict(n=n, **options, levels=levels, coarsest=coarsest.system.velocity_size,
                   coarsest_dense=coarsest.dense is not None, deflated_bodies=(mg._deflation or {}).get("bodies", 0),
                   edge_sets=(mg._edge or {}).get("sets", 0), setup_s=setup,
                   lam=" ".join(f"{level.lam_max / mg.chebyshev_interval[1]:.3f}" for level in mg.levels),
                   **{"cg_1e-6": first_reach(history, 1e-6), "cg_1e-8": its}, cg_s=cg_seconds,
                   rho_first=ratios[0], rho_asym=float(np.exp(np.mean(np.log(ratios[5:])))),
                   vcycle_s=float(np.median(seconds)), load=os.getloadavg()[0])
        print({k: v for k, v in row.items()}, flush=True)
        print("  cg history", " ".join(f"{h:.1e}" for h in history), flush=True)
        print("  stationary ratios", " ".join(f"{q:.3f}" for q in ratios), flush=True)
        if args.modes:
            for c in error_classes(mg, f):
                print(f"  error {c['cls']:16s} nodes {c['nodes']:8d} |e|² {c['e2']:.3f} eᵀAe {c['energy']:.3f} "
                      f"rms {c['rms']:.2e}", flush=True)
                row[f"e2_{c['cls'].replace(' ', '_')}"] = c["e2"]
                row[f"energy_{c['cls'].replace(' ', '_')}"] = c["energy"]
        if args.outer:
            del mg
            pc = ToleranceInner(system, inner_rtol=args.inner_rtol, **options)
            outer, hist, secs = outer_solve(system, pc)
            row.update(outer_exact=outer, outer_exact_1e6=first_reach(hist, 1e-6), outer_exact_vcycles=pc.vcycles,
                       outer_exact_s=secs, inner_rtol=args.inner_rtol)
            print(f"  outer with inner CG to {args.inner_rtol:g}: {outer} ({first_reach(hist, 1e-6)} to 1e-6), "
                  f"{pc.vcycles} V-cycles, {secs:.1f} s", flush=True)
            del pc
            if args.library_outer:
                pc = MultigridPreconditioner(system, **options)
                outer, hist, secs = outer_solve(system, pc)
                row.update(outer_library=outer, outer_library_1e6=first_reach(hist, 1e-6), outer_library_s=secs,
                           outer_library_inner=pc.inner_iterations)
                print(f"  outer library: {outer} ({first_reach(hist, 1e-6)}), {secs:.1f} s", flush=True)
                del pc
        rows.append(row)
        meta = metadata(device)
        meta.update(dtype="float64", scene="3D 8 sinkers, radius 0.075, seed 0, contrast 1e6")
        date = datetime.date.today().isoformat()
        fields = list(dict.fromkeys(k for r in rows for k in r))
        write_table(str(RESULTS / f"velocity_block_{device_tag(meta)}_float64_{date}{args.suffix}"), rows, meta, fields)


if __name__ == "__main__":
    main()
