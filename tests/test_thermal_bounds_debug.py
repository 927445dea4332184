"""The thermal kernels never read or write out of bounds, checked under Warp's debug mode (see
tests/test_bounds_debug.py for the mechanism and its planted negative control)."""

import textwrap

import pytest

from test_bounds_debug import _run

THERMAL_SCRIPT = textwrap.dedent(
    """
    import numpy as np, warp as wp
    wp.config.mode = "debug"
    import warpmic as wm

    # one-node-thick axes, odd counts, markers on the upper walls, all BC kinds, both schemes, both scatters, 2D and 3D
    for cells, dtype in (((3, 1), np.float64), ((2, 3, 1), np.float32), ((1, 2, 2), np.float64)):
        dim = len(cells)
        grid = wm.Grid(cells=cells, extent=(1.0,) * dim, device="cpu", dtype=dtype)
        corners = np.array(np.meshgrid(*[[0.0, 1.0]] * dim, indexing="ij")).reshape(dim, -1).T
        filled = wm.Markers.fill(grid, per_cell=2, seed=0).positions.numpy()
        markers = wm.Markers(grid, np.concatenate([filled, corners]))
        markers.add_field("T", np.linspace(0.0, 1.0, markers.count))
        markers.set_material(np.arange(markers.count) % 2)
        mats = wm.Materials([
            wm.Material("a", 1.0, wm.FrankKamenetskii(1.0, 1.0), thermal_conductivity=1.0, heat_capacity=1.0,
                        thermal_expansion=1.0, radiogenic_heat=1.0),
            wm.Material("b", 2.0, wm.Arrhenius(1.0, 1.0, temperature_offset=1.0), thermal_conductivity=2.0,
                        heat_capacity=1.0)])
        for scheme, scatter in (("backward_euler", "plain"), ("crank_nicolson", "plain"),
                                ("backward_euler", "debiased")):
            model = wm.Model(grid, markers, mats, velocity=lambda *x: tuple(0 * c for c in x), max_dt=0.1,
                             temperature_bc={"top" if dim == 2 else "front": 0.0, "left": ("flux", 1.0)},
                             thermal={"scheme": scheme, "scatter": scatter})
            model.step()
            model.thermal.marker_density()
            wm.rheology.marker_viscosity(markers, mats, markers["T"], markers["T"], wm.rheology.law_table(mats, grid))
            wm.thermal.nusselt(model.temperature)
        # viscosity_laws_at="nodes": the laws at every viscosity location from the nodal T, two materials' fractions
        laws = wm.rheology.laws.GridLawViscosity(grid, mats, model.thermal.solver.fixed, model.thermal.solver.fixed_value)
        for average in ("harmonic", "geometric", "arithmetic"):
            laws.evaluate(model.temperature, markers, average=average)
        # the heating kernels: one-cell axes read their ghost and clamped neighbours
        flow = wm.Velocity.from_function(grid, lambda *x: tuple(c * c for c in x), walls="no_slip")
        wm.heating.shear_heating(flow, 2.0)
        wm.heating.adiabatic_heating(model.temperature, flow, (0.0,) * (dim - 1) + (-1.0,), expansion_density=1.0)
        # buoyancy="nodes": ρ at every velocity component's nodes from the nodal T (one-cell axes clamp the corners)
        one = wm.Materials([wm.Material("a", 1.0, 1.0, thermal_conductivity=1.0, heat_capacity=1.0, thermal_expansion=1.0)])
        cycle = wm.thermal.TemperatureCycle(grid, markers, one, bc={"top" if dim == 2 else "front": 0.0},
                                            buoyancy="nodes")
        cycle.nodal_density({at: wm.GridField.zeros(grid, at=at) for at in ("vx", "vy", "vz")[:dim]}, (-1.0,) * dim)
    # diffusion_order=4: the correction's stencils reach two nodes (one-sided rows beside fixed walls, the mirror at
    # insulating and flux walls), on the smallest grids it allows (6 nodes an axis), 2D and 3D, one varying k
    for cells in ((5, 6), (5, 5, 6)):
        dim = len(cells)
        grid = wm.Grid(cells=cells, extent=(1.0,) * dim, device="cpu", dtype=np.float64)
        sides = {"left": 0.0, "right": ("flux", 1.0), "bottom" if dim == 2 else "back": 1.0}
        solver = wm.thermal.ThermalSolver(grid, bc=sides, diffusion_order=4)
        shape = grid.shape("nodes")
        t = wm.GridField.from_numpy(grid, np.random.default_rng(0).random(shape), at="nodes")
        k = wm.GridField.from_numpy(grid, 1.0 + (np.arange(np.prod(shape)) % 3 == 0).reshape(shape), at="nodes")
        solver.correction(t, conductivity=k, heat_source=1.0)
        solver.solve(t, 0.1, conductivity=k)
        solver.solve(t, None, heat_source=1.0)
    print("bounds ok")
    """
)


@pytest.mark.slow
def test_thermal_kernels_stay_in_bounds_under_debug_mode(tmp_path):
    result = _run(THERMAL_SCRIPT, tmp_path)
    assert result.returncode == 0 and "bounds ok" in result.stdout, result.stdout[-3000:] + result.stderr[-3000:]
