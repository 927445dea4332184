"""Thermal convection benchmarks: Blankenbach et al. (1989) Nu and v_rms against grid size and run time,
and the hot-blob marker transfer comparison (values vs increments vs subgrid diffusion).

Blankenbach: for each case and grid (``examples/thermal_convection.py``, run to steady state), Nu
(top) and v_rms against the references of /work/shared/REFERENCES.md, the observed order
p = log2(|e_h| / |e_h/2|) of successive grids, and Richardson extrapolation of the two finest
grids, X_R = X_h/2 + (X_h/2 − X_h) / (2^p − 1), with the theoretical p = 2 (``*_richardson``) and the
order the three finest grids show by themselves, p = log2(|X_2 − X_1| / |X_3 − X_2|)
(``*_richardson_self``, where there are three grids and 0.5 < p < 4). Run time is wall time
from the first step to steady state (kernels compiled beforehand by a warm-up model).

Blob (``examples/hot_blob.py``): a Gaussian (σ0 = 0.04, κ = 1e-4) carried by rigid rotation (ω = 2π) for one
turn; the marker error max|T_m − T_exact| and peak for each transfer (exact: the rotating, widening Gaussian).

``--continuation``: each finer grid of a case starts from the coarser grid's last nodal T (multilinear): the
steady state does not depend on the start, and the finer grid then only relaxes the O(h²) difference
instead of repeating the whole transient (``start`` and ``seconds_total``, with the coarser runs, say so).
``--max-seconds``: a wall-time budget per run (a run stopped by it is reported ``steady = False``).

Busse (``--busse 12,16``): the 3D case 1a of Busse et al. (1994), the scene's ``busse1a`` (rigid top and
bottom), to steady state; each row also says whether the flow kept the bimodal cell (``pattern``).
Stage cost (``--stage-cost``): time per step of the temperature stage against the Stokes solve of the same
step (``wm.Model(profile=True)``), Blankenbach 1a at ``--cost-2d`` (1024²) and Busse 1a at ``--cost-3d``
(128 along z: 128 × 80 × 128) from a developed cell (perturbation 0.2), after ``--cost-warmup`` steps.

Results: ``benchmarks/results/thermal_blankenbach_<cases>_<device>_<dtype>_<date>.csv/.json`` and ``.png``
(relative error against run time), ``thermal_busse1a_*``, ``thermal_stage_cost_*``,
``thermal_blob_<device>_<dtype>_<date>.json``.

    python3 benchmarks/thermal.py [--device cpu|cuda] [--cases 1a,1b,1c,2a] [--cells 32,64] [--continuation]
                                  [--busse 12,16] [--stage-cost] [--quick] [--blob]

CPU (2 shared cores): ``--cases 1a --cells 32,64`` takes several minutes; 3D and 1c are for the GPU
(``--busse 8 --max-steps 20`` and ``--stage-cost --cost-2d 32 --cost-3d 8`` are CPU smoke runs). Kernels for
the GPU can be compiled beforehand without one: ``WARP_CACHE_PATH=... python3 benchmarks/cuda_precompile.py
script benchmarks/thermal.py --device cpu --cases 1a,2a --cells 8 --max-steps 3 --window 2 --busse 4
--stage-cost --cost-2d 8 --cost-3d 4 --cost-steps 1 --cost-warmup 1 --results /tmp/thermal_precompile``.
Eulerian reference (``--eulerian 1c=32,64,128``, ``--busse-eulerian 16,20,24``; :class:`EulerianConvection`): the
scene's grid and Stokes operator without markers, backward Euler on the nodes to max|∂T/∂t| < 1e-5, CPU only
(scipy LU); its steady T (``*_<n>_T.npz``) starts MIC runs with ``--start-file`` (2D) / ``--busse-start-file``
(3D), which then relax only the difference of the two discretisations instead of the whole transient (1c's
takes thousands of steps of Δt ≈ 1e-5, Busse's t ≈ 5 at Δt ≈ 4e-4). CPU: 1c at 32²-128² in 2.5 min, Busse 1a at
16-24 cells in 2-25 min (load 10-16).

GPU (the lead's run, < 5 min together with these timeouts, in priority order; ~18 ms a 2D step at 32²-128²,
latency-bound; the start files are in benchmarks/results/):

    timeout 70 python3 benchmarks/thermal.py --device cuda --no-blankenbach --stage-cost
    timeout 90 python3 benchmarks/thermal.py --device cuda --cases 2a --cells 64,128 --continuation --steady 1e-3 --span 0.004 \
        --max-seconds 35 --start-file benchmarks/results/thermal_2a_eulerian_cpu_float64_2026-12-16_s8_order4_64_T.npz \
        --tag _gpu_from_eulerian_o4
    timeout 70 python3 benchmarks/thermal.py --device cuda --cases 1c --cells 128,256 --continuation --steady 1e-3 --max-seconds 25 \
        --start-file benchmarks/results/thermal_1c_eulerian_cpu_float64_2026-12-16_s8_order4_128_T.npz --tag _gpu_from_eulerian_o4
    timeout 70 python3 benchmarks/thermal.py --device cuda --no-blankenbach --busse 32 --busse-start continuation --busse-span 0.15 \
        --steady 1e-3 --max-seconds 55 --tag _gpu \
        --busse-start-file benchmarks/results/thermal_busse1a_eulerian_cpu_float64_2026-12-16_24_T.npz

(70 + 90 + 70 + 70 s at most; a run stopped by ``--max-seconds`` is reported ``steady = False`` with its last window
means. ``--busse 24,32`` adds 70 s at 24 cells. Since session 8 the 2D runs start from the fourth-order Eulerian states
(``--eulerian-order 4``), the nearer the references. CPU smoke runs of the same commands: ``--device cpu --cells 8,16
--max-steps 20`` (2a 74 s, 1c 31 s at load 9), ``--busse 4 --max-steps 5`` (34 s), ``--stage-cost --cost-2d 16 --cost-3d 4
--cost-steps 1 --cost-warmup 1`` (17 s).)

Earlier commands (published starts, long transients): ``--cases 1b,1c --cells 32,64,128 --continuation``,
``--cases 1a --cells 64 --courants 0.5,1,2,4`` (the dt part, ~75 s).

``--courants``: the time-step study, each case at the first size once per C (``thermal_courant_*``).

``--summary a.csv,b.csv,...``: one table and plot of earlier result files (Eulerian and MIC rows by case and grid,
orders, Richardson; ``thermal_blankenbach_summary_*``); session 7's is built from the files its results README lists.
2a on the Eulerian reference: ``--eulerian-centres`` (η at the centres from the corners: geometric, arithmetic,
harmonic, cell mean), ``--eulerian-advection flux`` (∇·(vT) instead of v·∇T), ``--eulerian-refactor 20`` (the
LU every 20 steps, GMRES between; for 128²). ``--log-every 100``: window means of Nu and v_rms while a MIC run goes.

``--eulerian-order 4`` (session 8): the reference's temperature equation by fourth-order central differences
(:func:`advection_diffusion_operator`, :func:`faces_to_nodes`; Stokes, η and buoyancy unchanged); its rows add the
fourth-order wall gradient ``nusselt_fourth`` (top) and ``nusselt_fourth_bottom``. ``--eulerian-continuation``: each
finer grid from the coarser one's steady T. The session-8 table (CPU, ~15 min at load 9):

    python3 benchmarks/thermal.py --no-blankenbach --eulerian 2a=32,48,64,96 --eulerian-order 4 --eulerian-continuation \
        --eulerian-start-file benchmarks/results/thermal_2a_eulerian_cpu_float64_2026-12-16_64_T.npz --eulerian-tol 1e-4 \
        --eulerian-refactor 20 --eulerian-steps 1000 --tag _s8_order4
    python3 benchmarks/thermal.py --no-blankenbach --eulerian 1b=32,64,128 --eulerian 1c=32,64,128 --eulerian-order 4 \
        --eulerian-continuation --tag _s8_order4

and ``--summary <the CSVs>`` gathers it (method ``eulerian-o4``, with X + a h² + b h⁴ through three grids,
:func:`richardson_two_term`, as ``*_richardson_24_error``).
"""

from __future__ import annotations

import argparse
import datetime
import math
import os
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from _common import ROOT, device_tag, load_scene, metadata, write_json, write_table  # noqa: E402

import warpmic as wm  # noqa: E402

RESULTS = ROOT / "benchmarks" / "results"


def richardson(coarse: float, fine: float, order: float, ratio: float = 2.0) -> float:
    """X_R = X_f + (X_f − X_c) / (r^p − 1), r = h_c / h_f."""
    return fine + (fine - coarse) / (ratio**order - 1.0)


def richardson_two_term(h: tuple[float, float, float], x: tuple[float, float, float]) -> float:
    """X of X_h = X + a h² + b h⁴ through three grids (the limit where two error terms of known orders 2 and 4
    add: ``EulerianConvection(order=4)``, whose temperature scheme is fourth order and its Stokes part and wall
    Nu second): the solution of the 3 × 3 system [1, h_i², h_i⁴] (X, a, b) = X_i."""
    A = np.array([[1.0, hi**2, hi**4] for hi in h])
    return float(np.linalg.solve(A, np.asarray(x, dtype=np.float64))[0])


def self_order(h: tuple[float, float, float], x: tuple[float, float, float]) -> float:
    """The order p of three grids h1 > h2 > h3 alone: (X2 − X1) / (X3 − X2) = (h1^p − h2^p) / (h2^p − h3^p)
    (p = log2 of the difference ratio when h halves), by bisection on p in (0.1, 8); nan without a root."""
    d1, d2 = x[1] - x[0], x[2] - x[1]
    if d1 == 0 or d2 == 0 or d1 * d2 < 0:
        return math.nan
    target = d1 / d2

    def f(p: float) -> float:
        return (h[0] ** p - h[1] ** p) / (h[1] ** p - h[2] ** p) - target

    lo, hi = 0.1, 8.0
    if f(lo) * f(hi) > 0:
        return math.nan
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if f(lo) * f(mid) <= 0:
            hi = mid
        else:
            lo = mid
    return 0.5 * (lo + hi)


def steady_field(model):
    """T(x, y[, z]) of a model's nodal temperature (multilinear), to start a finer grid from."""
    from scipy.interpolate import RegularGridInterpolator

    grid = model.grid
    f = RegularGridInterpolator(grid.coordinates("nodes"), model.temperature.numpy(), bounds_error=False, fill_value=None)
    return lambda *x: f(np.stack([np.clip(c, lo, hi) for c, lo, hi in zip(x, grid.origin, grid.upper)], axis=-1))


def case_cells(args, case: str) -> list[int]:
    return args.case_cells.get(case, args.cells)


def thermal_options(args) -> dict | None:
    """The temperature cycle's T⁰ scatter (``--scatter``, ``--debias-weight``) and ``--diffusion-order``, None for
    the defaults."""
    options = {}
    if args.scatter is not None:
        options["scatter"] = args.scatter
    if args.debias_weight is not None:
        options["debias_weight"] = args.debias_weight
    if args.wall_relaxation:
        options["wall_relaxation"] = True
    if args.diffusion_order != 2:
        options["diffusion_order"] = args.diffusion_order
    if args.fixed_wall_rows is not None:
        options["fixed_wall_rows"] = args.fixed_wall_rows
    if args.buoyancy is not None:
        options["buoyancy"] = args.buoyancy
    return options or None


def blankenbach(args, meta) -> list[dict]:
    scene = load_scene("thermal_convection")
    stokes = {} if args.stokes is None else {"method": args.stokes}
    if args.stokes_rtol is not None:
        stokes["rtol"] = args.stokes_rtol
    stokes = stokes or None
    # warm-up: compile every kernel of the step outside the timed runs
    for case in args.cases:
        scene.run(scene.build(case, 8, device=args.device, stokes=stokes, thermal=thermal_options(args)), steps=3,
                  case=case)
    rows = []
    for case in args.cases:
        ref = scene.CASES[case]
        previous, total = None, 0.0
        for n in case_cells(args, case):
            # --continuation: a finer grid starts from the coarser grid's steady temperature (the steady
            # state does not depend on the start; the fine grid only relaxes the O(h²) difference)
            initial = steady_field(previous) if args.continuation and previous is not None else None
            if previous is None and args.start_file:
                initial = field_from_file(args.start_file)
            model = scene.build(case, n, device=args.device, per_cell=args.per_cell, courant=args.courant, stokes=stokes,
                                initial=initial, viscosity_average=args.viscosity_average,
                                thermal=thermal_options(args))
            s = scene.run(model, steady=args.steady, window=args.window, steps=args.max_steps, case=case,
                          max_seconds=args.max_seconds, span=args.span, log_every=args.log_every)
            total += s["seconds"]
            row = {k: s[k] for k in ("case", "steps", "time", "steady", "seconds", "cpu_seconds", "nusselt", "nusselt_bottom", "vrms",
                                     "nusselt_error", "vrms_error", "markers_per_cell", "courant",
                                     "nusselt_step_std", "vrms_step_std", "stokes_iterations_mean", "span")}
            row["cells"] = n
            row["viscosity_average"] = model.viscosity_average
            row["scatter"], row["debias_weight"] = model.thermal.scatter, model.thermal.debias_weight
            row["wall_relaxation"] = model.thermal.wall_relaxation
            row["diffusion_order"] = model.thermal.solver.diffusion_order
            row["buoyancy"] = model.thermal.buoyancy
            row["start"] = ("published T0" if initial is None else f"the {previous.grid.cells[-1]}² run's last T"
                            if previous is not None else Path(args.start_file).name)
            row["seconds_total"] = total  # with the coarser runs this one started from
            row["nusselt_reference"], row["vrms_reference"] = ref["nusselt"], ref["vrms"]
            rows.append(row)
            save(args, meta, rows)
            print(f"{case} {n}² (from {row['start']}): {s['steps']} steps, {s['seconds']:.1f} s, steady {s['steady']}: "
                  f"Nu {s['nusselt']:.5f} ({100 * s['nusselt_error']:+.3f} %), v_rms {s['vrms']:.4f} "
                  f"({100 * s['vrms_error']:+.3f} %)", flush=True)
            previous = model
        mine = [r for r in rows if r["case"] == case]
        # orders against the reference, p = log(|e_c| / |e_f|) / log(h_c / h_f) (log2 where h halves)
        for a, b in zip(mine, mine[1:]):
            ratio = b["cells"] / a["cells"]
            for key in ("nusselt", "vrms"):
                ea, eb = abs(a[key + "_error"]), abs(b[key + "_error"])
                b[key + "_order"] = math.log(ea / eb) / math.log(ratio) if ea > 0 and eb > 0 else math.nan
                b[key + "_richardson"] = richardson(a[key], b[key], 2.0, ratio)
                b[key + "_richardson_error"] = b[key + "_richardson"] / b[key + "_reference"] - 1.0
        # with three grids, the order from the grids alone (no reference; self_order)
        for a, b, c in zip(mine, mine[1:], mine[2:]):
            for key in ("nusselt", "vrms"):
                p = self_order((1.0 / a["cells"], 1.0 / b["cells"], 1.0 / c["cells"]), (a[key], b[key], c[key]))
                c[key + "_order_self"] = p
                ok = 0.5 < p < 4.0
                c[key + "_richardson_self"] = richardson(b[key], c[key], p, c["cells"] / b["cells"]) if ok else math.nan
                c[key + "_richardson_self_error"] = c[key + "_richardson_self"] / c[key + "_reference"] - 1.0 if ok else math.nan
        save(args, meta, rows)
    return rows


def save(args, meta, rows) -> None:
    """The table and plot of the runs so far (written after each case, so a run cut short keeps its results)."""
    stem = str(Path(args.results) / f"thermal_blankenbach_{'_'.join(args.cases)}_{device_tag(meta)}_{args.dtype}_{meta['date'][:10]}{args.tag}")
    names = sorted({k for r in rows for k in r}, key=lambda k: (k not in ("case", "cells"), k))
    write_table(stem, [{k: r.get(k, "") for k in names} for r in rows], meta, names)
    plot(stem + ".png", rows, meta)


def plot(path: str, rows: list[dict], meta: dict) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.5, 4.5))
    for case in sorted({r["case"] for r in rows}):
        mine = [r for r in rows if r["case"] == case]
        t = [r.get("seconds_total", r["seconds"]) for r in mine]
        for key, m in (("nusselt", "o-"), ("vrms", "s--")):
            ax.loglog(t, [abs(r[key + "_error"]) for r in mine], m, label=f"{case} {'Nu' if key == 'nusselt' else 'v_rms'}")
            for r in mine:
                label = f"{r['cells']}²" if str(r["cells"]).isdigit() else str(r["cells"])
                ax.annotate(label, (r.get("seconds_total", r["seconds"]), abs(r[key + "_error"])), fontsize=7)
    ax.set_xlabel("run time to steady state [s] (with the coarser runs a grid started from)")
    ax.set_ylabel("|relative error|")
    source = "Busse et al. (1994)" if all(r["case"] == "busse1a" for r in rows) else "Blankenbach et al. (1989)"
    ax.set_title(f"{source}, {meta['device_name']}", fontsize=9)
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    print(f"wrote {path}")


def courant_study(args, meta) -> list[dict]:
    """The time-step part of the error: each case of ``--cases`` at the first ``--cells`` size, from the
    published start, once per Courant number of ``--courants`` (the Stokes → diffusion → advection
    splitting is first order in dt, so the steady values move with C)."""
    scene = load_scene("thermal_convection")
    scene.run(scene.build(args.cases[0], 8, device=args.device), steps=3, case=args.cases[0])  # compile
    rows = []
    for case in args.cases:
        n = case_cells(args, case)[0]
        for courant in args.courants:
            model = scene.build(case, n, device=args.device, per_cell=args.per_cell, courant=courant)
            s = scene.run(model, steady=args.steady, window=args.window, steps=args.max_steps, case=case,
                          max_seconds=args.max_seconds)
            rows.append({k: s[k] for k in ("case", "courant", "steps", "time", "steady", "seconds", "cpu_seconds",
                                           "nusselt", "vrms", "nusselt_error", "vrms_error", "stokes_iterations_mean")})
            rows[-1]["cells"] = n
            print(f"{case} {n}² C = {courant:g}: {s['steps']} steps to t = {s['time']:.3f}, {s['seconds']:.1f} s, "
                  f"steady {s['steady']}: Nu {100 * s['nusselt_error']:+.3f} %, v_rms {100 * s['vrms_error']:+.3f} %",
                  flush=True)
            stem = str(Path(args.results) / f"thermal_courant_{'_'.join(args.cases)}_{device_tag(meta)}_{args.dtype}_{meta['date'][:10]}{args.tag}")
            write_table(stem, rows, meta, list(rows[0]))
    return rows


def busse_initial(args):
    """The published start of Busse 1a with the mode amplitudes of ``--busse-amplitudes``, as T(x, y, z)."""
    ax, ay = args.busse_amplitudes
    (lx, ly, _) = load_scene("thermal_convection").CASES["busse1a"]["extent"]
    return lambda x, y, z: 1.0 - z + (ax * np.cos(np.pi * x / lx) + ay * np.cos(np.pi * y / ly)) * np.sin(np.pi * z)


def busse(args, meta) -> list[dict]:
    """Busse et al. (1994) case 1a in 3D (the scene's ``busse1a``: rigid top and bottom, free-slip sides) to
    steady state at ``--busse`` (cells along the height; the box is 1.0079 × 0.6283 × 1), 8 markers
    per cell by default; each row says which cell the flow settled into (the scene's ``pattern``: the
    mid-depth T on the two horizontal modes, bimodal when both are there). The steady test's windows span
    ``--busse-span`` of model time (the scene's 0.5 by default). ``--busse-start``: ``published`` (the
    scene's start with ``--busse-amplitudes``), ``continuation`` (each finer grid from the coarser run's last
    T) or ``eulerian`` (from the steady state of :class:`EulerianBusse` on the same grid, whose values the
    row also gives: the MIC run then only relaxes the difference of the two discretisations)."""
    scene = load_scene("thermal_convection")
    scene.run(scene.build("busse1a", 4, device=args.device, per_cell=2), steps=2, case="busse1a")  # compile
    rows = []
    stem = str(Path(args.results) / f"thermal_busse1a_{device_tag(meta)}_{args.dtype}_{meta['date'][:10]}{args.tag}")
    previous = None
    for n in args.busse_cells:
        reference = None
        if args.busse_start == "eulerian":
            euler = EulerianBusse(n, amplitudes=args.busse_amplitudes)
            reference = euler.run(log=print)
            initial = euler.field()
        elif args.busse_start == "continuation" and previous is not None:
            initial = steady_field(previous)
        elif args.busse_start_file and previous is None:
            initial = field_from_file(args.busse_start_file)
        else:
            initial = busse_initial(args)
        model = scene.build("busse1a", n, device=args.device, per_cell=args.busse_per_cell, courant=args.courant,
                            initial=initial)
        s = scene.run(model, steady=args.steady, window=args.window, steps=args.max_steps, case="busse1a",
                      max_seconds=args.max_seconds, span=args.busse_span)
        row = {k: s[k] for k in ("case", "steps", "time", "steady", "seconds", "cpu_seconds", "nusselt", "nusselt_bottom", "vrms",
                                 "nusselt_error", "vrms_error", "nusselt_reference", "vrms_reference",
                                 "markers_per_cell", "courant", "nusselt_step_std", "vrms_step_std",
                                 "stokes_iterations_mean", "span")}
        row["cells"] = "x".join(map(str, model.grid.cells))
        row.update(scene.pattern(model))
        row["nusselt_volume"] = scene.volume_nusselt(model)  # 1 + <v_z T>: the same as Nu at a steady state
        row["nusselt_volume_error"] = row["nusselt_volume"] / row["nusselt_reference"] - 1.0
        row["initial_amplitudes"] = "x".join(f"{a:g}" for a in args.busse_amplitudes)
        row["start"] = (args.busse_start if args.busse_start != "continuation" or previous is not None
                        else Path(args.busse_start_file).name if args.busse_start_file else "published")
        if reference is not None:
            row.update({f"eulerian_{k}": v for k, v in reference.items()})
        rows.append(row)
        print(f"busse1a {row['cells']}: {s['steps']} steps to t = {s['time']:.2f}, {s['seconds']:.1f} s, steady {s['steady']}: "
              f"Nu {s['nusselt']:.4f} ({100 * s['nusselt_error']:+.2f} %), v_rms {s['vrms']:.3f} ({100 * s['vrms_error']:+.2f} %), "
              f"{row['pattern']} (a_y/a_x = {row['ratio']:.3f})", flush=True)
        names = list(dict.fromkeys(k for r in rows for k in r))
        write_table(stem, [{k: r.get(k, "") for k in names} for r in rows], meta, names)
        busse_plot(f"{stem}_{n}.png", model, s, row)
        previous = model
    return rows


def fourth_order_nusselt(T: np.ndarray, w: np.ndarray, hz: float) -> tuple[float, float]:
    """Top and bottom Nu of nodal T (vertical axis last; ΔT = H = 1) from the fourth-order wall gradient
    −∂T/∂z = (8 (T_1 − T_w) − (T_2 − T_w)) / (6 h) into the fluid (the five-point derivative of the odd extension
    about the wall: order 4 where ∂²T/∂z² = 0 there), ``w`` the normalised trapezoidal weights along the wall."""
    top = float((w * (8.0 * (T[..., -2] - T[..., -1]) - (T[..., -3] - T[..., -1]))).sum() / (6.0 * hz))
    bottom = float(-(w * (8.0 * (T[..., 1] - T[..., 0]) - (T[..., 2] - T[..., 0]))).sum() / (6.0 * hz))
    return top, bottom


def field_from_file(path: str):
    """T(x, y[, z]) (multilinear) of a nodal field saved by ``--eulerian`` (``*_T.npz``: T, x, y[, z])."""
    from scipy.interpolate import RegularGridInterpolator

    data = np.load(path)
    axes = tuple(data[k] for k in "xyz" if k in data)
    f = RegularGridInterpolator(axes, data["T"])
    return lambda *p: f(np.stack([np.clip(c, a[0], a[-1]) for c, a in zip(p, axes)], axis=-1))


def eulerian(args, meta, case: str, sizes: list[int]) -> list[dict]:
    """:class:`EulerianConvection` of ``case`` to its steady state at each of ``sizes`` (cells along the height),
    with the errors against the reference, the observed order p of three grids alone (``self_order``) and X
    extrapolated with it. Each steady T is saved as ``*_<n>_T.npz`` (T and the node coordinates), a start for
    MIC runs (``--busse-start-file``, ``--start-file``)."""
    import time

    rows = []
    Path(args.results).mkdir(parents=True, exist_ok=True)  # the steady T is saved before the table
    stem = str(Path(args.results) / f"thermal_{case}_eulerian_cpu_{args.dtype}_{meta['date'][:10]}{args.tag}")
    ref = load_scene("thermal_convection").CASES[case]
    dt = args.eulerian_dt if args.eulerian_dt is not None else (0.04 if case == "busse1a" else (0.2 if ref["gamma"] else 0.5) / ref["rayleigh"] ** 0.5)
    previous = None  # the last grid's EulerianConvection (--eulerian-continuation)
    for n in sizes:
        start = time.perf_counter()
        first = args.eulerian_start_file if not rows and args.eulerian_start_file else None
        start_field = field_from_file(first) if first else None
        if rows and args.eulerian_continuation:  # the coarser grid's steady T (multilinear)
            start_field, first = previous.field(), f"the {rows[-1]['cells']} run's steady T"
        e = EulerianConvection(case, n, amplitudes=args.busse_amplitudes, start=start_field,
                               advection=args.eulerian_advection, centres=args.eulerian_centres,
                               refactor_every=args.eulerian_refactor, order=args.eulerian_order)
        row = {"case": case, "cells": "x".join(map(str, e.grid.cells)), "nz": n,
               "start": (first if rows and args.eulerian_continuation else Path(first).name) if first else "published",
               "advection": e.advection,
               "centres": e.centres, "order": e.order}
        if case == "busse1a":
            row["initial_amplitudes"] = "x".join(f"{a:g}" for a in args.busse_amplitudes)
        row.update(e.run(dt=dt, max_steps=args.eulerian_steps, tol=args.eulerian_tol, log=print))
        row["seconds"] = time.perf_counter() - start
        for key in ("nusselt", "vrms"):
            row[key + "_reference"] = ref[key]
            row[key + "_error"] = row[key] / ref[key] - 1.0
        for key in ("nusselt_fourth", "nusselt_fourth_bottom"):
            row[key + "_error"] = row[key] / ref["nusselt"] - 1.0
        np.savez_compressed(f"{stem}_{n}_T.npz", T=e.T, **{"xyz"[a]: c for a, c in enumerate(e.coords)})
        rows.append(row)
        previous = e
        print(f"eulerian {case} {row['cells']}: {row['steps']} steps to t = {row['time']:.3g} (steady {row['steady']}): "
              f"Nu {row['nusselt']:.4f} ({100 * row['nusselt_error']:+.2f} %), v_rms {row['vrms']:.3f} "
              f"({100 * row['vrms_error']:+.2f} %), a_y/a_x {row.get('ratio', math.nan):.3f}, {row['seconds']:.0f} s", flush=True)
        for a, b in zip(rows, rows[1:]):
            for key in ("nusselt", "vrms"):
                ea, eb = abs(a[key + "_error"]), abs(b[key + "_error"])
                b[key + "_order"] = math.log(ea / eb) / math.log(b["nz"] / a["nz"]) if ea > 0 and eb > 0 else math.nan
                b[key + "_richardson"] = richardson(a[key], b[key], 2.0, b["nz"] / a["nz"])
                b[key + "_richardson_error"] = b[key + "_richardson"] / ref[key] - 1.0
        for a, b, c in zip(rows, rows[1:], rows[2:]):
            for key in ("nusselt", "vrms"):
                p = self_order((1.0 / a["nz"], 1.0 / b["nz"], 1.0 / c["nz"]), (a[key], b[key], c[key]))
                c[key + "_order_self"] = p
                c[key + "_richardson_self"] = richardson(b[key], c[key], p, c["nz"] / b["nz"]) if 0.5 < p < 4.0 else math.nan
                c[key + "_richardson_self_error"] = c[key + "_richardson_self"] / ref[key] - 1.0
        names = list(dict.fromkeys(k for r in rows for k in r))
        write_table(stem, [{k: r.get(k, "") for k in names} for r in rows], meta, names)
        plot(stem + ".png", rows, {**meta, "device_name": f"Eulerian reference, {meta['device_name']}"})
    return rows


CENTRE_VISCOSITIES = ("geometric", "arithmetic", "harmonic", "cell")

# Finite-difference weights on a uniform grid (offset k in nodes → weight), by order of accuracy: the first
# derivative f' ≈ Σ w_k f_{i+k} / h (2: error h² f‴/6; 4: −h⁴ f⁽⁵⁾/30), the second f'' ≈ Σ w_k f_{i+k} / h²
# (2: h² f⁗/12; 4: −h⁴ f⁽⁶⁾/90), and a staggered value at the node between f_{i−1/2} and f_{i+1/2} from the
# 2 or 4 nearest (order 2: the mean, error h² f''/8; order 4: the cubic through four, −3h⁴ f⁗/128).
FIRST_DERIVATIVE = {2: {-1: -0.5, 1: 0.5}, 4: {-2: 1.0 / 12.0, -1: -2.0 / 3.0, 1: 2.0 / 3.0, 2: -1.0 / 12.0}}
SECOND_DERIVATIVE = {2: {-1: 1.0, 0: -2.0, 1: 1.0},
                     4: {-2: -1.0 / 12.0, -1: 4.0 / 3.0, 0: -2.5, 1: 4.0 / 3.0, 2: -1.0 / 12.0}}
MIDPOINT = {2: (0.5, 0.5), 4: (-1.0 / 16.0, 9.0 / 16.0, 9.0 / 16.0, -1.0 / 16.0)}


def faces_to_nodes(v: np.ndarray, axis: int, rigid, order: int = 2) -> np.ndarray:
    """A staggered velocity component ``v`` (at the nodes along ``axis``, at the cell centres along the others)
    to the basic nodes, by the weights ``MIDPOINT[order]`` along each other axis a, with ``order // 2`` ghost
    values beyond each wall: mirrored (v even about a free-slip wall, ∂v/∂n = 0) or negated where ``rigid[a]``
    (v odd about a no-slip wall, v = 0 there)."""
    weights, g = MIDPOINT[order], order // 2
    for a in range(v.ndim):
        if a == axis:
            continue
        sign = -1.0 if rigid[a] else 1.0
        m = v.shape[a]
        v = np.concatenate([sign * np.take(v, range(g - 1, -1, -1), a), v,
                            sign * np.take(v, range(m - 1, m - 1 - g, -1), a)], axis=a)
        v = sum(w * np.take(v, range(k, k + m + 1), a) for k, w in enumerate(weights))
    return v


def advection_diffusion_operator(u: list[np.ndarray], spacing, order: int = 4):
    """The steady operator L T = u·∇T − ∇²T on the basic nodes (the shape of ``u[0]``, the nodal velocity) as
    a scipy CSC matrix, by the central weights ``FIRST_DERIVATIVE[order]`` and ``SECOND_DERIVATIVE[order]``
    along each axis (spacing h_a). Rows of the interior nodes only (all but the first and last along the last
    axis, the isothermal walls, whose rows are zero: the caller fixes T there). The nodes a wide stencil needs
    beyond the box are ghosts: mirrored across the insulating sides (T even about a side, ∂T/∂n = 0), and
    T_{−k} = 2 T_w − T_k across the isothermal walls (T − T_w odd about the wall: where v_n = 0 and T = T_w
    along the wall, the equation itself gives ∂²T/∂n² = 0 there, so the odd extension is smooth to its third
    derivative)."""
    import scipy.sparse as sp

    shape = u[0].shape
    d, n = len(shape), int(np.prod(shape))
    index = np.arange(n).reshape(shape)
    interior = (slice(None),) * (d - 1) + (slice(1, -1),)
    at = [c[interior].ravel() for c in np.indices(shape)]
    row = index[interior].ravel()
    rows, cols, vals = [], [], []
    for axis, h in enumerate(spacing):
        velocity = u[axis][interior].ravel()
        last = shape[axis] - 1
        for k in sorted(set(FIRST_DERIVATIVE[order]) | set(SECOND_DERIVATIVE[order])):
            c = velocity * (FIRST_DERIVATIVE[order].get(k, 0.0) / h) - SECOND_DERIVATIVE[order].get(k, 0.0) / h**2
            j = at[axis] + k
            reflected = np.where(j < 0, -j, np.where(j > last, 2 * last - j, j))
            if axis < d - 1:  # insulating side: the mirrored node
                terms = [(reflected, c)]
            else:  # isothermal wall: 2 T_w − T_(mirrored node)
                outside = (j < 0) | (j > last)
                terms = [(reflected, np.where(outside, -c, c)), (np.where(j < 0, 0, last), np.where(outside, 2.0 * c, 0.0))]
            for target, coefficient in terms:
                where = list(at)
                where[axis] = target
                rows.append(row)
                cols.append(index[tuple(where)])
                vals.append(coefficient)
    return sp.csc_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(n, n))


class EulerianConvection:
    """An Eulerian reference for the scene's convection cases without markers: the same grid and Stokes
    operator as the scene (warpmic's staggered system with the case's walls, assembled and LU-factorised:
    once when η is constant, every step for 2a, or every ``refactor_every`` steps with GMRES to 1e-12 preconditioned
    by the last factors between), and the temperature at the basic nodes advanced by
    backward Euler,

        (T¹ − T⁰)/Δt + v·∇T¹ = ∇²T¹,

    v·∇T by central differences with v averaged from its faces to the nodes (ghost velocities by the wall
    rules: mirrored on free-slip walls, negated on rigid ones; ``advection="flux"``: the conservative ∇·(vT)
    instead, T averaged to the faces of each node's control volume and v there the mean of the two nodal values,
    divergence-free as the cells are), ∇² the (2d+1)-point Laplacian, insulating
    sides by mirrored nodes, T = 1 / 0 on the bottom / top nodes; the buoyancy ρ = 1 − T from the nodes to
    the velocity nodes as the Stokes system averages a nodal density; for 2a η = exp(−γ T) at the nodes and,
    at the cell centres, the geometric mean of the corner nodes' η (exact for T linear in the cell; ``centres``:
    also ``"arithmetic"``, ``"harmonic"`` of the corners, or ``"cell"``, the cell mean of exp(−γ T) for T bilinear). Each
    step solves Stokes with the last T, then T (Picard in time): the steady state is that of the discrete
    equations whatever Δt, so Δt is large and the run stops when max|T¹ − T⁰|/Δt < ``tol``, a test the
    marker noise of a MIC run does not allow. Its Nu, v_rms (and, in 3D, the cross-roll ratio) are what the
    MIC runs of the same grid tend to: a check on them that shares only the Stokes operator, and a start for
    them (``--busse-start eulerian``, ``--busse-start-file``).

    ``order=4`` (2D; ``--eulerian-order 4``): the temperature equation by fourth-order central differences,
    v·∇T with ``FIRST_DERIVATIVE[4]`` and ∇²T with ``SECOND_DERIVATIVE[4]`` (five points along each axis,
    :func:`advection_diffusion_operator`: ghost nodes mirrored across the insulating sides and odd about
    the isothermal walls), v from the faces to the nodes by the cubic through the four nearest
    (:func:`faces_to_nodes`). Stokes, η, the buoyancy and the diagnostics stay the second-order ones of the
    scene, so the values converge at order 2 with the Stokes part's constant, which is small: the order-2
    temperature scheme's dispersive error h² v T‴/6 in the hot, fast, low-viscosity lower boundary layer of
    2a (cell Péclet |v| h/κ up to 21 at 64², in the plume at the side wall; 14 along the bottom) is what put its 64²
    v_rms 2.9 % low."""

    def __init__(self, case: str, cells: int, *, amplitudes=(0.2, 0.2), start=None, advection: str = "nodal",
                 centres: str = "geometric", refactor_every: int = 1, order: int = 2) -> None:
        from warpmic.stokes.system import StokesSystem

        if advection not in ("nodal", "flux"):
            raise ValueError(f"advection must be 'nodal' or 'flux', got {advection!r}")
        if order not in (2, 4):
            raise ValueError(f"order must be 2 or 4, got {order!r}")
        if order == 4 and advection != "nodal":
            raise ValueError("order 4 is the nodal v·∇T (advection='nodal')")
        self.order = order
        if centres not in CENTRE_VISCOSITIES:
            raise ValueError(f"centres must be one of {CENTRE_VISCOSITIES}, got {centres!r}")
        self.advection, self.centres = advection, centres
        self.refactor_every = max(1, int(refactor_every))  # 2a: LU every so many solves, GMRES with it between

        scene = load_scene("thermal_convection")
        c = scene.CASES[case]
        self.case, self.gamma = case, c["gamma"]
        self.extent, self.rayleigh = c.get("extent", (1.0, 1.0)), c["rayleigh"]
        shape = tuple(max(1, round(cells * e)) for e in self.extent)
        self.grid = grid = wm.Grid(cells=shape, extent=self.extent, device="cpu", dtype=np.float64)
        self.dim = d = grid.dim
        if order == 4 and d != 2:
            raise ValueError("the fourth-order temperature scheme (order=4) is 2D only")
        self.coords = grid.coordinates("nodes")
        mesh = np.meshgrid(*self.coords, indexing="ij")
        if start is not None:
            self.T = np.asarray(start(*mesh), dtype=np.float64)
        elif d == 2:
            self.T = scene.initial_temperature(*mesh)
        else:
            ax, ay = amplitudes
            X, Y, Z = mesh
            self.T = 1.0 - Z + (ax * np.cos(np.pi * X / self.extent[0]) + ay * np.cos(np.pi * Y / self.extent[1])) * np.sin(np.pi * Z)
        self._fix_walls()
        bc = c.get("bc", "free_slip")
        sides = [s for pair in __import__("warpmic").velocity.SIDES[:d] for s in pair]
        self.rigid = [isinstance(bc, dict) and bc.get(sides[2 * a]) == "no_slip" for a in range(d)]
        self.gravity = (0.0,) * (d - 1) + (-self.rayleigh,)
        self.system = StokesSystem(grid, self._viscosity(), density=self._density(), gravity=self.gravity, bc=bc)
        self._pin = int(self.system.offsets[d])  # P = 0 in the first cell (a closed box: P up to a constant)
        self._lu, self._solves = None, 0
        self._x0 = self.system.initial_guess()
        self._r = self.system.zeros()
        self.time, self.steps, self.change = 0.0, 0, math.inf

    def _fix_walls(self) -> None:
        self.T[..., 0], self.T[..., -1] = 1.0, 0.0

    def _density(self):
        return wm.GridField.from_numpy(self.grid, 1.0 - self.T, at="nodes")

    def _viscosity(self):
        if not self.gamma:
            return 1.0
        eta = np.exp(-self.gamma * self.T)
        if self.dim != 2:
            raise ValueError("the Eulerian reference has temperature-dependent viscosity in 2D only")
        corners = (eta[:-1, :-1], eta[1:, :-1], eta[:-1, 1:], eta[1:, 1:])
        if self.centres == "geometric":  # exp(−γ T̄): the law at the mean of the corner temperatures
            centres = np.exp(0.25 * np.log(corners[0] * corners[1] * corners[2] * corners[3]))
        elif self.centres == "arithmetic":
            centres = 0.25 * sum(corners)
        elif self.centres == "harmonic":
            centres = 4.0 / sum(1.0 / c for c in corners)
        else:  # "cell": the cell mean of exp(−γ T) for T bilinear between the corners (4 × 4 Gauss points)
            points, weights = np.polynomial.legendre.leggauss(4)
            points, weights = 0.5 * (points + 1.0), 0.5 * weights
            T, centres = self.T, 0.0
            for a, wa in zip(points, weights):
                for b, wb in zip(points, weights):
                    t = ((1 - a) * (1 - b) * T[:-1, :-1] + a * (1 - b) * T[1:, :-1] + (1 - a) * b * T[:-1, 1:]
                         + a * b * T[1:, 1:])
                    centres = centres + wa * wb * np.exp(-self.gamma * t)
        return {"centers": wm.GridField.from_numpy(self.grid, centres, at="centers"),
                "nodes": wm.GridField.from_numpy(self.grid, eta, at="nodes")}

    def velocity(self) -> list[np.ndarray]:
        """Solve Stokes for the current T: the face velocities (v_x, v_y(, v_z))."""
        import scipy.sparse.linalg as spla

        from warpmic.stokes.assembly import assemble

        system = self.system
        system.update(self._viscosity(), density=self._density(), gravity=self.gravity)
        K = None
        if self._lu is None or self.gamma:
            K = assemble(system).tolil()
            K[self._pin, :] = 0.0
            K[self._pin, self._pin] = 1.0
            K = K.tocsc()
        refactor = self._lu is None or (self.gamma and self._solves % self.refactor_every == 0)
        if refactor:
            self._lu = spla.splu(K)
        system.residual(self._x0, self._r)
        rhs = self._r.numpy().astype(np.float64)
        rhs[self._pin] = 0.0
        if refactor or not self.gamma:
            dx = self._lu.solve(rhs)
        else:  # η changed since the factorisation: GMRES on the new matrix, the old LU as its preconditioner
            lu = self._lu
            M = spla.LinearOperator(K.shape, matvec=lu.solve, dtype=np.float64)
            dx, info = spla.gmres(K, rhs, x0=lu.solve(rhs), M=M, rtol=1e-12, atol=0.0, restart=40, maxiter=20)
            if info != 0:  # too far from the factorised η: factorise again
                self._lu = spla.splu(K)
                dx = self._lu.solve(rhs)
        self._solves += 1
        x = self._x0.numpy() + dx
        return [x[int(system.offsets[a]):int(system.offsets[a + 1])].reshape(system.shapes[a]) for a in range(self.dim)]

    def _nodal(self, v: np.ndarray, axis: int) -> np.ndarray:
        """A face component to the basic nodes along the axes where it sits at centres (:func:`faces_to_nodes`
        of the scheme's order: the mean of the two nearest for order 2, the cubic through four for 4)."""
        return faces_to_nodes(v, axis, self.rigid, order=self.order)

    def _second_order_operator(self, u, index, inner, rows, cols, vals):
        """The order-2 matrix of a step (``advection``: v·∇T with nodal v, or ∇·(vT)), added to the entries
        ``rows, cols, vals`` (the 1/Δt diagonal and the wall rows)."""
        import scipy.sparse as sp

        shape, d, n = self.T.shape, self.dim, self.T.size
        for axis, h in enumerate(self.grid.spacing):
            for sign in (-1, 1):
                neighbour = np.roll(index, -sign, axis)
                if axis < d - 1:  # insulating sides: the mirrored node
                    end, mirror = [slice(None)] * d, [slice(None)] * d
                    end[axis], mirror[axis] = (-1, -2) if sign == 1 else (0, 1)
                    neighbour[tuple(end)] = index[tuple(mirror)]
                if self.advection == "flux":  # ∇·(vT): the face velocity between the node and this neighbour
                    across = np.roll(u[axis], -sign, axis)
                    if axis < d - 1:
                        across[tuple(end)] = -u[axis][tuple(mirror)]  # the mirrored node's normal velocity
                    face = 0.5 * (u[axis] + across)
                    coefficient = -1.0 / h**2 + sign * face / (2.0 * h)
                    diagonal = 1.0 / h**2 + sign * face / (2.0 * h)
                else:
                    coefficient = -1.0 / h**2 + sign * u[axis] / (2.0 * h)
                    diagonal = np.full(shape, 1.0 / h**2)
                rows += [index[inner], index[inner]]
                cols += [neighbour[inner], index[inner]]
                vals += [coefficient[inner], diagonal[inner]]
        return sp.csc_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(n, n))

    def step(self, dt: float) -> None:
        import scipy.sparse as sp
        import scipy.sparse.linalg as spla

        self.faces = faces = self.velocity()
        u = [self._nodal(v, a) for a, v in enumerate(faces)]
        shape = self.T.shape
        index = np.arange(self.T.size).reshape(shape)
        inner = np.zeros(shape, bool)
        inner[..., 1:-1] = True
        rows, cols, vals = [index.ravel()], [index.ravel()], [np.where(inner, 1.0 / dt, 1.0).ravel()]
        if self.order == 4:
            A = advection_diffusion_operator(u, self.grid.spacing, order=4) + sp.diags(vals[0], format="csc")
        else:
            A = self._second_order_operator(u, index, inner, rows, cols, vals)
        new = spla.spsolve(A, np.where(inner, self.T / dt, self.T).ravel()).reshape(shape)
        self.change = float(np.abs(new - self.T).max() / dt)
        self.T = new
        self.time += dt
        self.steps += 1

    def diagnostics(self) -> dict:
        """Nu (the scene's wall formula, top and bottom), v_rms, Nu_V = 1 + ⟨v_z T⟩ and, in 3D, the mid-depth modes."""
        T, d = self.T, self.dim
        hz = self.grid.spacing[-1]
        ws = []
        for c in self.coords[:-1]:
            w = np.ones(len(c))
            w[[0, -1]] = 0.5
            ws.append(w / w.sum())
        w = ws[0] if d == 2 else np.outer(*ws)
        faces = getattr(self, "faces", None) or self.velocity()
        centre = [0.5 * (np.take(v, range(v.shape[a] - 1), a) + np.take(v, range(1, v.shape[a]), a)) for a, v in enumerate(faces)]
        vrms = math.sqrt(sum(float((c**2).sum()) for c in centre) / self.grid.cell_count)
        face_t = T
        for a in range(d - 1):
            face_t = 0.5 * (np.take(face_t, range(face_t.shape[a] - 1), a) + np.take(face_t, range(1, face_t.shape[a]), a))
        layers = (faces[-1] * face_t).mean(axis=tuple(range(d - 1)))
        lw = np.ones_like(layers)
        lw[[0, -1]] = 0.5
        out = {"nusselt": float(-(w * (T[..., -1] - T[..., -2])).sum() / hz),
               "nusselt_bottom": float(-(w * (T[..., 1] - T[..., 0])).sum() / hz),
               "nusselt_volume": float(1.0 + (lw * layers).sum() / lw.sum()), "vrms": vrms}
        out["nusselt_fourth"], out["nusselt_fourth_bottom"] = fourth_order_nusselt(T, w, hz)
        if d == 3:
            x, y, _ = self.coords
            mid = T[:, :, T.shape[2] // 2]
            mid = mid - (w * mid).sum()
            cx = np.cos(np.pi * x / self.extent[0])[:, None] + 0.0 * y[None, :]
            cy = 0.0 * x[:, None] + np.cos(np.pi * y / self.extent[1])[None, :]
            a_x, a_y = ((w * mid * c).sum() / (w * c * c).sum() for c in (cx, cy))
            out.update(mode_x=float(a_x), mode_y=float(a_y), ratio=float(a_y / a_x))
        return out

    def run(self, *, dt: float = 0.04, tol: float = 1e-5, max_steps: int = 400, log=None) -> dict:
        while self.steps < max_steps and self.change >= tol:
            self.step(dt)
            if log is not None and self.steps % 10 == 0:
                d = self.diagnostics()
                log(f"  eulerian {self.steps} t = {self.time:.3g}: Nu {d['nusselt']:.4f}, v_rms {d['vrms']:.3f}, "
                    f"a_y/a_x {d.get('ratio', math.nan):.3f}, max|dT/dt| {self.change:.1e}")
        return {**self.diagnostics(), "steps": self.steps, "time": self.time, "dt": dt,
                "steady": self.change < tol, "tolerance": tol, "max_dT_dt": self.change}

    def field(self):
        """T(x, y[, z]) of the current nodal T (multilinear), to start a MIC run from."""
        from scipy.interpolate import RegularGridInterpolator

        f = RegularGridInterpolator(self.coords, self.T)
        return lambda *p: f(np.stack([np.clip(c, 0.0, e) for c, e in zip(p, self.extent)], axis=-1))


def EulerianBusse(cells: int, **options) -> EulerianConvection:
    """:class:`EulerianConvection` of Busse 1a (3D, rigid top and bottom)."""
    return EulerianConvection("busse1a", cells, **options)


def busse_plot(path: str, model, summary: dict, row: dict) -> None:
    """Mid-depth T (the plane the pattern is read from) and the Nu, v_rms histories of one Busse run."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    T = model.temperature.numpy()
    lx, ly, _ = model.grid.extent
    fig, (a, b, c) = plt.subplots(1, 3, figsize=(13, 3.8))
    im = a.imshow(T[:, :, T.shape[2] // 2].T, origin="lower", extent=(0, lx, 0, ly), cmap="RdBu_r")
    fig.colorbar(im, ax=a, label="T")
    a.set_title(f"T at z = {model.grid.coordinates('nodes')[2][T.shape[2] // 2]:.2f}: {row['pattern']}", fontsize=9)
    im = b.imshow(T[:, T.shape[1] // 2, :].T, origin="lower", extent=(0, lx, 0, 1), cmap="RdBu_r", vmin=0, vmax=1)
    b.set_title("T, x-z section at mid y", fontsize=9)
    h = summary["history"]
    c.plot(h[:, 0], h[:, 1] / summary["nusselt_reference"], label="Nu / 3.5374")
    c.plot(h[:, 0], h[:, 3] / summary["vrms_reference"], label="v_rms / 40.999")
    c.axhline(1.0, color="k", lw=0.8, ls=":")
    c.set_xlabel("t")
    c.set_ylim(0.0, 2.5)
    c.legend(fontsize=8)
    c.grid(alpha=0.3)
    fig.suptitle(f"Busse et al. (1994) 1a, {row['cells']} cells, {model.grid.device}", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    print(f"wrote {path}")


def stage_cost(args, meta) -> list[dict]:
    """Time per step of the temperature stage against the Stokes solve of the same step (the issue's
    ratio: at most 30 % on the GPU at 1024² and 128³): Blankenbach 1a in 2D and Busse 1a in 3D,
    ``wm.Model(profile=True)`` (a device sync after every stage), after ``--cost-warmup`` steps."""
    scene = load_scene("thermal_convection")
    rows = []
    for case, n, per_cell in (("1a", args.cost_2d, 4), ("busse1a", args.cost_3d, 2)):
        if n <= 0:
            continue
        # a developed cell from the first step (perturbation 0.2, not Blankenbach's 0.01; Busse 1a's scene
        # start is 0.2 already): the flow, so dt = C h / max|v| and the thermal CG's conditioning, is that
        # of the convecting state, not of the nearly still start, whose long steps make the thermal solve
        # look dearer than it is
        initial = (lambda x, y: 1.0 - y + 0.2 * np.cos(np.pi * x) * np.sin(np.pi * y)) if case == "1a" else None  # noqa: E731
        model = scene.build(case, n, device=args.device, per_cell=per_cell, courant=args.courant, initial=initial)
        model.profile = True
        for _ in range(args.cost_warmup):
            model.step()
        model.stage_seconds.clear()
        for _ in range(args.cost_steps):
            model.step()
        per_step = {k: v / args.cost_steps for k, v in model.stage_seconds.items()}
        row = {"case": case, "cells": "x".join(map(str, model.grid.cells)), "markers": model.markers.count,
               "steps": args.cost_steps, "step_seconds": sum(per_step.values()),
               "temperature_seconds": per_step.get("temperature", 0.0), "stokes_seconds": per_step.get("stokes", 0.0),
               "dt": float(model.dt.numpy()[0]), "vrms": math.sqrt(float(model.vrms().numpy()[0]) / model.grid.cell_count),
               "thermal_iterations": model.thermal.last_solution.iterations,
               "stokes_iterations": model.stokes_solution.iterations}
        row["temperature_over_stokes"] = row["temperature_seconds"] / row["stokes_seconds"]
        row.update({f"stage_{k}": v for k, v in per_step.items()})
        rows.append(row)
        print(f"{case} {row['cells']}: temperature {1e3 * row['temperature_seconds']:.1f} ms "
              f"({row['thermal_iterations']} CG iterations), Stokes {1e3 * row['stokes_seconds']:.1f} ms "
              f"({row['stokes_iterations']} iterations): ratio {100 * row['temperature_over_stokes']:.1f} %", flush=True)
    if rows:
        stem = str(Path(args.results) / f"thermal_stage_cost_{device_tag(meta)}_{args.dtype}_{meta['date'][:10]}{args.tag}")
        names = sorted({k for r in rows for k in r}, key=lambda k: (not k.startswith(("case", "cells")), k))
        write_table(stem, [{k: r.get(k, "") for k in names} for r in rows], meta, names)
    return rows


def blob(args, meta) -> dict:
    scene = load_scene("hot_blob")
    out = {"meta": meta, "kappa": scene.KAPPA, "sigma0": scene.WIDTH, "turns": 1.0, "runs": []}
    for n in args.blob_cells:
        for transfer, scatter in (("values", "plain"), ("increments", "plain"), ("subgrid", "plain"),
                                  ("subgrid", "debiased")):
            run = scene.run(scene.build(n, transfer, device=args.device, scatter=scatter), 1.0)
            out["runs"].append(run)
            print(run, flush=True)
    path = Path(args.results) / f"thermal_blob_{device_tag(meta)}_{args.dtype}_{meta['date'][:10]}{args.tag}.json"
    write_json(str(path), out)
    print(f"wrote {path}")
    return out


SUMMARY_KEYS = ("nusselt", "vrms", "nusselt_fourth")  # nusselt_fourth: Eulerian rows since session 8


def summary(args, meta) -> list[dict]:
    """One table of result files (``--summary a.csv,b.csv``: rows of ``--eulerian`` and Blankenbach MIC runs),
    grouped by method (``eulerian`` for the marker-free reference, ``mic``) and case, sorted by grid: errors,
    the order of successive grids, Richardson with p = 2, and with three grids their own order (``self_order``);
    with the error-against-run-time plot (``seconds``: each run's wall time, from its start)."""
    import csv

    ref = load_scene("thermal_convection").CASES
    rows = []
    for path in args.summary:
        with open(path) as f:
            for r in csv.DictReader(line for line in f if not line.startswith("#")):
                cells = int(str(r.get("nz") or r["cells"]).split("x")[-1])
                method = "eulerian" if "eulerian" in Path(path).name and "from_eulerian" not in Path(path).name else "mic"
                if method == "eulerian" and r.get("order", "2") == "4":
                    method = "eulerian-o4"  # the fourth-order temperature scheme (--eulerian-order 4)
                case = r["case"]
                row = {"method": method, "case": case, "cells": cells, "source": Path(path).name,
                       "steady": r.get("steady"), "steps": int(float(r["steps"])), "seconds": float(r["seconds"]),
                       "start": r.get("start", "")}
                for key in SUMMARY_KEYS:
                    if r.get(key) in (None, ""):
                        continue
                    row[key] = float(r[key])
                    row[key + "_reference"] = ref[case][key.replace("_fourth", "")]  # the wall gradient's is Nu's
                    row[key + "_error"] = row[key] / row[key + "_reference"] - 1.0
                rows.append(row)
    rows.sort(key=lambda r: (r["method"], r["case"], r["cells"]))
    for method, case in sorted({(r["method"], r["case"]) for r in rows}):
        mine = [r for r in rows if r["method"] == method and r["case"] == case]
        for a, b in zip(mine, mine[1:]):
            ratio = b["cells"] / a["cells"]
            for key in (k for k in SUMMARY_KEYS if k in a and k in b):
                ea, eb = abs(a[key + "_error"]), abs(b[key + "_error"])
                b[key + "_order"] = math.log(ea / eb) / math.log(ratio) if ea > 0 and eb > 0 else math.nan
                b[key + "_richardson_error"] = richardson(a[key], b[key], 2.0, ratio) / b[key + "_reference"] - 1.0
        for a, b, c in zip(mine, mine[1:], mine[2:]):
            for key in (k for k in SUMMARY_KEYS if k in a and k in b and k in c):
                p = self_order((1.0 / a["cells"], 1.0 / b["cells"], 1.0 / c["cells"]), (a[key], b[key], c[key]))
                c[key + "_order_self"] = p
                c[key + "_richardson_self_error"] = (richardson(b[key], c[key], p, c["cells"] / b["cells"]) / c[key + "_reference"]
                                                     - 1.0 if 0.5 < p < 4.0 else math.nan)
                if method == "eulerian-o4":  # X + a h² + b h⁴ through the three grids
                    h = (1.0 / a["cells"], 1.0 / b["cells"], 1.0 / c["cells"])
                    c[key + "_richardson_24_error"] = richardson_two_term(h, (a[key], b[key], c[key])) / c[key + "_reference"] - 1.0
        for r in mine:
            r["case"] = f"{case} {method}"  # the plot's label
    stem = str(Path(args.results) / f"thermal_blankenbach_summary_{device_tag(meta)}_{args.dtype}_{meta['date'][:10]}{args.tag}")
    names = list(dict.fromkeys(k for r in rows for k in r))
    write_table(stem, [{k: r.get(k, "") for k in names} for r in rows], meta, names)
    plot(stem + ".png", rows, meta)
    for r in rows:
        extra = "".join(f", {k} {r[k]:+.2f}" for k in ("nusselt_order", "vrms_order") if k in r) + "".join(
            f", {k} {100 * r[k]:+.3f} %" for k in ("nusselt_richardson_error", "vrms_richardson_error", "nusselt_richardson_self_error",
                                                   "vrms_richardson_self_error", "nusselt_richardson_24_error",
                                                   "vrms_richardson_24_error", "nusselt_fourth_error",
                                                   "nusselt_fourth_richardson_error", "nusselt_fourth_richardson_24_error") if k in r)
        print(f"{r['case']} {r['cells']}²: Nu {100 * r['nusselt_error']:+.3f} %, v_rms {100 * r['vrms_error']:+.3f} %{extra}")
    return rows


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--cases", default="1a", help="comma-separated Blankenbach cases (default 1a)")
    parser.add_argument("--cells", default="32,64", help="comma-separated grid sizes (default 32,64)")
    parser.add_argument("--case-cells", action="append", default=[], metavar="CASE=N,N",
                        help="grid sizes of one case (e.g. 1c=64,128), replacing --cells for it; repeatable")
    parser.add_argument("--continuation", action="store_true",
                        help="start each finer grid of a case from the coarser grid's steady temperature")
    parser.add_argument("--stokes-rtol", type=float, default=None, help="Stokes rtol (default: the model's)")
    parser.add_argument("--start-file", default="",
                        help="start the first grid of each 2D case from this *_T.npz (an --eulerian steady state)")
    parser.add_argument("--busse", default="", help="comma-separated cells (along z) of Busse 1a 3D runs, e.g. 16")
    parser.add_argument("--busse-per-cell", type=int, default=2, help="markers per axis and cell in 3D (default 2)")
    parser.add_argument("--busse-span", type=float, default=None,
                        help="least model time of each steady-test window in 3D (default: the scene's, 0.5)")
    parser.add_argument("--busse-start", default="published", choices=("published", "continuation", "eulerian"),
                        help="start of the 3D runs: the published T, the coarser run's T, or the Eulerian steady state")
    parser.add_argument("--busse-start-file", default="",
                        help="start the first 3D run from this *_T.npz (a --busse-eulerian steady state)")
    parser.add_argument("--busse-amplitudes", default="0.2,0.2",
                        help="amplitudes of the x and y modes of the published start (default 0.2,0.2)")
    parser.add_argument("--busse-eulerian", default="", help="comma-separated cells (along z) of Eulerian Busse 1a runs")
    parser.add_argument("--eulerian", action="append", default=[], metavar="CASE=N,N",
                        help="the Eulerian reference (no markers) of a case at these sizes, e.g. 1c=32,64; repeatable")
    parser.add_argument("--eulerian-dt", type=float, default=None,
                        help="its time step (default 0.04 in 3D, 0.5/sqrt(Ra) in 2D, 0.2/sqrt(Ra) for 2a: the lagged coupling of "
                             "T and v is unstable at 2a's 5e-3)")
    parser.add_argument("--eulerian-steps", type=int, default=400)
    parser.add_argument("--eulerian-tol", type=float, default=1e-5, help="steady when max|dT/dt| < this")
    parser.add_argument("--eulerian-start-file", default="", help="start the first Eulerian grid from this *_T.npz")
    parser.add_argument("--eulerian-advection", default="nodal", choices=("nodal", "flux"),
                        help="v·∇T with nodal v (default) or the conservative ∇·(vT) (EulerianConvection)")
    parser.add_argument("--eulerian-continuation", action="store_true",
                        help="start each finer Eulerian grid from the coarser one's steady T")
    parser.add_argument("--eulerian-order", type=int, default=2, choices=(2, 4),
                        help="order of the temperature scheme (4: fourth-order central v·∇T and ∇²T, 2D; EulerianConvection)")
    parser.add_argument("--eulerian-refactor", type=int, default=1,
                        help="2a: factorise the Stokes matrix every so many steps, GMRES preconditioned by it between")
    parser.add_argument("--eulerian-centres", default="geometric", choices=CENTRE_VISCOSITIES,
                        help="η at the cell centres from the corner nodes' η (2a; EulerianConvection)")
    parser.add_argument("--stage-cost", action="store_true", help="temperature-stage cost against the Stokes solve")
    parser.add_argument("--cost-2d", type=int, default=1024, help="2D size of --stage-cost (0: skip)")
    parser.add_argument("--cost-3d", type=int, default=128, help="3D size (cells along z) of --stage-cost (0: skip)")
    parser.add_argument("--cost-steps", type=int, default=5)
    parser.add_argument("--cost-warmup", type=int, default=3)
    parser.add_argument("--tag", default="", help="suffix of the result file names")
    parser.add_argument("--summary", default="", help="comma-separated result CSVs to gather into one table and plot "
                        "(thermal_blankenbach_summary_*); runs nothing else")
    parser.add_argument("--per-cell", type=int, default=4)
    parser.add_argument("--scatter", default=None, choices=("plain", "debiased"),
                        help="the temperature cycle's marker → node T⁰ (default: the library's, plain)")
    parser.add_argument("--debias-weight", type=float, default=None, help="w of the debiased scatter (default 0.5)")
    parser.add_argument("--diffusion-order", type=int, default=2, choices=(2, 4),
                        help="the grid temperature solve's diffusion operator (ThermalSolver diffusion_order; default 2)")
    parser.add_argument("--fixed-wall-rows", default=None, choices=("one_sided", "second_order", "interior"),
                        help="with --diffusion-order 4: the row beside a fixed-temperature wall (ThermalSolver fixed_wall_rows)")
    parser.add_argument("--buoyancy", default=None, choices=("markers", "nodes"),
                        help="the Boussinesq ρ of the Stokes solve from the markers or the cycle's nodal T⁰ (TemperatureCycle)")
    parser.add_argument("--wall-relaxation", action="store_true",
                        help="keep the markers' subgrid relaxation toward fixed wall temperatures")
    parser.add_argument("--courant", type=float, default=None, help="Courant number (default: the scene's)")
    parser.add_argument("--courants", default="", help="comma-separated Courant numbers: the dt study instead of the grids")
    parser.add_argument("--max-seconds", type=float, default=None, help="wall-time budget of each run (stops it unsteady)")
    parser.add_argument("--stokes", default=None)
    parser.add_argument("--span", type=float, default=None,
                        help="least model time of each steady-test window in 2D (default: the case's, 0)")
    parser.add_argument("--viscosity-average", default=None, choices=("harmonic", "geometric", "arithmetic"),
                        help="marker → grid mean of η (2a; default: the scene's, geometric for 2a)")
    parser.add_argument("--log-every", type=int, default=0, help="print Nu, v_rms means every so many steps (2D)")
    parser.add_argument("--steady", type=float, default=2e-3, help="window-mean change that counts as steady")
    parser.add_argument("--window", type=int, default=100, help="steps per averaging window")
    parser.add_argument("--max-steps", type=int, default=50_000)
    parser.add_argument("--quick", action="store_true", help="1a at 16², 32² (a smoke run)")
    parser.add_argument("--blob", action="store_true", help="also the hot-blob transfer comparison")
    parser.add_argument("--blob-cells", default="32,64")
    parser.add_argument("--no-blankenbach", action="store_true")
    parser.add_argument("--results", default=str(RESULTS), help="where the result files go (default benchmarks/results)")
    args = parser.parse_args(argv)
    args.cases = args.cases.split(",")
    args.summary = [p for p in args.summary.split(",") if p]
    args.cells = [int(c) for c in args.cells.split(",")]
    args.case_cells = {k: [int(c) for c in v.split(",")] for k, v in (item.split("=", 1) for item in args.case_cells)}
    args.busse_cells = [int(c) for c in args.busse.split(",") if c]
    args.busse_eulerian = [int(c) for c in args.busse_eulerian.split(",") if c]
    args.busse_amplitudes = tuple(float(a) for a in args.busse_amplitudes.split(","))
    args.courants = [float(c) for c in args.courants.split(",") if c]
    args.blob_cells = [int(c) for c in args.blob_cells.split(",")]
    if args.quick:
        args.cases, args.cells, args.blob_cells = ["1a"], [16, 32], [32]
    args.dtype = "float64"
    if args.courant is None:
        args.courant = load_scene("thermal_convection").COURANT
    meta = metadata(args.device)
    meta.update(dtype=args.dtype, courant=args.courant, per_cell=args.per_cell, steady=args.steady,
                stokes=args.stokes or "model default")
    if args.summary:
        summary(args, meta)
        return
    if args.courants:
        courant_study(args, meta)
    elif not args.no_blankenbach:
        blankenbach(args, meta)
    for item in args.eulerian + ([f"busse1a={','.join(map(str, args.busse_eulerian))}"] if args.busse_eulerian else []):
        case, sizes = item.split("=", 1)
        eulerian(args, meta, case, [int(c) for c in sizes.split(",")])
    if args.busse_cells:
        busse(args, meta)
    if args.stage_cost:
        stage_cost(args, meta)
    if args.blob:
        blob(args, meta)


if __name__ == "__main__":
    main()
