"""Blankenbach 2a by the marker-in-cell temperature cycle: where the MIC values go from an accurate start.

Each run builds the thermal-convection scene's 2a (η = exp(−ln(1000) T), Ra 1e4) at ``--cells``, starts the
markers from an Eulerian steady state (``--start-file``, a ``benchmarks/thermal.py --eulerian`` ``*_T.npz``), and
steps it, logging every ``--log-every`` steps (means of the steps since the last log):

- Nu by the scene's two-point wall flux (the model's ``nusselt`` counter) and by the fourth-order wall gradient
  ``nusselt_fourth`` = (8 (T_1 − T_w) − (T_2 − T_w)) / (6 h) of the same nodal T (benchmarks/thermal.py's
  Eulerian diagnostic), top and bottom, and Nu_V = 1 + ⟨v_z T⟩ (the scene's ``volume_nusselt``);
- v_rms, the mean nodal T, the marker T range, and the rms of marker T minus the nodal T at the markers (the
  sub-grid part the grid does not see);
- the fewest and most markers in a cell, dt.

``--variant NAME=OPTIONS`` (repeatable) runs the same start with scene/model options changed, e.g.
``courant:0.5``, ``transfer:increments``, ``subgrid_diffusion:0.3``, ``viscosity_average:harmonic``, ``per_cell:6``; OPTIONS are
``key:value`` pairs joined by ``;``. Results: ``thermal_2a_mic_probe_<device>_<dtype>_<date><tag>.json``.

``--scatter-bias FILE[:cubic]`` (repeatable) runs nothing: it measures how the cycle's marker → node scatter
alone changes the top and bottom wall Nu of a saved state of its own grid (:func:`scatter_bias`), into
``thermal_2a_mic_scatter_bias_*.json``.

    PYTHONPATH=$PWD python3 benchmarks/thermal_2a_mic.py --cells 32 --steps 300 --log-every 25 \\
        --start-file benchmarks/results/thermal_2a_eulerian_cpu_float64_2026-12-16_s8_order4_64_T.npz \\
        --variant default= --variant increments=transfer:increments

Variant keys of the temperature cycle (session 9): ``scatter:debiased``, ``debias_weight:1``, ``wall_relaxation:true``;
session 10: ``viscosity_laws_at:nodes`` or ``:markers`` (η = exp(−γ T) at the viscosity locations from the grid T, or on the
markers and averaged; :class:`warpmic.Model`); without it the scene's, ``"nodes"`` for 2a since session 10 (the runs of
sessions 7-9 were ``"markers"``).
Session 10 round 2: ``diffusion_order:4`` and ``fixed_wall_rows:one_sided|second_order`` (the grid solve's fourth-order
diffusion, :class:`warpmic.ThermalSolver`), also in ``--frozen`` runs.
``--stokes scene`` takes the scene's iterative Stokes solver instead of the direct one (for the GPU). The session-9
GPU command (128² from the 128² fourth-order state, the plain cycle and the best session-9 options, 100 s each;
about 4 min on an H100 with the kernels precompiled, ``benchmarks/cuda_precompile.py script`` of the same command
with ``--device cpu --cells 8 --steps 3``):

    timeout 240 python3 benchmarks/thermal_2a_mic.py --device cuda --stokes scene --cells 128 --steps 100000 \\
        --log-every 100 --max-seconds 100 --tag _s9_gpu_128 \\
        --start-file benchmarks/results/thermal_2a_eulerian_cpu_float64_2026-12-16_s8_order4_128_128_T.npz \\
        --variant plain= --variant debiased_w1_wall='scatter:debiased;debias_weight:1;wall_relaxation:true'

``--viscosity-bias FILE[:linear|cubic[:markers|nodes]]`` (session 10) measures the model's η at the viscosity
locations of a saved state against the law at its T, row by row (:func:`viscosity_bias`).
``--frozen`` (session 10) runs the variants with the flow frozen to the start state's own Stokes solution (its grid):
the temperature transport alone, against the saved state and the steady T of the same v by central schemes of
mixed orders (:func:`frozen_velocity`, :func:`steady_mixed_orders`), into ``thermal_2a_mic_frozen_*.json``.

The session-10 GPU command (128² from the 128² fourth-order state, the law at the nodes with the debiased T⁰,
120 s of stepping; precompile with ``benchmarks/cuda_precompile.py script`` of the same command with ``--device cpu
--cells 8 --steps 3``):

    timeout 200 python3 benchmarks/thermal_2a_mic.py --device cuda --stokes scene --cells 128 --steps 100000 \\
        --log-every 100 --max-seconds 120 --tag _s10_gpu_128 \\
        --start-file benchmarks/results/thermal_2a_eulerian_cpu_float64_2026-12-16_s8_order4_128_128_T.npz \\
        --variant nodes_debiased_w1='scatter:debiased;debias_weight:1;viscosity_laws_at:nodes'

Session 11: ``--save-state FILE.npz`` writes each run's model state (:func:`warpmic.checkpoint.save`: markers with T,
the nodal T, v, P, η, the clock) at every log, ``--resume-file FILE.npz`` starts every variant from such a state
(a MIC state, so a variant needs only t ≈ 0.015-0.02 to settle instead of ≈ 0.05 from an Eulerian one); variant keys
``correction_from:previous`` (order 4's explicit part from the last T¹), ``fixed_wall_rows:interior`` (no correction
in the three rows beside a fixed wall), ``buoyancy:nodes`` (the Stokes ρ from the cycle's nodal T⁰; ``buoyancy_patch:nodes``
the key of its first run, a probe patch since replaced by that option, same numbers bit for bit), ``velocity_interpolation:linp`` (the markers' v, :class:`warpmic.Model`), and
in ``--frozen`` runs ``marker_velocity:spline`` (:func:`spline_advection`, RK4 through the bicubic spline of v, a
probe of the bilinear sampling's error); ``--frozen`` also prints the end state's row means of T − T_saved beside
the walls (:func:`row_means_against`), and of the mixed-order steady T. The session-11 baseline and its state:

    PYTHONPATH=$PWD nice -n 10 python3 benchmarks/thermal_2a_mic.py --cells 64 --steps 100000 --log-every 50 \
        --max-seconds 1560 --tag _s11_64_base \
        --start-file benchmarks/results/thermal_2a_eulerian_cpu_float64_2026-12-16_s8_order4_64_T.npz \
        --variant nodes_debiased_w1='scatter:debiased;debias_weight:1;viscosity_laws_at:nodes' \
        --save-state benchmarks/results/thermal_2a_mic_state_cpu_float64_2026-12-17_s11_64_base.npz

and a variant from its state at t = 0.052 (``…_s11_64_base_t052.npz``, committed):

    PYTHONPATH=$PWD nice -n 10 python3 benchmarks/thermal_2a_mic.py --cells 64 --steps 2000 --log-every 50 \
        --tag _s11_64_o4_wall --resume-file benchmarks/results/thermal_2a_mic_state_cpu_float64_2026-12-17_s11_64_base_t052.npz \
        --variant o4_wall='scatter:debiased;debias_weight:1;viscosity_laws_at:nodes;diffusion_order:4;wall_relaxation:true'

``--plot A.json,B.json`` draws the runs of those files (Nu and v_rms error against model time) into
``thermal_2a_mic_runs_*.png``.
"""

from __future__ import annotations

import argparse
import math
import re
import time
from pathlib import Path

import numpy as np

from _common import device_tag, load_scene, metadata, write_json

FLOAT_KEYS = ("courant", "subgrid_diffusion", "debias_weight")
INT_KEYS = ("per_cell", "diffusion_order")
FLAG_KEYS = ("wall_relaxation",)


def parse_options(text: str) -> dict:
    """``key:value;key:value`` → dict (floats for the numeric keys, True/False for the flags)."""
    out = {}
    for item in filter(None, (s.strip() for s in text.split(";"))):
        key, _, value = item.partition(":")
        if not value:
            raise ValueError(f"variant option {item!r} is not key:value")
        out[key] = (float(value) if key in FLOAT_KEYS else int(value) if key in INT_KEYS
                    else value == "true" if key in FLAG_KEYS else value)
    return out


def build(scene, cells: int, start, options: dict, *, device: str, per_cell: int, stokes: str = "direct"):
    keys = ("transfer", "subgrid_diffusion", "scatter", "debias_weight", "wall_relaxation", "diffusion_order",
            "fixed_wall_rows", "correction_from", "buoyancy")
    if options.get("buoyancy_patch") == "nodes":  # the first nodal-buoyancy run's probe patch: now the library's
        options = {**options, "buoyancy": "nodes"}  # option, the same numbers bit for bit (checked at 16²)
    thermal = {k: options[k] for k in keys if k in options}  # explicit: {} is the library's cycle, not the case's
    model = scene.build("2a", cells, device=device, per_cell=options.get("per_cell", per_cell), courant=options.get("courant", scene.COURANT),
                        stokes={"method": "direct"} if stokes == "direct" else None, thermal=thermal, initial=start,
                        viscosity_average=options.get("viscosity_average"),
                        viscosity_laws_at=options.get("viscosity_laws_at"))
    if "velocity_interpolation" in options:  # the marker advection's sampling of v (warpmic.Model's option)
        model.velocity_interpolation = options["velocity_interpolation"]
    return model


def wall_nusselt(T: np.ndarray, h: float) -> dict:
    """Two-point and fourth-order wall Nu, top and bottom, of a nodal T (ΔT = H = 1)."""
    from thermal import fourth_order_nusselt

    w = np.ones(T.shape[0])
    w[[0, -1]] = 0.5
    w /= w.sum()
    top4, bottom4 = fourth_order_nusselt(T, w, h)
    return {"nusselt": float((w * (T[:, -2] - T[:, -1])).sum() / h),
            "nusselt_bottom": float((w * (T[:, 0] - T[:, 1])).sum() / h),
            "nusselt_fourth": top4, "nusselt_fourth_bottom": bottom4}


def sample(scene, model, before: np.ndarray) -> dict:
    """The per-step diagnostics of the module doc (host reads of the nodal T and the markers). ``before``: the
    marker positions at the start of the step, where the temperature stage saw them (advection comes after it);
    the marker − nodal T rms is nan where the step reordered or added markers. ``scatter_correction_max``: the
    debiased scatter's largest T⁰ correction (0 for the plain scatter)."""
    import warpmic as wm

    T = model.temperature.numpy()
    walls = wall_nusselt(T, model.grid.spacing[-1])
    top4, bottom4 = walls["nusselt_fourth"], walls["nusselt_fourth_bottom"]
    markers = model.markers
    tm = markers["T"].numpy()
    at = markers.positions.numpy()
    # the nodal T at the markers (bilinear, where the step's temperature stage had them), against their own T
    same = len(before) == len(at) and not model.stage_calls.get("sort_markers", 0)
    x, y = (before[:, d] / model.grid.spacing[d] for d in range(2)) if same else (at[:, d] / model.grid.spacing[d] for d in range(2))
    i = np.clip(np.floor(x).astype(int), 0, T.shape[0] - 2)
    j = np.clip(np.floor(y).astype(int), 0, T.shape[1] - 2)
    fx, fy = x - i, y - j
    tn = (T[i, j] * (1 - fx) * (1 - fy) + T[i + 1, j] * fx * (1 - fy) + T[i, j + 1] * (1 - fx) * fy
          + T[i + 1, j + 1] * fx * fy)
    cx = np.clip((at[:, 0] / model.grid.spacing[0]).astype(int), 0, model.grid.cells[0] - 1)
    cy = np.clip((at[:, 1] / model.grid.spacing[1]).astype(int), 0, model.grid.cells[1] - 1)
    counts = np.bincount(cx * model.grid.cells[1] + cy, minlength=model.grid.cell_count)
    return {"nusselt": float(model.counters["nusselt"].numpy()[0]),
            "nusselt_bottom": float(model.counters["nusselt_bottom"].numpy()[0]),
            "nusselt_fourth": top4, "nusselt_fourth_bottom": bottom4,
            "nusselt_volume": scene.volume_nusselt(model),
            "vrms": math.sqrt(float(model.vrms().numpy()[0]) / wm.parallel.global_cell_count(model.grid)),
            "mean_temperature": float(T.mean()), "marker_T_min": float(tm.min()), "marker_T_max": float(tm.max()),
            "marker_minus_nodal_rms": float(np.sqrt(np.mean((tm - tn) ** 2))) if same else math.nan,
            "cell_markers_min": int(counts.min()), "cell_markers_max": int(counts.max()),
            "dt": float(model.dt.numpy()[0]),
            "scatter_correction_max": float(model.counters["scatter_correction"].numpy()[0])
            if "scatter_correction" in model.counters else 0.0}


def state_path(save_state: str | None, name: str, several: bool) -> str | None:
    """Where a variant's end state goes: ``save_state`` itself, or ``<stem>_<name>.npz`` when several variants run."""
    if not save_state or not several:
        return save_state
    path = Path(save_state)
    return str(path.with_name(f"{path.stem}_{name}{path.suffix}"))


def resume(model, resume_file: str) -> None:
    """Put ``model`` (built for the run's options) in the saved state of ``resume_file`` (a ``--save-state`` file:
    markers with their T, the nodal T, v, P, η, the clock): the run goes on from that MIC state, not from an
    Eulerian one. Options that change the marker count (``per_cell``) are overruled by the saved markers."""
    from warpmic import checkpoint

    saved = checkpoint.load(resume_file)
    if list(saved.meta["grid"]["cells"]) != list(model.grid.cells):
        raise ValueError(f"--resume-file {resume_file!r} is a {saved.meta['grid']['cells']} state, the run is "
                         f"{list(model.grid.cells)}")
    model.restore({"meta": saved.meta["state"], "arrays": saved.arrays})


def run(scene, cells: int, start, options: dict, *, device: str, per_cell: int, steps: int, log_every: int,
        max_seconds: float, name: str, stokes: str = "direct", save_state: str | None = None,
        resume_file: str | None = None) -> dict:
    """Step one variant (module doc), logging every ``log_every`` steps; ``resume_file``: start from that saved
    MIC state (:func:`resume`) instead of ``start``; ``save_state``: write the model's state there at every log
    (:func:`warpmic.checkpoint.save`; the last one is the run's end state)."""
    from warpmic import checkpoint

    model = build(scene, cells, start, options, device=device, per_cell=per_cell, stokes=stokes)
    if resume_file:
        resume(model, resume_file)
    t_start = model.time
    ref = scene.CASES["2a"]
    log, acc, wall = [], [], time.perf_counter()
    for step in range(1, steps + 1):
        before = model.markers.positions.numpy().copy()
        model.step()
        acc.append(sample(scene, model, before))
        if step % log_every == 0 or step == steps or time.perf_counter() - wall > max_seconds:
            row = {"step": step, "t": model.time, "t_run": model.time - t_start, "seconds": time.perf_counter() - wall}
            for key in acc[0]:
                vals = [a[key] for a in acc]
                row[key] = (min(vals) if key.endswith("_min") else max(vals) if key.endswith("_max")
                            else float(np.mean(vals)))
            for key in ("nusselt", "nusselt_fourth", "nusselt_volume", "vrms"):
                row[key + "_error_percent"] = 100.0 * (row[key] / ref["vrms" if key == "vrms" else "nusselt"] - 1.0)
            log.append(row)
            acc = []
            print(f"{name} {cells}² step {step} t {row['t']:.5f}: Nu {row['nusselt_error_percent']:+.2f} % "
                  f"(4th {row['nusselt_fourth_error_percent']:+.2f} %, vol {row['nusselt_volume_error_percent']:+.2f} %), "
                  f"v_rms {row['vrms_error_percent']:+.2f} %, <T> {row['mean_temperature']:.4f}, "
                  f"T_m [{row['marker_T_min']:.3f}, {row['marker_T_max']:.3f}], sub {row['marker_minus_nodal_rms']:.4f}, "
                  f"cell markers [{row['cell_markers_min']}, {row['cell_markers_max']}], "
                  f"T⁰ correction {row['scatter_correction_max']:.2e}, {row['seconds']:.0f} s", flush=True)
            if save_state:
                checkpoint.save(save_state, model)
            if time.perf_counter() - wall > max_seconds:
                break
    return {"variant": name, "cells": cells, "options": options, "seconds_per_step": log[-1]["seconds"] / log[-1]["step"],
            "resumed_from": Path(resume_file).name if resume_file else None, "resumed_at": t_start,
            "saved_state": Path(save_state).name if save_state else None, "log": log}


def scatter_bias(scene, start_file: str, *, device: str, per_cell: int, interpolation: str = "linear",
                 scatter: str = "plain") -> dict:
    """How much the cycle's first stage, marker T → nodes (the bilinear, ρc-weighted scatter T⁰), moves the wall
    heat flux of an accurate nodal state: the markers of the state's own grid take T from the saved nodal T
    (``interpolation`` "linear": multilinear, as ``--start-file`` runs start; "cubic": the smooth profile, so only the
    scatter's own averaging is left), T⁰ is scattered back, the wall values imposed as the cycle does, and Nu of
    T⁰ (two-point and fourth-order, top and bottom) is compared with Nu of the saved T. A bias that differs between
    the walls is a heat imbalance, −(Nu_top − Nu_bottom) in d⟨T⟩/dt, that the MIC run relaxes by changing ⟨T⟩."""
    from scipy.interpolate import RegularGridInterpolator

    import warpmic as wm

    data = np.load(start_file)
    f = RegularGridInterpolator((data["x"], data["y"]), data["T"], method=interpolation)
    cells = data["T"].shape[1] - 1
    model = scene.build("2a", cells, device=device, per_cell=per_cell, stokes={"method": "direct"},
                        thermal={"scatter": scatter},
                        initial=lambda *p: f(np.stack([np.clip(c, a[0], a[-1]) for c, a in zip(p, (data["x"], data["y"]))], axis=-1)))
    T0 = model.thermal.start(wm.GridField(model.grid, "nodes")).numpy()
    w = np.ones(cells + 1)
    w[[0, -1]] = 0.5
    w /= w.sum()
    h = model.grid.spacing[-1]
    saved, scattered = wall_nusselt(data["T"], h), wall_nusselt(T0, h)
    return {"cells": cells, "markers_per_cell": per_cell ** 2, "interpolation": interpolation, "scatter": scatter,
            "start": Path(start_file).name,
            "saved": saved, "scattered": scattered,
            "bias_percent": {k: 100.0 * (scattered[k] / saved[k] - 1.0) for k in saved},
            "row1_bottom_T0_minus_saved": float((w * (T0[:, 1] - data["T"][:, 1])).sum()),
            "row1_top_T0_minus_saved": float((w * (T0[:, -2] - data["T"][:, -2])).sum())}


def viscosity_bias(scene, start_file: str, *, device: str, per_cell: int, interpolation: str = "linear",
                   where: str = "markers") -> dict:
    """How far the model's η at the viscosity locations is from the law at the saved state's T: markers of the state's
    own grid take T from the saved nodes (``interpolation`` as in :func:`scatter_bias`), the model's viscosity stages
    run once (``where``: its ``viscosity_laws_at``; "nodes" reads the saved T itself as the grid temperature), and
    η / exp(−γ T(x)) − 1 is averaged along each row, T(x) the mean of the location's corner nodes (the Eulerian
    reference's η). The rows beside the walls show the one-sided marker mean."""
    from scipy.interpolate import RegularGridInterpolator

    data = np.load(start_file)
    f = RegularGridInterpolator((data["x"], data["y"]), data["T"], method=interpolation)
    cells = data["T"].shape[1] - 1
    model = scene.build("2a", cells, device=device, per_cell=per_cell, stokes={"method": "direct"},
                        viscosity_laws_at=where, thermal={},
                        initial=lambda *p: f(np.stack([np.clip(c, a[0], a[-1]) for c, a in zip(p, (data["x"], data["y"]))], axis=-1)))
    if where == "nodes":
        model.thermal.temperature.data.assign(data["T"])
    model._material_properties()
    model._scatter_viscosity()
    gamma = scene.CASES["2a"]["gamma"]
    T = data["T"]
    exact = {"nodes": np.exp(-gamma * T),
             "centers": np.exp(-gamma * 0.25 * (T[:-1, :-1] + T[1:, :-1] + T[:-1, 1:] + T[1:, 1:]))}
    rows = {at: (100.0 * (model.viscosity_fields[at].numpy() / exact[at] - 1.0)).mean(axis=0).tolist() for at in exact}
    margin = min(4, cells // 4)  # the interior: rows this far from the walls
    return {"cells": cells, "interpolation": interpolation, "viscosity_laws_at": where, "start": Path(start_file).name,
            "row_mean_error_percent": rows,
            "interior_mean_abs_error_percent": {at: float(np.abs(100.0 * (model.viscosity_fields[at].numpy() / exact[at]
                                                                          - 1.0))[:, margin:-margin].mean()) for at in exact}}


def frozen_velocity(scene, start_file: str, options: dict, *, device: str, per_cell: int, steps: int, log_every: int,
                    name: str) -> dict:
    """The temperature alone with the flow frozen: v is the Stokes solution of the saved Eulerian state
    (``start_file``, its own grid), the marker cycle of ``options`` runs kinematically (markers advected by that v,
    the temperature stage each step; ``courant``, ``per_cell`` and the cycle's keys as for the runs), and the wall Nu
    of its nodal T is logged against the saved state's. With v exact the MIC T should tend to the Eulerian T: what
    is left is the marker transport's own error, apart from the coupling (η, buoyancy, v). Also the steady T of the
    same v by the central Eulerian schemes of mixed orders (advection p, Laplacian q; :func:`steady_mixed_orders`)."""
    import warpmic as wm
    from thermal import EulerianConvection, field_from_file

    data = np.load(start_file)
    cells = data["T"].shape[1] - 1
    h = 1.0 / cells
    eulerian = EulerianConvection("2a", cells, start=field_from_file(start_file), order=4)
    faces = eulerian.velocity()
    saved = wall_nusselt(eulerian.T, h)
    grid = wm.Grid(cells=(cells, cells), extent=(1.0, 1.0), device=device, dtype=np.float64)
    velocity = wm.Velocity(grid, [wm.GridField.from_numpy(grid, faces[a], at=("vx", "vy")[a]) for a in range(2)])
    markers = wm.Markers.fill(grid, per_cell=int(options.get("per_cell", per_cell)), jitter=0.5, seed=0)
    markers.add_field("T", field_from_file(start_file)(*markers.positions.numpy().T))
    fluid = wm.Material("fluid", density=1.0, viscosity=1.0, thermal_conductivity=1.0, heat_capacity=1.0,
                        thermal_expansion=1.0, reference_temperature=0.0)
    keys = ("transfer", "subgrid_diffusion", "scatter", "debias_weight", "wall_relaxation", "diffusion_order",
            "fixed_wall_rows", "correction_from", "buoyancy")
    model = wm.Model(grid, markers, wm.Materials([fluid]), velocity=velocity, temperature_bc=scene.WALLS,
                     courant=float(options.get("courant", scene.COURANT)),
                     velocity_interpolation=options.get("velocity_interpolation", "linear"),
                     thermal={k: options[k] for k in keys if k in options} or None)
    if options.get("marker_velocity") == "spline":  # the markers move through the bicubic spline of v instead
        stage = spline_advection(model, faces, h)
        model._stages = [(n, stage if n == "advect" else f) for n, f in model._stages]
    log, acc, wall = [], [], time.perf_counter()
    for step in range(1, steps + 1):
        model.step()
        acc.append(wall_nusselt(model.temperature.numpy(), h))
        if step % log_every == 0 or step == steps:
            row = {"step": step, "t": model.time, "seconds": time.perf_counter() - wall,
                   "mean_temperature": float(model.temperature.numpy().mean())}
            row.update({k: float(np.mean([a[k] for a in acc])) for k in saved})
            row.update({f"{k}_against_saved_percent": 100.0 * (row[k] / saved[k] - 1.0) for k in saved})
            row["nusselt_error_percent"] = 100.0 * (row["nusselt"] / scene.CASES["2a"]["nusselt"] - 1.0)
            log.append(row)
            acc = []
            print(f"frozen {name} {cells}² step {step} t {row['t']:.4f}: top Nu {row['nusselt']:.4f} "
                  f"({row['nusselt_error_percent']:+.2f} % against the published), bottom {row['nusselt_bottom']:.4f}; "
                  f"against the saved state: top {row['nusselt_against_saved_percent']:+.2f} %, bottom "
                  f"{row['nusselt_bottom_against_saved_percent']:+.2f} %, <T> {row['mean_temperature']:.4f} "
                  f"({eulerian.T.mean():.4f}), {row['seconds']:.0f} s", flush=True)
    rows = row_means_against(model.temperature.numpy(), eulerian.T)
    print(f"frozen {name}: row means of T − T_saved, bottom rows 1-6 "
          + " ".join(f"{v:+.4f}" for v in rows["bottom"]) + ", top rows 1-6 " + " ".join(f"{v:+.4f}" for v in rows["top"]),
          flush=True)
    return {"variant": name, "cells": cells, "options": options, "saved": saved,
            "saved_mean_temperature": float(eulerian.T.mean()), "row_mean_minus_saved_end": rows, "log": log}


def row_means_against(T: np.ndarray, saved: np.ndarray, rows: int = 6) -> dict:
    """Trapezoidal row means of T − saved in the ``rows`` node rows beside each isothermal wall (row 1 first:
    ``bottom`` y = h, 2h, …; ``top`` y = 1 − h, 1 − 2h, …) and over all rows (``all``)."""
    w = np.ones(T.shape[0])
    w[[0, -1]] = 0.5
    w /= w.sum()
    mean = (w[:, None] * (T - saved)).sum(axis=0)
    return {"bottom": mean[1:rows + 1].tolist(), "top": mean[-2:-rows - 2:-1].tolist(), "all": mean.tolist()}


def spline_advection(model, faces: list[np.ndarray], h: float):
    """A stage for a frozen run (:func:`frozen_velocity`, ``marker_velocity:spline``): RK4 of the markers through
    the bicubic spline of the frozen face velocities (each component's free-slip mirror ghosts beyond the walls,
    v even about them, so the spline has ∂v_t/∂n ≈ 0 there), positions clamped into the box; instead of the
    library's bilinear staggered sampling. A host stage (numpy/scipy), a probe of how much the marker velocity's
    O(h²) interpolation error moves the wall Nu, not a library scheme."""
    from scipy.interpolate import RectBivariateSpline

    n = faces[0].shape[0] - 1
    nodes = np.linspace(0.0, 1.0, n + 1)
    centres = np.r_[-0.5 * h, (np.arange(n) + 0.5) * h, 1.0 + 0.5 * h]
    vx = np.concatenate([faces[0][:, :1], faces[0], faces[0][:, -1:]], axis=1)  # mirror in y about the walls
    vy = np.concatenate([faces[1][:1, :], faces[1], faces[1][-1:, :]], axis=0)  # mirror in x
    sx, sy = RectBivariateSpline(nodes, centres, vx, kx=3, ky=3), RectBivariateSpline(centres, nodes, vy, kx=3, ky=3)

    def v(p):
        return np.stack([sx.ev(p[:, 0], p[:, 1]), sy.ev(p[:, 0], p[:, 1])], axis=1)

    def stage():
        dt = float(model._dt.numpy()[0])
        p = model.markers.positions.numpy()
        k1 = v(p)
        k2 = v(np.clip(p + 0.5 * dt * k1, 0.0, 1.0))
        k3 = v(np.clip(p + 0.5 * dt * k2, 0.0, 1.0))
        k4 = v(np.clip(p + dt * k3, 0.0, 1.0))
        new = np.clip(p + dt / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4), 0.0, 1.0)
        model.markers.positions.assign(new.astype(p.dtype))

    return stage


def steady_mixed_orders(start_file: str, orders=((4, 4), (4, 2), (2, 2), (2, 4))) -> list[dict]:
    """The steady T of the saved state's velocity (as :func:`frozen_velocity`) solved directly,
    u·∇T = ∇²T with the walls fixed, by central differences of order p for the advection and q for the
    Laplacian (benchmarks/thermal.py's :func:`advection_diffusion_operator` with those weights), and its wall Nu."""
    import scipy.sparse.linalg as spla

    import thermal as TH

    data = np.load(start_file)
    cells = data["T"].shape[1] - 1
    eulerian = TH.EulerianConvection("2a", cells, start=TH.field_from_file(start_file), order=4)
    u = [TH.faces_to_nodes(v, a, eulerian.rigid, order=4) for a, v in enumerate(eulerian.velocity())]
    rows = []
    first, second = TH.FIRST_DERIVATIVE, TH.SECOND_DERIVATIVE
    key = max(list(first) + list(second)) + 1  # a scratch order: advection p, Laplacian q
    try:
        for p, q in orders:
            first[key], second[key] = first[p], second[q]
            A = TH.advection_diffusion_operator(u, (1.0 / cells,) * 2, order=key).tolil()
            n = cells + 1
            b = np.zeros((n, n))
            b[:, 0] = 1.0
            for k in np.r_[np.arange(n) * n, np.arange(n) * n + n - 1]:  # the wall rows: T fixed
                A[k, k] = 1.0
            T = spla.spsolve(A.tocsc(), b.ravel()).reshape(n, n)
            rows.append({"advection_order": p, "laplacian_order": q, "mean_temperature": float(T.mean()),
                         **wall_nusselt(T, 1.0 / cells), "row_mean_minus_saved": row_means_against(T, eulerian.T)})
    finally:
        first.pop(key, None)
        second.pop(key, None)
    return rows


def plot(files: list[str], path: str) -> list[dict]:
    """Nu and v_rms error (%) against model time of the runs in ``files``: probe JSONs (``runs[].log``) or
    a ``benchmarks/thermal.py --log-every`` JSON (one ``log``, named by its file's tag)."""
    import json

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    series = []
    for f in files:
        data = json.loads(Path(f).read_text())
        runs = data.get("runs") or [{"variant": "plain", "log": data["log"]}]
        tag = re.split(r"\d{4}-\d{2}-\d{2}", Path(f).stem)[-1]  # what follows the file's date
        for run in runs:
            series.append({"name": f"{run['variant']} {tag}".strip(), "t": [r["t"] for r in run["log"]],
                           "nusselt": [r["nusselt_error_percent"] for r in run["log"]],
                           "vrms": [r["vrms_error_percent"] for r in run["log"]]})
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2), sharex=True)
    for ax, key, title in zip(axes, ("nusselt", "vrms"), ("Nu (top, two-point)", "v_rms")):
        for one in series:
            ax.plot(one["t"], one[key], label=one["name"])
        ax.axhspan(-2, 2, color="0.9")
        ax.set_xlabel("model time")
        ax.set_ylabel(f"{title} error against Blankenbach 2a [%]")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7)
    fig.suptitle("Blankenbach 2a by the marker cycle from the fourth-order Eulerian state (grey: ±2 %)", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    return series


def saved_state_rows(args, items: list[str], measure, kind: str, note: str) -> dict:
    """One row per ``FILE[:a[:b]]`` item, ``measure(FILE, a, b)``, into ``thermal_2a_mic_<kind>_*.json``."""
    meta = metadata(args.device)
    meta.update(case="2a", dtype="float64", note=note)
    rows = []
    for item in items:
        path, _, how = item.partition(":")
        how, _, mode = how.partition(":")
        rows.append(measure(path, how, mode))
    stem = Path(args.results) / f"thermal_2a_mic_{kind}_{device_tag(meta)}_float64_{meta['date'][:10]}{args.tag}"
    write_json(str(stem) + ".json", {"meta": meta, "rows": rows})
    return {"meta": meta, "rows": rows}


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--device", default="cpu")
    p.add_argument("--cells", type=int, default=32)
    p.add_argument("--per-cell", type=int, default=4, help="markers per axis and cell (default 4: 16 a cell)")
    p.add_argument("--steps", type=int, default=300)
    p.add_argument("--log-every", type=int, default=25)
    p.add_argument("--max-seconds", type=float, default=600.0, help="wall-time budget of each variant")
    p.add_argument("--start-file", default=None, help="an Eulerian *_T.npz (default: the published initial T)")
    p.add_argument("--variant", action="append", default=None, help="NAME=key:value;key:value (repeatable)")
    p.add_argument("--scatter-bias", action="append", default=None, metavar="FILE[:linear|cubic[:plain|debiased]]",
                   help="instead of runs: the scatter bias of the wall Nu of this saved state (repeatable)")
    p.add_argument("--stokes", default="direct", choices=("direct", "scene"),
                   help="the Stokes solver: direct (scipy, CPU) or the scene's iterative default (for the GPU)")
    p.add_argument("--plot", default=None, metavar="A.json,B.json", help="instead of runs: plot these runs' errors")
    p.add_argument("--viscosity-bias", action="append", default=None, metavar="FILE[:linear|cubic[:markers|nodes]]",
                   help="instead of runs: η at the viscosity locations against the law at this saved state's T (repeatable)")
    p.add_argument("--frozen", action="store_true",
                   help="instead of coupled runs: the variants with v frozen to --start-file's Eulerian flow (its grid)")
    p.add_argument("--save-state", default=None, metavar="FILE.npz",
                   help="write each run's state there at every log (FILE_<variant>.npz when several variants run)")
    p.add_argument("--resume-file", default=None, metavar="FILE.npz",
                   help="start every variant from this --save-state file (the MIC state) instead of --start-file")
    p.add_argument("--tag", default="")
    p.add_argument("--results", default=str(Path(__file__).resolve().parent / "results"))
    args = p.parse_args(argv)
    import warpmic  # noqa: F401  (initialises Warp before the scene)
    from thermal import field_from_file

    if args.plot:
        date = metadata(args.device)["date"][:10]
        stem = Path(args.results) / f"thermal_2a_mic_runs_{args.device}_float64_{date}{args.tag}.png"
        series = plot(args.plot.split(","), str(stem))
        print(f"wrote {stem}")
        return {"series": series}
    scene = load_scene("thermal_convection")
    if args.scatter_bias:
        def scatter_row(path, how, scatter):
            row = scatter_bias(scene, path, device=args.device, per_cell=args.per_cell, interpolation=how or "linear",
                               scatter=scatter or "plain")
            print(f"{row['cells']}² {row['interpolation']} {row['scatter']}, {row['markers_per_cell']} a cell: "
                  + ", ".join(f"{k} {v:+.2f} %" for k, v in row["bias_percent"].items()), flush=True)
            return row

        return saved_state_rows(args, args.scatter_bias, scatter_row, "scatter_bias",
                                "Nu of the bilinear marker → node scatter T⁰ against the saved state's")
    if args.viscosity_bias:
        def viscosity_row(path, how, where):
            row = viscosity_bias(scene, path, device=args.device, per_cell=args.per_cell, interpolation=how or "linear",
                                 where=where or "markers")
            r = row["row_mean_error_percent"]
            print(f"{row['cells']}² {row['interpolation']} {row['viscosity_laws_at']}: centres bottom "
                  f"{r['centers'][0]:+.1f} %, top {r['centers'][-1]:+.1f} %; nodes bottom {r['nodes'][0]:+.1f} %, row 1 "
                  f"{r['nodes'][1]:+.1f} %, row n−1 {r['nodes'][-2]:+.1f} %, top {r['nodes'][-1]:+.1f} %; interior "
                  + ", ".join(f"{k} {v:.2f} %" for k, v in row["interior_mean_abs_error_percent"].items()), flush=True)
            return row

        return saved_state_rows(args, args.viscosity_bias, viscosity_row, "viscosity_bias",
                                "row means of η / exp(−γ T(x)) − 1 [%], bottom row first")
    variants = [v.partition("=") for v in (args.variant or ["default="])]
    if args.frozen:
        meta = metadata(args.device)
        meta.update(case="2a", start=Path(args.start_file).name, markers_per_cell=args.per_cell ** 2, dtype="float64",
                    note="the marker cycle with v frozen to the start state's flow; rows are means over each log interval")
        rows = steady_mixed_orders(args.start_file)
        for row in rows:
            r = row["row_mean_minus_saved"]
            print(f"steady, advection order {row['advection_order']}, Laplacian order {row['laplacian_order']}: "
                  f"top Nu {row['nusselt']:.4f}, bottom {row['nusselt_bottom']:.4f}, <T> {row['mean_temperature']:.4f}; "
                  "T − T_saved bottom rows 1-6 " + " ".join(f"{v:+.4f}" for v in r["bottom"]) + ", top "
                  + " ".join(f"{v:+.4f}" for v in r["top"]))
        runs = []
        stem = Path(args.results) / f"thermal_2a_mic_frozen_{device_tag(meta)}_float64_{meta['date'][:10]}{args.tag}"
        for name, _, text in variants:
            runs.append(frozen_velocity(scene, args.start_file, parse_options(text), device=args.device,
                                        per_cell=args.per_cell, steps=args.steps, log_every=args.log_every, name=name))
            write_json(str(stem) + ".json", {"meta": meta, "steady_mixed_orders": rows, "runs": runs})
        return {"meta": meta, "steady_mixed_orders": rows, "runs": runs}
    start = field_from_file(args.start_file) if args.start_file else None
    meta = metadata(args.device)
    meta.update(case="2a", start=Path(args.resume_file).name if args.resume_file else
                Path(args.start_file).name if args.start_file else "published T0",
                markers_per_cell=args.per_cell ** 2, stokes=args.stokes, dtype="float64",
                note="means over each log interval; *_min / *_max the extremes over it")
    runs = []
    for name, _, text in variants:
        runs.append(run(scene, args.cells, start, parse_options(text), device=args.device, per_cell=args.per_cell,
                        steps=args.steps, log_every=args.log_every, max_seconds=args.max_seconds, name=name,
                        stokes=args.stokes, save_state=state_path(args.save_state, name, len(variants) > 1),
                        resume_file=args.resume_file))
        stem = Path(args.results) / f"thermal_2a_mic_probe_{device_tag(meta)}_float64_{meta['date'][:10]}{args.tag}"
        write_json(str(stem) + ".json", {"meta": meta, "runs": runs})
    return {"meta": meta, "runs": runs}


if __name__ == "__main__":
    main()
