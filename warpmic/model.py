"""The MIC model: the physics of one time step, in the order of Gerya (2019, ch. 8).

    1. material properties on the markers      ρ_m, η_m from each marker's material id
    2. markers → grid                          ρ at the velocity nodes, η at centres and shear nodes
    3. Stokes                                  ∇·σ' − ∇P = −ρ g,  ∇·v = 0
    4. time step                               dt = C min_d(h_d / max|v_d|)
    5. temperature (scenes with temperature)   T_m → nodes, implicit ρc ∂T/∂t = ∇·k∇T + H over dt,
                                               back to the markers (Gerya ch. 10; :mod:`warpmic.thermal`)
    6. advection                               x_m ← x_m + ∫ v dt by RK4 (and F when tracked)

:class:`Model` builds its :attr:`~Model.pipeline` from the scene, so a step runs only the stages
the scene needs: a prescribed velocity (kinematic scene) drops 1–3; a viscosity equal in every
material is passed to the solver as a number and drops its scatter; F is advected only when the
markers track strain. Everything between stages stays on the device: dt is a 1-element device
array, the clock a float64 device scalar, v_rms a device reduction. The Stokes solver itself reads
its coefficients on the host (see :mod:`warpmic.stokes.system`) and checks convergence there.
"""

from __future__ import annotations

import copy
import inspect
from time import perf_counter
from collections import Counter
from typing import Callable, Mapping, Sequence

import numpy as np
import warp as wp

from . import stokes as _stokes
from ._kernels.model_kernels import clock_kernels, vrms_kernel
from ._kernels.surface_kernels import fssa_dt_kernel
from .advection import advect
from . import rheology as _rheology
from . import surface as _surface
from .thermal import TemperatureCycle
from ._kernels.function_kernels import declared_arguments
from .grid import Grid, GridField, is_device_function
from .interpolation import warn_empty_nodes
from .materials import Materials
from .markers import Markers
from .parallel import model as _parallel_model
from .parallel.migration import migrate as _parallel_migrate
from .parallel import simulation as _parallel_simulation
from .population import PopulationControl, default_band
from .timestep import TimeStepControl
from .validation import check_model
from .velocity import SIDES, Velocity

__all__ = ["Model", "STAGES", "TIME_INTEGRATIONS"]

TIME_INTEGRATIONS = ("euler", "predictor_corrector")
VISCOSITY_LAWS_AT = ("markers", "nodes")  # where the viscosity laws are evaluated (Model doc)
# the time-step limits of a dynamic scene by default (chosen on the Rayleigh-Taylor benchmark)
DT_GROWTH = 1.2
FLOW_CHANGE = 0.01

# every stage a model can run, in pipeline order
STAGES = (
    "sort_markers",
    "prescribed_velocity",
    "material_properties",
    "scatter_density",
    "scatter_viscosity",
    "stokes",
    "courant_dt",
    "temperature",
    "predictor",
    "stress",
    "advect",
    "advect_with_strain",
    "topography",
    "population_control",
    "marker_census",
)


class Model:
    """A marker-in-cell model of ``markers`` of ``materials`` on ``grid``; :meth:`step` advances it.

    ``gravity`` [m/s²]: default (0, −9.81) in 2D, (0, 0, −9.81) in 3D. ``bc``: the Stokes boundary
    conditions (``"free_slip"``, ``"no_slip"`` or per side, see :mod:`warpmic.stokes.system`).
    ``stokes``: options for :func:`~warpmic.solve_stokes` (``method``, ``rtol``, ...), and
    ``warm_start`` (default True): start each step's solve from the last step's velocity and
    pressure. One :class:`~warpmic.StokesSolver` serves every step: the coefficients are updated on
    the device and the multigrid hierarchy is refreshed, not rebuilt.
    ``advection``: ``"rk4"``, ``"rk2"`` or ``"euler"``; ``courant``: C of the time step; ``max_dt``
    [s] caps it (needed when the flow can be at rest). ``boundary``: what happens to a marker that
    leaves the box (see :func:`~warpmic.advect`).
    ``velocity_interpolation``: ``"linear"`` or ``"linp"`` (Pusok et al. 2017 blend; fewer empty
    cells in strongly sheared flow), see :func:`~warpmic.advect`.
    ``velocity``: prescribe the flow instead of solving for it (a kinematic scene): a
    :class:`~warpmic.Velocity`, a callable ``f(x, y[, z]) -> (v_x, v_y[, v_z])`` (steady) or
    ``f(x, y[, z], t)`` (re-sampled every step); a ``@wp.func`` of the same arguments returning a
    vector is evaluated on the device (a time-dependent one at the device clock: no host read a step).
    ``viscosity_average``: the marker → node mean of η, one mode or one per location
    (``"centers"``, ``"nodes"``/``"xy"``...): ``"harmonic"`` (default), ``"geometric"``, ``"arithmetic"``.
    ``sort_every``: reorder the markers by cell every so many steps (0: never; default 20 on CUDA,
    where sorted markers scatter ~10x faster, 0 on CPU). ``profile``: synchronise the device after
    each stage and add its wall time to :attr:`stage_seconds` (for benchmarks; it costs the syncs).
    ``temperature_bc``: the thermal walls (see :mod:`warpmic.thermal`; e.g. ``{"top": 0.0, "bottom": 1.0}``,
    other sides insulating): the scene then has temperature, carried by ``markers["T"]``, and the
    step runs the temperature stage; the materials' α gives Boussinesq buoyancy and a viscosity law
    (:class:`~warpmic.FrankKamenetskii`, :class:`~warpmic.Arrhenius`) is evaluated on the markers.
    ``thermal``: options of :class:`~warpmic.thermal.TemperatureCycle` (``transfer``,
    ``subgrid_diffusion``, ``scatter`` (``"plain"`` or ``"debiased"`` T⁰, with ``debias_weight``),
    ``wall_relaxation``, ``scheme``, ``diffusion_order`` (2 or 4, :class:`~warpmic.ThermalSolver`), ``correction_from``
    (``"start"`` or ``"previous"``, the T of order 4's explicit part), ``buoyancy`` (``"markers"`` or ``"nodes"``:
    the Boussinesq ρ of the Stokes solve from the markers or from the cycle's nodal T⁰), ``rtol``, ...,
    ``shear_heating`` and ``adiabatic_heating``: add
    2η ε̇'_ij ε̇'_ij and α ρ0 T (v·g) to H from the step's flow, :mod:`warpmic.heating`).

    ``markers_per_cell=(min, max)``: population control (:mod:`warpmic.population`) after each
    advection: cells with fewer than ``min`` markers get copies of their nearest marker at random
    places in the cell, cells with more than ``max`` lose the markers closest to another of their
    material (never a cell's last of a material). Default ``"auto"``: (max(1, n // 2), 2 n) for the
    fill's n = markers / cells at construction; ``None`` turns it off (then the model only counts, and
    warns every step a scatter leaves nodes without a marker). ``inflow``: wall name (``"left"``,
    ``"right"``, ``"bottom"``, ``"top"``, 3D ``"back"``, ``"front"``) -> material name or id: markers of
    that material enter where the velocity points into the box, at the fill density n.
    ``population_seed``: the seed of the injected positions (with the step number).
    ``population_every``: repair the population every so many steps (the census and counters run
    every step; on CUDA a repair costs a sort of the markers; not with ``inflow``, which feeds every step).
    Per-step counts go to :attr:`counters` (1-element int32 device arrays).

    Time step (:mod:`warpmic.timestep`): dt = min(Courant, ``max_dt``, ``dt_growth`` · dt_prev,
    dt_prev · ``flow_change`` · max|v| / max|v − v_prev|, ``max_displacement`` / max|v|); with
    ``flow_change`` the first step is ``flow_change`` times the Courant step. ``"auto"`` (default):
    dynamic scenes get dt_growth = 1.2 and flow_change = 0.01 (measured on the Rayleigh–Taylor
    benchmark, see ``benchmarks/rayleigh_taylor.py``), kinematic ones neither (their flow is given, and
    RK4 along it is fourth order); None switches a limit off.
    ``time_integration``: ``"euler"`` (default; the flow solved at the start of the step is held over
    it: first order in dt) or ``"predictor_corrector"`` (advect to t + dt/2 with that flow, scatter and
    solve Stokes there, then advect the whole step from the start with the midpoint flow: second
    order, two Stokes solves a step).

    Rheology (:mod:`warpmic.rheology`): materials with a creep law (:class:`~warpmic.PowerLaw`,
    :class:`~warpmic.Composite`, ...), a ``shear_modulus`` or a yield stress get their effective
    viscosity on the markers each step. A flow-dependent one (power law, plasticity) is solved by
    Picard iterations inside the ``stokes`` stage, with the Stokes options ``nonlinear_rtol``
    (default 1e-5: the relative nonlinear residual, :mod:`warpmic.rheology.cycle`),
    ``max_nonlinear_iterations`` (default 50; more raises :class:`~warpmic.StokesError`) and
    ``initial_strain_rate`` (ε̇_II [1/s] the creep laws see before the first solve, default 1e-15),
    ``anderson_depth`` (default 0: plain Picard; m > 0: Anderson acceleration over m iterates);
    ``yield_on`` (``"markers"``, default, or ``"grid"`` in 2D: where the Drucker-Prager yield is
    evaluated, :mod:`warpmic.rheology.cycle`); ``old_stress`` (``"markers"``, default, or ``"grid"``:
    τ_old of the Maxwell step is the last step's grid stress, carried by the markers' changes,
    :mod:`warpmic.rheology.cycle`);
    ``counters["nonlinear_iterations"]`` counts the linear solves of the step. ``elastic_dt``: the
    elastic time step Δt_e [s] (needed with a ``shear_modulus``; dt is capped at it);
    ``stress_diffusion``: d of the subgrid stress diffusion (0: off); ``stress_rotation`` (default True):
    the analytical rotation of the stress by the spin, False for an Eulerian benchmark that drops the
    advective and rotational terms of the objective rate (the shear-band test). The ``stress`` stage updates
    the marker stress ``tau_xx``, ... and ``plastic_strain``; :attr:`deviatoric_stress` holds the grid stress.
    ``advection="none"`` keeps the markers in place (an Eulerian benchmark such as the shear-band test).

    ``fssa``: θ ∈ [0, 1] of the free-surface stabilisation (Kaus et al. 2010; :class:`~warpmic.FSSA`):
    each step's Stokes solve carries the term θ Δt (v·∇ρ) g, with Δt the last step's dt (the
    first step: ``max_dt`` when finite, else unstabilised). None or 0: off. 0.5 is the usual value;
    it lets a sticky-air or free surface take time steps several times the relaxation-limited one.

    Sticky air and topography (:mod:`warpmic.surface`): a material with ``sticky_air=True`` is the air
    above a free surface; the model reports the Crameri et al. (2012) validity number of the layer
    in :attr:`sticky_air` when it is built (a :class:`~warpmic.surface.StickyAirWarning` when C is
    not ≪ 1) and refuses an air layer thinner than two cells. ``topography``: the initial surface
    height [m], a number or a callable of the horizontal coordinates, tracked by surface markers
    (:class:`~warpmic.surface.Topography`, stage ``topography`` after the advection) and reported
    as ``counters["topography_max"]``, ``["topography_min"]``, ``["topography_mean"]`` [m, relative
    to the initial mean]; None (default) or True: tracked when the model has sticky air, from the
    air layer's mean base; False: not tracked. With ``bc={"top": "free_surface"}`` (``"front"`` in 3D)
    the surface is the box's upper wall (no air): its topography (default flat at the top) is tracked
    on the wall and loads it each step with the traction ρ g (h − top) (a linearised free surface:
    the box does not deform), with FSSA as the rows' θΔt term.

    ``cut_cells=True`` (sticky air with a tracked surface): the density at the vertical-velocity nodes
    near the surface is rebuilt each scatter from the surface, ρ = f ρ̄_rock + (1 − f) ρ̄_air with f the
    rock fraction of the node's control volume below the tracked surface
    (:meth:`~warpmic.surface.Topography.cut_cell_density`), instead of the markers' sampling of the cut
    cells (in steps of one marker's share of a cell, whose noise loads the surface); so is the
    viscosity at every viscosity location, in the model's ``viscosity_average``
    (:meth:`~warpmic.surface.Topography.cut_cell_viscosity`; constant viscosities, no rheology).
    ``cut_cells="density"``: the density only. The surface is the step's start (also at a predictor-corrector's
    midpoint scatter: the surface moves in the ``topography`` stage).

    ``viscosity_laws_at``: where the materials' temperature-dependent viscosity laws are evaluated.
    ``"markers"`` (default): on each marker from its own T, then averaged to the grid by ``viscosity_average``.
    ``"nodes"`` (a scene with ``temperature_bc``): at each viscosity location from the grid temperature
    ``model.temperature`` (the last step's nodal T, before the first step the marker scatter; fixed-temperature
    walls at their exact value), T(x) the mean of the basic nodes around the location, the materials combined
    by their scattered marker fractions with ``viscosity_average``
    (:class:`~warpmic.rheology.laws.GridLawViscosity`). It removes the one-sided marker average beside a
    fixed-temperature wall (Blankenbach 2a at 64²: the top Nu excess +7 % → +2.5 % in 400 steps,
    benchmarks/results/README.md, session 10). Strain-rate- or pressure-dependent laws and elastic, plastic or
    compressible materials are refused with ``"nodes"``; so are ``cut_cells=True`` and a decomposed grid.
    """

    def __init__(
        self,
        grid: Grid,
        markers: Markers,
        materials: Materials,
        *,
        gravity: Sequence[float] | None = None,
        bc: str | Mapping = "free_slip",
        stokes: Mapping | None = None,
        advection: str = "rk4",
        courant: float = 0.5,
        max_dt: float = np.inf,
        boundary: str | Sequence[str] = "clamp",
        velocity_interpolation: str = "linear",
        velocity: Velocity | Callable | None = None,
        viscosity_average: str | Mapping[str, str] = "harmonic",
        sort_every: int | None = None,
        profile: bool = False,
        temperature_bc: Mapping | None = None,
        thermal: Mapping | None = None,
        markers_per_cell: tuple[int, int] | str | None = "auto",
        inflow: Mapping[str, str | int] | None = None,
        population_seed: int = 0,
        population_every: int = 1,
        dt_growth: float | str | None = "auto",
        flow_change: float | str | None = "auto",
        max_displacement: float | None = None,
        time_integration: str = "euler",
        elastic_dt: float | None = None,
        stress_diffusion: float = 1.0,
        stress_rotation: bool = True,
        fssa: float | None = None,
        topography: float | Callable | bool | None = None,
        cut_cells: bool = False,
        viscosity_laws_at: str = "markers",
    ) -> None:
        if markers.grid is not grid:
            raise ValueError("markers were made on another grid")
        if not isinstance(materials, Materials):
            raise TypeError(f"materials must be a wm.Materials table, got {type(materials).__name__}")
        self.grid = grid
        self.markers = markers
        self.materials = materials
        dim = grid.dim
        if gravity is None:
            gravity = (0.0, -9.81) if dim == 2 else (0.0, 0.0, -9.81)
        gravity = tuple(float(g) for g in gravity)
        if len(gravity) != dim or not all(np.isfinite(gravity)):
            raise ValueError(f"gravity must be {dim} finite numbers [m/s²], got {gravity!r}")
        self.gravity = gravity
        self.bc = bc
        self.stokes_options = dict(stokes or {})
        self._stokes_solver = None
        self.advection = advection
        if not courant > 0.0:
            raise ValueError(f"courant must be positive, got {courant!r}")
        self.courant = float(courant)
        self.max_dt = float(max_dt)
        self.elastic_dt = None if elastic_dt is None else float(elastic_dt)
        self.stress_diffusion = float(stress_diffusion)
        if self.elastic_dt is not None and self.elastic_dt > 0.0 and any(m.elastic for m in materials):
            self.max_dt = min(self.max_dt, self.elastic_dt)  # the stress history is one of Δt_e steps
        self.boundary = boundary
        self.velocity_interpolation = velocity_interpolation
        self.viscosity_average = viscosity_average
        self.sort_every = (20 if grid.device.is_cuda else 0) if sort_every is None else int(sort_every)
        policies = (boundary,) * dim if isinstance(boundary, str) else tuple(boundary)
        if "periodic" in policies:
            raise ValueError(
                "boundary='periodic' is not supported by wm.Model: the marker scatter and the Stokes solve are not "
                "periodic, so wrapped markers would meet a walled flow; use 'clamp' or 'remove' (wm.advect alone "
                "still wraps positions)")
        self.counters: dict[str, wp.array] = {}
        """Per-step counters of the stages: 1-element device arrays (int32/int64/float64) that
        :class:`~warpmic.Simulation` records as diagnostics columns every step."""
        fill = _parallel_model.fill_density(markers)  # markers per cell (over every rank of a decomposed grid)
        if isinstance(markers_per_cell, str):
            if markers_per_cell != "auto":
                raise ValueError(f"markers_per_cell must be (min, max), 'auto' or None, got {markers_per_cell!r}")
            markers_per_cell = default_band(fill) if fill else None
        inflow_ids = {}
        for wall, material in dict(inflow or {}).items():
            inflow_ids[wall] = materials.id(material) if isinstance(material, str) else material
            if not 0 <= int(inflow_ids[wall]) < len(materials):
                raise ValueError(f"the inflow material of wall {wall!r} is not in the materials table: {material!r}")
        self.population = PopulationControl(grid, markers_per_cell=markers_per_cell,
                                            fill_per_cell=fill, inflow=inflow_ids,
                                            seed=population_seed)
        """The marker population control (its band ``lo``/``hi``; off when ``markers_per_cell=None``)."""
        if int(population_every) != population_every or population_every < 1:
            raise ValueError(f"population_every must be a positive int, got {population_every!r}")
        if population_every > 1 and inflow_ids:
            raise ValueError("inflow walls feed markers every step: population_every must be 1 with inflow=")
        self.population_every = int(population_every)
        self.markers_per_cell = None if not self.population.enabled else (self.population.lo, self.population.hi)
        self.counters.update(self.population.counters)
        if time_integration not in TIME_INTEGRATIONS:
            raise ValueError(f"unknown time_integration {time_integration!r}: expected one of {TIME_INTEGRATIONS}")
        self.time_integration = time_integration
        if time_integration == "predictor_corrector" and velocity is not None:
            raise ValueError("time_integration='predictor_corrector' couples advection to the Stokes solve; "
                             "a kinematic scene (velocity=...) has none: use 'euler' (RK4 along the given flow)")
        dynamic = velocity is None
        self.dt_growth = (DT_GROWTH if dynamic else None) if dt_growth == "auto" else dt_growth
        self.flow_change = (FLOW_CHANGE if dynamic else None) if flow_change == "auto" else flow_change
        self.max_displacement = max_displacement
        self._timestep = TimeStepControl(grid, courant=self.courant, max_dt=self.max_dt, dt_growth=self.dt_growth,
                                         flow_change=self.flow_change, max_displacement=max_displacement)

        self.iteration: int = 0
        """Steps taken."""
        self.stage_calls: Counter = Counter()
        """How many times each stage ran (what :attr:`pipeline` promises, checked)."""
        self.profile = bool(profile)
        self.stage_seconds: Counter = Counter()
        """Wall time per stage [s], accumulated when ``profile`` is on."""
        self.stokes_solution: _stokes.StokesSolution | None = None
        self.pressure: GridField | None = None
        """Pressure [Pa] at the cell centres from the last Stokes solve (None in kinematic scenes)."""

        # the prescribed velocity of a kinematic scene
        self._velocity_function: Callable | None = None
        if velocity is None:
            self.velocity: Velocity = Velocity(grid)
            """The velocity [m/s] of the last step (solved or prescribed)."""
        elif isinstance(velocity, Velocity):
            if velocity.grid is not grid:
                raise ValueError("the prescribed velocity lives on another grid")
            self.velocity = velocity
        elif is_device_function(velocity):  # a @wp.func: sampled on the device, f(*x) or f(*x, t)
            self.velocity = Velocity(grid)
            timed = declared_arguments(velocity) == dim + 1
            if timed:
                self._velocity_function = velocity
            self.velocity.assign(velocity, time=wp.zeros(1, dtype=wp.float64, device=grid.device) if timed else None,
                                 check=True)
        elif callable(velocity):
            if _takes_time(velocity, dim):
                self._velocity_function = velocity
                self.velocity = Velocity.from_function(grid, lambda *x: velocity(*x, 0.0))
            else:
                self.velocity = Velocity.from_function(grid, velocity)
        else:
            raise TypeError(f"velocity must be a wm.Velocity or a callable, got {type(velocity).__name__}")
        self.kinematic: bool = velocity is not None
        self.uniform_density: bool = True  # set from the materials for a dynamic scene
        self.uniform_viscosity: bool = True
        self._until = np.inf

        device = grid.device
        self._time = wp.zeros(1, dtype=wp.float64, device=device)
        self._step_start = wp.zeros(1, dtype=wp.float64, device=device)
        self._dt = wp.zeros(1, dtype=grid.scalar, device=device)
        self._sum_sq = wp.zeros(1, dtype=wp.float64, device=device)
        self._unknown = Materials.unknown_counter(grid)
        self._checked_material: wp.array | None = None  # the material array last checked for bad ids
        self._density_values: wp.array | None = None
        self._viscosity_values: wp.array | None = None
        self._density_fields: dict[str, GridField] = {}
        self._viscosity_fields: dict[str, GridField] = {}
        self.temperature_bc = None if temperature_bc is None else dict(temperature_bc)
        self.thermal_options = dict(thermal or {})
        self.thermal: TemperatureCycle | None = None
        """The temperature cycle (None in a scene without temperature)."""
        if temperature_bc is not None:
            self.thermal = TemperatureCycle(grid, markers, materials, bc=temperature_bc, counters=self.counters,
                                            **self.thermal_options)
        elif thermal:
            raise ValueError("thermal options need temperature_bc (a scene without it has no temperature)")
        elif materials.laws_need_temperature:
            raise ValueError("a viscosity law depends on temperature: give the model temperature_bc and markers['T']")
        self.rheology: _rheology.RheologyCycle | None = None
        """The visco-elasto-plastic state (None when every viscosity is a constant, or kinematic scenes)."""
        if materials.has_rheology and velocity is None:
            initial = float(self.stokes_options.get("initial_strain_rate", 1.0e-15))
            self.rheology = _rheology.RheologyCycle(grid, markers, materials, elastic_dt=elastic_dt,
                                                    stress_diffusion=stress_diffusion, initial_strain_rate=initial,
                                                    stress_rotation=stress_rotation,
                                                    counters=self.counters,
                                                    yield_on=str(self.stokes_options.get("yield_on", "markers")),
                                                    old_stress=str(self.stokes_options.get("old_stress", "markers")))
        if self.thermal is not None and self.thermal.shear_heating and velocity is not None and not (
                materials.is_uniform("viscosity") and not materials.has_viscosity_laws):
            raise ValueError("shear heating in a kinematic scene (velocity=...) needs one viscosity for every "
                             "material: the scene has no viscosity scatter to read η from")
        self._fssa = None
        if fssa is not None:
            if isinstance(fssa, bool) or not isinstance(fssa, (int, float, np.floating, np.integer)) \
                    or not 0.0 <= float(fssa) <= 1.0:
                raise ValueError(f"fssa must be θ in [0, 1] (or None: off), got {fssa!r}")
            if velocity is not None:
                raise ValueError("fssa stabilises a Stokes solve; a kinematic scene (velocity=...) has none")
        self.fssa: float | None = None if fssa is None or float(fssa) == 0.0 else float(fssa)
        """θ of the free-surface stabilisation (None: off)."""
        if self.fssa is not None:
            self._fssa_theta = wp.full(1, self.fssa, dtype=grid.scalar, device=device)
            self._fssa_dt = wp.zeros(1, dtype=grid.scalar, device=device)
            self._fssa = _stokes.FSSA(theta=self._fssa_theta, dt=self._fssa_dt)
        self.sticky_air: dict | None = None
        """The sticky-air layer (:func:`~warpmic.surface.sticky_air_report`: ``C``, ``thickness`` [m],
        ``air_viscosity``, ``channel_viscosity`` [Pa s], ...), None without sticky air."""
        self.topography: _surface.Topography | None = None
        """The tracked surface (None when not tracked)."""
        if materials.sticky_air_ids and not self.kinematic:
            self.sticky_air = _surface.sticky_air_report(grid, markers, materials)
            _surface.check_sticky_air(self.sticky_air)
        self.free_surface = isinstance(bc, Mapping) and bc.get(SIDES[dim - 1][1]) == "free_surface"
        """Whether the top is a ``"free_surface"`` wall (its topography then loads it: module doc)."""
        self._surface_traction: wp.array | None = None
        if self.free_surface and topography is not False:
            height = grid.upper[-1] if topography is None or topography is True else topography
            self.topography = _surface.Topography(grid, height, wall=True)
        elif topography is None or topography is True:
            if self.sticky_air is not None:
                self.topography = _surface.Topography(grid, self.sticky_air["base"])
            elif topography is True:
                raise ValueError("topography=True takes the surface from the sticky air, and no material is "
                                 "sticky_air: give the initial height (a number or a callable) instead")
        elif topography is not False:
            if not (callable(topography) or isinstance(topography, (int, float, np.floating))):
                raise TypeError(f"topography must be a height [m], a callable, True, False or None, got {topography!r}")
            self.topography = _surface.Topography(grid, topography)
        if self.topography is not None:
            self.counters.update(self.topography.counters)
        if cut_cells not in (True, False, "density"):
            raise ValueError(f"cut_cells must be True, False or 'density', got {cut_cells!r}")
        self.cut_cells = cut_cells
        """What of the cut cells comes from the tracked surface: True (density and viscosity), "density", False."""
        if self.cut_cells and self.thermal is not None and self.thermal.buoyancy == "nodes":
            raise ValueError("thermal={'buoyancy': 'nodes'} takes one material's Boussinesq ρ from the nodal T; "
                             "cut_cells rebuilds the cut cells' density from the markers: use one of them")
        if self.cut_cells:
            self._cut_cell_setup()
        self._grid_laws = self._viscosity_laws_setup(viscosity_laws_at)
        self._stages = self._build_pipeline()
        _parallel_model.check_supported(self)  # what does not run over MPI ranks yet (issue 14)
        check_model(self)  # a set-up that cannot run is refused here, not at the first step

    def _viscosity_laws_setup(self, where: str):
        """``viscosity_laws_at`` (class doc): None for ``"markers"``, the grid evaluation for ``"nodes"``."""
        if where not in VISCOSITY_LAWS_AT:
            raise ValueError(f"viscosity_laws_at must be one of {VISCOSITY_LAWS_AT}, got {where!r}")
        self.viscosity_laws_at = where
        if where == "markers":
            return None
        if self.thermal is None:
            raise ValueError("viscosity_laws_at='nodes' evaluates the viscosity laws from the grid temperature: "
                             "the model needs temperature_bc (and markers['T'])")
        if self.cut_cells is True:
            raise ValueError("cut_cells=True rebuilds the cut cells' viscosity from the markers; "
                             "use viscosity_laws_at='markers' or cut_cells='density'")
        if self.grid.decomposition is not None and self.grid.decomposition.distributed:
            raise ValueError("viscosity_laws_at='nodes' is not supported on a decomposed grid (MPI ranks) yet; "
                             "use viscosity_laws_at='markers'")
        solver = self.thermal.solver
        return _rheology.laws.GridLawViscosity(self.grid, self.materials, solver.fixed, solver.fixed_value)

    # ------------------------------------------------------------------ the pipeline
    def _build_pipeline(self) -> list[tuple[str, Callable[[], None]]]:
        stages: list[tuple[str, Callable[[], None]]] = []
        if self.sort_every > 0:
            stages.append(("sort_markers", self._sort_markers))
        if self.kinematic:
            if self._velocity_function is not None:
                stages.append(("prescribed_velocity", self._prescribed_velocity))
        else:
            buoyant = self.thermal is not None and self.thermal.buoyant
            self.uniform_density = (self.materials.is_uniform("density") and not buoyant) or not any(self.gravity)
            self.uniform_viscosity = self.materials.is_uniform("viscosity") and self.rheology is None
            if not (self.uniform_density and self.uniform_viscosity):
                stages.append(("material_properties", self._material_properties))
            if not self.uniform_density:
                stages.append(("scatter_density", self._scatter_density))
            if not self.uniform_viscosity:
                stages.append(("scatter_viscosity", self._scatter_viscosity))
            self._last_scatter = "viscosity" if not self.uniform_viscosity else "density"
            stages.append(("stokes", self._solve_stokes))
        stages.append(("courant_dt", self._courant_dt))
        if self.thermal is not None:
            stages.append(("temperature", self._temperature))
        if self.time_integration == "predictor_corrector":
            self._midpoint_stages = [stage for stage in stages if stage[0] in ("scatter_density", "scatter_viscosity", "stokes")]
            stages.append(("predictor", self._predictor))
        if self.rheology is not None and (self.rheology.elastic or self.rheology.plastic or self.rheology.compressible):
            stages.append(("stress", self._stress))
        if self.advection != "none":
            stages.append(("advect_with_strain" if self.markers.tracks_strain else "advect", self._advect))
        if self.topography is not None:
            stages.append(("topography", self._topography))
        if self.population.enabled or self.population.inflow:
            stages.append(("population_control", self._population_control))
        else:
            stages.append(("marker_census", self._marker_census))
        return stages

    @property
    def pipeline(self) -> tuple[str, ...]:
        """The names of the stages a step runs, in order (``sort_markers`` only every ``sort_every`` steps)."""
        return tuple(name for name, _ in self._stages)

    def step(self, *, until: float = np.inf) -> None:
        """Advance the model by one time step; the step is shortened so as not to pass ``until`` [s]."""
        self._until = float(until)
        self.population.begin_step()
        self._timestep.begin_step(self.velocity, self._dt)
        for name, stage in self._stages:
            if name == "sort_markers" and self.iteration % self.sort_every:
                continue
            if self.profile:
                start = perf_counter()
                stage()
                wp.synchronize_device(self.grid.device)
                self.stage_seconds[name] += perf_counter() - start
            else:
                stage()
            self.stage_calls[name] += 1
        advance = clock_kernels(self.grid.scalar).advance
        wp.launch(advance, dim=1, inputs=[self._dt, self._time, self._until, self._step_start], device=self.grid.device)
        self.iteration += 1

    # ------------------------------------------------------------------ stages
    def _sort_markers(self) -> None:
        was_checked = self._checked_material is self.markers.material
        self.markers.sort()
        if was_checked:  # sorting permutes ids, it cannot introduce a bad one
            self._checked_material = self.markers.material

    def _prescribed_velocity(self) -> None:
        if is_device_function(self._velocity_function):  # sampled on the device at the device clock: no read
            self.velocity.assign(self._velocity_function, time=self._time)
            return
        t = self.time  # host sampling of a prescribed field: one scalar read
        self.velocity.assign(lambda *x: self._velocity_function(*x, t))

    def _material_properties(self) -> None:
        markers, materials = self.markers, self.materials
        if self.thermal is not None and self._checked_material is not markers.material:
            materials.marker_values(markers, "density", unknown=self._unknown)  # the law kernels clamp ids: count them here
        if self.thermal is not None and self.thermal.buoyant:  # Boussinesq ρ0 (1 − α (T − T0)) on the markers
            self._density_values = self.thermal.marker_density(out=self._density_values)
        elif not self.uniform_density:
            self._density_values = materials.marker_values(markers, "density", out=self._density_values, unknown=self._unknown)
        # viscosity_laws_at="nodes": the laws are evaluated on the grid by the scatter_viscosity stage instead
        if self._grid_laws is None and self.rheology is not None:
            self._viscosity_values = self.rheology.marker_viscosity(
                self._marker_temperature(), self._marker_pressure(self.pressure), out=self._viscosity_values, moved=True)
        elif self._grid_laws is None and not self.uniform_viscosity:
            self._viscosity_values = materials.marker_values(markers, "viscosity", out=self._viscosity_values, unknown=self._unknown)
        if self._checked_material is not markers.material:
            # ids only change when the material array is replaced (set_material, removal), so one
            # host read the first time, and after each such change, covers every step
            materials.check_unknown(self._unknown)
            self._checked_material = markers.material

    def _marker_temperature(self) -> wp.array:
        markers = self.markers
        if self.thermal is not None:
            return markers[self.thermal.field]
        return markers._scratch("zero_marker_field", self.grid.scalar, markers.count)  # zeroed when made, never written

    def _marker_pressure(self, pressure: GridField | None) -> wp.array:
        return _rheology.marker_pressure(self.markers, self.materials, pressure,
                                         always=self.rheology is not None and self.rheology.plastic)

    def _scatter_density(self) -> None:
        first = not self._density_fields
        self._density_fields = self.materials.grid_density(
            self.markers, self.gravity, values=self._density_values, out=self._density_fields, check=False)
        self._check_empty(self._density_fields, "density", first)
        if self.thermal is not None and self.thermal.buoyancy == "nodes":  # ρ(T) from the cycle's nodal T⁰
            self.thermal.nodal_density(self._density_fields, self.gravity)
        if self.cut_cells:
            self._cut_cell_density()

    def _cut_cell_setup(self) -> None:
        if self.sticky_air is None or self.topography is None or self.topography.wall:
            raise ValueError("cut_cells=True rebuilds the density of the cells a sticky-air surface cuts: it needs a "
                             "sticky_air material and its tracked topography (not a free-surface wall, not topography=False)")
        materials = self.materials
        air = [materials[i].density for i in materials.sticky_air_ids]
        channel = next(m for m in materials if m.name == self.sticky_air["channel"])
        rock = channel.density
        self._cut_cell_stand_ins = (float(rock) if isinstance(rock, (int, float)) else 0.0,
                                    float(max(air)) if all(isinstance(a, (int, float)) for a in air) else 0.0)
        # the report has refused viscosity laws on the air and the channel: constants
        self._cut_cell_viscosities = (float(channel.viscosity), float(self.sticky_air["air_viscosity"]))
        if self.cut_cells is True and self.rheology is not None:
            raise ValueError("cut_cells=True rebuilds the cut cells' viscosity from constant material viscosities; "
                             "with a rheology use cut_cells='density'")
        flags = np.zeros(len(materials.names), dtype=np.int32)
        flags[list(materials.sticky_air_ids)] = 1
        self._air_flags = wp.array(flags, dtype=wp.int32, device=self.grid.device)

    def _cut_cell_density(self) -> None:
        at = ("vx", "vy", "vz")[self.grid.dim - 1]
        field = self._density_fields.get(at)
        if not isinstance(field, GridField):
            return
        rock, air = self._cut_cell_stand_ins
        self.topography.cut_cell_density(self.markers, field, self._density_values, self._air_flags,
                                         rock_density=rock, air_density=air)

    def _scatter_viscosity(self) -> None:
        first = not self._viscosity_fields
        if self._grid_laws is not None:  # viscosity_laws_at="nodes": the laws at the locations from the grid T
            self._viscosity_fields = self._grid_laws.evaluate(self.thermal.temperature, self.markers,
                                                              average=self.viscosity_average, out=self._viscosity_fields)
            self._check_empty(self._viscosity_fields, "viscosity", first)
            return
        self._viscosity_fields = self.materials.grid_viscosity(
            self.markers, average=self.viscosity_average, values=self._viscosity_values,
            out=self._viscosity_fields, check=False)
        self._check_empty(self._viscosity_fields, "viscosity", first)
        if self.rheology is not None:
            self.rheology.scatter(self.viscosity_average)
        if self.cut_cells is True:
            modes = self.viscosity_average
            rock, air = self._cut_cell_viscosities
            for at, field in self._viscosity_fields.items():
                if isinstance(field, GridField):
                    self.topography.cut_cell_viscosity(
                        self.markers, field, self._viscosity_values, self._air_flags, rock_viscosity=rock,
                        air_viscosity=air, average=modes if isinstance(modes, str) else modes.get(at, "harmonic"))

    def _check_empty(self, fields: Mapping[str, GridField | float], what: str, first: bool) -> None:
        """Nodes that no marker reaches: refused on the first scatter (no value to keep), afterwards
        counted into ``counters["empty_nodes"]`` and warned about every step (they keep the last value).
        After the first step one scalar is read a step for all the step's scatters (the counter, by
        the last scatter stage); the per-location counts only when it is not zero."""
        for at, field in fields.items():
            if isinstance(field, GridField) and field.empty_count is not None:
                self.population.count_empty(field.empty_count)
        if not first and (what != self._last_scatter or not int(self.population.counters["empty_nodes"].numpy()[0])):
            return
        scattered = [(what, fields)] if first else [("density", self._density_fields), ("viscosity", self._viscosity_fields)]
        for kind, kind_fields in scattered:
            for at, field in kind_fields.items():
                if not isinstance(field, GridField) or field.empty_count is None:
                    continue
                empty = field.empty_nodes
                if empty and first:
                    raise ValueError(
                        f"{empty} {kind} node(s) at {at!r} have no marker near them; "
                        "fill the box with markers (wm.Markers.fill) or use more markers per cell"
                    )
                if empty:
                    warn_empty_nodes(empty, kind, at, step=self.iteration + 1, population=self.population.enabled)

    def _solve_stokes(self) -> None:
        viscosity = self.materials[0].viscosity if self.uniform_viscosity else self._viscosity_fields
        density = self.materials[0].density if self.uniform_density else self._density_fields
        options = dict(self.stokes_options)
        warm_start = bool(options.pop("warm_start", True))
        nonlinear_rtol = float(options.pop("nonlinear_rtol", 1.0e-5))
        max_nonlinear = int(options.pop("max_nonlinear_iterations", 50))
        anderson = options.pop("anderson_depth", 0)
        if isinstance(anderson, bool) or not isinstance(anderson, (int, np.integer)) or anderson < 0:
            raise ValueError(f"stokes option anderson_depth must be a non-negative integer (0: plain Picard), got {anderson!r}")
        options.pop("initial_strain_rate", None)
        options.pop("yield_on", None)
        options.pop("old_stress", None)
        if np.dtype(self.grid.dtype) == np.float32:  # keep float32 fields: solve to the float32 floor (warned)
            options.setdefault("on_floor", "warn")
        settings = (options, self.gravity, self.bc)
        if self._stokes_solver is None or settings != self._stokes_solver_settings:
            # built once, and again only when what it was built with changes (a script may switch the
            # method, the boundary conditions or gravity mid-run)
            # StokesSolver, or on a decomposed grid the solver over its ranks (issue 14)
            self._stokes_solver = _parallel_model.stokes_solver(self.grid, gravity=self.gravity, bc=self.bc, **options)
            self._stokes_solver_settings = (options, self.gravity, copy.deepcopy(self.bc))
        # warm start from the last step's flow (also after a restart: velocity and pressure are checkpointed)
        guess = (self.velocity, self.pressure) if warm_start and self.pressure is not None else None
        if self._fssa is not None:
            fallback = self.max_dt if np.isfinite(self.max_dt) else 0.0
            wp.launch(fssa_dt_kernel(self.grid.scalar), dim=1, inputs=[self._dt, self.grid.scalar(fallback), self._fssa_dt],
                      device=self.grid.device)
        traction = None
        if self.free_surface and self.topography is not None:
            if self._surface_traction is None:
                slab = list(self.grid.shape(("vx", "vy", "vz")[self.grid.dim - 1]))
                slab[-1] = 1
                self._surface_traction = wp.zeros(tuple(slab), dtype=self.grid.scalar, device=self.grid.device)
            rho = density if not isinstance(density, Mapping) else density[("vx", "vy", "vz")[self.grid.dim - 1]]
            traction = self.topography.load(rho, self.gravity[-1], self._surface_traction)
        rheology = self.rheology
        self._stokes_extra = {"fssa": self._fssa, "surface_traction": traction}
        if rheology is not None and rheology.compressible:  # contract 6: ∇·v = −(P − P_old)/(K Δt_e)
            self._stokes_extra["compressibility"] = rheology.compressibility()
        body = rheology.body_force(self.bc, viscosity) if rheology is not None else None
        try:
            solution = self._stokes_solver.solve(viscosity, density=density, body_force=body, guess=guess,
                                                 **self._stokes_extra)
        except _stokes.StokesError as error:
            raise _stokes.StokesError(f"step {self.iteration + 1}: {error}", error.residuals, error.iterations) from error
        if rheology is not None and rheology.nonlinear:
            solution = self._picard(solution, density, nonlinear_rtol, max_nonlinear, warm_start, int(anderson))
        self.stokes_solution = solution
        self.velocity = solution.velocity
        self.pressure = solution.pressure

    def _picard(self, solution, density, rtol: float, max_iterations: int, warm_start: bool, anderson: int = 0):
        """Picard iterations of a flow-dependent viscosity (:mod:`warpmic.rheology.cycle`, step 3):
        η(v_k) on the markers and the grid, the nonlinear residual of (v_k, P_k) with it, and a new
        solve (warm started from v_k) until that residual is ≤ ``rtol``.

        ``anderson`` m > 0 (Stokes option ``anderson_depth``): Anderson acceleration (type II, Walker &
        Ni 2011) of the fixed-point map x ↦ S(x) = the solve with η(x): with f_i = S(x_i) − x_i over the
        last m + 1 iterates, γ = argmin ‖f_k − ΔF γ‖ and x_{k+1} = S(x_k) − ΔG γ (ΔF, ΔG the
        differences of f and S); velocity and pressure weighted by 1/‖·‖ of the first S so that
        both count. The mix is affine (weights sum to 1): boundary values stay. Host arithmetic (one
        read of the solution per iteration)."""
        solver, rheology, markers = self._stokes_solver, self.rheology, self.markers
        system = solver.system
        history = []
        solves = 1
        mixer = _Anderson(anderson) if anderson > 0 else None
        while True:
            rheology.flow_to_markers(system, solution.velocity)
            self._viscosity_values = rheology.marker_viscosity(
                self._marker_temperature(), self._marker_pressure(solution.pressure), out=self._viscosity_values)
            self._viscosity_fields = self.materials.grid_viscosity(
                markers, average=self.viscosity_average, values=self._viscosity_values, out=self._viscosity_fields,
                check=False)
            rheology.grid_yield(self._viscosity_fields, solution.pressure)  # yield_on="grid": η_ve → η_vep in place
            body = rheology.body_force(self.bc, self._viscosity_fields)
            # one coefficient update serves the residual of x_k and the solve for x_{k+1}
            solver.prepare(self._viscosity_fields, density=density, body_force=body, **self._stokes_extra)
            residual = solver.relative_residual((solution.velocity, solution.pressure))
            history.append(residual)
            if residual <= rtol:
                break
            if solves >= max_iterations:
                raise _stokes.StokesError(
                    f"step {self.iteration + 1}: the nonlinear (Picard) iterations did not converge: relative "
                    f"nonlinear residual {residual:.3e} after {solves} solves does not meet nonlinear_rtol {rtol:.1e} "
                    "(raise max_nonlinear_iterations, or check the rheology)", history, solves)
            guess = (solution.velocity, solution.pressure) if warm_start else None
            previous = solution
            try:
                solution = solver.solve(self._viscosity_fields, density=density, body_force=body, guess=guess,
                                        prepared=True, reuse_setup=True, **self._stokes_extra)
            except _stokes.StokesError as error:
                raise _stokes.StokesError(f"step {self.iteration + 1}, Picard solve {solves + 1}: {error}",
                                          error.residuals, error.iterations) from error
            solves += 1
            if mixer is not None:
                mixer.mix(previous, solution)
        self.counters["nonlinear_iterations"].fill_(solves)
        solution.nonlinear_residuals = history
        return solution

    def _stress(self) -> None:
        self.rheology.update_stress(self._stokes_solver.system, self.velocity, self._viscosity_fields,
                                    self._viscosity_values, self._dt, pressure=self.pressure)

    @property
    def deviatoric_stress(self) -> dict[str, GridField]:
        """The deviatoric stress τ [Pa] of the last step by component (``"xx"``, ``"yy"``, ``"xy"`` in
        2D; ``"xx"``, ``"yy"``, ``"zz"``, ``"xy"``, ``"xz"``, ``"yz"`` in 3D): normal components at the
        cell centres, shear ones at the shear locations (basic nodes in 2D, the edges in 3D), as
        :mod:`warpmic.rheology.stress` computes them; empty before a step or without rheology."""
        if self.rheology is None:
            return {}
        return dict(self.rheology.deviatoric_stress)

    def _courant_dt(self) -> None:
        # after a predictor-corrector step the previous flow is its midpoint's, half a step back
        lag = 0.5 if self.time_integration == "predictor_corrector" else 1.0
        self._timestep.compute(self.velocity, self._dt, lag=lag)
        if np.isfinite(self._until):
            limit_dt = clock_kernels(self.grid.scalar).limit_dt
            wp.launch(limit_dt, dim=1, inputs=[self._dt, self._time, self._until], device=self.grid.device)

    def _temperature(self) -> None:
        viscosity = None
        if self.thermal.shear_heating:  # η as the Stokes solve had it (a number where uniform)
            viscosity = self.materials[0].viscosity if self.uniform_viscosity else self._viscosity_fields
        self.thermal.step(self._dt, velocity=self.velocity, viscosity=viscosity, gravity=self.gravity)

    def _advect(self) -> None:
        block = self.grid.decomposition
        if block is not None and block.distributed:  # no marker may pass the halo (one host read of dt)
            block.check_dt(self.velocity, float(self._dt.numpy()[0]))
        advect(self.markers, self.velocity, self._dt, scheme=self.advection, boundary=self.boundary,
               interpolation=self.velocity_interpolation, wall_counts=self.population.wall_counter)
        if block is not None and block.distributed:  # markers that left the block go to their owners
            _parallel_migrate(self.markers)

    def _topography(self) -> None:
        self.topography.advance(self.velocity, self._dt, scheme=self.advection, interpolation=self.velocity_interpolation)

    def _predictor(self) -> None:
        """Advect a copy of the positions to t + dt/2 with the step's flow, and solve Stokes there; the
        advect stage then moves the markers from the start over dt with that midpoint flow."""
        markers = self.markers
        start = wp.clone(markers.positions)
        half = self._timestep.half(self._dt, markers._scratch("half_dt", self.grid.scalar, 1))
        strain, total = markers.deformation_gradient, markers._left_total
        # positions only (F is advanced once, by the corrector), clamped (nothing is removed), and not
        # counted as wall crossings
        markers.deformation_gradient = None
        markers._left_total = markers._scratch("predictor_left", wp.int32, 1)
        try:
            advect(markers, self.velocity, half, scheme=self.advection, boundary="clamp",
                   interpolation=self.velocity_interpolation)
        finally:
            markers.deformation_gradient, markers._left_total = strain, total
        for _, stage in self._midpoint_stages:
            stage()
        wp.copy(markers.positions, start)

    def _population_control(self) -> None:
        if self.iteration % self.population_every:
            self.population.census(self.markers)
            return
        material = self.markers.material
        self.population.apply(self.markers, self.velocity, self._dt, self.iteration)
        if self._checked_material is material and not self.population.inflow:
            # injected markers copy ids that were checked, deletion drops some: no new id to check
            self._checked_material = self.markers.material

    def _marker_census(self) -> None:
        self.population.census(self.markers)  # on a decomposed grid: the rank's owned cells (issue 14)

    # ------------------------------------------------------------------ state
    @property
    def time(self) -> float:
        """Model time [s] (one scalar read from the device)."""
        return float(self._time.numpy()[0])

    @time.setter
    def time(self, value: float) -> None:
        self._time.fill_(float(value))

    @property
    def temperature(self) -> GridField | None:
        """T [K] at the basic nodes (``at="nodes"``) from the last temperature stage (None without temperature)."""
        return None if self.thermal is None else self.thermal.temperature

    @property
    def dt(self) -> wp.array:
        """The last time step [s], a 1-element device array of ``grid.scalar`` (``float(model.dt.numpy()[0])``)."""
        return self._dt

    @property
    def time_dependent_velocity(self) -> bool:
        """Whether the prescribed velocity is a Python function of time (re-sampled every step; a
        checkpoint cannot hold it, the scene must rebuild the model)."""
        return self._velocity_function is not None

    @property
    def density_fields(self) -> Mapping[str, GridField | float]:
        """ρ [kg/m³] of the last scatter by location (``"vx"``, ``"vy"``[, ``"vz"``]): a GridField,
        or a number where it is uniform; empty before the first scatter and in kinematic scenes."""
        return dict(self._density_fields)

    @property
    def viscosity_fields(self) -> Mapping[str, GridField | float]:
        """η [Pa s] of the last scatter by location (``"centers"``, ``"nodes"`` in 2D / edges in 3D)."""
        return dict(self._viscosity_fields)

    def state(self) -> dict:
        """The state a step changes, as host data: ``{"meta": {...JSON...}, "arrays": {name: numpy}}``.

        Meta: ``iteration``, ``stage_calls``, the constant density/viscosity values and the locations
        of the grid fields, ``markers`` (see :meth:`Markers.state`). Arrays (copies): the clock
        ``clock/time`` [s] (float64), ``clock/step_start``, ``clock/dt``; ``velocity/<at>`` [m/s],
        ``pressure`` [Pa] (after a solve), ``density/<at>`` and ``viscosity/<at>`` (their nodes that no
        marker reaches keep the previous value, so they are state, not a cache), ``temperature`` (the
        nodal T of a thermal model, likewise), ``rheology/strain_rate/<component>`` (the last flow's ε̇',
        gathered again at the moved markers by the next step; ``rheology_has_flow`` in the meta),
        ``rheology/pressure_old`` (P_old of a compressible model), ``rheology/stress_correction/<component>``
        (``old_stress="grid"``: the grid stress the markers do not carry), ``markers/<name>``, ``population/accumulator`` (the
        inflow's carried fractions, with ``population`` in the meta: see :meth:`PopulationControl.state
        <warpmic.population.PopulationControl.state>`).
        :meth:`restore` takes it back; a restored model steps on as this one would, bit for bit on the CPU.
        """
        markers = self.markers.state()
        population = self.population.state()
        meta = {
            "iteration": self.iteration,
            "stage_calls": dict(self.stage_calls),
            "density_constants": {at: f for at, f in self._density_fields.items() if not isinstance(f, GridField)},
            "viscosity_constants": {at: f for at, f in self._viscosity_fields.items() if not isinstance(f, GridField)},
            "density_locations": list(self._density_fields),
            "viscosity_locations": list(self._viscosity_fields),
            "velocity_walls": [list(pair) for pair in self.velocity.walls],
            "markers": markers["meta"],
            "population": population["meta"],
        }
        arrays = {"clock/time": _copy(self._time), "clock/step_start": _copy(self._step_start), "clock/dt": _copy(self._dt)}
        arrays.update({f"markers/{k}": v for k, v in markers["arrays"].items()})
        arrays.update({f"population/{k}": v for k, v in population["arrays"].items()})
        for field in self.velocity.fields:
            arrays[f"velocity/{field.at}"] = field.numpy().copy()
        if self.pressure is not None:
            arrays["pressure"] = self.pressure.numpy().copy()
        for kind, fields in (("density", self._density_fields), ("viscosity", self._viscosity_fields)):
            for at, field in fields.items():
                if isinstance(field, GridField):
                    arrays[f"{kind}/{at}"] = field.numpy().copy()
        if self.thermal is not None:  # nodes no marker reaches keep the last T: state, like density
            arrays["temperature"] = self.thermal.temperature.numpy().copy()
        if self.rheology is not None:  # the last flow's strain rate, gathered again at the moved markers
            meta["rheology_has_flow"] = self.rheology.has_flow
            for c, field in self.rheology.strain_rate.items():
                arrays[f"rheology/strain_rate/{c}"] = field.numpy().copy()
            if self.rheology.pressure_old is not None:  # the compressible continuity's P_old (cell centres)
                arrays["rheology/pressure_old"] = self.rheology.pressure_old.numpy().copy()
            for c, field in self.rheology.stress_correction.items():  # old_stress="grid": B = τ_nodal − S(τ_m)
                arrays[f"rheology/stress_correction/{c}"] = field.numpy().copy()
        if self.topography is not None:
            arrays.update({f"topography/{k}": v for k, v in self.topography.state().items()})
        return {"meta": meta, "arrays": arrays}

    def restore(self, state: dict) -> None:
        """Put the model in a :meth:`state` (taken from a model of the same grid, materials and stages)."""
        meta, arrays = state["meta"], state["arrays"]
        grid = self.grid
        device = grid.device

        def put(key: str, dtype) -> wp.array:
            return wp.array(np.ascontiguousarray(arrays[key]), dtype=dtype, device=device)

        self.markers.restore({"meta": meta["markers"],
                              "arrays": {k[len("markers/"):]: v for k, v in arrays.items() if k.startswith("markers/")}})
        wp.copy(self._time, put("clock/time", wp.float64))
        wp.copy(self._step_start, put("clock/step_start", wp.float64))
        wp.copy(self._dt, put("clock/dt", grid.scalar))
        self.iteration = int(meta["iteration"])
        self.stage_calls = Counter(meta["stage_calls"])
        walls = {side: rule for (lo, hi), (a, b) in zip(SIDES, meta["velocity_walls"]) for side, rule in ((lo, a), (hi, b))}
        components = [GridField(grid, at, put(f"velocity/{at}", grid.scalar)) for at in ("vx", "vy", "vz")[: grid.dim]]
        if self.kinematic:  # keep the prescribed Velocity object (a scene may hold it), refill its values
            for mine, theirs in zip(self.velocity.fields, components):
                wp.copy(mine.data, theirs.data)
            self.velocity.set_walls(walls)
        else:
            self.velocity = Velocity(grid, components, walls=walls)
        self.pressure = GridField(grid, "centers", put("pressure", grid.scalar)) if "pressure" in arrays else None
        self.stokes_solution = None
        for kind in ("density", "viscosity"):
            constants = meta[f"{kind}_constants"]
            fields = {at: constants[at] if at in constants else GridField(grid, at, put(f"{kind}/{at}", grid.scalar))
                      for at in meta[f"{kind}_locations"]}
            setattr(self, f"_{kind}_fields", fields)
        if self.thermal is not None and "temperature" in arrays:
            wp.copy(self.thermal.temperature.data, put("temperature", grid.scalar))
        if "population" in meta:  # older states lack it: their inflow restarts with no fractions carried
            self.population.restore({"meta": meta["population"],
                                     "arrays": {k[len("population/"):]: v for k, v in arrays.items()
                                                if k.startswith("population/")}})
        if self.rheology is not None:
            from .rheology.stress import component_location

            self.rheology.has_flow = bool(meta.get("rheology_has_flow", self.rheology.has_flow))
            self.rheology.strain_rate = {
                c: GridField(grid, component_location(grid.dim, c), put(f"rheology/strain_rate/{c}", grid.scalar))
                for c in self.rheology.components if f"rheology/strain_rate/{c}" in arrays}
            if self.rheology.pressure_old is not None and "rheology/pressure_old" in arrays:
                wp.copy(self.rheology.pressure_old.data, put("rheology/pressure_old", grid.scalar))
            self.rheology.stress_correction = {
                c: GridField(grid, component_location(grid.dim, c), put(f"rheology/stress_correction/{c}", grid.scalar))
                for c in self.rheology.components if f"rheology/stress_correction/{c}" in arrays}
        if self.topography is not None and "topography/height" in arrays:
            self.topography.restore({k[len("topography/"):]: v for k, v in arrays.items() if k.startswith("topography/")})
        self._checked_material = None  # one host read of the restored ids on the next property stage
        self._density_values = self._viscosity_values = None  # per-marker scratch, sized by the old count

    def vrms(self, *, out: wp.array | None = None) -> wp.array:
        """Σ_cells |v̄|² of the current velocity on the device (v_rms = sqrt(that / cells); see
        :mod:`warpmic._kernels.model_kernels`); ``out``: a 1-element float64 device array to write."""
        grid = self.grid
        out = self._sum_sq if out is None else out
        if _parallel_model.distributed(grid):  # over the owned cells of every rank (issue 14)
            return _parallel_simulation.block_vrms(self, out)
        out.zero_()
        wp.launch(vrms_kernel(grid.dim, grid.scalar), dim=grid.cells, inputs=[*self.velocity.components, out], device=grid.device)
        return out

    def __repr__(self) -> str:
        return (f"Model(grid={self.grid!r}, markers={self.markers.count}, materials={list(self.materials.names)}, "
                f"pipeline={list(self.pipeline)})")


class _Anderson:
    """Anderson mixing of Stokes solutions (:meth:`Model._picard`): keeps the last ``depth`` + 1
    (x, S(x)) pairs as flat host vectors and overwrites the new solution's fields with the mix."""

    def __init__(self, depth: int) -> None:
        self.depth, self.xs, self.gs, self.weights = depth, [], [], None

    @staticmethod
    def _fields(solution) -> list:
        return list(solution.velocity.fields) + [solution.pressure]

    def mix(self, previous, solution) -> None:
        fields = self._fields(solution)
        blocks = [f.numpy().astype(np.float64).ravel() for f in fields]
        if self.weights is None:  # velocity blocks together, pressure alone
            v = np.sqrt(sum(float(b @ b) for b in blocks[:-1]))
            p = float(np.linalg.norm(blocks[-1]))
            self.weights = [1.0 / v if v > 0 else 1.0] * (len(blocks) - 1) + [1.0 / p if p > 0 else 1.0]
        g = np.concatenate([w * b for w, b in zip(self.weights, blocks)])
        x = np.concatenate([w * f.numpy().astype(np.float64).ravel() for w, f in zip(self.weights, self._fields(previous))])
        self.xs.append(x)
        self.gs.append(g)
        del self.xs[:-(self.depth + 1)], self.gs[:-(self.depth + 1)]
        if len(self.gs) < 2:
            return
        f = [gi - xi for gi, xi in zip(self.gs, self.xs)]
        d_f = np.stack([f[i + 1] - f[i] for i in range(len(f) - 1)], axis=1)
        d_g = np.stack([self.gs[i + 1] - self.gs[i] for i in range(len(f) - 1)], axis=1)
        gamma = np.linalg.lstsq(d_f, f[-1], rcond=None)[0]
        mixed = g - d_g @ gamma
        start = 0
        for w, field, b in zip(self.weights, fields, blocks):
            part = mixed[start:start + b.size] / w
            start += b.size
            field.data.assign(part.reshape(field.data.shape).astype(field.numpy().dtype))


def _copy(array: wp.array) -> np.ndarray:
    return np.array(array.numpy(), copy=True)  # .numpy() is a view on the CPU device


def _takes_time(function: Callable, dim: int) -> bool:
    """Whether a prescribed velocity is ``f(*x, t)`` (time-dependent) rather than ``f(*x)``."""
    try:
        parameters = [p for p in inspect.signature(function).parameters.values()
                      if p.kind in (p.POSITIONAL_ONLY, p.POSITIONAL_OR_KEYWORD)]
    except (TypeError, ValueError):
        return False
    return len(parameters) == dim + 1

