"""Multigrid on the multi-sinker family (issue 16): iterations and seconds against Δη and sinker count.

For each dimension, grid size, number of sinkers (:class:`warpmic.analytical.MultiSinker`: random
non-overlapping circles / spheres, η = Δη inside and 1 outside, ρ = 1 inside, free slip, unit box)
and viscosity contrast Δη, one ``wm.solve_stokes`` per method to rtol 1e-8 (or the rounding floor,
which stiff sinkers raise above 1e-8: the row says so), timed after a warm-up solve (compilation
outside the clock):

- ``multigrid``: the default options (deflated V-cycle inside 4 CG iterations where there are
  stiff inclusions; :mod:`warpmic.stokes.multigrid`);
- ``multigrid_plain``: the previous default (one plain V-cycle per FGMRES iteration,
  ``deflate=False, inner_iterations=1``), for the before/after table (8 sinkers only unless
  ``--all-plain``: it fails after 500 iterations from Δη = 1e4 on);
- ``multigrid_wbfbt`` / ``multigrid_lsc``: the default with the BFBT Schur approximation
  (``schur="wbfbt"``: w = √η_eff, Rudi et al. 2017; ``"lsc"``: w = diag A), 4 pressure V-cycles
  per Poisson solve (``schur_cycles=4``; :mod:`warpmic.stokes.pressure_multigrid`);
- ``multigrid_mixed``: the default with its V-cycle in float32 (``precision="mixed"``; Krylov, deflation
  and Schur scaling in float64), for ``--methods multigrid,multigrid_mixed`` (issue 17, point 1);
- ``multigrid_edge`` / ``multigrid_noedge``: with / without the stiff-edge blocks (``edge_blocks``,
  the default since session 8: exact 2 × 2 solves on the node pairs that a staircase's convex-corner
  stiff edges couple; :func:`warpmic.stokes.multigrid.stiff_edge_sets`);
- ``multigrid_galerkin``: the default with Galerkin coarse operators R A P instead of rediscretised
  ones (``coarse="galerkin"``, :mod:`warpmic.stokes.galerkin`; session 9); ``multigrid_rt0``: the same with the
  Raviart-Thomas prolongation and restriction (``coarse="galerkin_rt0"``; session 10), ``multigrid_rt0_al3`` plus
  ``augmentation=3``;
- ``multigrid_al1`` / ``multigrid_al3``: the default with the augmented-Lagrangian velocity blocks,
  ``augmentation`` γ = 1 / 3 (A + γ G diag(η_n) Gᵀ on every level, Schur diagonal Ŝ⁻¹ − γ h_min; session 10);
- ``multigrid_gap`` / ``multigrid_rt0_gap``: the default / RT0 levels with ``gap_checks=True`` (FGMRES cycles restarted
  where rounding parts the true residual from the estimate; session 11); ``multigrid_rt0_tol1`` / ``_tol2`` / ``_tol3``:
  RT0 levels, gap checks and the inner CG to ``inner_tolerance`` 1e-1 / 1e-2 / 1e-3 (D⁻¹-weighted residual, capped at
  50 steps) instead of 4 fixed steps. Every row records ``velocity_solves`` (the preconditioner's count of deflated
  V-cycles with their corrections: the inner work that a count of outer iterations hides);
- ``multigrid_rt0_cc`` / ``multigrid_galerkin_cc``: RT0 / multilinear Galerkin levels with each coarse level's own body
  deflation and strong pairs (``coarse_corrections=True``, :mod:`warpmic.stokes.level_corrections`; session 12);
  ``multigrid`` is since then ``coarse="auto"`` (these RT0 levels, and gap checks, with two or more bodies) and
  ``multigrid_rediscretised`` the rediscretised levels everywhere (the default until session 12);
- ``direct``: scipy's sparse LU, where it fits (2D up to 256², 3D up to 24³), the reference for
  the velocity error ``err_v`` = max |v − v_direct| / max |v_direct| of each iterative row.

A failed solve (``StokesError``) is a row with ``converged = False`` and its iteration count.
Results: ``benchmarks/results/multisinker_<device>_<dtype>_<date>.csv`` / ``.json`` (metadata:
device, warp version, dtype, date, source) and ``.png`` (iterations against Δη, one line per
sinker count and method, a panel per dimension and size).

    python benchmarks/multisinker.py [--device cpu|cuda] [--quick] [--methods multigrid,multigrid_plain]
    python benchmarks/multisinker.py --device cuda --gpu     # the lead's H100 run (sizes below)
    python benchmarks/multisinker.py --device cuda --sphere-sizes 32,64,128,256 --suffix _sphere
    python benchmarks/multisinker.py --refresh-sizes 32,64 --suffix _refresh
    python benchmarks/multisinker.py --methods multigrid,multigrid_lsc --cases 2:64:8:1e6,3:16:8:1e6 --suffix _schur

``--sphere-sizes``: the sinking sphere (one body, Δη = 1e6; ``--sphere-means staircase,harmonic``: the
sampled sphere of ``benchmarks/stokes.py`` and the volume-fraction smoothed one of
``benchmarks/sphere_reference.py``) with the default multigrid, iterations, seconds and sinking speed per
size (about 2 minutes on an H100 to 256³, most of it the host-side volume fractions and coefficients).
``--sphere-cost``: each sphere row also times a multigrid build, a refresh and one application
(:func:`preconditioner_cost`). ``--refresh-sizes``: the cost of a multigrid refresh in a Picard-like loop, ``reuse_setup`` off and on
(:func:`refresh_rows`).

CPU default (2 cores, about 5 minutes): 2D 64² for 1-32 sinkers at Δη = 1, 1e2, 1e4, 1e6, 1e8
and 2D 128² / 3D 16³ at 8 sinkers. ``--quick``: 2D 64², 8 sinkers, Δη = 1e4 and 1e6 (a smoke
run, under a minute). ``--gpu``: Δη = 1e2, 1e4, 1e6, 1e8 for 8 sinkers at 2D 128² and 3D 32³, for
4, 8, 16, 32 sinkers at 2D 512², for 4, 8, 16 at 3D 64³, plus 3D 128³ with 8 sinkers at 1e6; the old
default at 8 sinkers (estimated 3 minutes on an H100, most of it the old default's failures).
"""

from __future__ import annotations

import argparse
import csv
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
from _common import metadata, write_json  # noqa: E402

RESULTS = ROOT / "benchmarks" / "results"
METHOD_OPTIONS = {
    "multigrid": dict(method="multigrid"),
    "multigrid_plain": dict(method="multigrid", deflate=False, inner_iterations=1),
    "multigrid_mixed": dict(method="multigrid", precision="mixed"),
    "multigrid_wbfbt": dict(method="multigrid", schur="wbfbt", schur_cycles=4),  # w-BFBT Schur (session 7)
    "multigrid_lsc": dict(method="multigrid", schur="lsc", schur_cycles=4),  # BFBT scaled by diag A
    "multigrid_edge": dict(method="multigrid", edge_blocks=True),  # stiff-edge blocks (session 8; the default)
    "multigrid_noedge": dict(method="multigrid", edge_blocks=False),  # the session-7 default
    "multigrid_galerkin": dict(method="multigrid", coarse="galerkin"),  # Galerkin coarse levels R A P (session 9)
    # the augmented-Lagrangian velocity blocks A + γ G diag(η_n) Gᵀ with the shifted Schur diagonal (session 10)
    "multigrid_al1": dict(method="multigrid", augmentation=1.0),
    "multigrid_al3": dict(method="multigrid", augmentation=3.0),
    # Galerkin coarse levels with the divergence-preserving Raviart-Thomas transfers (session 10, round 2)
    "multigrid_rt0": dict(method="multigrid", coarse="galerkin_rt0"),
    "multigrid_rt0_al3": dict(method="multigrid", coarse="galerkin_rt0", augmentation=3.0),
    # session 11: FGMRES cycles restarted where rounding parts the true residual from the estimate (gap_checks),
    # and the inner CG to a relative tolerance instead of 4 fixed steps (inner_tolerance, capped at 50)
    "multigrid_gap": dict(method="multigrid", gap_checks=True),
    "multigrid_rt0_gap": dict(method="multigrid", coarse="galerkin_rt0", gap_checks=True),
    "multigrid_rt0_tol1": dict(method="multigrid", coarse="galerkin_rt0", gap_checks=True, inner_tolerance=1e-1),
    "multigrid_rt0_tol2": dict(method="multigrid", coarse="galerkin_rt0", gap_checks=True, inner_tolerance=1e-2),
    "multigrid_rt0_tol3": dict(method="multigrid", coarse="galerkin_rt0", gap_checks=True, inner_tolerance=1e-3),
    # session 12: the coarse Galerkin levels' own bodies (carried down) and strong pairs (coarse_corrections); the
    # default since (coarse="auto": these levels with two or more deflated bodies), and the rediscretised levels
    "multigrid_rt0_cc": dict(method="multigrid", coarse="galerkin_rt0", coarse_corrections=True),
    "multigrid_rediscretised": dict(method="multigrid", coarse="rediscretised"),
    "multigrid_galerkin_cc": dict(method="multigrid", coarse="galerkin", coarse_corrections=True),
    "direct": dict(method="direct"),
}
RADIUS = {2: 0.05, 3: 0.075}  # 6.4 cells at 128², 2.4 cells at 32³


def _direct_fits(dim: int, n: int) -> bool:
    return n <= (256 if dim == 2 else 24)


def solve_case(dim: int, n: int, count: int, contrast: float, method: str, device, dtype, *, rtol: float = 1e-8,
               max_iterations: int = 500, seed: int = 0, restart: int | None = None):
    """One solve: (row dict, solution or None). ``restart``: the FGMRES restart length (default: what
    24 GB hold, at most 100; 3D 128³ in float64 holds 13.5 GB of Krylov vectors at 100, more than a
    shared 23 GB CPU host gives: ``--restart 48`` changes nothing where a solve needs fewer iterations)."""
    import warnings

    scene = MultiSinker(dim, count, contrast=contrast, radius=RADIUS[dim], seed=seed)
    grid = wm.Grid((n,) * dim, (1.0,) * dim, device=device, dtype=dtype)
    options = dict(METHOD_OPTIONS[method])
    if options["method"] != "direct":
        options["max_iterations"] = max_iterations
        if restart is not None:
            options["restart"] = restart
    row = dict(dim=dim, n=n, sinkers=count, contrast=contrast, method=method, restart=restart or "")
    start = time.perf_counter()
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", wm.stokes.StokesFloorWarning)
            solver = wm.StokesSolver(grid, rtol=rtol, **options)  # solve_stokes' steps, keeping the preconditioner
            sol = solver.solve(scene.viscosity, density=scene.density)
        # velocity solves (deflated V-cycles with their corrections) applied by the FGMRES: the inner work
        row["velocity_solves"] = getattr(getattr(solver, "preconditioner", None), "velocity_solves", "")
        row.update(converged=True, iterations=sol.iterations, seconds=sol.seconds, residual=sol.residual,
                   stop=sol.stop_reason, **reach_counts(sol.residuals), load=os.getloadavg()[0])
        return row, sol
    except wm.StokesError as error:
        row.update(converged=False, iterations=error.iterations, seconds=time.perf_counter() - start,
                   residual=error.residuals[-1], stop="failed", **reach_counts(error.residuals), load=os.getloadavg()[0])
        return row, None


def reach_counts(residuals, thresholds=(1e-4, 1e-6)) -> dict:
    """The first iteration whose relative residual ‖r‖/‖b‖ is at or below each threshold (-1: never), from
    a solve's residual history: a count that the rounding floor (where a stiff field raises it above
    rtol) does not move."""
    history = np.asarray(residuals, dtype=float)
    return {f"it_{t:.0e}": int(np.argmax(history <= t)) if np.any(history <= t) else -1 for t in thresholds}


def velocity_error(sol, ref) -> float:
    return max(float(np.abs(a.numpy() - b.numpy()).max() / np.abs(b.numpy()).max())
               for a, b in zip(sol.velocity.fields, ref.velocity.fields))


def cases(args) -> list[tuple[int, int, int, float]]:
    if args.cases:  # "dim:n:count:contrast,..."
        return [(int(d), int(n), int(k), float(c)) for d, n, k, c in (item.split(":") for item in args.cases.split(","))]
    if args.quick:
        return [(2, 64, 8, c) for c in (1e4, 1e6)]
    if args.gpu:
        contrasts = (1e2, 1e4, 1e6, 1e8)
        out = [(2, 128, 8, c) for c in contrasts] + [(3, 32, 8, c) for c in contrasts]
        out += [(2, 512, k, c) for k in (4, 8, 16, 32) for c in contrasts]
        out += [(3, 64, k, c) for k in (4, 8, 16) for c in contrasts]
        return out + [(3, 128, 8, 1e6)]
    out = [(2, 64, k, c) for k in (1, 4, 8, 16, 32) for c in (1.0, 1e2, 1e4, 1e6, 1e8)]
    out += [(2, 128, 8, c) for c in (1e2, 1e4, 1e6, 1e8)]
    out += [(3, 16, 8, c) for c in (1e2, 1e4, 1e6)]
    return out


def run(args) -> list[dict]:
    device = wp.get_device(args.device)
    dtype = np.float64 if args.dtype == "float64" else np.float32
    methods = args.methods.split(",")
    for dim in (2, 3):  # warm-up: compile every kernel outside the clock
        for method in methods:
            solve_case(dim, 8, 1, 1e4, method, device, dtype)
    rows = []
    for dim, n, count, contrast in cases(args):
        ref = None
        if _direct_fits(dim, n) and device.is_cpu or (_direct_fits(dim, n) and args.error_on_gpu):
            ref_row, ref = solve_case(dim, n, count, contrast, "direct", device, dtype)
            rows.append(ref_row)
            _print(ref_row)
        for method in methods:
            if method == "multigrid_plain" and not args.all_plain and count != 8:
                continue  # the previous default fails after 500 iterations from 1e4 on: one count for the table
            row, sol = solve_case(dim, n, count, contrast, method, device, dtype, restart=args.restart)
            row["err_v"] = velocity_error(sol, ref) if sol is not None and ref is not None else float("nan")
            rows.append(row)
            _print(row)
    return rows


def sphere_rows(args) -> list[dict]:
    """The 3D sinking sphere (one stiff body, Δη = 1e6; :func:`sphere_reference.sphere_fields`) at
    ``--sphere-sizes`` for each of ``--sphere-means`` (``staircase``: every coefficient location inside
    or out, benchmarks/stokes.py's sphere; ``harmonic``: the volume-fraction-smoothed sphere of
    benchmarks/sphere_reference.py): iterations of the default against the grid (issue 16: at most
    2 more per doubling), seconds, and the φ-weighted sinking speed. ``--sphere-options``: a JSON list
    of multigrid option sets to compare (default ``[{}]``, the defaults); each row also records the
    iterations to reach 1e-4 and 1e-6."""
    import json
    import warnings

    from sphere_reference import sinking_speed, sphere_fields

    device = wp.get_device(args.device)
    dtype = np.float64 if args.dtype == "float64" else np.float32
    option_sets = json.loads(args.sphere_options) if args.sphere_options else [{}]
    rows = []
    for options in option_sets:
        warm = wm.Grid((8,) * 3, (1.0,) * 3, device=device, dtype=dtype)  # compile outside the timed solves
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            wm.solve_stokes(warm, method="multigrid", rtol=1e-3, viscosity=sphere_fields(warm, "staircase")[0],
                            density=1.0, gravity=(0.0, 0.0, -1.0), **dict(dict(coarsest_size=50), **options))
        for mean in args.sphere_means.split(","):
            for n in (int(v) for v in args.sphere_sizes.split(",")):
                grid = wm.Grid((n,) * 3, (1.0,) * 3, device=device, dtype=dtype)
                viscosity, density, phi_z = sphere_fields(grid, mean)
                base = dict(dim=3, n=n, sinkers=1, contrast=1e6, method=f"multigrid_sphere_{mean}", err_v=float("nan"),
                            options=json.dumps(options))
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore", wm.stokes.StokesFloorWarning)
                    try:
                        solver = wm.StokesSolver(grid, method="multigrid", rtol=1e-8, gravity=(0.0, 0.0, -1.0), **options)
                        sol = solver.solve(viscosity, density=density)  # (solve_stokes, keeping the preconditioner)
                    except wm.StokesError as error:
                        row = dict(base, converged=False, iterations=error.iterations, seconds=float("nan"),
                                   residual=error.residuals[-1], stop="failed")
                        rows.append(row)
                        _print(row)
                        continue
                    except (RuntimeError, ValueError) as error:  # a device allocation or an index range that does not fit (256³)
                        row = dict(base, converged=False, iterations=-1, seconds=float("nan"), residual=float("nan"),
                                   stop=f"error: {str(error)[:80]}")
                        rows.append(row)
                        _print(row)
                        continue
                row = dict(base, converged=True, iterations=sol.iterations, seconds=sol.seconds, residual=sol.residual,
                           stop=sol.stop_reason, speed=sinking_speed(sol, phi_z), **reach_counts(sol.residuals),
                           velocity_solves=solver.preconditioner.velocity_solves)
                if args.sphere_cost:
                    row.update(preconditioner_cost(grid, viscosity, density, options))
                rows.append(row)
                _print(row)
    return rows


def preconditioner_cost(grid, viscosity, density, options: dict, *, applications: int = 5) -> dict:
    """Seconds of one multigrid refresh (the set-up a solve and a time step pay; the hierarchy built
    and compiled before) and milliseconds per preconditioner application (synchronised), for
    ``--sphere-cost``: which part of a solve the option changes."""
    from warpmic.stokes.multigrid import MultigridPreconditioner, preconditioner_options
    from warpmic.stokes.system import StokesSystem

    system = StokesSystem(grid, viscosity, density=density, gravity=(0.0, 0.0, -1.0))
    start = time.perf_counter()
    pre = MultigridPreconditioner(system, **preconditioner_options(options))
    wp.synchronize_device(grid.device)
    build = time.perf_counter() - start
    start = time.perf_counter()
    pre.refresh()
    wp.synchronize_device(grid.device)
    refresh = time.perf_counter() - start
    src, dst = system.zeros(), system.zeros()
    src.assign(np.random.default_rng(0).standard_normal(system.size).astype(np.dtype(grid.dtype)))
    pre.apply(src, dst)  # capture / record
    wp.synchronize_device(grid.device)
    start = time.perf_counter()
    for _ in range(applications):
        pre.apply(src, dst)
    wp.synchronize_device(grid.device)
    return dict(build_s=build, refresh_s=refresh, apply_ms=1e3 * (time.perf_counter() - start) / applications)


def refresh_rows(args) -> list[dict]:
    """The multigrid refresh of a Picard loop (issue 16): 2D, 8 sinkers at Δη = 1e4, solved once,
    then 6 updates of η × (1 + 0.02 k sin(7x + 3y)), k = 1 … 6 (2 % steps, what late Picard
    iterations do), each refreshed and solved, with ``reuse_setup`` off (every refresh inverts the
    coarsest block, sets the deflation up and runs 20 power iterations per level: the behaviour
    before it existed) and on. Seconds of each refresh and solve, iterations, and how often the
    coarsest block was inverted."""
    import warnings

    from warpmic.stokes.multigrid import solve_multigrid

    device = wp.get_device(args.device)
    dtype = np.float64 if args.dtype == "float64" else np.float32
    rows = []
    for n in (int(v) for v in args.refresh_sizes.split(",")):
        scene = MultiSinker(2, 8, contrast=1e4, radius=RADIUS[2], seed=0)
        for reuse in (False, True):
            grid = wm.Grid((n, n), (1.0, 1.0), device=device, dtype=dtype)
            solver = wm.StokesSolver(grid, method="multigrid", rtol=1e-8)
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", wm.stokes.StokesFloorWarning)
                solver.solve(scene.viscosity, density=scene.density)
                system, pc = solver.system, solver.preconditioner
                for k in range(1, 7):
                    visc = lambda x, y, a=0.02 * k: scene.viscosity(x, y) * (1.0 + a * np.sin(7.0 * x + 3.0 * y))  # noqa: E731
                    system.update(visc, density=scene.density)
                    wp.synchronize_device(device)
                    t0 = time.perf_counter()
                    pc.refresh(reuse=reuse)
                    wp.synchronize_device(device)
                    refresh = time.perf_counter() - t0
                    x = system.initial_guess()
                    r = system.zeros()
                    system.residual(x, r)
                    t0 = time.perf_counter()
                    iterations, history, _ = solve_multigrid(system, x, r0=system.norm(r), rtol=1e-8, preconditioner=pc)
                    wp.synchronize_device(device)
                    row = dict(dim=2, n=n, sinkers=8, contrast=1e4, method=f"refresh_reuse_{reuse}", converged=True,
                               iterations=iterations, seconds=time.perf_counter() - t0, refresh_seconds=refresh,
                               residual=history[-1], stop="rtol", step=k, inversions=pc.inversions)
                    rows.append(row)
                    print(f"n={n} reuse={reuse} k={k} refresh {refresh:.3f} s solve {row['seconds']:.2f} s "
                          f"it={iterations} inversions={pc.inversions}", flush=True)
    return rows


def _print(row: dict) -> None:
    print(f"{row['dim']}D n={row['n']:4d} sinkers={row['sinkers']:2d} Δη={row['contrast']:.0e} {row['method']:16s} "
          f"it={row['iterations']:4d} t={row['seconds']:7.2f}s res={row['residual']:.1e} {row['stop']:14s} "
          f"err_v={row.get('err_v', float('nan')):.1e} {row.get('it_1e-04', '')} {row.get('it_1e-06', '')} "
          f"{row.get('options', '')} vs={row.get('velocity_solves', '')}", flush=True)


def write(rows: list[dict], args) -> Path:
    device = wp.get_device(args.device)
    name = "cpu" if device.is_cpu else device.name.replace(" ", "_")
    stem = RESULTS / f"multisinker_{name}_{args.dtype}_{datetime.date.today().isoformat()}{args.suffix}"
    meta = metadata(device)
    meta.update(dtype=args.dtype, rtol=1e-8, radius=RADIUS)
    keys = ["dim", "n", "sinkers", "contrast", "method", "converged", "iterations", "seconds", "residual", "stop", "err_v",
            "speed", "options", "it_1e-04", "it_1e-06", "load", "restart", "step", "refresh_seconds", "inversions",
            "velocity_solves"]
    with open(stem.with_suffix(".csv"), "w", newline="") as f:
        for k, v in meta.items():
            f.write(f"# {k}: {v}\n")
        w = csv.DictWriter(f, fieldnames=keys, extrasaction="ignore")
        w.writeheader()
        for r in rows:
            w.writerow({k: r.get(k, "") for k in keys})
    write_json(stem.with_suffix(".json"), dict(meta=meta, rows=rows))
    _plot(rows, stem.with_suffix(".png"))
    return stem


def _plot(rows: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    panels = sorted({(r["dim"], r["n"]) for r in rows if r["method"] in ("multigrid", "multigrid_plain")})
    if any(r["method"].startswith("refresh") for r in rows):
        return  # --refresh-sizes: a table, no plot
    if not panels:  # --sphere-sizes: iterations against the grid
        fig, ax = plt.subplots(figsize=(4.5, 3.8))
        for key in dict.fromkeys((r["method"], r.get("options", "{}")) for r in rows):
            sel = [r for r in rows if (r["method"], r.get("options", "{}")) == key]
            ax.plot([r["n"] for r in sel], [r["iterations"] for r in sel], "-o",
                    label=f"{key[0].replace('multigrid_sphere_', '')} {key[1]}")
        ax.legend(fontsize=6)
        ax.set_xscale("log", base=2)
        ax.set_xlabel("cells per axis")
        ax.set_ylabel("FGMRES iterations")
        ax.set_title("3D sinking sphere, Δη = 1e6")
        fig.tight_layout()
        fig.savefig(path, dpi=120)
        plt.close(fig)
        return
    fig, axes = plt.subplots(1, len(panels), figsize=(4.5 * len(panels), 3.8), squeeze=False)
    for ax, (dim, n) in zip(axes[0], panels):
        sel = [r for r in rows if (r["dim"], r["n"]) == (dim, n) and r["method"] != "direct"]
        for method, style in (("multigrid", "-o"), ("multigrid_plain", "--x")):
            for count in sorted({r["sinkers"] for r in sel}):
                pts = sorted((r["contrast"], r["iterations"], r["converged"]) for r in sel
                             if r["method"] == method and r["sinkers"] == count)
                if not pts:
                    continue
                c, it, ok = zip(*pts)
                line, = ax.plot(c, it, style, label=f"{method} {count}")
                bad = [(ci, ii) for ci, ii, oi in pts if not oi]
                if bad:
                    ax.plot(*zip(*bad), "rs", mfc="none", ms=10)
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel("Δη")
        ax.set_ylabel("FGMRES iterations")
        ax.set_title(f"{dim}D {n}^{dim} (red square: failed)")
        ax.legend(fontsize=6)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--dtype", default="float64", choices=("float64", "float32"))
    parser.add_argument("--quick", action="store_true", help="smoke run: 2D 64², 8 sinkers, Δη 1e4 and 1e6")
    parser.add_argument("--gpu", action="store_true", help="the GPU sizes (module doc)")
    parser.add_argument("--methods", default="multigrid,multigrid_plain")
    parser.add_argument("--cases", default=None, help='instead of the size sets: "dim:n:sinkers:contrast,...", e.g. 2:64:8:1e6')
    parser.add_argument("--all-plain", action="store_true", help="multigrid_plain for every sinker count (default: 8 only)")
    parser.add_argument("--error-on-gpu", action="store_true", help="also the direct reference on a CUDA device")
    parser.add_argument("--sphere-sizes", default=None, help="instead: the sinking sphere at these cube sizes, e.g. 32,64,128")
    parser.add_argument("--sphere-options", default=None,
                        help='with --sphere-sizes: JSON list of multigrid option sets, e.g. \'[{}, {"eigen_iterations": 60}]\'')
    parser.add_argument("--sphere-means", default="staircase,harmonic",
                        help="with --sphere-sizes: staircase (sampled) and/or harmonic (volume-fraction smoothed) spheres")
    parser.add_argument("--sphere-cost", action="store_true",
                        help="with --sphere-sizes: also time one preconditioner build, refresh and application per row")
    parser.add_argument("--refresh-sizes", default=None,
                        help="instead: the refresh cost of a Picard-like loop at these 2D sizes, e.g. 32,64")
    parser.add_argument("--suffix", default="", help="appended to the result files' names")
    parser.add_argument("--restart", type=int, default=None,
                        help="the multigrid FGMRES restart length (default: the memory rule, at most 100)")
    args = parser.parse_args()
    rows = refresh_rows(args) if args.refresh_sizes else sphere_rows(args) if args.sphere_sizes else run(args)
    stem = write(rows, args)
    print(f"wrote {stem}.csv/.json/.png")


if __name__ == "__main__":
    main()
