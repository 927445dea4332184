"""Free surface: the drunken-sailor instability and FSSA, Crameri's topography relaxation, the cost of FSSA.

Parts (``--part``, default sailor, relaxation and cost):

- ``sailor``: the Kaus et al. (2010) drunken sailor (``examples/drunken_sailor.py``), with sticky air and with the
  free-surface wall (``--surface``): dt = 10 kyr and 2.5 kyr without FSSA, dt = 10 kyr with θ = 0.5 and 1; v_rms(t)
  and topography_max(t) per case, whether it went unstable (v_rms past 3 m/yr), to ``--until`` Myr (default 6;
  ``--quick``: 25 cells across to 1 Myr); the 2.5 kyr control runs as many steps, a quarter of that time, or to
  ``--control-until`` Myr.
- ``relaxation``: Crameri et al. (2012) case 1 (``examples/topography_relaxation.py``): h_max(t) against
  7 km·exp(−t/14.8 kyr) and the fitted relaxation time, against the grid, the sticky-air thickness and its
  viscosity (the validity number C) (``--quick``: the coarse grid to 30 kyr).
- ``case2``: Crameri et al. (2012) case 2, the plume lifting the surface: h_max(t) to 20 Myr against the
  published ~800 m (``--cells``, ``--surface``, ``--dt-cap`` [kyr], ``--wall-limit`` [s]; not in the default
  set: ~1000 steps); files ``free_surface_case2_<cells>[_dt<cap>]_...``.
- ``case2-summary``: every ``case2`` run in ``benchmarks/results`` (all devices) against the published codes'
  curves (``CASE2_PUBLISHED``: h_max at 1/3/5/10/15/20 Myr, the largest shortfall below their band).
- ``modes``: case 1 by modes: the cos kx and cos 2kx amplitudes of the tracked surface against the linear
  reference and a local-thickness estimate of the cos 2kx part, the free-surface wall and sticky air at two
  grids (``--widths``, default 28 56), and h_max beside the published codes' h_max (``--quick``: 28, to 30 kyr);
  ``modes-report`` redoes its table and plot from its files.
- ``cost``: one multigrid Stokes solve of the drunken-sailor column at a viscosity contrast of 1e6 (air 1e15,
  lid 1e21, mantle 1e20; dt = 10 kyr) per case of ``COST_CASES`` (``--cost-cases``, default ``plain fused band``:
  without FSSA, θ = 0.5 with the term fused into the operator (session 8), θ = 0.5 on its band (the default);
  ``lumped``: without the translation mode; ``reuse``: the mode kept) on n × n cells (``--cost-sizes``, default
  64 128), the cases interleaved: FGMRES iterations, the solve's wall time (median and fastest of ``--repeats``) and
  process time (fastest; what the shared machine's load distorts least), the load average (after a warm-up; the
  hierarchy is built once, each timed solve refreshes it as a time step would); ``--cost-precision mixed``: the
  float32 V-cycle (files ``..._mixed``). Files ``free_surface_cost_<sizes>_s9_...``.
- ``cost-loop``: the Stokes solves of the drunken sailor's own time loop (its model and ``wm.Simulation``, FSSA
  θ = 0.5, multigrid; ``--cost-steps`` steps, default 10, after a first), each solve repeated per case with the same
  coefficients and guess (``plain``: without FSSA); files ``free_surface_cost_loop_<sizes>_s9_...``.

Results: ``benchmarks/results/free_surface_<part>_<device>_float64_<date>.csv/.json`` (the sailor with one
``--surface``: ``free_surface_sailor_<surface>_...``) and PNG plots (v_rms and
topography curves; h_max(t) against the analytical curve).

    python benchmarks/free_surface.py [--device cpu|cuda] [--quick] [--part sailor|relaxation|cost|cost-loop|case2|...]
"""

from __future__ import annotations

import argparse
import datetime
import time

import numpy as np
import warp as wp

import _common
import warpmic as wm

YEAR = 365.25 * 24 * 3600.0
KYR, MYR = 1.0e3 * YEAR, 1.0e6 * YEAR
RESULTS = _common.ROOT / "benchmarks" / "results"


def _stem(part: str, meta: dict) -> str:
    return str(RESULTS / f"free_surface_{part}_{_common.device_tag(meta)}_float64_{datetime.date.today().isoformat()}")


def sailor(device, *, quick: bool, until_myr: float | None, surfaces=("sticky_air", "free"),
           control_until_myr: float | None = None, air_viscosity: float | None = None,
           viscosity_average: str = "harmonic") -> None:
    scene = _common.load_scene("drunken_sailor")
    cells = 25 if quick else 50
    until = (1.0 if quick else 6.0) if until_myr is None else until_myr
    cases = [(surface, dt, theta) for surface in surfaces
             for dt, theta in ((10.0, None), (2.5, None), (10.0, 0.5), (10.0, 1.0))]
    rows, curves = [], {}
    stokes = {"method": "direct"} if device == "cpu" else {"method": "multigrid"}
    for surface, dt_kyr, theta in cases:
        model = scene.build(cells, device=device, dt=dt_kyr * KYR, fssa=theta, stokes=stokes, surface_kind=surface,
                            air_viscosity=air_viscosity or scene.AIR_MATERIAL["viscosity"], viscosity_average=viscosity_average)
        t, vrms, top, bottom = [], [], [], []
        start = time.perf_counter()
        unstable = False
        # the small-dt control runs as many steps as the others (a quarter of the time) unless told how far
        horizon = control_until_myr if (dt_kyr < 10.0 and control_until_myr is not None) else until * dt_kyr / 10.0
        steps = int(round(horizon * 1e3 / dt_kyr))
        for _ in range(steps):
            try:
                model.step()
            except wm.StokesError:
                unstable = True
                break
            v = float(np.sqrt(model.vrms().numpy()[0] / model.grid.cell_count))
            t.append(model.time)
            vrms.append(v)
            top.append(float(model.counters["topography_max"].numpy()[0]))
            bottom.append(float(model.counters["topography_min"].numpy()[0]))
            if not v < scene.MAX_VRMS:
                unstable = True
                break
        seconds = time.perf_counter() - start
        label = (("sticky air" if surface == "sticky_air" else "free surface") + f", dt {dt_kyr:g} kyr, "
                 + ("no FSSA" if theta is None else f"FSSA θ = {theta:g}"))
        curves[label] = (np.array(t), np.array(vrms), np.array(top))
        rows.append({"surface": surface, "dt_kyr": dt_kyr, "fssa": theta or 0.0,
                     "cells": "x".join(str(c) for c in model.grid.cells), "steps": len(t),
                     "time_myr": t[-1] / MYR if t else 0.0, "unstable": unstable,
                     "vrms_first_cm_yr": vrms[0] * YEAR * 100, "vrms_max_cm_yr": max(vrms) * YEAR * 100,
                     "vrms_last_cm_yr": vrms[-1] * YEAR * 100, "topography_max_m": max(top), "topography_min_m": min(bottom),
                     "seconds": seconds})
        print(f"sailor {label}: {len(t)} steps to {rows[-1]['time_myr']:.3f} Myr, "
              f"{'UNSTABLE' if unstable else 'stable'}, v_rms max {rows[-1]['vrms_max_cm_yr']:.3g} cm/yr ({seconds:.1f} s)")
    meta = {**_common.metadata(device), "dtype": "float64", "part": "sailor", "stokes": stokes["method"]}
    meta["air_viscosity"] = air_viscosity or scene.AIR_MATERIAL["viscosity"]
    meta["viscosity_average"] = viscosity_average
    stem = _stem("sailor" + ("" if len(surfaces) > 1 else f"_{surfaces[0]}")
                 + ("" if air_viscosity is None else f"_air{air_viscosity:.0e}")
                 + ("" if viscosity_average == "harmonic" else f"_{viscosity_average}"), meta)
    _common.write_table(stem, rows, meta)
    _common.write_json(stem + "_curves.json", {"meta": meta, "curves": {k: {"time_myr": (c[0] / MYR).tolist(),
                       "vrms_cm_yr": (c[1] * YEAR * 100).tolist(), "topography_max_m": c[2].tolist()}
                       for k, c in curves.items()}})
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a, b) = plt.subplots(1, 2, figsize=(12, 4.5), constrained_layout=True)
    for label, (t, v, top) in curves.items():
        style = "-" if label.startswith("sticky") else "--"
        a.semilogy(t / MYR, v * YEAR * 100, style, label=label)
        b.plot(t / MYR, top / 1e3, style, label=label)
    a.set(xlabel="time [Myr]", ylabel="v_rms [cm/yr]", title=f"drunken sailor, {rows[-1]['cells']}, {meta['device_name']}")
    b.set(xlabel="time [Myr]", ylabel="topography max [km]", ylim=(-1, 5))
    a.legend(fontsize=7)
    fig.savefig(stem + ".png", dpi=110)
    plt.close(fig)
    print(f"wrote {stem}.png")


def relaxation(device, *, quick: bool, widths: tuple[int, ...] | None = None) -> None:
    scene = _common.load_scene("topography_relaxation")
    until = 30.0 if quick else 100.0
    dt = 2.0 if quick else 1.0
    widths = widths or ((28,) if quick else (28, 56, 112))
    grids = [(n, n * 20 // 7) for n in widths]
    # (cells, air thickness [km] (0: the free-surface wall), air viscosity [Pa s], build options)
    plain = {}
    cases = [((g[0], g[1] * 7 // 8), 0.0, 0.0, plain) for g in grids]
    cases += [(g, 100.0, 1e18, plain) for g in grids]
    base = grids[0] if len(grids) == 1 else grids[1]
    # the variants at the base grid: the lid 100 km thick everywhere (its base parallel to the surface)
    # rather than over a flat base; sticky air with the cut cells from the markers (before session 6);
    # the wall with geometric viscosity means (the lid's base resolved differently)
    cases += [((base[0], base[1] * 7 // 8), 0.0, 0.0, {"lid": "uniform"}), (base, 100.0, 1e18, {"lid": "uniform"}),
              (base, 100.0, 1e18, {"cut_cells": False}), ((base[0], base[1] * 7 // 8), 0.0, 0.0, {"viscosity_average": "geometric"})]
    # the same cell size for every air thickness (the error depends on where the surface sits in its cells)
    cases += [((base[0], round(base[1] * (700.0 + air) / 800.0)), air, 1e18, plain) for air in (50.0, 150.0, 200.0)]
    cases += [(base, 100.0, eta, plain) for eta in (1e17, 1e19, 1e20)]
    stokes = {"method": "direct"} if device == "cpu" else {"method": "multigrid"}
    rows, curves = [], {}
    for cells, air, eta, options in cases:
        try:
            model = scene.build(cells, device=device, air=air * 1e3, air_viscosity=eta or 1e18, dt=dt * KYR, stokes=stokes,
                                surface_kind="sticky_air" if air else "free", **options)
        except ValueError as error:  # an air layer thinner than two cells
            print(f"relaxation {cells} air {air} km: {error}")
            continue
        t, h, a = [0.0], [scene.AMPLITUDE], [scene.AMPLITUDE]
        start = time.perf_counter()
        while t[-1] < until * KYR * (1 - 1e-9):
            model.step()
            t.append(model.time)
            h.append(float(model.counters["topography_max"].numpy()[0]))
            a.append(scene.cosine_amplitude(model))
        seconds = time.perf_counter() - start
        result = scene.compare(np.array(t), np.array(h), until=until * KYR)
        cosine = scene.compare(np.array(t), np.array(a), until=until * KYR)
        result.update(cosine_relaxation_time_kyr=cosine["relaxation_time_kyr"],
                      cosine_max_relative_error=cosine["max_relative_error"])
        variant = ", ".join(f"{k} {v}" for k, v in options.items())
        label = (f"{cells[0]}x{cells[1]}, " + (f"air {air:g} km, {eta:.0e} Pa s" if air else "free surface")
                 + (f", {variant}" if variant else ""))
        curves[label] = (np.array(t), np.array(h))
        rows.append({"cells": f"{cells[0]}x{cells[1]}", "air_km": air, "air_viscosity": eta, "variant": variant or "-",
                     "cut_cells": bool(air) and options.get("cut_cells", True), "lid": options.get("lid", "flat"),
                     "viscosity_average": options.get("viscosity_average", "harmonic"),
                     "cosine_final_m": a[-1], "h_max_final_m": h[-1], "analytical_final_m": float(scene.analytical(t[-1])),
                     "C": model.sticky_air["C"] if model.sticky_air else 0.0, "dt_kyr": dt, "until_kyr": until, **result, "seconds": seconds})
        print(f"relaxation {label}: C = {rows[-1]['C']:.2e}, τ = {result['relaxation_time_kyr']:.2f} kyr "
              f"(cosine mode {cosine['relaxation_time_kyr']:.2f}), largest relative error {result['max_relative_error']:.3f} "
              f"(cosine mode {cosine['max_relative_error']:.3f}) ({seconds:.1f} s)")
    meta = {**_common.metadata(device), "dtype": "float64", "part": "relaxation", "stokes": stokes["method"], "fssa": 0.5}
    stem = _stem("relaxation", meta)
    _common.write_table(stem, rows, meta)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.5, 4.5), constrained_layout=True)
    tt = np.linspace(0.0, until * KYR, 200)
    ax.semilogy(tt / KYR, scene.analytical(tt), "k--", label="7 km exp(−t / 14.8 kyr)")
    for label, (t, h) in curves.items():
        ax.semilogy(t / KYR, np.maximum(h, 1.0), label=label)
    ax.set(xlabel="time [kyr]", ylabel="h_max [m]", title=f"Crameri et al. 2012 case 1, {meta['device_name']}")
    ax.legend(fontsize=7)
    fig.savefig(stem + ".png", dpi=110)
    plt.close(fig)
    print(f"wrote {stem}.png")


def modes(device, *, quick: bool, widths: tuple[int, ...] | None = None) -> None:
    """Crameri et al. (2012) case 1 by modes: the cos kx and cos 2kx amplitudes of the tracked surface
    (``wm.Topography.cosine_modes``) against the linear 7 km·exp(−t/τ) and the local-thickness estimate of
    the cos 2kx part (``lid_thickness_modes``), with the free-surface wall and with sticky air, at two grids;
    h_max against the reference beside the published codes' h_max (``CASE1_PUBLISHED``)."""
    scene = _common.load_scene("topography_relaxation")
    until = 30.0 if quick else 100.0
    dt = 2.0 if quick else 1.0
    widths = widths or ((28,) if quick else (28, 56))
    # (surface, cells, air [km], viscosity mean): the wall with geometric means (the lid's base on a cell face:
    # harmonic means thin it, session 6), 150 km of 1e18 Pa s air (C = 3.9e-4) with harmonic and geometric means
    cases = [("free", (n, n * 5 // 2), 0.0, "geometric") for n in widths]
    cases += [("sticky_air", (n, n * 85 // 28), 150.0, mean) for n in widths for mean in ("harmonic", "geometric")]
    stokes = {"method": "direct"} if device == "cpu" else {"method": "multigrid"}
    rows, curves = [], {}
    for surface, cells, air, mean in cases:
        model = scene.build(cells, device=device, air=air * 1e3, air_viscosity=1e18, dt=dt * KYR, stokes=stokes,
                            surface_kind=surface, viscosity_average=mean)
        t, h, a1, a2 = [0.0], [scene.AMPLITUDE], [scene.AMPLITUDE], [0.0]
        start = time.perf_counter()
        while t[-1] < until * KYR * (1 - 1e-9):
            model.step()
            t.append(model.time)
            h.append(float(model.counters["topography_max"].numpy()[0]))
            c1, c2 = model.topography.cosine_modes((1, 2))
            a1.append(c1)
            a2.append(c2)
        seconds = time.perf_counter() - start
        label = f"{'wall' if surface == 'free' else f'air {air:g} km'}, {cells[0]}x{cells[1]}, {mean}"
        curves[label] = {"time_kyr": (np.array(t) / KYR).tolist(), "h_max_m": h, "cos1_m": a1, "cos2_m": a2}
        rows.append({"surface": surface, "cells": f"{cells[0]}x{cells[1]}", "air_km": air, "viscosity_average": mean,
                     "C": model.sticky_air["C"] if model.sticky_air else 0.0, "dt_kyr": dt, "until_kyr": until, "seconds": seconds})
        print(f"modes {label}: {seconds:.0f} s", flush=True)
    meta = {**_common.metadata(device), "dtype": "float64", "part": "modes", "stokes": stokes["method"], "fssa": 0.5,
            "published": "h_max of the free-surface codes of Crameri et al. (2012) as distributed with ASPECT "
                         "(benchmarks/crameri_et_al/case_1), at 10-kyr spacing (and 89 kyr)"}
    stem = _stem("modes", meta)
    _common.write_table(stem, rows, meta)
    _common.write_json(stem + "_curves.json", {"meta": meta, "curves": curves})
    modes_report(stem)


def modes_report(stem: str) -> None:
    """The ``modes`` table and plot from its files (``stem.json``: one row a case, ``stem_curves.json``: h_max, the
    cos kx and cos 2kx amplitudes against time): the cos kx mode's largest error against the reference to the
    end, the cos 2kx amplitude at 20/40/60/100 kyr beside :func:`lid_thickness_modes`, h_max's error and where
    it leaves 5 %; then the published codes' h_max against the same reference. ``--part modes-report`` redoes it."""
    import json

    scene = _common.load_scene("topography_relaxation")
    saved = json.loads(open(stem + ".json").read())
    meta, curves = saved["meta"], json.loads(open(stem + "_curves.json").read())["curves"]
    cases = [r for r in saved["rows"] if not str(r["surface"]).startswith("published")]
    rows = []
    for case, (label, c) in zip(cases, curves.items()):
        t = np.array(c["time_kyr"]) * KYR
        h, a1, a2 = (np.array(c[k]) for k in ("h_max_m", "cos1_m", "cos2_m"))
        until = float(case["until_kyr"])
        estimate = scene.lid_thickness_modes(t, surface_kind=case["surface"], lid="flat")
        c["cos2_estimate_m"] = estimate["cos2"].tolist()
        exact = scene.analytical(t)
        cos1, hmax = scene.compare(t, a1, until=until * KYR), scene.compare(t, h, until=until * KYR)
        outside = np.abs(h - exact) / exact > 0.05
        row = {k: case[k] for k in ("surface", "cells", "air_km", "viscosity_average", "C", "dt_kyr", "until_kyr")}
        row.update(cos1_max_relative_error=cos1["max_relative_error"], cos1_relaxation_time_kyr=cos1["relaxation_time_kyr"],
                   cos1_final_m=float(a1[-1]), analytical_final_m=float(exact[-1]))
        checkpoints = [x for x in (20.0, 40.0, 60.0, 100.0) if x <= until]
        for x in checkpoints:
            i = int(np.argmin(np.abs(t - x * KYR)))
            row[f"cos2_{x:g}kyr_m"] = float(a2[i])
            row[f"cos2_estimate_{x:g}kyr_m"] = float(estimate["cos2"][i])
        for x in (50.0, 89.0, 100.0):
            if x <= until:
                i = int(np.argmin(np.abs(t - x * KYR)))
                row[f"h_max_relative_error_{x:g}kyr"] = float((h[i] - exact[i]) / exact[i])
        row.update(h_max_final_m=float(h[-1]), h_max_max_relative_error=hmax["max_relative_error"],
                   h_max_first_outside_5pc_kyr=float(t[np.argmax(outside)] / KYR) if outside.any() else None,
                   h_minus_cos1_cos2_final_m=float(h[-1] - a1[-1] - a2[-1]), seconds=case["seconds"])
        rows.append(row)
        print(f"modes {label}: cos kx within {cos1['max_relative_error']:.3f} (τ {cos1['relaxation_time_kyr']:.2f} kyr), "
              "cos 2kx " + ", ".join(f"{row[f'cos2_{x:g}kyr_m']:.1f} (estimate {row[f'cos2_estimate_{x:g}kyr_m']:.1f})"
                                     for x in checkpoints)
              + f" m at {checkpoints} kyr; h_max within {hmax['max_relative_error']:.3f}")
    until = max(float(r["until_kyr"]) for r in cases)
    times = np.array(scene.CASE1_PUBLISHED_TIMES_KYR)
    for code, values in scene.CASE1_PUBLISHED.items():  # the published codes' h_max against the same reference
        have = np.array([v is not None for v in values]) & (times <= until)
        hv = np.array(values, dtype=object)[have].astype(float)
        err = (hv - scene.analytical(times[have] * KYR)) / scene.analytical(times[have] * KYR)
        at = {f"h_max_relative_error_{x:g}kyr": float(e) for x, e in zip(times[have], err) if x in (50.0, 89.0, 100.0)}
        rows.append({"surface": f"published {code} (free surface)", "cells": "-", "until_kyr": float(times[have][-1]), **at,
                     "h_max_final_m": float(hv[-1]), "analytical_final_m": float(scene.analytical(times[have][-1] * KYR)),
                     "h_max_max_relative_error": float(np.abs(err).max()),
                     "h_max_first_outside_5pc_kyr": float(times[have][np.argmax(np.abs(err) > 0.05)]) if (np.abs(err) > 0.05).any() else None})
        print(f"published {code}: h_max relative error " + ", ".join(f"{e:+.3f} at {tt:g}" for e, tt in zip(err, times[have])))
    _common.write_table(stem, rows, meta, fieldnames=list(dict.fromkeys(k for row in rows for k in row)))
    _common.write_json(stem + "_curves.json", {"meta": meta, "curves": curves})
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a, b) = plt.subplots(1, 2, figsize=(12, 4.5), constrained_layout=True)
    tt = np.linspace(0.0, until * KYR, 200)
    a.axhspan(-0.05, 0.05, color="0.9", label="±5 %")
    for code, values in scene.CASE1_PUBLISHED.items():
        keep = [i for i, v in enumerate(values) if v is not None and times[i] <= until]
        a.plot(times[keep], [values[i] / scene.analytical(times[i] * KYR) - 1.0 for i in keep], "x",
               label=f"{code} h_max (published)")
    for label, c in curves.items():
        exact = scene.analytical(np.array(c["time_kyr"]) * KYR)
        line, = a.plot(c["time_kyr"], np.array(c["cos1_m"]) / exact - 1.0, label=f"{label}: cos kx")
        a.plot(c["time_kyr"], np.array(c["h_max_m"]) / exact - 1.0, ":", color=line.get_color())
        b.plot(c["time_kyr"], c["cos2_m"], color=line.get_color(), label=label)
    for surface, style in (("sticky_air", "k-."), ("free", "k:")):
        est = scene.lid_thickness_modes(tt, surface_kind=surface)
        b.plot(tt / KYR, est["cos2"], style, label=f"estimate, lid thickness ({'air' if surface == 'sticky_air' else 'wall'})")
    a.set(xlabel="time [kyr]", ylabel="relative to 7 km exp(−t/14.8 kyr), minus 1", ylim=(-0.5, 1.0),
          title=f"Crameri case 1: cos kx (solid), h_max (dotted), {meta['device_name']}")
    b.set(xlabel="time [kyr]", ylabel="cos 2kx amplitude [m]", title="the second-order cos 2kx part")
    a.legend(fontsize=6)
    b.legend(fontsize=6)
    fig.savefig(stem + ".png", dpi=110)
    plt.close(fig)
    print(f"wrote {stem}.png")


def case2(device, *, quick: bool, cells: tuple[int, int] | None = None, surfaces=("sticky_air",),
          stokes: str | None = None, dt_cap: float = 20.0, wall_limit: float | None = None) -> None:
    """Crameri et al. (2012) case 2: the plume under the lid lifts the surface; h_max(t) to 20 Myr (the
    Courant step capped at 20 kyr; ``--quick``: 1 Myr) against the published ~800 m, one row per surface."""
    import tempfile

    scene = _common.load_scene("topography_relaxation")
    cells = cells or ((28, 80) if quick else (56, 160))
    until = 1000.0 if quick else 20000.0
    rows, curves = [], {}
    for surface in surfaces:
        grid = cells if surface == "sticky_air" else (cells[0], cells[1] * 7 // 8)
        with tempfile.TemporaryDirectory() as out:
            summary = scene.main(["--device", device, "--case", "2", "--cells", str(grid[0]), str(grid[1]),
                                  "--surface", surface, "--until", str(until), "--every", "100000", "--out", out, "--dt", str(dt_cap),
                                  *(["--wall-limit", str(wall_limit)] if wall_limit else []),
                                  "--stokes", stokes or ("multigrid" if device != "cpu" else "direct")])
        t, h = np.array(summary["time_kyr"]), np.array(summary["h_max_m"])
        curves[surface] = (t, h)
        at = {f"h_max_{myr}myr_m": float(np.interp(myr * 1e3, t, h)) for myr in (5, 10, 15, 20) if myr * 1e3 <= t[-1]}
        rows.append({"surface": surface, "cells": f"{grid[0]}x{grid[1]}", "steps": summary["steps"],
                     "time_myr": t[-1] / 1e3, "h_max_final_m": summary["h_max_final_m"], **at,
                     "dt_cap_kyr": dt_cap, "reference_m": scene.CASE2_UPLIFT, "seconds": summary["seconds"]})
        print(f"case 2 {surface} {rows[-1]['cells']}: h_max {rows[-1]['h_max_final_m']:.0f} m at {t[-1] / 1e3:.1f} Myr "
              f"(about {scene.CASE2_UPLIFT:g} m at 20 Myr in Crameri et al. 2012; {summary['seconds']:.0f} s)")
    meta = {**_common.metadata(device), "dtype": "float64", "part": "case2",
            "stokes": stokes or ("multigrid" if device != "cpu" else "direct")}
    stem = _stem(f"case2_{cells[0]}x{cells[1]}" + ("" if dt_cap == 20.0 else f"_dt{dt_cap:g}") + ("" if surfaces == ("sticky_air",) else "_" + "_".join(surfaces)), meta)
    _common.write_table(stem, rows, meta)
    _common.write_json(stem + "_curves.json", {"meta": meta, "curves": {k: {"time_kyr": c[0].tolist(), "h_max_m": c[1].tolist()}
                                                                         for k, c in curves.items()}})
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.5, 4.5), constrained_layout=True)
    for surface, (t, h) in curves.items():
        ax.plot(t / 1e3, h, label=surface.replace("_", " "))
    ax.axhline(scene.CASE2_UPLIFT, color="k", ls="--", lw=0.8, label="~800 m at 20 Myr (Crameri et al. 2012)")
    ax.set(xlabel="time [Myr]", ylabel="h_max [m]", title=f"Crameri et al. 2012 case 2, {meta['device_name']}")
    ax.legend(fontsize=7)
    fig.savefig(stem + ".png", dpi=110)
    plt.close(fig)
    print(f"wrote {stem}.png")


def case2_summary(device) -> None:
    """Case 2 against resolution: the ``case2`` runs' curves in ``benchmarks/results`` (``*_case2*_curves.json``,
    every device's) side by side, h_max at the published codes' times against their band (``CASE2_PUBLISHED``:
    the free-surface results of Crameri et al. 2012 as ASPECT distributes them); one table and one plot."""
    import json

    scene = _common.load_scene("topography_relaxation")
    every = np.array(scene.CASE2_PUBLISHED_TIMES_MYR)
    curves = np.array(list(scene.CASE2_PUBLISHED.values()))
    key = np.isin(every, (1.0, 3.0, 5.0, 10.0, 15.0, 20.0))  # the table's times; the plot has every Myr
    times, band = every[key], curves[:, key]
    low, high = band.min(axis=0), band.max(axis=0)
    runs = []
    for path in sorted(RESULTS.glob("free_surface_case2*_float64_*_curves.json")):  # every device's runs
        data = json.loads(path.read_text())
        where = "CPU" if data["meta"]["device"] == "cpu" else data["meta"]["device_name"]
        for surface, curve in data["curves"].items():
            t, h = np.array(curve["time_kyr"]) / 1e3, np.array(curve["h_max_m"])
            summary = json.loads(path.with_name(path.name.replace("_curves.json", ".json")).read_text())
            row = next(r for r in summary["rows"] if r["surface"] == surface)
            cells = row["cells"] + ("" if row.get("dt_cap_kyr", 20.0) == 20.0 else f", dt ≤ {row['dt_cap_kyr']:g} kyr") + f", {where}"
            runs.append((cells, surface, t, h, path.name))
    runs.sort(key=lambda r: (int(r[0].split("x")[0]), r[0], r[1]))
    table = []
    for code, values in scene.CASE2_PUBLISHED.items():
        table.append({"run": f"published {code}", "cells": "-",
                      **{f"h_max_{m:g}myr_m": v for m, v in zip(times, np.array(values)[key])}})
    table.append({"run": "published band (min)", "cells": "-", **{f"h_max_{m:g}myr_m": float(v) for m, v in zip(times, low)}})
    table.append({"run": "published band (max)", "cells": "-", **{f"h_max_{m:g}myr_m": float(v) for m, v in zip(times, high)}})
    for cells, surface, t, h, name in runs:
        at = np.where(times <= t[-1] * (1 + 1e-9), np.interp(times, t, h), np.nan)  # NaN past where a run stopped
        reached = every <= t[-1] * (1 + 1e-9)
        short = curves.min(axis=0) - np.interp(every, t, h)  # below the band's lower edge [m]
        row = {"run": f"warpmic {surface}", "cells": cells, **{f"h_max_{m:g}myr_m": float(v) for m, v in zip(times, at)},
               "h_max_peak_m": float(h.max()), "peak_myr": float(t[np.argmax(h)]),
               "below_band_20myr_m": float(max(low[-1] - at[-1], 0.0)), "within_band_20myr": bool(low[-1] <= at[-1] <= high[-1]),
               "largest_shortfall_from_band_m": float(np.max(short[reached])) if reached.any() else None,
               "largest_shortfall_at_myr": float(every[reached][np.argmax(short[reached])]) if reached.any() else None,
               "reached_myr": float(t[-1]), "file": name}
        table.append(row)
        print(f"case 2 {cells} {surface}: " + ", ".join(f"{v:.0f}" for v in at) + f" m at {times.tolist()} Myr "
              f"(band {', '.join(f'{a:.0f}-{b:.0f}' for a, b in zip(low, high))}); peak {h.max():.0f} m at {t[np.argmax(h)]:.1f} Myr")
    meta = {**_common.metadata(device), "dtype": "float64", "part": "case2_summary",
            "published": "h_max of the free-surface codes of Crameri et al. (2012) as distributed with ASPECT "
                         "(geodynamics/aspect benchmarks/crameri_et_al/case_2/*_fs.dat)"}
    stem = _stem("case2_summary", meta)
    _common.write_table(stem, table, meta, fieldnames=list(dict.fromkeys(k for row in table for k in row)))
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.5, 4.5), constrained_layout=True)
    ax.fill_between(every, curves.min(axis=0), curves.max(axis=0), color="0.85",
                    label="published band (MILAMIN_VEP, SULEC, Underworld)")
    for code, values in scene.CASE2_PUBLISHED.items():
        ax.plot(every, values, "x", ms=4, label=code)
    for cells, surface, t, h, name in runs:
        ax.plot(t, h, label=f"warpmic {cells} ({surface.replace('_', ' ')})")
    ax.set(xlabel="time [Myr]", ylabel="h_max [m]", title=f"Crameri et al. 2012 case 2, {meta['device_name']}")
    ax.legend(fontsize=7)
    fig.savefig(stem + ".png", dpi=110)
    plt.close(fig)
    print(f"wrote {stem}.png")


def _column():
    """Viscosity and density of the drunken-sailor column (air 1e15: a contrast of 1e6 to the lid)."""
    def interface(x):
        return 400e3 + 5e3 * np.cos(2 * np.pi * x / 500e3)

    def density(x, y):
        return np.where(y > 500e3, 0.0, np.where(y > interface(x), 3300.0, 3200.0))

    def viscosity(x, y):
        return np.where(y > 500e3, 1e15, np.where(y > interface(x), 1e21, 1e20))

    return viscosity, density


class _krylov_clock:
    """Wall time spent in the multigrid FGMRES loop (``warpmic.stokes.multigrid.fgmres``, wrapped while the cost
    part runs) apart from the setup (coefficients, the hierarchy's refresh); ``wrapped`` False where that
    function is not there (the timing then stays whole-call only)."""

    def __init__(self) -> None:
        from warpmic.stokes import multigrid

        self.module, self.seconds = multigrid, 0.0
        self.original = getattr(multigrid, "fgmres", None)
        self.wrapped = callable(self.original)
        if self.wrapped:
            def timed(*args, **kwargs):
                start = time.perf_counter()
                try:
                    return self.original(*args, **kwargs)
                finally:
                    self.seconds += time.perf_counter() - start
            multigrid.fgmres = timed

    def restore(self) -> None:
        if self.wrapped:
            self.module.fgmres = self.original


COST_CASES = {  # key: (FSSA θ, StokesSystem.fssa_band, schur_fssa: the translation mode)
    "plain": (None, "auto", True),
    "fused": (0.5, "fused", True),  # session 8: the FSSA term fused into every operator launch
    "band": (0.5, "auto", True),  # session 9 default: the term on its band (warpmic.stokes.system.FSSA_BAND_FRACTION)
    "lumped": (0.5, "auto", False),  # the lumped Schur diagonal alone (before session 8)
    "reuse": (0.5, "auto", "reuse"),  # the band, the translation mode kept across refreshes (schur_fssa="reuse")
    "s9a": (0.5, "auto", True),  # the band as session 9's first round left it: the coarsest inverse without FSSA, u by CG
    "cg": (0.5, "auto", True),  # the band, the mode's u by 2 V-cycle-preconditioned CG steps (SETUP "cg", session 9a)
    "coarse": (0.5, "auto", True),  # the band, the mode's u from level 1 (SETUP "coarse": the default since session 9b)
}
"""``s9a`` (:func:`_emulate_s9a`): the coarse systems' own θ and Δt left at 0, as before session 9b's fix of
:func:`warpmic.stokes.multigrid.coarsen_fssa`, so the coarsest level's assembled dense inverse lacked the FSSA
term (its matrix-free operator had it)."""


_SETUPS = {"s9a": "cg", "cg": "cg", "coarse": "coarse"}  # case: the translation mode's set-up (fssa_schur.SETUP)


def _case_setup(solver, key: str) -> None:
    """The case's set-up of the solver's translation mode (:data:`_SETUPS`; ``"coarse"`` from level 1), set on the
    kept mode object from the next refresh on (trees without ``fssa_schur.SETUP``: nothing), and ``s9a``'s coarse
    levels (:func:`_emulate_s9a`)."""
    if key == "s9a":
        _emulate_s9a(solver)
    mode = solver.preconditioner.__dict__.get("_fssa_mode_work")
    if key in _SETUPS and mode is not None and hasattr(mode, "method"):
        mode.method, mode.level = _SETUPS[key], 1


def _emulate_s9a(solver) -> None:
    """Mark ``solver``'s coarse levels so that each refresh leaves their own θ and Δt at 0 (case ``s9a``): a
    wrapper of ``multigrid.coarsen_fssa``, installed once, zeroes them after the function for marked systems."""
    from warpmic.stokes import multigrid

    if not getattr(multigrid.coarsen_fssa, "emulates_s9a", False):
        original = multigrid.coarsen_fssa

        def coarsen(fine, coarse):
            original(fine, coarse)
            if getattr(coarse, "_emulate_s9a", False):
                coarse.fssa_theta.zero_()
                coarse.fssa_dt.zero_()

        coarsen.emulates_s9a = True
        multigrid.coarsen_fssa = coarsen
    for level in solver.preconditioner.levels[1:]:
        level.system._emulate_s9a = True


def fssa_cost(device, *, quick: bool, sizes: list[int] | None = None, repeats: int = 3, precision: str = "working",
              cases: tuple[str, ...] = ("plain", "fused", "band")) -> None:
    """One solve per case and size (module doc), the cases interleaved so that a change of the shared machine's
    load hits them alike; wall and process (CPU) time, fastest of ``repeats``, the load average beside them."""
    import os

    sizes = sizes or ([32] if quick else [64, 128])
    rows = []
    for n in sizes:
        grid = wm.Grid(cells=(n, n), extent=(500e3, 600e3), device=device)
        viscosity, density = _column()
        eta = {at: wm.GridField.from_function(grid, viscosity, at=at) for at in ("centers", "nodes")}
        rho = {at: wm.GridField.from_function(grid, density, at=at) for at in ("vx", "vy")}
        krylov = _krylov_clock()
        runs = {}
        for key in cases:
            theta, band, mode = COST_CASES[key]
            fssa = None if theta is None else wm.FSSA(theta=theta, dt=wp.full(1, 10 * KYR, dtype=grid.scalar, device=device))
            solver = wm.StokesSolver(grid, gravity=(0.0, -10.0), bc={"bottom": "no_slip"}, method="multigrid", rtol=1e-8,
                                    precision=precision, schur_fssa=mode)
            solver.solve(eta, density=rho)  # build the system and the hierarchy, compile
            solver.system.fssa_band = band
            solver.solve(eta, density=rho, fssa=fssa)
            _case_setup(solver, key)  # the mode object exists from the first FSSA solve on
            solver.solve(eta, density=rho, fssa=fssa)
            runs[key] = (solver, fssa, {"times": [], "cpu": [], "krylov": [], "iterations": [], "residuals": []})
        loads = [os.getloadavg()[0]]
        for _ in range(repeats):
            for key, (solver, fssa, record) in runs.items():
                wp.synchronize_device(device)
                krylov.seconds = 0.0
                start, cpu = time.perf_counter(), time.process_time()
                solution = solver.solve(eta, density=rho, fssa=fssa)
                wp.synchronize_device(device)
                record["times"].append(time.perf_counter() - start)
                record["cpu"].append(time.process_time() - cpu)
                record["krylov"].append(krylov.seconds)
                record["iterations"].append(solution.iterations)
                record["residuals"].append(float(solution.residual))
            loads.append(os.getloadavg()[0])
        krylov.restore()
        first = len(rows)
        for key, (solver, fssa, record) in runs.items():
            times, krylov_times = np.array(record["times"]), np.array(record["krylov"])
            bands = [int(getattr(level.system.fssa[1], "banded", 0)) for level in solver.preconditioner.levels] if fssa else []
            rows.append({"cells": f"{n}x{n}", "case": key, "fssa": COST_CASES[key][0] or 0.0,
                         "schur": "lumped+mode" if COST_CASES[key][2] and fssa else "lumped",
                         "fssa_band": COST_CASES[key][1] if fssa else "", "banded_levels": "".join(map(str, bands)),
                         "iterations": int(np.median(record["iterations"])),
                         "seconds": float(np.median(times)), "seconds_min": float(times.min()),
                         "cpu_seconds_min": float(np.min(record["cpu"])),
                         "krylov_seconds_min": float(krylov_times.min()) if krylov.wrapped else None,
                         "setup_seconds_min": float(np.min(times - krylov_times)) if krylov.wrapped else None,
                         "repeats": repeats, "residual": max(record["residuals"]),
                         "load_min": float(min(loads)), "load_max": float(max(loads))})
        plain = next((row for row in rows[first:] if row["case"] == "plain"), None)
        for row in rows[first:]:
            if plain is None:
                break
            row["iterations_ratio"] = row["iterations"] / plain["iterations"]
            for name in ("seconds", "seconds_min", "cpu_seconds_min", "krylov_seconds_min"):
                if row.get(name) is not None:
                    row[name + "_ratio"] = row[name] / plain[name]
            if row.get("setup_seconds_min") is not None:
                row["setup_seconds_extra"] = row["setup_seconds_min"] - plain["setup_seconds_min"]
            print(f"cost {row['cells']} {row['case']:>6s}: {row['iterations']} iterations, fastest {row['seconds_min']:.3f} s "
                  f"(x{row['seconds_min_ratio']:.3f}), CPU {row['cpu_seconds_min']:.3f} s (x{row['cpu_seconds_min_ratio']:.3f})"
                  + (f", Krylov loop x{row['krylov_seconds_min_ratio']:.3f}, set-up {row['setup_seconds_extra']:+.3f} s"
                     if krylov.wrapped else "") + f"; load {row['load_min']:.2f}-{row['load_max']:.2f}")
    meta = {**_common.metadata(device), "dtype": "float64", "part": "cost", "contrast": 1e6, "rtol": 1e-8, "precision": precision,
            "multigrid": "StokesSolver(method='multigrid') defaults", "cases": {k: COST_CASES[k] for k in cases},
            "timing": "median and fastest of the repeats (wall; cpu: process time), after a warm-up solve, cases interleaved",
            "openblas_threads": os.environ.get("OPENBLAS_NUM_THREADS")}
    _common.write_table(_stem("cost" + ("" if sizes == [50] else "_" + "_".join(str(n) for n in sizes))
                                  + ("" if precision == "working" else "_" + precision) + "_s9b", meta), rows, meta,
                        fieldnames=list(dict.fromkeys(k for row in rows for k in row)))


def fssa_cost_loop(device, *, quick: bool, sizes: list[int] | None = None, steps: int = 10,
                   cases: tuple[str, ...] = ("plain", "fused", "band"), suffix: str = "") -> None:
    """The Stokes solves of the drunken sailor's own time loop (``examples/drunken_sailor.py``'s model, FSSA
    θ = 0.5, sticky air 1e16, dt = 10 kyr, multigrid, n × 6n/5 cells, run by ``wm.Simulation``) for ``steps``
    steps after a first (compile, hierarchy). The model's solver (case ``band``, the default) is wrapped so that
    each of its solves is repeated, with the same coefficients and warm-start guess, by a solver per other case of
    :data:`COST_CASES` (``plain``: the same solve without FSSA; dt = 10 kyr without FSSA is the unstable case, so
    a run of its own would not share the flow); the order of the cases rotates from step to step. Wall and
    process time of each solve (set-up included), FGMRES iterations per step."""
    import os

    scene = _common.load_scene("drunken_sailor")
    sizes = sizes or ([32] if quick else [64, 128])
    rows = []
    for n in sizes:
        model = scene.build(n, device=device, dt=10 * KYR, fssa=0.5, stokes={"method": "multigrid"})
        sim = wm.Simulation(model, stop_iteration=steps + 1, units=wm.Units.geological())
        sim.step()  # compile, build the model's solver
        own = model._stokes_solver
        solvers = {}
        for key in cases:
            theta, band, mode = COST_CASES[key]
            solver = own if key == "band" else wm.StokesSolver(model.grid, gravity=model.gravity, bc=model.bc,
                                                                 method="multigrid", schur_fssa=mode)
            solvers[key] = (solver, theta is not None, band)
        records = {key: {"wall": [], "cpu": [], "iterations": []} for key in cases}
        original = own.solve
        turn = [0]

        def solve(viscosity, **kwargs):
            order = list(solvers)
            order = order[turn[0] % len(order):] + order[:turn[0] % len(order)]
            turn[0] += 1
            result = None
            for key in order:
                solver, stabilised, band = solvers[key]
                arguments = dict(kwargs) if stabilised else {k: v for k, v in kwargs.items() if k != "fssa"}
                run = original if solver is own else solver.solve
                wp.synchronize_device(device)
                start, cpu = time.perf_counter(), time.process_time()
                solution = run(viscosity, **arguments)
                wp.synchronize_device(device)
                if records[key] is not None:
                    records[key]["wall"].append(time.perf_counter() - start)
                    records[key]["cpu"].append(time.process_time() - cpu)
                    records[key]["iterations"].append(int(solution.iterations))
                if solver.system is not None and solver.system.fssa_band != band:
                    solver.system.fssa_band = band  # from its next solve on (the first built the system)
                if records[key] is None and solver.preconditioner is not None:
                    _case_setup(solver, key)  # from its next refresh on
                if solver is own:
                    result = solution
            return result

        own.solve = solve
        saved = records
        records = {key: None for key in cases}  # the first wrapped step builds the other solvers: not timed
        sim.step()
        records = saved
        loads = [os.getloadavg()[0]]
        for _ in range(steps):
            sim.step()
            loads.append(os.getloadavg()[0])
        own.solve = original
        first = len(rows)
        for key, record in records.items():
            rows.append({"cells": "x".join(str(c) for c in model.grid.cells), "case": key,
                         "fssa": COST_CASES[key][0] or 0.0, "steps": steps,
                         "iterations": int(np.sum(record["iterations"])),
                         "iterations_per_step": " ".join(map(str, record["iterations"])),
                         "stokes_seconds": float(np.sum(record["wall"])), "stokes_cpu_seconds": float(np.sum(record["cpu"])),
                         "load_min": float(min(loads)), "load_max": float(max(loads))})
        plain = next((row for row in rows[first:] if row["case"] == "plain"), None)
        for row in rows[first:]:
            if plain is not None:
                for name in ("iterations", "stokes_seconds", "stokes_cpu_seconds"):
                    row[name + "_ratio"] = row[name] / plain[name]
            print(f"loop {row['cells']} {row['case']:>6s}: {steps} steps, {row['iterations']} iterations "
                  f"({row['iterations_per_step']}), Stokes {row['stokes_seconds']:.2f} s, CPU {row['stokes_cpu_seconds']:.2f} s"
                  + (f" (x{row['stokes_seconds_ratio']:.3f}, CPU x{row['stokes_cpu_seconds_ratio']:.3f})" if plain else "")
                  + f"; load {row['load_min']:.2f}-{row['load_max']:.2f}")
    meta = {**_common.metadata(device), "dtype": "float64", "part": "cost-loop", "steps": steps, "dt_kyr": 10,
            "cases": {k: COST_CASES[k] for k in cases}, "scene": "examples/drunken_sailor.py build(n), FSSA 0.5, multigrid",
            "timing": "each solve of the model's step repeated per case with the same arguments (wall, synchronised; "
                      "cpu: process time), after a first step, the order rotating",
            "coarsest_symmetric": bool(suffix),
            "openblas_threads": os.environ.get("OPENBLAS_NUM_THREADS")}
    _common.write_table(_stem("cost_loop_" + "_".join(str(n) for n in sizes) + "_s9b" + suffix, meta), rows, meta,
                        fieldnames=list(dict.fromkeys(k for row in rows for k in row)))


def schur_study(device, *, quick: bool, sizes: list[int] | None = None, spectrum_size: int | None = None) -> None:
    """FGMRES iterations of the drunken-sailor column (as ``cost``) without FSSA and with FSSA θ ∈ {0.5, 1} at
    Δt ∈ {1, 10, 100} kyr, the Schur scaling the lumped diagonal alone or with the FSSA translation mode
    (:mod:`warpmic.stokes.fssa_schur`), on n × n cells (``--cost-sizes``, default 64 96 128; ``--quick``: 32);
    and (``--spectrum-size`` n, default 32 where n ≤ 48 is asked; 0: none) the smallest eigenvalues of the
    lumped-preconditioned Schur complement Ŝ⁻¹ S, S = C − D A⁻¹ G from the assembled operator (scipy, exact A⁻¹),
    with the mode's correction and without, and the overlap of the first eigenvector with z."""
    sizes = sizes or ([32] if quick else [64, 96, 128])
    viscosity, density = _column()
    rows, spectra = [], []
    for n in sizes:
        grid = wm.Grid(cells=(n, n), extent=(500e3, 600e3), device=device)
        eta = {at: wm.GridField.from_function(grid, viscosity, at=at) for at in ("centers", "nodes")}
        rho = {at: wm.GridField.from_function(grid, density, at=at) for at in ("vx", "vy")}
        plain = None
        for theta, dt_kyr in [(None, 0.0)] + [(t, d) for t in (0.5, 1.0) for d in (1.0, 10.0, 100.0)]:
            row = {"cells": f"{n}x{n}", "fssa": theta or 0.0, "dt_kyr": dt_kyr}
            for mode in ((True,) if theta is None else (False, True)):
                fssa = None if theta is None else wm.FSSA(theta=theta, dt=dt_kyr * KYR)
                solver = wm.StokesSolver(grid, gravity=(0.0, -10.0), bc={"bottom": "no_slip"}, method="multigrid",
                                        rtol=1e-8, schur_fssa=mode)
                solution = solver.solve(eta, density=rho, fssa=fssa)
                key = "iterations_mode" if mode and theta is not None else "iterations_lumped"
                row[key] = solution.iterations
                translation = solver.preconditioner._fssa_mode
                if translation is not None:
                    row["E"] = translation.energy
            plain = row["iterations_lumped"] if theta is None else plain
            if theta is not None:
                row["increase_lumped"] = row["iterations_lumped"] / plain - 1.0
                row["increase_mode"] = row["iterations_mode"] / plain - 1.0
            rows.append(row)
            print(f"schur {row['cells']} θ = {theta} Δt = {dt_kyr:g} kyr: lumped {row['iterations_lumped']}"
                  + (f", with the mode {row['iterations_mode']} ({100 * row['increase_mode']:+.0f} % against "
                     f"{100 * row['increase_lumped']:+.0f} %)" if theta is not None else ""), flush=True)
    if spectrum_size is None:
        spectrum_size = 32 if min(sizes) <= 48 else 0
    if spectrum_size:
        spectra = _schur_spectrum(device, spectrum_size, viscosity, density)
    meta = {**_common.metadata(device), "dtype": "float64", "part": "schur", "contrast": 1e6, "rtol": 1e-8,
            "multigrid": "StokesSolver(method='multigrid') defaults; schur_fssa False (lumped) / True (mode)",
            "spectrum": spectra}
    _common.write_table(_stem("schur_" + "_".join(str(n) for n in sizes), meta), rows, meta,
                        fieldnames=list(dict.fromkeys(k for row in rows for k in row)))


def _schur_spectrum(device, n: int, viscosity, density) -> list[dict]:
    """The smallest eigenvalues of Ŝ⁻¹ S and (Ŝ⁻¹ + z zᵀ/E) S at n × n (``schur_study``)."""
    import scipy.sparse.linalg as spla
    from warpmic.stokes.assembly import assemble

    grid = wm.Grid(cells=(n, n), extent=(500e3, 600e3), device=device)
    eta = {at: wm.GridField.from_function(grid, viscosity, at=at) for at in ("centers", "nodes")}
    rho = {at: wm.GridField.from_function(grid, density, at=at) for at in ("vx", "vy")}
    out = []
    for theta, dt_kyr in ((None, 0.0), (0.5, 10.0), (1.0, 100.0)):
        fssa = None if theta is None else wm.FSSA(theta=theta, dt=dt_kyr * KYR)
        solver = wm.StokesSolver(grid, gravity=(0.0, -10.0), bc={"bottom": "no_slip"}, method="multigrid", rtol=1e-8)
        solver.solve(eta, density=rho, fssa=fssa)
        system, pre = solver.system, solver.preconditioner
        K = assemble(system).tocsc()
        nv = system.velocity_size
        A, G, D, C = K[:nv, :nv], K[:nv, nv:], K[nv:, :nv], K[nv:, nv:]
        S = C.toarray() - D @ spla.splu(A).solve(G.toarray())
        lumped = pre.schur_inv.numpy().astype(np.float64).ravel()
        entry = {"cells": f"{n}x{n}", "fssa": theta or 0.0, "dt_kyr": dt_kyr}
        M = lumped[:, None] * S
        values, vectors = np.linalg.eig(M)
        order = np.argsort(np.abs(values))  # [0]: the constant pressure (the closed box's null space)
        entry["smallest_lumped"] = [round(float(v), 4) for v in values[order[1:5]].real]
        if pre._fssa_mode is not None:
            z = pre._fssa_mode.z.numpy().astype(np.float64).ravel()
            corrected = np.linalg.eigvals(M + np.outer(z, z @ S) / (z @ S @ z))
            entry["smallest_mode"] = [round(float(v), 4) for v in np.sort_complex(corrected)[1:5].real]
            ones = np.ones_like(z) / np.sqrt(z.size)
            v = vectors[:, order[1]].real
            zc, vc = z - (z @ ones) * ones, v - (v @ ones) * ones  # modulo the constant
            entry["first_eigenvector_overlap_with_z"] = round(float(abs(vc @ zc) / np.linalg.norm(vc) / np.linalg.norm(zc)), 4)
        print(f"schur spectrum {entry}")
        out.append(entry)
    return out


def loop_stall(device, *, quick: bool, sizes: list[int] | None = None, step: int = 5, spectrum: bool = True) -> None:
    """Why the warm-started FSSA solves of the drunken sailor's loop take 2-3 iterations more than the plain ones
    (``--part loop-stall``): the scene (``examples/drunken_sailor.py``, θ 0.5, multigrid, n × 6n/5 cells,
    ``--cost-sizes``, default 32) run ``step`` steps, the next step's solve captured (coefficients, warm-start
    guess, assembled operator K, b). At that state: the model's multigrid solve again with the translation mode's
    velocity u from 2 CG steps (default), 6 steps, or exact (scipy), without the mode, and with a near-exact
    velocity solve (``inner_iterations=4``), and as session 9's first round solved it (case ``s9a``: the coarsest
    level's dense inverse without the FSSA term), beside the same solves without FSSA; FGMRES (numpy) with the exact
    A⁻¹ in the block-triangular preconditioner, lumped Ŝ⁻¹ with and without the mode, cold and warm; and
    (``spectrum``) the smallest eigenvalues of Ŝ⁻¹S (exact S) with each eigenvector's lateral wavenumber k (its
    row of largest weight against cos(kπx/L)) and its rows. Files ``free_surface_loop_stall_<n>_...``."""
    import scipy.sparse.linalg as spla
    from warpmic.stokes import fssa_schur
    from warpmic.stokes.assembly import assemble

    scene = _common.load_scene("drunken_sailor")
    rows, spectra = [], []
    for n in sizes or [32]:
        model = scene.build(n, device=device, dt=10 * KYR, fssa=0.5, stokes={"method": "multigrid"})
        sim = wm.Simulation(model, stop_iteration=step + 2, units=wm.Units.geological())
        for _ in range(step):
            sim.step()
        own, captured = model._stokes_solver, {}
        original = own.solve

        def capture(viscosity, **kwargs):
            solution = original(viscosity, **kwargs)
            if not captured:
                captured.update(viscosity=viscosity, kwargs=kwargs)
            return solution

        own.solve = capture
        sim.step()
        own.solve = original
        viscosity, kwargs = captured["viscosity"], captured["kwargs"]
        plain_kwargs = {k: v for k, v in kwargs.items() if k != "fssa"}
        solution = original(viscosity, **kwargs)  # the state again (the step moved the markers, not this solve's inputs)
        system, pre = own.system, own.preconditioner
        nv = system.velocity_size
        K = assemble(system).tocsc()
        A, G, D, C = K[:nv, :nv].tocsc(), K[:nv, nv:], K[nv:, :nv], K[nv:, nv:]
        b = system.zeros()
        system.residual(system.zeros(), b)
        b = b.numpy().astype(np.float64)
        own._set_guess(kwargs.get("guess"))
        guess = own._x.numpy().astype(np.float64).copy()
        z = pre._fssa_mode.z.numpy().astype(np.float64).ravel()
        lumped = pre.schur_inv.numpy().astype(np.float64).ravel()
        lu = spla.splu(A)
        u_exact = -lu.solve(G @ z)
        cells = "x".join(str(c) for c in model.grid.cells)

        def live(label, *, steps=None, exact=False, mode=True, inner=None, s9a=False, cg=False):
            saved = fssa_schur.STEPS, fssa_schur.TranslationMode._velocity, pre.schur_fssa, pre._inner_option
            setup = getattr(fssa_schur, "SETUP", None)
            if s9a:
                _emulate_s9a(own)
                fssa_schur.SETUP = "cg"
            if cg or steps is not None:
                fssa_schur.SETUP = "cg"
            if steps is not None:
                fssa_schur.STEPS = steps
            if exact:
                fssa_schur.TranslationMode._velocity = lambda self, pre, top: self._u.assign(u_exact)
            pre.schur_fssa, pre._inner_option, pre._fssa_mode_work, pre._tape = mode, inner, None, None
            try:
                result = original(viscosity, **kwargs)
            finally:
                fssa_schur.STEPS, fssa_schur.TranslationMode._velocity, pre.schur_fssa, pre._inner_option = saved
                pre._fssa_mode_work, pre._tape = None, None
                if setup is not None:
                    fssa_schur.SETUP = setup
                for level in pre.levels[1:]:
                    level.system._emulate_s9a = False
            return result

        cases = [("FSSA, mode u from level 1 (default)", lambda: solution),
                 ("FSSA, mode u by 2 CG steps", lambda: live("cg", cg=True)),
                 ("FSSA, session 9a: the coarsest inverse without the FSSA term", lambda: live("s9a", s9a=True)),
                 ("FSSA, mode u by 6 CG steps", lambda: live("6", steps=6)),
                 ("FSSA, mode u exact", lambda: live("exact", exact=True)),
                 ("FSSA, lumped alone", lambda: live("lumped", mode=False)),
                 ("FSSA, mode, inner_iterations=4", lambda: live("inner", inner=4))]
        for inner in (None, 4):
            other = wm.StokesSolver(model.grid, gravity=model.gravity, bc=model.bc, method="multigrid",
                                    **({} if inner is None else {"inner_iterations": inner}))
            cases.append((f"plain{'' if inner is None else ', inner_iterations=4'}",
                          lambda other=other: other.solve(viscosity, **plain_kwargs)))
        for label, run in cases:
            result = run()
            rows.append({"cells": cells, "step": step + 1, "solver": "multigrid FGMRES", "case": label,
                         "iterations": int(result.iterations), "warm": bool(result.warm_started),
                         "history": " ".join(f"{h:.3g}" for h in result.residuals[:12])})
            print(f"loop-stall {cells} {label}: {result.iterations} iterations; {rows[-1]['history']}", flush=True)
        # the same problem without FSSA, assembled (a solver of its own: the plain coefficients)
        plain = wm.StokesSolver(model.grid, gravity=model.gravity, bc=model.bc, method="multigrid")
        plain.solve(viscosity, **plain_kwargs)
        Kp = assemble(plain.system).tocsc()
        lumped_p = plain.preconditioner.schur_inv.numpy().astype(np.float64).ravel()
        lu_p = spla.splu(Kp[:nv, :nv].tocsc())
        schur = {"FSSA": (K, lu, lumped, G, D, C), "plain": (Kp, lu_p, lumped_p, Kp[:nv, nv:], Kp[nv:, :nv], Kp[nv:, nv:])}
        S = {key: C_.toarray() - D_ @ lu_.solve(G_.toarray()) for key, (_, lu_, _, G_, D_, C_) in schur.items()}
        energy = float(z @ S["FSSA"] @ z)
        for key, with_mode in (("plain", False), ("FSSA", False), ("FSSA", True)):
            K_, lu_, lumped_, G_, _, _ = schur[key]
            for start, x0 in (("cold", np.zeros_like(guess)), ("warm", guess)):
                history = _exact_fgmres(K_, lu_, lumped_, G_, nv, b, x0, z if with_mode else None, energy, 25)
                tolerance = 1e-8  # the model's rtol, relative to F(0) as the solver's r0
                reached = np.flatnonzero(history <= tolerance)
                rows.append({"cells": cells, "step": step + 1, "solver": "GMRES, exact A⁻¹ (numpy)",
                             "case": f"{key}{', mode' if with_mode else ''}, {start}",
                             "iterations": int(reached[0]) if reached.size else -1, "warm": start == "warm",
                             "history": " ".join(f"{h:.3g}" for h in history[:12])})
                print(f"loop-stall {cells} exact A {rows[-1]['case']}: {rows[-1]['iterations']}; {rows[-1]['history']}", flush=True)
        if spectrum:
            ny = model.grid.cells[1]
            x = (np.arange(n) + 0.5) / n
            for key, with_mode in (("plain", False), ("FSSA", False), ("FSSA", True)):
                M = schur[key][2][:, None] * S[key]
                if with_mode:
                    M = M + np.outer(z, z @ S[key]) / energy
                values, vectors = np.linalg.eig(M)
                order = np.argsort(np.abs(values))[1:8]  # [0]: the constant pressure
                entry = {"cells": cells, "case": key + (", mode" if with_mode else ""), "eigenvalues": [], "k": [], "rows": []}
                for i in order:
                    v = vectors[:, i].real.reshape(n, ny)
                    peak = int(np.argmax(np.abs(v).sum(axis=0)))
                    profile = v[:, peak]
                    fit = [abs(np.cos(k * np.pi * x) @ profile) / np.linalg.norm(np.cos(k * np.pi * x)) for k in range(6)]
                    entry["eigenvalues"].append(round(float(values[i].real), 4))
                    entry["k"].append(int(np.argmax(fit)))
                    entry["rows"].append(peak)
                spectra.append(entry)
                print(f"loop-stall spectrum {entry}", flush=True)
    meta = {**_common.metadata(device), "dtype": "float64", "part": "loop-stall", "step": step + 1,
            "scene": "examples/drunken_sailor.py build(n), FSSA 0.5, dt 10 kyr, multigrid", "spectrum": spectra,
            "surface_row": "the surface at 5/6 of the height (row 5·ny/6), the lid/mantle interface near 2/3"}
    _common.write_table(_stem("loop_stall_" + "_".join(str(n) for n in (sizes or [32])), meta), rows, meta,
                        fieldnames=list(dict.fromkeys(k for row in rows for k in row)))


def _exact_fgmres(K, lu, lumped, G, nv: int, b: np.ndarray, x0: np.ndarray, z, energy: float, iterations: int) -> np.ndarray:
    """‖b − K x_j‖/‖b‖ of right-preconditioned GMRES from x0 (numpy, no restart), P⁻¹ the block-triangular
    preconditioner with the exact velocity solve (``lu``: A's LU) and Ŝ⁻¹ = diag(lumped) (+ z zᵀ/E where z)."""
    def precondition(r):
        p = lumped * r[nv:]
        if z is not None:
            p = p + z * (z @ r[nv:]) / energy
        return np.concatenate([lu.solve(r[:nv] - G @ p), p])

    r = b - K @ x0
    beta, scale = np.linalg.norm(r), np.linalg.norm(b)
    V, H, history = [r / beta], np.zeros((iterations + 1, iterations)), [beta / scale]
    for j in range(iterations):
        w = K @ precondition(V[j])
        for _ in range(2):  # classical Gram-Schmidt, twice
            h = np.array([v @ w for v in V])
            H[: j + 1, j] += h
            w = w - sum(c * v for c, v in zip(h, V))
        H[j + 1, j] = np.linalg.norm(w)
        V.append(w / H[j + 1, j])
        e1 = np.zeros(j + 2)
        e1[0] = beta
        y = np.linalg.lstsq(H[: j + 2, : j + 1], e1, rcond=None)[0]
        history.append(np.linalg.norm(e1 - H[: j + 2, : j + 1] @ y) / scale)
    return np.array(history)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--quick", action="store_true", help="small grids, short runs (CPU-sized)")
    parser.add_argument("--part", choices=("sailor", "relaxation", "cost", "cost-loop", "loop-stall", "schur", "case2", "case2-summary", "modes", "modes-report"),
                        action="append",
                        help="which part (repeatable; default all)")
    parser.add_argument("--until", type=float, default=None, help="drunken sailor: model time [Myr] of the 10 kyr cases")
    parser.add_argument("--control-until", type=float, default=None,
                        help="drunken sailor: model time [Myr] of the 2.5 kyr control (default: as many steps, a quarter of --until)")
    parser.add_argument("--widths", type=int, nargs="+", default=None,
                        help="relaxation: cells across (default 28 56 112; --quick 28); the air sweeps use the second")
    parser.add_argument("--air-viscosity", type=float, default=None,
                        help="drunken sailor: the sticky air's viscosity [Pa s] (default the scene's 1e16; files named _air<η>)")
    parser.add_argument("--viscosity-average", choices=("harmonic", "geometric", "arithmetic"), default="harmonic",
                        help="drunken sailor: the viscosity mean (files named _<mean> unless harmonic)")
    parser.add_argument("--surface", choices=("sticky_air", "free"), action="append",
                        help="drunken sailor: which surface (repeatable; default both); case 2: default sticky air")
    parser.add_argument("--dt-cap", type=float, default=20.0, help="case 2: the cap on the Courant step [kyr] (default 20)")
    parser.add_argument("--wall-limit", type=float, default=None,
                        help="case 2: stop each run after this many seconds of wall time and write what it reached")
    parser.add_argument("--cost-sizes", type=int, nargs="+", default=None,
                        help="cost: cells n (an n x n grid) per size (default 64 128; --quick 32)")
    parser.add_argument("--spectrum-size", type=int, default=None,
                        help="schur: the n x n grid of the assembled Schur spectra (default 32 if a size ≤ 48 is asked; 0: none)")
    parser.add_argument("--repeats", type=int, default=3, help="cost: timed solves per case (default 3)")
    parser.add_argument("--cost-cases", nargs="+", choices=tuple(COST_CASES), default=None,
                        help="cost: which solves (default plain fused band: without FSSA, the session-8 fused term, its band)")
    parser.add_argument("--stall-step", type=int, default=5, help="loop-stall: steps before the studied solve (default 5)")
    parser.add_argument("--cost-steps", type=int, default=10, help="cost-loop: timed steps (default 10)")
    parser.add_argument("--cost-precision", choices=("working", "mixed"), default="working",
                        help="cost: the multigrid's precision (mixed: the V-cycle in float32; files named _mixed)")
    parser.add_argument("--coarsest-symmetric", action="store_true",
                        help="cost-loop experiment (session 9c): the coarsest dense inverse of the block's symmetric part "
                             "(Cholesky; the FSSA block is LU-inverted) for every solver; files named _sym")
    parser.add_argument("--stokes", default=None, help="case 2: the Stokes method (default multigrid on CUDA, direct on the CPU)")
    parser.add_argument("--cells", type=int, nargs=2, default=None,
                        help="case 2: cells (x, y) with sticky air (default 56 160; --quick 28 80; the wall 7/8 of y)")
    args = parser.parse_args()
    wp.init()
    device = str(wp.get_device(args.device))
    parts = args.part or ["sailor", "relaxation", "cost"]
    if "case2" in parts:
        case2(device, quick=args.quick, cells=tuple(args.cells) if args.cells else None,
              surfaces=tuple(args.surface or ("sticky_air",)), stokes=args.stokes, dt_cap=args.dt_cap,
              wall_limit=args.wall_limit)
    if "case2-summary" in parts:
        case2_summary(device)
    if "cost" in parts:
        fssa_cost(device, quick=args.quick, sizes=args.cost_sizes, repeats=args.repeats, precision=args.cost_precision,
                  cases=tuple(args.cost_cases or ("plain", "fused", "band")))
    if "cost-loop" in parts:
        if args.coarsest_symmetric:  # the plain block is symmetric already: 0.5 (A + Aᵀ) = A bit for bit there
            from warpmic.stokes import multigrid

            inverse = multigrid.dense_inverse
            multigrid.dense_inverse = lambda A: inverse(0.5 * (A + A.T))
        fssa_cost_loop(device, quick=args.quick, sizes=args.cost_sizes, steps=args.cost_steps,
                       cases=tuple(args.cost_cases or ("plain", "fused", "band")), suffix="_sym" if args.coarsest_symmetric else "")
    if "loop-stall" in parts:
        loop_stall(device, quick=args.quick, sizes=args.cost_sizes, step=args.stall_step, spectrum=args.spectrum_size != 0)
    if "schur" in parts:
        schur_study(device, quick=args.quick, sizes=args.cost_sizes, spectrum_size=args.spectrum_size)
    if "sailor" in parts:
        sailor(device, quick=args.quick, until_myr=args.until, surfaces=tuple(args.surface or ("sticky_air", "free")),
               control_until_myr=args.control_until, air_viscosity=args.air_viscosity,
               viscosity_average=args.viscosity_average)
    if "modes-report" in parts:
        modes_report(_stem("modes", _common.metadata(device)))
    if "modes" in parts:
        modes(device, quick=args.quick, widths=tuple(args.widths) if args.widths else None)
    if "relaxation" in parts:
        relaxation(device, quick=args.quick, widths=tuple(args.widths) if args.widths else None)


if __name__ == "__main__":
    main()
