"""wm.Model(viscosity_laws_at="nodes"): the temperature-dependent viscosity laws evaluated at the Stokes
viscosity locations from the grid temperature (warpmic.rheology.laws.GridLawViscosity), against hand values."""

import numpy as np
import pytest

import warpmic as wm
from warpmic.rheology.laws import GridLawViscosity

GAMMA = np.log(1000.0)


def fluid(viscosity=None, **extra):
    return wm.Material("fluid", density=1.0, viscosity=wm.FrankKamenetskii(1.0, GAMMA) if viscosity is None else viscosity,
                       thermal_conductivity=1.0, heat_capacity=1.0, thermal_expansion=1.0, reference_temperature=0.0,
                       **extra)


def profile(x, z):
    """T = (1 − z)(1 + 0.3 x): multilinear, so the mean of a location's corner nodes is its exact value, 0 on the
    top wall, and varying along x so that the x corners count too."""
    return (1.0 - z) * (1.0 + 0.3 * x)


def linear_model(device, dim, where, *, materials=None, average="geometric", jitter=0.5, material=None):
    """A box with markers T = profile(x, z) (z the vertical axis), a cold top wall, the other sides insulating."""
    grid = wm.Grid(cells=(8,) * dim if dim == 2 else (4,) * dim, extent=(1.0,) * dim, device=device, dtype=np.float64)
    markers = wm.Markers.fill(grid, per_cell=4 if dim == 2 else 2, jitter=jitter, seed=0)
    p = markers.positions.numpy()
    markers.add_field("T", profile(p[:, 0], p[:, -1]))
    if material is not None:
        markers.set_material(material(p))
    walls = {"top": 0.0} if dim == 2 else {"front": 0.0}
    gravity = (0.0,) * (dim - 1) + (-1.0e4,)
    return wm.Model(grid, markers, wm.Materials(materials or [fluid()]), gravity=gravity, bc="free_slip",
                    temperature_bc=walls, viscosity_average=average, viscosity_laws_at=where)


def set_grid_temperature(model, garbage_walls=True):
    """model.temperature = profile exactly, its fixed top row overwritten with garbage (the kernel must read the
    boundary value there, not the field)."""
    values = location_temperature(model.grid, "nodes")
    if garbage_walls:
        values[..., -1] = 0.61
    model.thermal.temperature.data.assign(values)


def location_temperature(grid, at):
    """The exact T = profile at the nodes of ``at``."""
    mesh = np.meshgrid(*grid.coordinates(at), indexing="ij")
    return profile(mesh[0], mesh[-1])


@pytest.mark.parametrize("dim", [2, 3])
def test_law_at_every_location_is_exact_for_a_linear_grid_temperature_and_the_marker_mean_is_not(device, dim):
    # T multilinear: the mean of the corner nodes is the exact T at every location (centres, basic nodes, 3D edges),
    # so η = exp(−γ T(x)) to rounding, the top row included (its garbage nodal values are replaced by the fixed one).
    # Catches a wrong corner set (a centred axis not averaged, an offset by one), a wrong flat index of the fixed
    # mask (the garbage would show), and the wall rows read from the field.
    model = linear_model(device, dim, "nodes")
    set_grid_temperature(model)
    model._material_properties()
    model._scatter_viscosity()
    grid = model.grid
    for at in wm.materials.viscosity_locations(dim):
        expected = np.exp(-GAMMA * location_temperature(grid, at))
        np.testing.assert_allclose(model.viscosity_fields[at].numpy(), expected, rtol=1e-12, atol=0, err_msg=at)
    if dim == 3:
        return
    # the marker path on the same T: the wall-side locations are measurably off (the tent reaches past the wall,
    # so only warmer markers inside count: −8 % at the top centres, 8² and 16 markers a cell), the interior rows' mean is not
    markers = linear_model(device, dim, "markers")
    markers._material_properties()
    markers._scatter_viscosity()
    error = markers.viscosity_fields["centers"].numpy() / np.exp(-GAMMA * location_temperature(grid, "centers")) - 1.0
    rows = error[1:-1].mean(axis=0)  # row means (the side columns have one-sided tents too)
    assert rows[-1] < -0.04
    assert np.abs(rows[2:-2]).max() < 0.01, rows


@pytest.mark.parametrize("average", ["harmonic", "geometric", "arithmetic"])
def test_two_materials_combine_by_their_marker_fractions(device, average):
    # left half: Frank-Kamenetskii, right half: a constant 10 (T = profile); markers on a regular lattice (no jitter), so a node on
    # x = 1/2 has fraction ½ of each (symmetric tent), a node away from it 1 and 0. Hand values of the three means.
    # Catches fractions read for the wrong material or location, and a wrong mean.
    hot = fluid()
    stiff = wm.Material("stiff", density=1.0, viscosity=10.0, thermal_conductivity=1.0, heat_capacity=1.0,
                        thermal_expansion=1.0, reference_temperature=0.0)
    model = linear_model(device, 2, "nodes", materials=[hot, stiff], average=average, jitter=0.0,
                         material=lambda p: (p[:, 0] > 0.5).astype(np.int32))
    set_grid_temperature(model)
    model._material_properties()
    model._scatter_viscosity()
    eta = model.viscosity_fields["nodes"].numpy()
    T = location_temperature(model.grid, "nodes")
    law = np.exp(-GAMMA * T)
    np.testing.assert_allclose(eta[:4], law[:4], rtol=1e-12)  # x ≤ 3/8: FK markers only
    np.testing.assert_allclose(eta[5:], 10.0, rtol=1e-12)  # x ≥ 5/8: the constant
    half = {"harmonic": 2.0 / (1.0 / law[4] + 1.0 / 10.0), "geometric": np.sqrt(law[4] * 10.0),
            "arithmetic": 0.5 * (law[4] + 10.0)}[average]
    np.testing.assert_allclose(eta[4], half, rtol=1e-12)


def test_bad_option_and_unsupported_materials_are_refused_by_name(device):
    with pytest.raises(ValueError, match="viscosity_laws_at must be one of"):
        linear_model(device, 2, "grid")
    grid = wm.Grid(cells=(4, 4), extent=(1.0, 1.0), device=device)
    markers = wm.Markers.fill(grid, per_cell=2)
    with pytest.raises(ValueError, match="needs temperature_bc"):
        wm.Model(grid, markers, wm.Materials([wm.Material("m", 1.0, 1.0)]), viscosity_laws_at="nodes")
    refused = [(wm.PowerLaw(A=1.0, n=3.0, stress_unit="Pa"), {}, "strain-rate-dependent"),
               (wm.Arrhenius(1.0, 1.0, activation_volume=1e-6, temperature_offset=1.0), {}, "activation volume"),
               (None, {"shear_modulus": 1.0}, "elastic"),
               (None, {"cohesion": 1.0}, "plastic")]
    for law, extra, what in refused:
        with pytest.raises(ValueError, match=f"'fluid' \\([^)]*{what}"):
            GridLawViscosity(grid, wm.Materials([fluid(law, **extra)]), None, None)


def test_an_overflowing_law_names_the_material_and_the_temperature_range(device):
    # η = exp(E / (R (T + 1e-3))) overflows float64 for T near 0 (the cold top): refused as on the markers
    law = wm.Arrhenius(1.0, 1.0e5, temperature_offset=1.0e-3)
    model = linear_model(device, 2, "nodes", materials=[fluid(law)])
    set_grid_temperature(model, garbage_walls=False)
    model._material_properties()
    with pytest.raises(ValueError, match=r"material 'fluid'.*grid location\(s\) with temperatures in \[0, "):
        model._scatter_viscosity()


def test_a_convecting_model_with_laws_at_the_nodes_restarts_bit_for_bit(device, assert_restarts_bit_for_bit):
    # nothing new is stored: η is recomputed each step from the checkpointed nodal T
    def build():
        grid = wm.Grid(cells=(8, 8), extent=(1.0, 1.0), device=device)
        markers = wm.Markers.fill(grid, per_cell=3, jitter=0.5, seed=1)
        x, y = markers.positions.numpy().T
        markers.add_field("T", 1.0 - y + 0.05 * np.cos(np.pi * x) * np.sin(np.pi * y))
        return wm.Model(grid, markers, wm.Materials([fluid()]), gravity=(0.0, -1.0e4), bc="free_slip",
                        temperature_bc={"top": 0.0, "bottom": 1.0}, viscosity_average="geometric",
                        viscosity_laws_at="nodes", stokes={"method": "direct"})

    straight, _ = assert_restarts_bit_for_bit(build, marker_fields=["T"],
                                              arrays=lambda m: {f"eta {at}": f.numpy() for at, f in m.viscosity_fields.items()})
    assert "scatter_viscosity" in straight.pipeline
