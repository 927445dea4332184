"""The discrete Stokes system on the staggered grid: coefficients, boundary conditions, operator.

Equations (Gerya 2019, ch. 7), for velocity v [m/s], pressure P [Pa], viscosity η [Pa s]:

    ∂σ'_ij/∂x_j − ∂P/∂x_i = −ρ g_i − f_i,    ∂v_i/∂x_i = 0,
    σ'_ii = 2 η_n ∂v_i/∂x_i  (η_n at cell centres),   σ'_ij = η_s (∂v_i/∂x_j + ∂v_j/∂x_i)  (η_s at
    basic nodes in 2D, at the edges ``xy``, ``xz``, ``yz`` in 3D).

σ'_ii is written with ∂v_i/∂x_i, not its deviatoric part, as in Gerya's scheme; the two agree for
the incompressible solution and this form keeps the velocity block symmetric positive definite.
The stencils and boundary treatment are documented in :mod:`warpmic._kernels.stokes_kernels`.

Unknowns form one flat vector ``[v_x, v_y(, v_z), P]``, each block the grid array of its location
raveled x-index first (C order). Every boundary condition here prescribes the normal velocity, so
the pressure is fixed only up to a constant: the solvers return the solution with **mean P = 0**
over the cells, and a prescribed in/outflow whose net flux does not vanish is rejected (or, when
the imbalance is a discretisation-size mismatch, removed; see :func:`_balance_flux`).

Boundary conditions per side (``"left"``/``"right"`` normal to x, ``"bottom"``/``"top"`` y,
``"back"``/``"front"`` z):

- ``"free_slip"``: v_n = 0, ∂v_t/∂n = 0 (zero shear traction);
- ``"no_slip"``: v = 0;
- ``{"velocity": (vx, vy[, vz]) or callable(x, y[, z]) -> tuple}``: the whole velocity prescribed
  (simple shear, analytical boundary values);
- ``{"normal": value or callable(x, y[, z])}``: normal velocity prescribed (inflow/outflow, pure
  shear), tangential free slip;
- ``"free_surface"`` (the upper wall of the vertical, last axis only: ``"top"`` in 2D, ``"front"``
  in 3D): zero normal and shear stress, σ_nn = t (the surface traction, default 0:
  :meth:`StokesSystem.set_surface_traction`), the normal velocity there an unknown. The pressure
  is then determined (no mean is removed) and the flux through the wall need not vanish. It is
  never singular with the other walls of this module, whatever their kind: every other wall
  prescribes its normal velocity, so no rigid motion is free (a vertical translation is stopped
  by the bottom, horizontal ones and rotations by the sides) and the open wall fixes P; no slip on
  the sides changes neither. Two open walls (the only singular case, a free vertical translation)
  cannot be set: only one wall may be open.

Free-surface stabilisation (:class:`FSSA`, :meth:`StokesSystem.set_fssa`): the momentum rows gain
−θ Δt g_d (v·∇ρ_d) (stencil in :mod:`warpmic._kernels.stokes_kernels`), so the flow is solved for
the density the surface will have θΔt later and a stiff time step does not make a sticky-air or
free surface oscillate (the "drunken sailor" of Kaus et al. 2010). The term is non-zero only where the
density varies (the surface and interface band, a few node rows), so by default (``fssa_band="auto"``)
it is added by a second launch over the list of those nodes where that list is short, the operator
kernel skipping it (:meth:`StokesSystem.update_fssa_band`; the same operator to rounding).

Compressibility (:class:`Compressibility`, :meth:`StokesSystem.set_compressibility`; elastic, as
JustRelax.jl's shear-band test uses): the continuity equation becomes ∇·v = −β (P − P_old),
β = 1/(K Δt) at the cell centres (K the bulk modulus [Pa], Δt [s]), a pressure-diagonal term of the
operator and a forcing β P_old (stencil in :mod:`warpmic._kernels.stokes_kernels`). The pressure is
then determined (no mean is removed). Off (the default) the operator is bit for bit the plain one.
"""

from __future__ import annotations

from typing import Callable, Mapping

import numpy as np
import warp as wp

from .._kernels import stokes_kernels as K
from . import _tape as tape
from ..grid import Grid, GridField
from ..velocity import SIDES

__all__ = ["StokesSystem", "FSSA", "Compressibility", "shear_location", "parse_bc", "FSSA_BAND_FRACTION",
           "FSSA_BAND_OVERHEAD"]

FSSA_BAND_FRACTION = 0.4
FSSA_BAND_OVERHEAD = 256
"""``fssa_band="auto"`` (:meth:`StokesSystem.update_fssa_band`) applies the FSSA term of component d by its
band launch where the band holds at most ``FSSA_BAND_FRACTION · N_d − FSSA_BAND_OVERHEAD`` of the N_d
v_d nodes, else fused into the operator kernel (e.g. ρ(T) varying everywhere in thermal convection, or
a coarse level whose restricted interface is a few cells wide). From the CPU's costs (warp 1.19, float64,
2D; drunken-sailor hierarchies at 64²-192² and a density varying everywhere): the fused term adds ~7 ns
per v_d node, the band launch ~15 ns per band node and ~3.5 µs per launch, so the band pays below
~0.45 N_d − 230 nodes."""

_AXES = "xyz"
_COMPONENTS = ("vx", "vy", "vz")


def shear_location(dim: int, d: int, j: int) -> str:
    """Where η_s and σ'_dj live: basic nodes in 2D, the edge location named by the two axes in 3D."""
    if dim == 2:
        return "nodes"
    return {frozenset((0, 1)): "xy", frozenset((0, 2)): "xz", frozenset((1, 2)): "yz"}[frozenset((d, j))]


# ---------------------------------------------------------------------------------------------- BCs
class _Side:
    """One wall: which of normal / tangential velocity is prescribed, and the values."""

    def __init__(self, kind: str, values: Callable | None = None) -> None:
        self.kind = kind  # "free_slip" | "no_slip" | "velocity" | "normal" | "free_surface"
        self.values = values  # callable(*coords) -> tuple of dim components, for velocity / normal

    @property
    def tangential_fixed(self) -> bool:
        return self.kind in ("no_slip", "velocity")

    @property
    def walls_rule(self) -> str:
        """The :class:`~warpmic.Velocity` ghost rule of this wall (for sampling between nodes)."""
        return {"free_slip": "free_slip", "no_slip": "no_slip", "normal": "free_slip", "velocity": "linear",
                "free_surface": "free_slip"}[self.kind]


def _as_function(value, dim: int, what: str) -> Callable:
    if callable(value):
        return value
    v = np.asarray(value, dtype=np.float64)
    if v.shape != (dim,) or not np.all(np.isfinite(v)):
        raise ValueError(f"{what} must be {dim} finite numbers or a callable of the coordinates, got {value!r}")
    return lambda *x: tuple(float(c) for c in v)


def parse_bc(dim: int, bc) -> list[tuple[_Side, _Side]]:
    """Per axis (low, high) walls from ``"free_slip"``/``"no_slip"`` or a per-side mapping (default free slip)."""
    if isinstance(bc, str):
        bc = {s: bc for pair in SIDES[:dim] for s in pair}
    if not isinstance(bc, Mapping):
        raise ValueError(f"bc must be a string or a mapping of sides, got {type(bc).__name__}")
    known = [s for pair in SIDES[:dim] for s in pair]
    unknown = set(bc) - set(known)
    if unknown:
        raise ValueError(f"unknown side(s) {sorted(unknown)} for a {dim}D grid: expected {known}")
    out = []
    for lo, hi in SIDES[:dim]:
        pair = []
        for side in (lo, hi):
            spec = bc.get(side, "free_slip")
            if spec in ("free_slip", "no_slip"):
                pair.append(_Side(spec))
            elif spec == "free_surface":
                upper = SIDES[dim - 1][1]
                if side != upper:
                    raise ValueError(f"'free_surface' is the upper wall of the vertical axis ({upper!r} in {dim}D, "
                                     f"gravity along −{'yz'[dim - 2]}), not {side!r}")
                pair.append(_Side(spec))
            elif isinstance(spec, Mapping) and set(spec) == {"velocity"}:
                pair.append(_Side("velocity", _as_function(spec["velocity"], dim, f"velocity on {side!r}")))
            elif isinstance(spec, Mapping) and set(spec) == {"normal"}:
                value = spec["normal"]
                if callable(value):
                    pair.append(_Side("normal", lambda *x, f=value: (f(*x),) * dim))
                else:
                    value = float(value)
                    if not np.isfinite(value):
                        raise ValueError(f"normal velocity on {side!r} must be finite, got {value!r}")
                    pair.append(_Side("normal", lambda *x, v=value: (v,) * dim))
            else:
                raise ValueError(
                    f"bc on {side!r} must be 'free_slip', 'no_slip', 'free_surface', {{'velocity': ...}} or "
                    f"{{'normal': ...}}, got {spec!r}"
                )
        out.append(tuple(pair))
    return out


def _wall_values(function: Callable, coords: tuple[np.ndarray, ...], d: int, shape) -> np.ndarray:
    value = function(*np.meshgrid(*coords, indexing="ij"))
    return np.broadcast_to(np.asarray(value[d], dtype=np.float64), shape).copy()


# --------------------------------------------------------------------------------- coefficients
def _check_positive(values: np.ndarray, what: str, *, allow_zero: bool = False) -> None:
    if not np.all(np.isfinite(values)):
        raise ValueError(f"{what} contains NaN or infinite values")
    bad = values < 0.0 if allow_zero else values <= 0.0
    if np.any(bad):
        raise ValueError(f"{what} must be {'non-negative' if allow_zero else 'positive'}; min is {values.min()!r}")


def _field_at(grid: Grid, value, at: str, what: str) -> np.ndarray:
    """A float, a callable of the coordinates, a GridField or an array, as numpy values at ``at``."""
    if isinstance(value, GridField):
        if value.grid is not grid and (value.grid.cells != grid.cells or value.grid.extent != grid.extent):
            raise ValueError(f"{what} field is on another grid")
        if value.at != at:
            raise ValueError(f"{what} field is at {value.at!r}, expected {at!r}")
        return value.numpy().astype(np.float64)
    if isinstance(value, wp.array):
        value = value.numpy()
    if callable(value):
        out = np.asarray(value(*grid.mesh(at)), dtype=np.float64)
        return np.broadcast_to(out, grid.shape(at)).copy()
    out = np.asarray(value, dtype=np.float64)
    if out.ndim == 0:
        return np.full(grid.shape(at), float(out))
    if out.shape != grid.shape(at):
        raise ValueError(f"{what} at {at!r} must have shape {grid.shape(at)}, got {out.shape}")
    return out.copy()


def _gravity_vector(dim: int, gravity) -> np.ndarray:
    """``gravity`` [m/s²] checked, as float64; None: (0, −1) in 2D, (0, 0, −1) in 3D."""
    if gravity is None:
        gravity = (0.0, -1.0) if dim == 2 else (0.0, 0.0, -1.0)
    g = np.asarray(gravity, dtype=np.float64)
    if g.shape != (dim,) or not np.all(np.isfinite(g)):
        raise ValueError(f"gravity must be {dim} finite numbers, got {gravity!r}")
    return g


def _is_number(value) -> bool:
    return isinstance(value, (int, float, np.floating, np.integer)) and not isinstance(value, bool)


def _on_device(grid: Grid, value, locations, *, floats_any: bool = False) -> bool:
    """Whether ``value`` is a mapping over ``locations`` of GridFields of ``grid`` (same device,
    dtype and location) or plain floats: the form :meth:`StokesSystem.update` copies on the device."""
    if not isinstance(value, Mapping) or any(at not in value for at in locations):
        return False
    fields = 0
    for at in locations:
        v = value[at]
        if isinstance(v, GridField):
            if v.at != at or v.grid.device != grid.device or v.data.dtype != grid.scalar or v.data.shape != grid.shape(at):
                return False
            fields += 1
        elif not _is_number(v):
            return False
    return fields > 0 or floats_any


def _positive_float(value, what: str) -> float:
    v = float(value)
    if not (np.isfinite(v) and v > 0.0):
        raise ValueError(f"{what} must be positive and finite, got {value!r}")
    return v


def viscosity_locations(dim: int) -> tuple[str, ...]:
    """Where the discretisation needs viscosity: centres (η_n) and the shear locations (η_s)."""
    return ("centers", "nodes") if dim == 2 else ("centers", "xy", "xz", "yz")


def evaluate_viscosity(grid: Grid, viscosity) -> dict[str, np.ndarray]:
    """Viscosity [Pa s] at every location of :func:`viscosity_locations` (numpy, float64)."""
    locs = viscosity_locations(grid.dim)
    if isinstance(viscosity, Mapping):
        missing = set(locs) - set(viscosity)
        if missing:
            raise ValueError(f"viscosity mapping needs fields at {locs}; missing {sorted(missing)}")
        out = {at: _field_at(grid, viscosity[at], at, "viscosity") for at in locs}
    elif isinstance(viscosity, GridField):
        raise ValueError(f"viscosity as grid fields must be a mapping with keys {locs} (one field per location)")
    else:
        out = {at: _field_at(grid, viscosity, at, "viscosity") for at in locs}
    for at, v in out.items():
        _check_positive(v, f"viscosity at {at!r}")
    return out


def evaluate_force(grid: Grid, density, gravity, body_force) -> list[np.ndarray]:
    """Body force f_d = ρ g_d + body_force_d [N/m³] at the nodes of each velocity component.

    ``density`` [kg/m³] is a float, a callable (evaluated at each v_d node), a mapping
    ``{"vx": ..., "vy": ...(, "vz")}`` of values per velocity location, or a GridField at
    ``"nodes"`` (what a marker scatter produces), averaged to each v_d node from the 2 (2D) or
    4 (3D) basic nodes around it. Negative values are accepted: the analytical benchmarks (SolCx,
    SolKz, and the issue's own example) prescribe a density *anomaly* ρ = sin(πy) cos(πx); only
    NaN and infinite values are rejected. ``body_force`` [N/m³]: a callable of the coordinates
    returning one component per axis, or a mapping ``{"vx": ..., "vy": ...(, "vz")}`` of GridFields
    or arrays at the velocity nodes (the visco-elastic old-stress term, see :mod:`warpmic.rheology`).
    """
    dim = grid.dim
    g = _gravity_vector(dim, gravity)
    forces = []
    for d in range(dim):
        at = _COMPONENTS[d]
        f = np.zeros(grid.shape(at))
        if density is not None:
            if isinstance(density, GridField) and density.at == "nodes":
                rho_n = density.numpy().astype(np.float64)
                rho = rho_n
                for axis in range(dim):  # average over the axes along which v_d sits at a cell centre
                    if axis != d:
                        rho = 0.5 * (np.take(rho, range(rho.shape[axis] - 1), axis) + np.take(rho, range(1, rho.shape[axis]), axis))
            elif isinstance(density, Mapping):
                if at not in density:
                    raise ValueError(f"density mapping needs {_COMPONENTS[:dim]}; missing {at!r}")
                rho = _field_at(grid, density[at], at, "density")
            else:
                rho = _field_at(grid, density, at, "density")
            if not np.all(np.isfinite(rho)):
                raise ValueError(f"density at {at!r} contains NaN or infinite values")
            f += rho * g[d]
        if isinstance(body_force, Mapping):  # {"vx": ..., "vy": ...}: values per velocity location
            if at not in body_force:
                raise ValueError(f"body_force mapping needs {_COMPONENTS[:dim]}; missing {at!r}")
            bf = _field_at(grid, body_force[at], at, "body_force")
            if not np.all(np.isfinite(bf)):
                raise ValueError(f"body_force component {_AXES[d]} contains NaN or infinite values")
            f += bf
        elif body_force is not None:
            bf = body_force(*grid.mesh(at))
            if len(bf) != dim:
                raise ValueError(f"body_force must return {dim} components, got {len(bf)}")
            bf = np.broadcast_to(np.asarray(bf[d], dtype=np.float64), grid.shape(at))
            if not np.all(np.isfinite(bf)):
                raise ValueError(f"body_force component {_AXES[d]} contains NaN or infinite values")
            f += bf
        forces.append(f)
    return forces


# ------------------------------------------------------------------------------------------- FSSA
class FSSA:
    """Free-surface stabilisation data for one solve (Kaus, Mühlhaus & May 2010; Duretz et al. 2011).

    The momentum equations are solved with the body force at ρ(t + θΔt) ≈ ρ − θΔt v·∇ρ:

        ∂σ'_ij/∂x_j − ∂P/∂x_i = −ρ g_i + θ Δt (v·∇ρ) g_i,

    a term linear in v (stencil: :mod:`warpmic._kernels.stokes_kernels`). ``theta`` θ ∈ [0, 1]
    [-] and ``dt`` Δt [s]: numbers, or 1-element device arrays of the grid's scalar type (a time
    loop writes them on the device; the solver copies them, so no host sync is needed and the
    arrays may be reused). ``density`` [kg/m³]: what :meth:`StokesSolver.solve
    <warpmic.stokes.StokesSolver.solve>` takes as ``density`` (a mapping ``{"vx", "vy"(, "vz")}``
    of GridFields at the velocity nodes is copied on the device); None: the solve's own density.
    θ = 0.5 is the value Kaus et al. recommend (θ = 1 is also stable, a little more damped).
    """

    def __init__(self, *, theta: float | wp.array = 0.5, dt: float | wp.array, density=None) -> None:
        for name, value in (("theta", theta), ("dt", dt)):
            if isinstance(value, wp.array):
                if value.shape != (1,):
                    raise ValueError(f"FSSA {name} as a device array must have one element, got shape {value.shape}")
            elif not (_is_number(value) and np.isfinite(float(value))):
                raise ValueError(f"FSSA {name} must be a finite number or a 1-element device array, got {value!r}")
        if _is_number(theta) and not 0.0 <= float(theta) <= 1.0:
            raise ValueError(f"FSSA theta must lie in [0, 1], got {theta!r}")
        if _is_number(dt) and float(dt) < 0.0:
            raise ValueError(f"FSSA dt must not be negative [s], got {dt!r}")
        self.theta = theta
        self.dt = dt
        self.density = density


class Compressibility:
    """Elastic compressibility of one solve: ∇·v = −β (P − P_old) (module doc).

    ``beta`` β = 1/(K Δt) [1/(Pa s)] and ``pressure_old`` P_old [Pa] at the cell centres: numbers or
    GridFields at ``"centers"`` of the solve's grid (copied on the device into the system's arrays).
    A cell with β = 0 is incompressible.
    """

    def __init__(self, *, beta, pressure_old=0.0) -> None:
        for name, value in (("beta", beta), ("pressure_old", pressure_old)):
            if isinstance(value, GridField):
                if value.at != "centers":
                    raise ValueError(f"Compressibility {name} must be a field at 'centers', got {value.at!r}")
            elif not (_is_number(value) and np.isfinite(float(value))):
                raise ValueError(f"Compressibility {name} must be a finite number or a GridField at 'centers', got {value!r}")
        if _is_number(beta) and float(beta) < 0.0:
            raise ValueError(f"Compressibility beta = 1/(K Δt) must not be negative, got {beta!r}")
        self.beta = beta
        self.pressure_old = pressure_old


# ------------------------------------------------------------------------------------- the system
class StokesSystem:
    """Coefficients, boundary data and the matrix-free operator of one Stokes problem on ``grid``.

    ``residual(x, out)`` writes F(x) = b − K x (module doc of the kernels); ``apply`` is the
    ``warp.optim.linear`` matvec z = α K x + β y. Vectors are flat ``grid.scalar`` arrays of
    length :attr:`size` on ``grid.device``, laid out ``[v_x, v_y(, v_z), P]``.
    """

    def __init__(self, grid: Grid, viscosity, *, density=None, gravity=None, bc="free_slip", body_force=None,
                 forces: list[np.ndarray] | None = None, compressible: bool = False) -> None:
        self.grid = grid
        self.allow_net_flux = bool(compressible)
        """Built for compressible solves (:meth:`set_compressibility`): the prescribed walls may have a net flux."""
        dim = grid.dim
        self.dim = dim
        self.sides = parse_bc(dim, bc)
        self.open_axis = dim - 1 if self.sides[dim - 1][1].kind == "free_surface" else -1
        """The axis whose upper wall is a free surface (module doc), −1 for a closed box."""
        self.gravity_np = _gravity_vector(dim, gravity)
        self._eta_host = evaluate_viscosity(grid, viscosity)
        self._uniform_viscosity = float(viscosity) if _is_number(viscosity) else None
        if forces is None:
            forces = evaluate_force(grid, density, gravity, body_force)
        self._force_host = forces
        self._views: dict[tuple[int, bool], tuple[wp.array, list[wp.array]]] = {}
        self.shapes = [grid.shape(at) for at in _COMPONENTS[:dim]] + [grid.shape("centers")]
        self.sizes = [int(np.prod(s)) for s in self.shapes]
        self.offsets = np.concatenate([[0], np.cumsum(self.sizes)]).astype(int)
        self.size = int(self.offsets[-1])
        self.velocity_size = int(self.offsets[dim])
        self._build_boundary()
        self._upload()

    # ------------------------------------------------------------------ coefficients
    @property
    def eta_np(self) -> dict[str, np.ndarray]:
        """Viscosity [Pa s] at each location as float64 numpy (copied from the device after :meth:`update`)."""
        if self._eta_host is None:
            self._eta_host = {at: a.numpy().astype(np.float64) for at, a in self.eta.items()}
        return self._eta_host

    @property
    def force_np(self) -> list[np.ndarray]:
        """Body force [N/m³] at each velocity location as float64 numpy (copied from the device after :meth:`update`)."""
        if self._force_host is None:
            self._force_host = [f.numpy().astype(np.float64) for f in self.force]
        return self._force_host

    def update(self, viscosity, *, density=None, gravity=None, body_force=None) -> bool:
        """New viscosity and forcing on the same grid and boundary conditions, written in place;
        returns whether the viscosity may have changed (False when it is the same number as the
        last time it was set: a uniform-viscosity scene then needs no multigrid refresh).

        Takes what the constructor takes. A number fills the arrays on the device; a mapping of
        GridFields on this grid (what the model's marker scatter produces; floats allowed for
        uniform locations) is copied and checked on the device, with one read of two counters for
        the checks; other forms are evaluated on the host as in the constructor. The device arrays
        keep their addresses, so the operator, the multigrid hierarchy built on this system (after
        its ``refresh()``) and any captured graph that reads them stay valid.
        """
        grid, dim = self.grid, self.dim
        locs = viscosity_locations(dim)
        counts = wp.zeros(2, dtype=wp.int32, device=grid.device)  # bad viscosity, bad density entries
        uniform = _is_number(viscosity)
        changed = not (uniform and self._uniform_viscosity == float(viscosity))
        if changed:
            self._uniform_viscosity = None  # the arrays no longer hold one known number
        if uniform:
            if changed:
                value = _positive_float(viscosity, "viscosity")
                for at in locs:
                    self.eta[at].fill_(value)
                self._eta_host = None
                self._uniform_viscosity = value
        elif _on_device(grid, viscosity, locs):
            nonpositive = K.vector_kernels(grid.scalar).count_nonpositive
            for at in locs:
                value = viscosity[at]
                if isinstance(value, GridField):
                    wp.copy(self.eta[at], value.data)
                else:
                    self.eta[at].fill_(_positive_float(value, f"viscosity at {at!r}"))
                wp.launch(nonpositive, dim=self.eta[at].size, inputs=[self.eta[at].flatten(), counts], device=grid.device)
            self._eta_host = None
        else:
            eta = evaluate_viscosity(grid, viscosity)
            for at, v in eta.items():
                self.eta[at].assign(np.ascontiguousarray(v, dtype=grid.dtype))
            self._eta_host = eta
        g = _gravity_vector(dim, gravity)
        self.gravity_np = g
        # contract 1: a mapping of GridFields on this device is added to ρ g on the device
        device_force = body_force is not None and _on_device(grid, body_force, _COMPONENTS[:dim])
        if (body_force is None or device_force) and _on_device(grid, density, _COMPONENTS[:dim], floats_any=True):
            sc = grid.scalar
            vector = K.vector_kernels(sc)
            axpby, nonfinite = vector.axpby, vector.count_nonfinite
            for d, at in enumerate(_COMPONENTS[:dim]):
                value = density[at]
                if isinstance(value, GridField):
                    rho = value.data.flatten()
                    wp.launch(nonfinite, dim=rho.size, inputs=[rho, counts[1:]], device=grid.device)
                    out = self.force[d].flatten()
                    wp.launch(axpby, dim=rho.size, inputs=[sc(g[d]), rho, sc(0.0), rho, out], device=grid.device)
                else:
                    rho = float(value)
                    if not np.isfinite(rho):
                        raise ValueError(f"density at {at!r} contains NaN or infinite values")
                    self.force[d].fill_(rho * float(g[d]))
                if device_force:
                    value = body_force[at]
                    if isinstance(value, GridField):
                        bf = value.data.flatten()
                        out = self.force[d].flatten()
                        wp.launch(nonfinite, dim=bf.size, inputs=[bf, counts[1:]], device=grid.device)
                        wp.launch(axpby, dim=bf.size, inputs=[sc(1.0), bf, sc(1.0), out, out], device=grid.device)
                    else:
                        self.force[d].assign(self.force[d].numpy() + float(value))
            self._force_host = None
        else:
            forces = evaluate_force(grid, density, g, body_force)
            for f, v in zip(self.force, forces):
                f.assign(np.ascontiguousarray(v, dtype=grid.dtype))
            self._force_host = forces
        bad_viscosity, bad_density = (int(c) for c in counts.numpy())  # the one host read of the device path
        if bad_viscosity:
            for at in locs:
                _check_positive(self.eta[at].numpy(), f"viscosity at {at!r}")
        if bad_density:
            raise ValueError(f"density or body_force contains NaN or infinite values ({bad_density} entries)")
        if changed and hasattr(self, "_inv_diag"):
            self._fill_inv_diag(self._inv_diag)
        return changed

    # ------------------------------------------------------------------ layout
    def views(self, x: wp.array) -> list[wp.array]:
        """The blocks of a flat vector as grid-shaped arrays (views, no copy; cached per array)."""
        return self._cached_views(x, False)

    def _cached_views(self, x: wp.array, velocity_only: bool) -> list[wp.array]:
        key = (x.ptr, velocity_only)
        hit = self._views.get(key)
        if hit is not None and hit[0] is x:
            return hit[1]
        blocks = self.dim if velocity_only else self.dim + 1
        views = [x[int(self.offsets[b]):int(self.offsets[b + 1])].reshape(self.shapes[b]) for b in range(blocks)]
        if len(self._views) > 512:  # temporaries come and go: keep the cache bounded
            self._views.clear()
        self._views[key] = (x, views)
        return views

    def zeros(self) -> wp.array:
        return wp.zeros(self.size, dtype=self.grid.scalar, device=self.grid.device)

    # ------------------------------------------------------------------ boundary data
    def _build_boundary(self) -> None:
        grid, dim = self.grid, self.dim
        self.dirichlet_np: list[np.ndarray] = []
        self.tangent_np: list[list[np.ndarray]] = []
        self.sign_np: list[np.ndarray] = []
        for d in range(dim):
            at = _COMPONENTS[d]
            shape = grid.shape(at)
            coords = grid.coordinates(at)
            dirichlet = np.zeros(shape)
            for s, side in enumerate(self.sides[d]):
                if side.values is not None:
                    wall = list(coords)
                    wall[d] = np.array([grid.lower[d] if s == 0 else grid.upper[d]])
                    idx = [slice(None)] * dim
                    idx[d] = slice(0, 1) if s == 0 else slice(shape[d] - 1, shape[d])
                    dirichlet[tuple(idx)] = _wall_values(side.values, tuple(wall), d, dirichlet[tuple(idx)].shape)
            self.dirichlet_np.append(dirichlet)
            tangents, signs = [], np.ones(4)
            for t, axis in enumerate(K.tangential_axes(dim, d)):
                if axis < 0:
                    tangents.append(np.zeros((1,) * dim))
                    continue
                tshape = list(shape)
                tshape[axis] = 2
                c = np.zeros(tshape)
                for s, side in enumerate(self.sides[axis]):
                    if side.tangential_fixed:
                        signs[2 * t + s] = -1.0
                        if side.values is not None:
                            wall = list(coords)
                            wall[axis] = np.array([grid.lower[axis] if s == 0 else grid.upper[axis]])
                            idx = [slice(None)] * dim
                            idx[axis] = slice(s, s + 1)
                            c[tuple(idx)] = 2.0 * _wall_values(side.values, tuple(wall), d, c[tuple(idx)].shape)
                tangents.append(c)
            self.tangent_np.append(tangents)
            self.sign_np.append(signs)
        _balance_flux(self)

    def _upload(self) -> None:
        grid, dim = self.grid, self.dim
        dev, sc = grid.device, grid.scalar
        arr = lambda a: wp.array(np.ascontiguousarray(a, dtype=grid.dtype), dtype=sc, device=dev)  # noqa: E731
        self.eta = {at: arr(v) for at, v in self.eta_np.items()}
        self.force = [arr(f) for f in self.force_np]
        self.dirichlet = [arr(v) for v in self.dirichlet_np]
        BC = K.bc_type(dim, sc)
        vec4 = wp.types.vector(4, sc)
        self.dummy = wp.zeros((1,) * dim, dtype=sc, device=dev)
        self.bc = []
        for d in range(dim):
            b = BC()
            b.dirichlet = self.dirichlet[d]
            b.tangent_a = arr(self.tangent_np[d][0])
            b.tangent_b = arr(self.tangent_np[d][1])
            b.sign = vec4(*self.sign_np[d])
            b.open_hi = int(d == self.open_axis)
            b.traction = self.dummy
            self.bc.append(b)
        vec, veci = grid.vec, wp.types.vector(dim, wp.int32)
        self.cells_v = veci(*grid.cells)
        self.inv_h_v = vec(*(1.0 / h for h in grid.spacing))
        self.inv_hmin = sc(1.0 / min(grid.spacing))
        self._tmp = wp.zeros(self.size, dtype=sc, device=dev)
        self._sum = wp.zeros(1, dtype=sc, device=dev)
        if self.open_axis >= 0:
            slab = list(self.shapes[self.open_axis])
            slab[self.open_axis] = 1
            self.surface_traction = wp.zeros(tuple(slab), dtype=sc, device=dev)
            """σ_nn on the free surface [Pa] at its v_d nodes (shape 1 along the vertical axis)."""
            self.bc[self.open_axis].traction = self.surface_traction
        FS = K.fssa_type(dim, sc)
        self.fssa_theta = wp.zeros(1, dtype=sc, device=dev)  # θ and Δt of the FSSA term (module doc)
        self.fssa_dt = wp.zeros(1, dtype=sc, device=dev)
        self.fssa_density: list[wp.array | None] = [None] * dim  # ρ_d at the v_d nodes, allocated when used
        self.fssa = []
        veci = wp.types.vector(dim, wp.int32)
        for d in range(dim):
            f = FS()
            f.density, f.theta, f.dt, f.gravity, f.enabled = self.dummy, self.fssa_theta, self.fssa_dt, sc(0.0), 0
            f.band, f.band_count, f.banded = wp.zeros(1, dtype=veci, device=dev), wp.zeros(1, dtype=wp.int32, device=dev), 0
            self.fssa.append(f)
        self.fssa_band = "auto"
        """How the FSSA term is applied (:meth:`set_fssa`): ``"auto"`` (default) by the band list where the band
        is small enough to pay (:data:`FSSA_BAND_FRACTION`), else fused into the operator kernel; ``"band"``
        or ``"fused"`` always. Set before :meth:`set_fssa` (the multigrid's coarse levels follow the
        finest system's choice at each refresh)."""
        self.compressibility = K.compressibility_type(dim, sc)()  # off until set_compressibility
        self.compressibility.beta, self.compressibility.p_old, self.compressibility.enabled = self.dummy, self.dummy, 0

    # ------------------------------------------------------------------ free surface
    def set_surface_traction(self, traction) -> None:
        """The normal traction σ_nn [Pa] on the free surface at its v_d nodes: a number, a numpy array or
        a device array of :attr:`surface_traction`'s shape (copied on the device), e.g. ρ g_d h for the
        load of a topography h. It enters the free-surface rows directly (no :meth:`update` needed)."""
        if self.open_axis < 0:
            raise ValueError("set_surface_traction needs a 'free_surface' wall")
        if isinstance(traction, wp.array):
            wp.copy(self.surface_traction, traction)
        else:
            self.surface_traction.assign(np.broadcast_to(np.asarray(traction, dtype=self.grid.dtype),
                                                         self.surface_traction.shape).copy())

    # ------------------------------------------------------------------ FSSA
    @property
    def fssa_enabled(self) -> bool:
        """Whether the operator carries the FSSA term (on some component)."""
        return any(f.enabled for f in self.fssa)

    def set_fssa(self, fssa: FSSA, *, density=None) -> None:
        """Switch the FSSA term on with ``fssa``'s θ, Δt and density (``density``: the solve's, used
        when ``fssa.density`` is None), written into this system's arrays in place (device copies
        for device arrays and GridField mappings; other density forms are evaluated on the host).
        The rows along which gravity vanishes get no term."""
        grid, dim, sc = self.grid, self.dim, self.grid.scalar
        for name, value, out in (("theta", fssa.theta, self.fssa_theta), ("dt", fssa.dt, self.fssa_dt)):
            if isinstance(value, wp.array):
                if value.device != grid.device or value.dtype != sc:
                    raise ValueError(f"FSSA {name} must be a {sc.__name__} array on {grid.device}")
                wp.copy(out, value)
            else:
                out.fill_(float(value))
        rho = fssa.density if fssa.density is not None else density
        if rho is None:
            raise ValueError("FSSA needs a density: give FSSA(density=...) or the solve's density")
        g = self.gravity_np
        device = _on_device(grid, rho, _COMPONENTS[:dim], floats_any=True)
        host = None if device else evaluate_force(grid, rho, np.ones(dim), None)
        for d, at in enumerate(_COMPONENTS[:dim]):
            f = self.fssa[d]
            if g[d] == 0.0:
                f.enabled = 0
                continue
            if self.fssa_density[d] is None:
                self.fssa_density[d] = grid.zeros(at)
            target = self.fssa_density[d]
            if host is not None:
                target.assign(np.ascontiguousarray(host[d], dtype=grid.dtype))
            elif isinstance(rho[at], GridField):
                wp.copy(target, rho[at].data)
            else:
                target.fill_(float(rho[at]))
            f.density, f.gravity, f.enabled = target, sc(g[d]), 1
        self.update_fssa_band()
        if hasattr(self, "_inv_diag"):
            self._fill_inv_diag(self._inv_diag)

    def update_fssa_band(self) -> None:
        """The FSSA band of each component with the term on, from its density (module doc; kernels
        :func:`~warpmic._kernels.stokes_kernels.fssa_band_kernels`): the interior v_d nodes whose term
        does not vanish (a density difference above 1e-9 of max |ρ_d| in float64, 1e-5 in float32: a
        scattered density is uniform only to rounding), marked on the device, and whether the operator
        uses it (:attr:`fssa_band`).
        One host read per component (the band's length sizes its launch); the list grows (by a
        quarter more than needed) only when the band outgrows it, so a captured graph stays valid while
        the band moves within it. Called by :meth:`set_fssa` and, for coarse levels, by
        :func:`~warpmic.stokes.multigrid.coarsen_fssa`."""
        if self.fssa_band not in ("auto", "band", "fused"):
            raise ValueError(f"fssa_band must be 'auto', 'band' or 'fused', got {self.fssa_band!r}")
        dev, sc = self.grid.device, self.grid.scalar
        for d in range(self.dim):
            f = self.fssa[d]
            if not f.enabled or self.fssa_band == "fused":
                f.banded = 0
                continue
            kernels = K.fssa_band_kernels(self.dim, sc, d)
            if not hasattr(self, "_fssa_band_scale"):
                self._fssa_band_scale = wp.zeros(1, dtype=sc, device=dev)  # max |ρ_d| (the kernels' floor)
            self._fssa_band_scale.zero_()
            wp.launch(kernels.scale, dim=f.density.size, inputs=[f.density.flatten(), self._fssa_band_scale], device=dev)
            while True:
                f.band_count.zero_()
                wp.launch(kernels.mark, dim=self.shapes[d], device=dev,
                          inputs=[f, self.cells_v, self.inv_h_v, self._fssa_band_scale, sc(K.band_floor(sc))])
                count = int(f.band_count.numpy()[0])
                f.banded = int(self.fssa_band == "band" or count <= FSSA_BAND_FRACTION * self.sizes[d] - FSSA_BAND_OVERHEAD)
                if count <= f.band.shape[0] or not f.banded:  # a band too wide to pay is not stored
                    break
                f.band = wp.zeros(min(count + count // 4 + 16, self.sizes[d]), dtype=f.band.dtype, device=dev)

    def fssa_band_key(self) -> tuple:
        """What a captured band launch bakes in besides device arrays written in place: per component
        whether it is used and the list (address, length)."""
        return tuple((f.enabled, f.banded, f.band.ptr, f.band.shape[0]) for f in self.fssa)

    def clear_fssa(self) -> None:
        """Switch the FSSA term off (the operator is then bit for bit the plain one)."""
        for f in self.fssa:
            f.enabled = 0
        if hasattr(self, "_inv_diag"):
            self._fill_inv_diag(self._inv_diag)

    def fssa_host(self):
        """(θ Δt, [ρ_d numpy or None per component], g) of the FSSA term for the assembled operator;
        None when it is off (one host read of θ and Δt)."""
        if not self.fssa_enabled:
            return None
        theta_dt = float(self.fssa_theta.numpy()[0]) * float(self.fssa_dt.numpy()[0])
        rho = [self.fssa_density[d].numpy().astype(np.float64) if self.fssa[d].enabled else None for d in range(self.dim)]
        return theta_dt, rho, [float(self.fssa[d].gravity) for d in range(self.dim)]

    # ------------------------------------------------------------------ compressibility
    @property
    def compressible(self) -> bool:
        """Whether the continuity rows carry the compressibility term (module doc)."""
        return bool(self.compressibility.enabled)

    def set_compressibility(self, compressibility: Compressibility) -> None:
        """Switch the compressibility term on with ``compressibility``'s β and P_old, copied (on the
        device for GridFields) into this system's arrays."""
        grid, comp = self.grid, self.compressibility
        if comp.enabled == 0:
            self._beta, self._p_old = grid.zeros("centers"), grid.zeros("centers")
        for value, target, name in ((compressibility.beta, self._beta, "beta"),
                                    (compressibility.pressure_old, self._p_old, "pressure_old")):
            if isinstance(value, GridField):
                if value.grid.device != grid.device or value.data.dtype != grid.scalar or value.data.shape != target.shape:
                    raise ValueError(f"Compressibility {name} must be a {grid.scalar.__name__} field at 'centers' of this "
                                     f"grid on {grid.device}")
                wp.copy(target, value.data)
            else:
                target.fill_(float(value))
        comp.beta, comp.p_old, comp.enabled = self._beta, self._p_old, 1

    def clear_compressibility(self) -> None:
        """Switch the compressibility term off (the operator is then bit for bit the incompressible one)."""
        self.compressibility.enabled = 0

    def compressibility_host(self) -> np.ndarray | None:
        """β at the cell centres (float64 numpy) for the assembled operator; None when it is off."""
        return self._beta.numpy().astype(np.float64) if self.compressible else None

    # ------------------------------------------------------------------ operator
    def _launch(self, x: wp.array, w: float, alpha: float, y: wp.array | None, beta: float, out: wp.array,
                *, velocity_only: bool = False, pressure: wp.array | None = None, augmentation: float = 0.0) -> None:
        """out = α F_w(x) + β y; F_1 is the full residual, F_0 = −K x. ``velocity_only``: momentum rows
        of the velocity block alone (pressure taken as ``pressure``, default 0), for the multigrid.
        ``augmentation`` γ: the momentum rows with the augmented Lagrangian's grad-div term (stokes_kernels
        doc; the multigrid's augmented velocity blocks), 0: without (the system's own operator)."""
        dim, grid, sc = self.dim, self.grid, self.grid.scalar
        xs = self.views(x) if not velocity_only else self._velocity_views(x)
        outs = self.views(out) if not velocity_only else self._velocity_views(out)
        ys = (self.views(y) if not velocity_only else self._velocity_views(y)) if y is not None else outs
        homogeneous = velocity_only and pressure is None and w == 0.0  # the multigrid's velocity block
        if not velocity_only:
            p = xs[dim]
        elif pressure is not None:
            p = pressure
        else:  # the homogeneous kernel reads no pressure: no zero array for it
            p = self.dummy if homogeneous else self._zero_p()
        for d in range(dim):
            a, b = K.tangential_axes(dim, d)
            tape.launch(
                K.momentum_kernel(dim, sc, d, homogeneous, augmentation != 0.0),
                dim=self.shapes[d],
                inputs=[
                    xs[d], xs[a], xs[b] if b >= 0 else self.dummy, p, self.eta["centers"],
                    self.eta[shear_location(dim, d, a)], self.eta[shear_location(dim, d, b)] if b >= 0 else self.dummy,
                    self.force[d], self.bc[d], self.dirichlet[a], self.dirichlet[b] if b >= 0 else self.dummy,
                    sc(w), self.cells_v, self.inv_h_v, sc(alpha), ys[d], sc(beta if y is not None else 0.0), outs[d],
                    self.fssa[d], sc(augmentation),
                ],
                device=grid.device,
            )
            f = self.fssa[d]
            if f.enabled and f.banded:  # the FSSA term on its band (the momentum kernel skipped it)
                tape.launch(
                    K.fssa_band_kernels(dim, sc, d).add, dim=f.band.shape[0],
                    inputs=[xs[d], xs[a], xs[b] if b >= 0 else self.dummy, self.dirichlet[a],
                            self.dirichlet[b] if b >= 0 else self.dummy, f, sc(w), self.cells_v, self.inv_h_v,
                            sc(alpha), outs[d]],
                    device=grid.device,
                )
        if velocity_only:
            return
        tape.launch(
            K.continuity_kernel(dim, sc),
            dim=self.shapes[dim],
            inputs=[
                xs[0], xs[1], xs[2] if dim == 3 else self.dummy,
                self.dirichlet[0], self.dirichlet[1], self.dirichlet[2] if dim == 3 else self.dummy,
                self.eta["centers"], sc(w), self.cells_v, self.inv_h_v, self.inv_hmin,
                sc(alpha), ys[dim], sc(beta if y is not None else 0.0), outs[dim], self.open_axis,
                xs[dim], self.compressibility,
            ],
            device=grid.device,
        )

    def _velocity_views(self, x: wp.array) -> list[wp.array]:
        return self._cached_views(x, True)

    def _zero_p(self) -> wp.array:
        if not hasattr(self, "_p0"):
            self._p0 = self.grid.zeros("centers")
        return self._p0

    def residual(self, x: wp.array, out: wp.array) -> None:
        """out = F(x) = b − K x, the full residual with boundary values and forcing."""
        self._launch(x, 1.0, 1.0, None, 0.0, out)

    def apply(self, x: wp.array, y: wp.array, z: wp.array, alpha: float, beta: float) -> None:
        """z = α K x + β y (``warp.optim.linear`` matvec); z may alias y, not x."""
        self._launch(x, 0.0, -float(alpha), y, float(beta), z)

    def linear_operator(self):
        from warp.optim.linear import LinearOperator

        return LinearOperator((self.size, self.size), self.grid.scalar, self.grid.device, self.apply)

    # ------------------------------------------------------------------ norms and vectors
    def norm_device(self, r: wp.array, out: wp.array | None = None) -> wp.array:
        """‖r‖₂² summed on the device into a 1-element array (no host sync)."""
        square = K.vector_kernels(self.grid.scalar).square
        tmp = self._tmp if r.shape[0] == self.size else wp.empty_like(r)
        wp.launch(square, dim=r.shape[0], inputs=[r, tmp], device=self.grid.device)
        out = self._sum if out is None else out
        wp.utils.array_sum(tmp, out=out)
        return out

    def norm(self, r: wp.array) -> float:
        return float(np.sqrt(self.norm_device(r).numpy()[0]))

    def initial_guess(self) -> wp.array:
        """x0: zero inside, the boundary values on the Dirichlet nodes (so their rows vanish)."""
        x = self.zeros()
        for d, v in enumerate(self.views(x)[: self.dim]):
            wp.copy(v, self.dirichlet[d])
        return x

    def remove_mean_pressure(self, x: wp.array) -> None:
        """Shift P to zero mean over the cells (the null space of a closed box, see module doc); nothing
        with a free surface or compressibility, which fix P."""
        if self.open_axis >= 0 or self.compressible:
            return
        p = x[int(self.offsets[self.dim]):]
        total = wp.utils.array_sum(p, out=wp.empty(1, dtype=self.grid.scalar, device=self.grid.device))
        wp.launch(K.vector_kernels(self.grid.scalar).subtract_mean, dim=p.shape[0], inputs=[p, total, p.shape[0]], device=self.grid.device)

    def velocity_diagonal_inverse(self) -> wp.array:
        """1 / diagonal of the velocity block, flat over the velocity rows (cached)."""
        if not hasattr(self, "_inv_diag"):
            self._inv_diag = wp.zeros(self.velocity_size, dtype=self.grid.scalar, device=self.grid.device)
            self._fill_inv_diag(self._inv_diag)
        return self._inv_diag

    def _fill_inv_diag(self, out: wp.array, *, augmentation: float = 0.0) -> None:
        """out = 1 / diagonal of the velocity block (with ``augmentation`` γ: of the augmented block, stokes_kernels doc)."""
        from .._kernels import multigrid_kernels as MK

        views = self._velocity_views(out)
        for d in range(self.dim):
            a, b = K.tangential_axes(self.dim, d)
            wp.launch(MK.diagonal_kernel(self.dim, self.grid.scalar, d), dim=self.shapes[d], device=self.grid.device,
                      inputs=[self.eta["centers"], self.eta[shear_location(self.dim, d, a)],
                              self.eta[shear_location(self.dim, d, b)] if b >= 0 else self.dummy,
                              self.bc[d], self.cells_v, self.inv_h_v, views[d], self.fssa[d], self.grid.scalar(augmentation)])

    def rounding_floor(self, x: wp.array) -> float:
        """The smallest residual norm floating point can be expected to reach near x:
        16 ε (‖D v‖₂² + dim ‖P − mean P‖₂² / h_min²)^½.

        D is the velocity-block diagonal (the largest terms each momentum row sums), P / h_min the
        size of the pressure-gradient terms; the residual of the direct solver sits at 2-5 ε ‖D v‖
        (measured, 1e6 contrasts, 2D and 3D, float64), and in float32 the rounding of a large
        (e.g. hydrostatic) pressure dominates. A requested rtol below this floor cannot be met by
        any method, so the solvers stop there.
        """
        inv_diag = self.velocity_diagonal_inverse()
        nv = self.velocity_size
        tmp = wp.empty(nv, dtype=self.grid.scalar, device=self.grid.device)
        wp.launch(K.vector_kernels(self.grid.scalar).divide_into, dim=nv, inputs=[x[:nv], inv_diag, tmp], device=self.grid.device)
        velocity = self.norm(tmp)
        p = x[nv:]
        total = float(wp.utils.array_sum(p))  # P is defined up to a constant: measure P − mean
        spread = max(self.norm(p) ** 2 - total * total / p.shape[0], 0.0)
        pressure = np.sqrt(spread * self.dim) * float(self.inv_hmin)
        return 16.0 * float(np.finfo(self.grid.dtype).eps) * float(np.hypot(velocity, pressure))

    def count_nonfinite(self, x: wp.array) -> int:
        count = wp.zeros(1, dtype=wp.int32, device=self.grid.device)
        wp.launch(K.vector_kernels(self.grid.scalar).count_nonfinite, dim=x.shape[0], inputs=[x, count], device=self.grid.device)
        return int(count.numpy()[0])


def _balance_flux(system: StokesSystem) -> None:
    """Make the prescribed normal velocities conserve volume: Σ_walls v_n A = 0.

    The discrete continuity equations sum to the net boundary flux, so a closed box needs it to
    vanish. Analytical boundary values sampled at nodes leave a small quadrature mismatch; it is
    removed by a uniform normal-velocity correction on the prescribed walls. A mismatch larger
    than 1e-3 of the total boundary flux is a modelling error and raises ``ValueError``. A system
    built ``compressible`` (or with a free surface) takes any net flux as it is.
    """
    grid, dim = system.grid, system.dim
    if system.open_axis >= 0 or system.allow_net_flux:  # the free surface (or compressibility) takes up any net flux
        return
    net, total, area = 0.0, 0.0, 0.0
    faces = []
    for d in range(dim):
        face = float(np.prod([h for k, h in enumerate(grid.spacing) if k != d]))
        for s, side in enumerate(system.sides[d]):
            if side.values is None:
                continue
            idx = [slice(None)] * dim
            idx[d] = 0 if s == 0 else -1
            v = system.dirichlet_np[d][tuple(idx)]
            sign = -1.0 if s == 0 else 1.0
            net += sign * float(v.sum()) * face
            total += float(np.abs(v).sum()) * face
            area += v.size * face
            faces.append((d, s, tuple(idx), sign))
    if not faces or total == 0.0:
        return
    if abs(net) > 1.0e-3 * total:
        raise ValueError(
            f"prescribed boundary velocities have a net outflow {net:.3e} (of total flux {total:.3e}): "
            "an incompressible flow in a closed box needs zero net flux"
        )
    correction = net / area  # subtract from each outward normal velocity
    for d, s, idx, sign in faces:
        system.dirichlet_np[d][idx] -= sign * correction
