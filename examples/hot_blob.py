"""A hot blob carried by rigid rotation while it diffuses: how the marker temperature update keeps a peak.

Setup (nondimensional): unit box, a Gaussian T = exp(−|x − x0|² / (2σ0²)), σ0 = 0.04 at x0 = (0.5, 0.75),
carried by the prescribed rigid rotation v = ω (−(y − ½), x − ½), ω = 2π (one turn per time unit),
κ = k / (ρ c_p) = 1e-4, insulating walls (the blob never reaches them). Each step: marker T → nodes,
implicit diffusion over dt (C = 0.5, dt ≤ 0.01), back to the markers by ``--transfer``, RK4 advection.

Exact: the rotating, widening Gaussian T = (σ0²/σ²) exp(−|x − x_c(t)|² / (2σ²)), σ² = σ0² + 2κt
(:func:`warpmic.thermal.rotating_gaussian`). Measured (CPU, float64, one turn, max |T_m − T_exact| on
the markers; benchmarks/results/README.md): 64², values 0.84 (the blob is wiped out), increments 0.0115,
subgrid 0.0066. Runtime: seconds on a CPU.

    python examples/hot_blob.py [--transfer values|increments|subgrid] [--cells N] [--turns T] [--device cpu|cuda]
"""

from __future__ import annotations

import argparse

import numpy as np

import warpmic as wm

KAPPA, WIDTH, OMEGA = 1e-4, 0.04, 2 * np.pi


def exact(x: np.ndarray, y: np.ndarray, t: float) -> np.ndarray:
    return wm.thermal.rotating_gaussian(x, y, t, diffusivity=KAPPA, width=WIDTH, angular_velocity=OMEGA)


def build(cells: int = 32, transfer: str = "subgrid", *, device: str | None = None, scatter: str = "plain") -> wm.Model:
    grid = wm.Grid(cells=(cells, cells), extent=(1.0, 1.0), device=device)
    markers = wm.Markers.fill(grid, per_cell=4, jitter=0.5, seed=0)
    x, y = markers.positions.numpy().T
    markers.add_field("T", exact(x, y, 0.0))
    rock = wm.Material("rock", density=1.0, viscosity=1.0, thermal_conductivity=KAPPA, heat_capacity=1.0)
    return wm.Model(grid, markers, wm.Materials([rock]), velocity=lambda x, y: (-OMEGA * (y - 0.5), OMEGA * (x - 0.5)),
                    temperature_bc={}, thermal={"transfer": transfer, "scatter": scatter}, max_dt=1e-2)


def run(model: wm.Model, turns: float = 1.0) -> dict:
    """Step to ``turns`` time units; the marker error and peaks against the exact solution."""
    while model.time < turns - 1e-12:
        model.step(until=turns)
    x, y = model.markers.positions.numpy().T
    t = model.markers["T"].numpy()
    e = exact(x, y, model.time)
    return {"cells": model.grid.cells[0], "transfer": model.thermal.transfer, "scatter": model.thermal.scatter,
            "steps": model.iteration,
            "max_error": float(np.abs(t - e).max()), "peak": float(t.max()),
            "peak_exact": float(WIDTH**2 / (WIDTH**2 + 2 * KAPPA * model.time)),
            "nodal_peak": float(model.temperature.numpy().max())}


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--device", default=None)
    parser.add_argument("--cells", type=int, default=32)
    parser.add_argument("--transfer", default="subgrid", choices=wm.thermal.TRANSFERS)
    parser.add_argument("--turns", type=float, default=1.0)
    parser.add_argument("--scatter", default="plain", choices=wm.thermal.SCATTERS, help="the marker → node T⁰")
    args = parser.parse_args(argv)
    result = run(build(args.cells, args.transfer, device=args.device, scatter=args.scatter), args.turns)
    print(result)
    return result


if __name__ == "__main__":
    main()
