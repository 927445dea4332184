"""Time per MIC step and its split by stage, on the falling-block scene (examples/falling_block.py).

Sizes of issue 4: 2D 1024² with 16 markers per cell (4 per axis) and 3D 128³ with 8 per cell
(2 per axis), float32 and float64; plus the same scene kinematic (prescribed velocity: no property,
scatter or Stokes stages) to show what skipping stages saves. Each configuration: one warm-up step
(compilation), then ``--steps`` profiled steps (``wm.Model(profile=True)`` synchronises after every
stage, so the split adds up to the step). Writes ``model_stages_<device>_<date>.{csv,json}``.

    python benchmarks/model_stages.py --device cuda [--sizes2d 1024] [--sizes3d 128] [--steps 3]
    python benchmarks/model_stages.py --device cpu --sizes2d 64 --sizes3d 12 --steps 2   # a CPU smoke run
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import numpy as np
import warp as wp

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
sys.path.insert(0, os.path.dirname(HERE))

import warpmic as wm  # noqa: E402
from _common import device_tag, metadata, write_table  # noqa: E402

BOX = 500.0e3
G = 10.0


def build(dim: int, cells: int, per_cell: int, dtype, device: str, *, kinematic: bool, method: str, strain: bool) -> wm.Model:
    grid = wm.Grid(cells=(cells,) * dim, extent=(BOX,) * dim, device=device, dtype=dtype)
    materials = wm.Materials([wm.Material("mantle", density=3200.0, viscosity=1.0e21),
                              wm.Material("block", density=3300.0, viscosity=1.0e23)])
    markers = wm.Markers.fill(grid, per_cell=per_cell, jitter=0.5, seed=0, strain=strain)
    x = markers.positions.numpy()
    centre = np.array([250.0e3] * (dim - 1) + [350.0e3])
    markers.set_material(np.all(np.abs(x - centre) <= 50.0e3, axis=1).astype(np.int32))
    velocity = None
    if kinematic:  # a steady cellular flow of about 1 cm/yr
        u = 0.01 / 3.15e7
        k = np.pi / BOX
        if dim == 2:
            velocity = lambda x, y: (u * np.sin(k * x) * np.cos(k * y), -u * np.cos(k * x) * np.sin(k * y))  # noqa: E731
        else:
            velocity = lambda x, y, z: (u * np.sin(k * x) * np.cos(k * z), 0.0 * y, -u * np.cos(k * x) * np.sin(k * z))  # noqa: E731
    gravity = (0.0,) * (dim - 1) + (-G,)
    stokes = {"method": method, "rtol": 1.0e-8} if not kinematic else None
    return wm.Model(grid, markers, materials, gravity=gravity, bc="free_slip", stokes=stokes,
                    advection="rk4", courant=0.5, velocity=velocity, profile=True, sort_every=20)


def measure(model: wm.Model, steps: int, device: str) -> dict:
    model.step()  # warm-up: compilation and first-step checks
    wp.synchronize_device(device)
    model.stage_seconds.clear()
    t0 = time.perf_counter()
    for _ in range(steps):
        model.step()
    wp.synchronize_device(device)
    per_step = (time.perf_counter() - t0) / steps
    split = {k: v / steps for k, v in model.stage_seconds.items()}
    return {"seconds_per_step": per_step, **{f"stage_{k}": v for k, v in sorted(split.items())}}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--device", default=None)
    parser.add_argument("--sizes2d", type=int, nargs="*", default=[1024])
    parser.add_argument("--sizes3d", type=int, nargs="*", default=[128])
    parser.add_argument("--dtypes", nargs="+", default=["float32", "float64"])
    parser.add_argument("--steps", type=int, default=3)
    parser.add_argument("--method", default="multigrid")
    parser.add_argument("--out", default=os.path.join(HERE, "results"))
    args = parser.parse_args()
    device = str(wm.resolve_device(args.device))
    meta = metadata(device)
    rows = []
    tag = f"model_stages_{device_tag(meta)}_{meta['date'][:10]}"
    model = None
    configs = [(2, n, 4) for n in args.sizes2d] + [(3, n, 2) for n in args.sizes3d]
    for dim, n, per in configs:
        for name in args.dtypes:
            for kinematic in (False, True):
                for strain in ((False, True) if not kinematic else (False,)):
                    label = f"{dim}D {n}^{dim} {name} {'kinematic' if kinematic else 'dynamic'}{' +F' if strain else ''}"
                    try:
                        model = build(dim, n, per, np.dtype(name).type, device, kinematic=kinematic, method=args.method, strain=strain)
                        row = dict(dim=dim, cells=n, markers=model.markers.count, dtype=name, kinematic=kinematic,
                                   strain=strain, pipeline=" ".join(model.pipeline), **measure(model, args.steps, device))
                        if model.stokes_solution is not None:
                            row["stokes_iterations"] = model.stokes_solution.iterations
                    except Exception as exc:  # report and go on: one failing size must not hide the others
                        row = dict(dim=dim, cells=n, dtype=name, kinematic=kinematic, strain=strain, error=f"{type(exc).__name__}: {exc}"[:300])
                    rows.append(row)
                    stages = ", ".join(f"{k[6:]} {v * 1e3:.1f}" for k, v in row.items() if k.startswith("stage_"))
                    print(f"{label:40s} {row.get('seconds_per_step', float('nan')) * 1e3:9.1f} ms/step  [{stages}] ms {row.get('error', '')}", flush=True)
                    model = None
                    # written after every row, so a run stopped at a time limit keeps what it measured
                    keys = sorted({k for r in rows for k in r}, key=lambda k: (k.startswith("stage_"), k))
                    write_table(os.path.join(args.out, tag), rows, meta, keys)


if __name__ == "__main__":
    main()
