"""``thermal={"buoyancy": "nodes"}`` (warpmic/thermal.py): the Boussinesq density of the Stokes solve from the
temperature cycle's nodal T⁰ instead of the marker scatter of ρ_m, 2D and 3D, against hand values."""

import numpy as np
import pytest

import warpmic as wm


def _model(device, cells, buoyancy, *, materials=None, bump=0.0):
    dim = len(cells)
    grid = wm.Grid(cells=cells, extent=(1.0,) * dim, device=device, dtype=np.float64)
    markers = wm.Markers.fill(grid, per_cell=2, jitter=0.0)
    p = markers.positions.numpy()
    z = p[:, -1]
    markers.add_field("T", 1.0 - z + bump * np.sin(np.pi * z) * np.prod(np.cos(np.pi * p[:, :-1]) + 0.5 * p[:, :-1], axis=1))
    mats = materials or [wm.Material("m", density=2.0, viscosity=1.0, thermal_conductivity=1.0, heat_capacity=1.0,
                                     thermal_expansion=0.5, reference_temperature=0.2)]
    walls = {"bottom": 1.0, "top": 0.0} if dim == 2 else {"back": 1.0, "front": 0.0}
    gravity = (0.0,) * (dim - 1) + (-10.0,)
    model = wm.Model(grid, markers, wm.Materials(mats), gravity=gravity, temperature_bc=walls,
                     thermal={"buoyancy": buoyancy})
    model._material_properties()
    model._scatter_density()
    return model


@pytest.mark.parametrize("cells", [(8, 8), (4, 4, 4)], ids=["2d", "3d"])
def test_nodal_buoyancy_hand_values(device, cells):
    """Markers on a regular lattice holding T = 1 − z with the walls T(0) = 1, T(1) = 0: the scatter reads T⁰ = 1 − z
    exactly at every node (symmetric tents, the wall rows imposed), so ρ at the vertical-velocity nodes (z on the
    node rows) is ρ0 (1 − α ((1 − z) − T0)) = 2 (1 − 0.5 (0.8 − z)) by hand, on the wall rows too; the other
    components stay 0.0 (no gravity along them). Catches a wrong corner mean (2 or 4 nodes, the centred axes),
    wrong ρ0, α or T0, and the option not reaching the model: the marker scatter's wall rows read only the markers
    inside, at h/4 and 3h/4 with tent weights ¾ and ¼, a mean 3h/8 from the wall, so ρ0 α 3h/8 denser (hand value)."""
    model = _model(device, cells, "nodes")
    at = ("vx", "vy", "vz")[len(cells) - 1]
    rho = model._density_fields[at].numpy()
    z = np.linspace(0.0, 1.0, cells[-1] + 1)
    expect = np.broadcast_to(2.0 * (1.0 - 0.5 * (0.8 - z)), rho.shape)
    np.testing.assert_allclose(rho, expect, rtol=0, atol=1e-12)
    assert all(model._density_fields[a] == 0.0 for a in ("vx", "vy", "vz")[: len(cells) - 1])
    markers = _model(device, cells, "markers")._density_fields[at].numpy()
    h = 1.0 / cells[-1]
    np.testing.assert_allclose((markers - expect)[..., 0], 2.0 * 0.5 * 3 * h / 8, rtol=0, atol=1e-12)
    np.testing.assert_allclose((markers - expect)[..., -1], -2.0 * 0.5 * 3 * h / 8, rtol=0, atol=1e-12)


def test_nodal_buoyancy_bad_input(device):
    """Materials with different ρ0 (α, T0) cannot share one nodal ρ(T): refused by name; an unknown value too."""
    two = [wm.Material(name, density=d, viscosity=1.0, thermal_conductivity=1.0, heat_capacity=1.0,
                       thermal_expansion=0.5, reference_temperature=0.2) for name, d in (("a", 2.0), ("b", 3.0))]
    with pytest.raises(ValueError, match="buoyancy='nodes'.*density"):
        _model(device, (8, 8), "nodes", materials=two)
    with pytest.raises(ValueError, match="unknown buoyancy"):
        _model(device, (8, 8), "grid")


@pytest.mark.parametrize("cells", [(8, 6), (4, 5, 6)], ids=["2d", "3d"])
def test_nodal_buoyancy_is_the_corner_mean_of_the_cycle_T0(device, cells):
    """A T varying along every axis: ρ at the vertical-velocity nodes is ρ0 (1 − α (T̄ − T0)) with T̄ the mean of the
    2 (2D) or 4 (3D) basic nodes around each of them of the cycle's own T⁰ (``TemperatureCycle.start``), computed
    here in numpy. Catches wrong corners (an offset along a centred axis, the face axis averaged)."""
    model = _model(device, cells, "nodes", bump=0.3)
    T = model.thermal.start(wm.GridField(model.grid, "nodes")).numpy()
    if len(cells) == 2:
        mean = 0.5 * (T[:-1, :] + T[1:, :])
    else:
        mean = 0.25 * (T[:-1, :-1, :] + T[1:, :-1, :] + T[:-1, 1:, :] + T[1:, 1:, :])
    at = ("vx", "vy", "vz")[len(cells) - 1]
    np.testing.assert_allclose(model._density_fields[at].numpy(), 2.0 * (1.0 - 0.5 * (mean - 0.2)), rtol=0, atol=1e-12)
    assert np.ptp(mean[:, 1:-1]) > 0.1  # T varies across the rows: the corners matter
