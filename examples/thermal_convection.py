"""Thermal convection in a unit square: the steady benchmark cases of Blankenbach et al. (1989, GJI 98, 23).

Setup (nondimensional, as published): unit box, free slip on every wall, T = 1 at the bottom and 0
at the top, insulating sides, initial T₀ = 1 − y + 0.01 cos(πx) sin(πy). Scaling: height h = 1,
ΔT = 1, κ = k / (ρ0 c_p) = 1, ρ0 = α = 1 and η0 = 1 (at T = 0), so Ra = ρ0 α g ΔT h³ / (κ η0) = g:
gravity is (0, −Ra). Boussinesq buoyancy ρ = ρ0 (1 − α T) on the markers. Cases (``--case``):

====  =====  ================================  ==========  ==========
case  Ra     viscosity                         Nu          v_rms
====  =====  ================================  ==========  ==========
1a    1e4    1                                 4.884409    42.864947
1b    1e5    1                                 10.534095   193.21454
1c    1e6    1                                 21.972465   833.98977
2a    1e4    exp(−ln(1000) T) (FK, η0 = 1)     10.0660     480.4334
====  =====  ================================  ==========  ==========

``busse1a``: the 3D case 1a of Busse et al. (1994, GAFD 75, 39), Ra = 3e4, isoviscous, box
1.0079 × 0.6283 × 1 (z up; ``--cells`` along z), **no slip on the top and bottom walls** and free slip on
the four sides (the benchmark's walls: 1.0079 = π/3.117 is the half wavelength of the critical roll of a
layer between rigid plates, and the bimodal cell is a rigid-wall pattern), Nu 3.5374, v_rms 40.999 (Busse et
al.'s value; 42.865, which REFERENCES.md gives, is Blankenbach 1a's). Initial T = 1 − z + 0.2 (cos(πx/L_x) +
cos(πy/L_y)) sin(πz) (``BUSSE_AMPLITUDE``; the form of Busse et al., amplitude 0.2 as in G-ADOPT's
3d_cartesian demo of this case): hot at (0, 0), cold at (L_x, L_y), both horizontal modes, the start of
the bimodal cell. :func:`pattern` measures which cell the flow settles into. The cell settles slowly (t ≈ 5;
the steady test's windows span 0.5 of model time, ``CASES["busse1a"]["span"]``), and below 24 cells an
equal-amplitude start can settle into the y-roll instead (an Eulerian solve of the same grid: 12 and 16
cells), a start with a weaker y mode (``benchmarks/thermal.py --busse-amplitudes 0.2,0.05``) into Busse's
x-dominant bimodal cell from 16 cells up. (Free slip on every wall, as
earlier sessions ran it, gives a free-slip roll at Ra 3e4 instead: Nu +68 %, v_rms +89 %.)

(references: /work/shared/REFERENCES.md; Nu the top-wall Nusselt number −∫∂T/∂y dx, v_rms =
sqrt(∫|v|² dA)). Each step (``wm.Model``): the Boussinesq density from the marker T to the v_y nodes
(and η from the law for 2a), Stokes, dt = C min(h / |v|), the temperature cycle (marker T → nodes,
implicit diffusion over dt, subgrid diffusion and increments back to the markers; warpmic/thermal.py),
RK4 advection. The run stops when the means of Nu and v_rms over the last w steps and the w before differ by
less than ``--steady`` (relative; w = max(``--window``, 10 % of the steps so far);
:class:`warpmic.thermal.SteadyState`), or at
``--until`` / ``--steps``; Nu and v_rms are reported as the means of the last window.

Expected: Nu and v_rms converge to the references (measured numbers and run times:
benchmarks/results/README.md, ``benchmarks/thermal.py``). Defaults for a steady state: C = 1 (``COURANT``;
the Nu error grows with C by about 0.5 % per unit at 32², a splitting error O(dt)) and the Stokes solve
to rtol 1e-6 (``STOKES``), warm-started. Runtime on the 2-core CPU (float64, multigrid Stokes): 1a at 64²
takes 853 steps to steady (Nu −0.36 %, v_rms −0.09 %) in 85 s of CPU time; with ``--courant 2`` 429 steps to steady (Nu −0.51 %, v_rms −0.27 %): at the 0.08-0.09 s a step
measured on the idle machine about 40 s (143 s wall measured on the shared, 4× oversubscribed one); 2a's Stokes solves with η varying 1000× are
much dearer (about 0.3 s a step at 32² with ``--stokes direct``). GPU: ``--device cuda --cells 128``.

Writes ``thermal_convection.json`` (Nu top/bottom, v_rms, their errors, steps, run time),
``thermal_convection.png`` (T and the Nu, v_rms histories) and the simulation's diagnostics into ``--out``.

    python examples/thermal_convection.py [--case 1a|1b|1c|2a] [--cells N] [--device cpu|cuda] [--steps N] [--out DIR]
"""

from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path

import numpy as np

import warpmic as wm

# ---------------------------------------------------------------- parameters (Blankenbach et al. 1989)
CASES = {  # Ra, viscosity γ of η = exp(−γ T) (0: isoviscous), reference Nu, v_rms
    "1a": dict(rayleigh=1.0e4, gamma=0.0, nusselt=4.884409, vrms=42.864947),
    "1b": dict(rayleigh=1.0e5, gamma=0.0, nusselt=10.534095, vrms=193.21454),
    "1c": dict(rayleigh=1.0e6, gamma=0.0, nusselt=21.972465, vrms=833.98977),
    # 2a's span: windows of at least 0.004 of model time (a MIC run from the Eulerian steady state drifts over
    # t ≈ 0.01-0.04, 300-1500 steps at 32²; 100-step windows stopped a run from the published start at t = 0.03)
    "2a": dict(rayleigh=1.0e4, gamma=math.log(1000.0), nusselt=10.0660, vrms=480.4334, span=0.004),
    # 3D: Busse et al. (1994, GAFD 75, 39) case 1a, box 1.0079 × 0.6283 × 1, rigid top and bottom, free-slip
    # sides; v_rms 40.999 is Busse et al.'s (REFERENCES.md's 42.865 is Blankenbach 1a's 42.864947 rounded)
    # span: the steady test's windows cover at least 0.5 of model time (a diffusion time H²/κ = 1): the cross
    # roll drifts over t ≈ 2-5 (an Eulerian solve of the same grid), and 100-step windows (t ≈ 0.04 at 16³)
    # stopped the runs at t ≈ 0.2, Nu 8 % high, just past its overshoot
    "busse1a": dict(rayleigh=3.0e4, gamma=0.0, nusselt=3.5374, vrms=40.999, extent=(1.0079, 0.6283, 1.0),
                    bc={"back": "no_slip", "front": "no_slip"}, span=0.5),
}
# the steady state is sought, not the transient: C = 1 (measured on 1a: the Nu error grows by about
# 0.5 % per unit of C at 32², by half that at 64²; C = 2 reaches a steady 64² in 429 steps at −0.5 %),
# and the Stokes solve to 1e-6 from the last step's flow (v_rms is reported to 1e-4)
COURANT = 1.0
STOKES = {"rtol": 1.0e-6}
WALLS = {"top": 0.0, "bottom": 1.0, "left": "insulating", "right": "insulating"}


def initial_temperature(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    return 1.0 - y + 0.01 * np.cos(np.pi * x) * np.sin(np.pi * y)


BUSSE_AMPLITUDE = 0.2


def initial_temperature_3d(x: np.ndarray, y: np.ndarray, z: np.ndarray, extent, *,
                           amplitude: float = BUSSE_AMPLITUDE) -> np.ndarray:
    """Busse 1a: T = 1 − z + A (cos(πx/L_x) + cos(πy/L_y)) sin(πz), both horizontal modes of the bimodal cell."""
    return 1.0 - z + amplitude * (np.cos(np.pi * x / extent[0]) + np.cos(np.pi * y / extent[1])) * np.sin(np.pi * z)


def case_viscosity_average(case: str) -> str:
    """The marker → grid mean of η the scene uses for ``case``: ``"geometric"`` where η depends on T (2a),
    ``"harmonic"`` (the model's default; unused: isoviscous cases scatter no η) otherwise.

    For η = η0 exp(−γ T) the geometric mean of the markers' η is the law at their mean temperature,
    exp(−γ Σ w T_m / Σ w): η at the viscosity location itself when T is linear across the markers'
    footprint (γ = ln 1000: e^{γ h |∇T|} ≈ 70 across a boundary-layer cell at 32²). The harmonic mean is
    weighted to the hottest, softest markers: 6 % below the law at T(x) already for T = 1 − y at 8²
    (tests/test_thermal_model.py), and the Nusselt number follows the cells' η closely (the Eulerian
    reference at 32² with η at the centres from the corner nodes: harmonic +33 %, geometric +7.4 %,
    arithmetic −11 %; benchmarks/results/README.md, session 7)."""
    return "geometric" if CASES[case]["gamma"] else "harmonic"


def case_viscosity_laws_at(case: str) -> str:
    """Where the scene evaluates ``case``'s viscosity law: ``"nodes"`` where η depends on T (2a), from the grid
    temperature with the wall values exact (:class:`warpmic.Model`), ``"markers"`` otherwise (isoviscous: unused).

    Averaged from the markers, the viscosity locations beside the isothermal walls see only the markers inside
    (the tent reaches past the wall): at 64² the top-row centres of 2a's stiff lid were 10 % too soft and the
    MIC run's top Nu went to +7…+8 %; with the law at the nodes it is about +3 %, v_rms −1.6 % (64², debiased
    scatter; plain scatter and 32² in benchmarks/results/README.md, session 10)."""
    return "nodes" if CASES[case]["gamma"] else "markers"


def case_thermal(case: str) -> dict:
    """The temperature-cycle options (:class:`warpmic.thermal.TemperatureCycle`) the scene uses for ``case`` when
    none are given: for 2a (session 11) the debiased T⁰ with w = 1, the fourth-order grid diffusion
    (``diffusion_order=4``, one-sided wall rows), the subgrid relaxation kept beside the isothermal walls
    (``wall_relaxation=True``) and the buoyancy from the cycle's nodal T⁰ (``buoyancy="nodes"``); the library's
    defaults (the plain scatter, order 2, marker buoyancy) for the isoviscous cases.

    2a's MIC run at 64² (16 markers a cell; benchmarks/results/README.md, session 11): from the fourth-order Eulerian
    state Nu (top, two-point) / v_rms +1.7 / −1.2 % over the last 200 steps to t = 0.09 (1000-step windows +1.2…+1.8 /
    −0.7…−1.4 %); continued from the order-2 run's MIC state +0.8 / −1.8 %; against +2.7 / −1.8 % with order 2, no
    wall relaxation and marker buoyancy. Order 4 alone brings Nu in but
    cools the interior (v_rms −3.3…−3.9 %); the wall relaxation keeps the heat the markers beside the hot wall take
    from it (with the flow frozen: ⟨T⟩ 0.7317 against the Eulerian 0.7320, 0.7303 without); the nodal buoyancy
    adds about +0.2 points to v_rms. 1a with the same options stays within 1 %."""
    if CASES[case]["gamma"]:
        return {"scatter": "debiased", "debias_weight": 1.0, "diffusion_order": 4, "wall_relaxation": True,
                "buoyancy": "nodes"}
    return {}


def pattern(model: wm.Model) -> dict:
    """Which cell a 3D run settled into: the mid-depth nodal T projected on the box's two horizontal modes.

    a_x = ⟨T' cos(πx/L_x)⟩ / ⟨cos²⟩ and a_y likewise (T' = T − its plane mean, ⟨⟩ trapezoidal means over the
    plane z = L_z/2, interpolated between the two nearest node planes). A roll whose axis runs along y has
    a_y ≈ 0; Busse's bimodal cell (rising at (0, 0), sinking at (L_x, L_y)) has a_x and a_y both positive.
    ``ratio`` = a_y / a_x; ``pattern``: "bimodal" where both exceed 10 % of the larger, else "roll"."""
    grid = model.grid
    if grid.dim != 3:
        raise ValueError("pattern() measures a 3D cell; this grid is 2D")
    x, y, z = grid.coordinates("nodes")
    T = model.temperature.numpy()
    mid = 0.5 * (z[0] + z[-1])
    k = min(int(np.searchsorted(z, mid)), len(z) - 1)
    k0 = max(k - 1, 0)
    f = 0.0 if k == k0 else (mid - z[k0]) / (z[k] - z[k0])
    plane = (1.0 - f) * T[:, :, k0] + f * T[:, :, k]

    def weights(c):
        w = np.ones_like(c)
        w[0] = w[-1] = 0.5
        return w / w.sum()

    w = np.outer(weights(x), weights(y))
    tp = plane - (w * plane).sum()
    modes = {}
    for name, m in (("x", np.cos(np.pi * (x[:, None] - x[0]) / (x[-1] - x[0])) + 0.0 * y[None, :]),
                    ("y", 0.0 * x[:, None] + np.cos(np.pi * (y[None, :] - y[0]) / (y[-1] - y[0])))):
        modes[name] = float((w * tp * m).sum() / (w * m * m).sum())
    big = max(abs(modes["x"]), abs(modes["y"]))
    both = big > 0 and min(abs(modes["x"]), abs(modes["y"])) > 0.1 * big
    return {"mode_x": modes["x"], "mode_y": modes["y"],
            "ratio": modes["y"] / modes["x"] if modes["x"] else float("nan"),
            "pattern": "bimodal" if both else "roll"}


def build(case: str = "1a", cells: int = 32, *, device: str | None = None, per_cell: int = 4, seed: int = 0,
          jitter: float = 0.5,
          courant: float = COURANT, stokes: dict | None = None, thermal: dict | None = None, dtype=np.float64,
          initial=None, viscosity_average: str | None = None, viscosity_laws_at: str | None = None) -> wm.Model:
    """The Blankenbach ``case`` on ``cells`` × ``cells`` (per_cell markers per axis and cell, placed at random
    within ``jitter`` of a regular lattice, :meth:`warpmic.Markers.fill`).

    ``viscosity_average``: the marker → grid mean of η (:class:`warpmic.Model`); None (default): the
    case's, :func:`case_viscosity_average` (``"geometric"`` for 2a; isoviscous cases scatter no η).
    ``viscosity_laws_at``: ``"markers"`` or ``"nodes"``, where 2a's law η = exp(−γ T) is evaluated
    (:class:`warpmic.Model`; ``"nodes"``: from the grid T, the wall values exact); None (default): the case's,
    :func:`case_viscosity_laws_at`.

    ``thermal``: the temperature-cycle options (:class:`warpmic.thermal.TemperatureCycle`); None (default): the
    case's, :func:`case_thermal` (an empty dict: the library's defaults).

    ``initial``: a callable T(x, y[, z]) for the marker temperatures instead of the published initial
    field (e.g. a coarser grid's steady state: the steady state does not depend on where it starts)."""
    c = CASES[case]
    extent = c.get("extent", (1.0, 1.0))
    shape = tuple(max(1, round(cells * e)) for e in extent)  # square (cubic) cells, ``cells`` along the height
    # over the MPI ranks when started by mpiexec (warpmic run thermal-convection --ranks N), else undivided
    grid = wm.Grid(cells=shape, extent=extent, device=device, dtype=dtype,
                   decomposition=wm.parallel.world_decomposition(len(shape)))
    viscosity = wm.FrankKamenetskii(1.0, c["gamma"]) if c["gamma"] else 1.0
    fluid = wm.Material("fluid", density=1.0, viscosity=viscosity, thermal_conductivity=1.0, heat_capacity=1.0,
                        thermal_expansion=1.0, reference_temperature=0.0)
    markers = wm.Markers.fill(grid, per_cell=per_cell, jitter=jitter, seed=seed)
    p = markers.positions.numpy().T
    if initial is not None:
        markers.add_field("T", np.asarray(initial(*p), dtype=np.float64))
        walls, gravity = (WALLS, (0.0, -c["rayleigh"])) if grid.dim == 2 else \
            ({"front": 0.0, "back": 1.0}, (0.0, 0.0, -c["rayleigh"]))
    elif grid.dim == 2:
        markers.add_field("T", initial_temperature(*p))
        walls, gravity = WALLS, (0.0, -c["rayleigh"])
    else:
        markers.add_field("T", initial_temperature_3d(*p, extent))
        # z is the vertical axis in 3D: its walls are "back" (z = 0, hot) and "front" (z = 1, cold)
        walls, gravity = {"front": 0.0, "back": 1.0}, (0.0, 0.0, -c["rayleigh"])
    return wm.Model(grid, markers, wm.Materials([fluid]), gravity=gravity, bc=c.get("bc", "free_slip"),
                    temperature_bc=walls, courant=courant, stokes={**STOKES, **(stokes or {})},
                    thermal=case_thermal(case) if thermal is None else thermal,
                    viscosity_average=viscosity_average or case_viscosity_average(case),
                    flow_change=None, dt_growth=None,  # a steady state is sought: Courant alone, no transient limits
                    viscosity_laws_at=viscosity_laws_at or case_viscosity_laws_at(case))


def volume_nusselt(model: wm.Model) -> float:
    """Nu_V = 1 + ⟨v_z T⟩ (κ = H = ΔT = 1, as the scene is scaled): at a steady state the horizontal mean of
    the vertical heat flux, v_z T − ∂T/∂z, is the same at every height, so its volume mean, 1 + ⟨v_z T⟩, is
    the wall Nusselt number; a check on the wall-flux ``nusselt`` that does not depend on the wall's first
    cell. ⟨⟩: v_z on its faces times T averaged from the face's corner nodes, mean over each face layer,
    trapezoidal over the layers."""
    grid = model.grid
    d = grid.dim
    vz = model.velocity.components[-1].numpy()  # cells per horizontal axis, nodes along the vertical
    T = model.temperature.numpy()
    if d == 2:
        face_t = 0.5 * (T[:-1, :] + T[1:, :])
        layers = (vz * face_t).mean(axis=0)
    else:
        face_t = 0.25 * (T[:-1, :-1, :] + T[1:, :-1, :] + T[:-1, 1:, :] + T[1:, 1:, :])
        layers = (vz * face_t).mean(axis=(0, 1))
    w = np.ones_like(layers)
    w[0] = w[-1] = 0.5
    return float(1.0 + (w * layers).sum() / w.sum())


class History:
    """A callback keeping (t, Nu top, Nu bottom, v_rms) of every step (the model counters read on the host)."""

    def __init__(self) -> None:
        self.rows: list[tuple[float, float, float, float]] = []

    def __call__(self, sim) -> None:
        m = sim.model
        self.rows.append((m.time, float(m.counters["nusselt"].numpy()[0]), float(m.counters["nusselt_bottom"].numpy()[0]),
                          math.sqrt(float(m.vrms().numpy()[0]) / wm.parallel.global_cell_count(m.grid))))

    def array(self) -> np.ndarray:
        return np.array(self.rows).reshape(-1, 4)


def run(model: wm.Model, *, steady: float = 2e-3, window: int = 100, fraction: float = 0.1, steps: int | None = None,
        until: float | None = None, output_dir: Path | None = None, case: str = "1a",
        max_seconds: float | None = None, span: float | None = None, log_every: int = 0) -> dict:
    """Run to steady state (or ``steps`` / ``until``) and return the summary (errors against ``case``).

    Steady: the means of Nu and v_rms over the last w steps and the w before differ by less than
    ``steady`` (relative), w = max(``window``, ``fraction`` × steps so far). The reported Nu and v_rms are the means of the last window
    (the marker scatter makes the per-step values jitter, Nu by ~1 % at 32²; the means do not).
    ``max_seconds``: stop (not steady) after this much wall time, a budget for benchmark runs.
    ``log_every``: print the means of Nu and v_rms over the last ``log_every`` steps every so many steps (0: never).
    ``span``: the least model time of each window (three windows compared, :class:`warpmic.thermal.SteadyState`);
    default the case's (``CASES[case]["span"]``: 0 for 1a-1c, 0.004 for 2a, 0.5 for busse1a, whose cross roll
    settles over 2-5 diffusion times).
    """
    span = CASES[case].get("span", 0.0) if span is None else span
    stop = wm.thermal.SteadyState(steady, window=window, fraction=fraction, span=span)
    history = History()
    start = time.perf_counter()

    def budget(sim) -> None:
        if max_seconds is not None and time.perf_counter() - start > max_seconds:
            sim.stop_iteration = sim.model.iteration
        if log_every and sim.model.iteration % log_every == 0:
            last = history.array()[-log_every:]
            nu, vrms = last[:, 1].mean(), last[:, 3].mean()
            print(f"{case} step {sim.model.iteration} t {sim.model.time:.5f}: Nu {nu:.4f} "
                  f"({100 * (nu / CASES[case]['nusselt'] - 1):+.2f} %), v_rms {vrms:.3f} "
                  f"({100 * (vrms / CASES[case]['vrms'] - 1):+.2f} %), {time.perf_counter() - start:.0f} s", flush=True)

    sim = wm.Simulation(model, stop_iteration=steps if steps is not None else 200_000, stop_time=until,
                        callbacks=[history, stop, budget], output_dir=output_dir, output_every=0,
                        units=wm.Units.nondimensional())
    start, cpu = time.perf_counter(), time.process_time()
    sim.run()
    seconds, cpu = time.perf_counter() - start, time.process_time() - cpu
    h = history.array()
    ref = CASES[case]
    last = h[-window:]
    nu, nu_bottom, vrms = (float(v) for v in last[:, 1:].mean(axis=0)) if len(h) else (math.nan,) * 3
    spread = last[:, 1:].std(axis=0) if len(h) else (math.nan,) * 3
    return {
        "case": case, "cells": list(getattr(model.grid.decomposition, "global_cells", model.grid.cells)), "device": str(model.grid.device),
        "dtype": np.dtype(model.grid.dtype).name, "markers_per_cell": wm.parallel.fill_density(model.markers),
        "courant": model.courant, "transfer": model.thermal.transfer, "steps": model.iteration, "time": model.time,
        "steady": stop.reached, "steady_tolerance": steady, "seconds": seconds, "cpu_seconds": cpu,
        "nusselt": nu, "nusselt_bottom": nu_bottom, "vrms": vrms,
        "nusselt_reference": ref["nusselt"], "vrms_reference": ref["vrms"],
        "nusselt_error": nu / ref["nusselt"] - 1.0, "vrms_error": vrms / ref["vrms"] - 1.0,
        "window": window, "span": span, "nusselt_step_std": float(spread[0]), "vrms_step_std": float(spread[2]),
        "stokes_iterations_mean": float(np.mean(sim.diagnostics["stokes_iterations"])) if model.iteration else math.nan,
        "history": h,
    }


def plot(path: Path, model: wm.Model, summary: dict, *, temperature: np.ndarray | None = None) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    h = summary["history"]
    fig, (a, b) = plt.subplots(1, 2, figsize=(10, 4.2))
    T = model.temperature.numpy() if temperature is None else temperature  # the gathered T of a run over ranks
    extent = model.grid.extent if model.grid.decomposition is None else model.grid.decomposition.global_extent
    if model.grid.dim == 3:  # the vertical x-z section through the middle of y
        T = T[:, T.shape[1] // 2, :]
        extent = (extent[0], extent[2])
    im = a.imshow(T.T, origin="lower", extent=(0, extent[0], 0, extent[-1]), cmap="RdBu_r", vmin=0, vmax=1)
    fig.colorbar(im, ax=a, label="T")
    a.set_title(f"{summary['case']}, {'×'.join(map(str, summary['cells']))} cells, t = {summary['time']:.3g}")
    b.plot(h[:, 0], h[:, 1] / summary["nusselt_reference"], label="Nu / Nu_ref")
    b.plot(h[:, 0], h[:, 3] / summary["vrms_reference"], label="v_rms / v_rms_ref")
    b.axhline(1.0, color="k", lw=0.8, ls=":")
    b.set_ylim(0.0, 2.0)
    b.set_xlabel("t")
    b.legend()
    b.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--case", default="1a", choices=sorted(CASES), help="Blankenbach case (default 1a)")
    parser.add_argument("--device", default=None, help="cpu, cuda or cuda:N (default: warpmic's default device)")
    parser.add_argument("--cells", type=int, default=32, help="cells along the height (default 32)")
    parser.add_argument("--per-cell", type=int, default=4, help="markers per axis and cell (default 4: 16 per cell)")
    parser.add_argument("--courant", type=float, default=COURANT, help=f"Courant number (default {COURANT})")
    parser.add_argument("--stokes", default=None, help="Stokes method (direct, multigrid, ...; default: the model's)")
    parser.add_argument("--transfer", default="subgrid", choices=wm.thermal.TRANSFERS, help="marker T update (default subgrid)")
    parser.add_argument("--steady", type=float, default=2e-3,
                        help="steady when the window means of Nu, v_rms change < this (relative; default 2e-3)")
    parser.add_argument("--window", type=int, default=100, help="steps per averaging window (default 100)")
    parser.add_argument("--span", type=float, default=None,
                        help="least model time of each steady-test window (default: the case's, 0.5 for busse1a)")
    parser.add_argument("--steps", type=int, default=None, help="stop after this many steps")
    parser.add_argument("--until", type=float, default=None, help="stop at this model time")
    parser.add_argument("--out", type=Path, default=Path("output/thermal_convection"), help="output directory")
    parser.add_argument("--cycle", default="case", choices=("case", "plain"),
                        help="temperature-cycle options: the case's (default; 2a: debiased T⁰, order-4 diffusion, "
                             "wall relaxation, nodal buoyancy: case_thermal) or plain (the library's defaults)")
    parser.add_argument("--viscosity-laws-at", default=None, choices=("markers", "nodes"),
                        help="where a viscosity law is evaluated (default: the case's, nodes for 2a)")
    args = parser.parse_args(argv)

    stokes = None if args.stokes is None else {"method": args.stokes}
    model = build(args.case, args.cells, device=args.device, per_cell=args.per_cell, courant=args.courant, stokes=stokes,
                  thermal={**(case_thermal(args.case) if args.cycle == "case" else {}), "transfer": args.transfer},
                  viscosity_laws_at=args.viscosity_laws_at)
    summary = run(model, steady=args.steady, window=args.window, steps=args.steps, until=args.until, output_dir=args.out,
                  case=args.case, span=args.span)
    args.out.mkdir(parents=True, exist_ok=True)
    block = model.grid.decomposition
    temperature = None if block is None else block.gather(model.temperature)  # over MPI ranks: rank 0 writes
    if not wm.parallel.is_root(model.grid):
        return summary
    plot(args.out / "thermal_convection.png", model, summary, temperature=temperature)
    (args.out / "thermal_convection.json").write_text(
        json.dumps({k: v for k, v in summary.items() if k != "history"}, indent=2) + "\n")
    print(f"{args.case}, {'×'.join(map(str, summary['cells']))} cells, {model.iteration} steps to t = {model.time:.4g} "
          f"({'steady' if summary['steady'] else 'not steady'}) on {model.grid.device} in {summary['seconds']:.1f} s: "
          f"Nu {summary['nusselt']:.5f} ({100 * summary['nusselt_error']:+.3f} %), v_rms {summary['vrms']:.4f} "
          f"({100 * summary['vrms_error']:+.3f} %) -> {args.out}")
    return summary


if __name__ == "__main__":
    main()
