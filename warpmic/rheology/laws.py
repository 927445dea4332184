"""Creep laws, given as a material's ``viscosity`` (a number stays constant), and plastic softening.

    Frank-Kamenetskii   η = η0 exp(−γ (T − T0))
    Arrhenius           η = A exp((E + p V) / (n R (T + T_offset)))
    PowerLaw            η = F A^(−1/n) ε̇_II^((1−n)/n) exp((E + p V) / (n R (T + T_offset)))
    Composite           1/η = Σ_k 1/η_k   (diffusion + dislocation creep deform in parallel)

each clipped to ``[minimum, maximum]`` [Pa s] (a Composite clips each law to its own bounds, then the
sum to its bounds). ε̇_II = (½ ε̇'_ij ε̇'_ij)^½ is the second invariant of the deviatoric strain rate
[1/s], τ_II likewise of the deviatoric stress, and η = τ_II / (2 ε̇_II).

PowerLaw units: laboratory flow laws ε̇ = A σ^n exp(−(E + pV)/RT) give A in MPa^−n s^−1 for a
differential stress σ in MPa; ``stress_unit="MPa"`` (default) converts A to Pa^−n s^−1
(A_Pa = A_MPa · 10^(−6n)), ``"Pa"`` takes it as given. ``geometry`` names the experiment A was fitted
to and sets the correction factor F that turns it into the invariant form (Gerya 2019, ch. 6;
Ranalli 1995):

- ``"uniaxial"`` (default; triaxial/uniaxial compression, ε̇ the axial rate, σ = σ1 − σ3):
  ε̇_II = ½ 3^((n+1)/2) A τ_II^n, F = 1 / (2^((n−1)/n) 3^((n+1)/(2n)));
- ``"simple_shear"`` (γ̇ = 2 ε̇_xy = A τ^n): ε̇_II = ½ A τ_II^n, F = 2^(1/n) / 2;
- ``"invariant"`` (A already relates the invariants, ε̇_II = A τ_II^n): F = ½, the formula of issue 12.

A grain-size term d^−p belongs in A (A d^−p). The laws are evaluated on the markers every step
(:class:`Rheology`), from the marker temperature and pressure and the strain rate of the last
Stokes solve at the marker (:mod:`warpmic.rheology.stress`), before the viscosity is averaged to
the grid like any other (see :mod:`warpmic.materials`). A law whose value has no finite value where
no bound catches it is an error naming the material and the temperature range of the offending
markers.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import warp as wp

from .._kernels import rheology_kernels as K
from ..grid import GridField

__all__ = ["ViscosityLaw", "FrankKamenetskii", "Arrhenius", "PowerLaw", "Composite", "Softening", "law_table",
           "marker_viscosity", "marker_pressure", "GridLawViscosity", "GAS_CONSTANT"]

GAS_CONSTANT = K.GAS_CONSTANT
GEOMETRIES = ("uniaxial", "simple_shear", "invariant")


def _positive(name: str, value: float, *, allow_zero: bool = False, allow_inf: bool = False) -> float:
    try:
        value = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a number, got {value!r}") from None
    if math.isnan(value) or (math.isinf(value) and not allow_inf) or value < 0.0 or (value == 0.0 and not allow_zero):
        raise ValueError(f"{name} must be {'non-negative' if allow_zero else 'positive'} and finite, got {value!r}")
    return value


def _finite(name: str, value: float) -> float:
    value = float(value)
    if not math.isfinite(value):
        raise ValueError(f"{name} must be finite, got {value!r}")
    return value


class ViscosityLaw:
    """Base of the creep laws: ``kind`` (kernel id), ``parameters()`` (8 float64 for the kernel),
    ``strain_rate_dependent`` and ``needs_temperature``."""

    kind: int = K.CONSTANT
    minimum: float = 0.0
    maximum: float = math.inf

    def _bounds(self) -> None:
        object.__setattr__(self, "minimum", _positive("minimum viscosity", self.minimum, allow_zero=True))
        object.__setattr__(self, "maximum", _positive("maximum viscosity", self.maximum, allow_inf=True))
        if not self.minimum < self.maximum:
            raise ValueError(f"viscosity bounds need minimum < maximum, got [{self.minimum}, {self.maximum}]")

    @property
    def strain_rate_dependent(self) -> bool:
        return False

    @property
    def needs_temperature(self) -> bool:
        return True

    def laws(self) -> tuple["ViscosityLaw", ...]:
        """The laws summed harmonically (one for a plain law)."""
        return (self,)

    def parameters(self) -> tuple[float, ...]:
        raise NotImplementedError

    def __call__(self, temperature=0.0, pressure=0.0, strain_rate=1.0) -> np.ndarray:
        """η [Pa s] at ``temperature`` [K or model units], ``pressure`` [Pa] and ``strain_rate`` ε̇_II
        [1/s] (numpy, the kernel's formula; for checks and plots)."""
        t, p, e = (np.asarray(v, dtype=np.float64) for v in (temperature, pressure, strain_rate))
        with np.errstate(over="ignore", divide="ignore", invalid="ignore"):
            inverse = 0.0
            for law in self.laws():
                q = law.parameters()
                if law.kind == K.FRANK_KAMENETSKII:
                    log_eta = np.log(q[0]) - q[1] * (t - q[2])
                elif law.kind == K.ARRHENIUS:
                    tk = t + q[6]
                    log_eta = np.where(tk > 0, np.log(q[0]) + (q[1] + p * q[2]) / (q[3] * GAS_CONSTANT * tk), np.inf)
                elif law.kind == K.POWER_LAW:
                    tk = t + q[6]
                    thermal = 0.0 if q[2] == 0.0 and q[3] == 0.0 else np.where(tk > 0, (q[2] + p * q[3]) / (q[1] * GAS_CONSTANT * tk), np.inf)
                    log_eta = q[0] + (1.0 - q[1]) / q[1] * np.log(e) + thermal
                else:
                    log_eta = np.log(q[0]) + 0.0 * t
                inverse = inverse + np.exp(-np.clip(log_eta, np.log(q[4]), np.log(q[5])))
            return np.clip(1.0 / inverse, self.minimum, self.maximum)


@dataclass(frozen=True)
class FrankKamenetskii(ViscosityLaw):
    """η = η0 exp(−γ (T − T0)) [Pa s], clipped to [minimum, maximum].

    ``viscosity`` η0 [Pa s] at the reference temperature ``reference_temperature`` T0; ``gamma`` γ [1/K]
    (Blankenbach case 2a: η0 = 1, γ = ln 1000, T0 = 0 in nondimensional units).
    """

    viscosity: float
    gamma: float
    reference_temperature: float = 0.0
    minimum: float = 0.0
    maximum: float = math.inf
    kind = K.FRANK_KAMENETSKII

    def __post_init__(self) -> None:
        object.__setattr__(self, "viscosity", _positive("Frank-Kamenetskii viscosity", self.viscosity))
        for name in ("gamma", "reference_temperature"):
            object.__setattr__(self, name, _finite(f"Frank-Kamenetskii {name}", getattr(self, name)))
        self._bounds()

    def parameters(self) -> tuple[float, ...]:
        return (self.viscosity, self.gamma, self.reference_temperature, 1.0, self.minimum, self.maximum, 0.0, 0.0)


@dataclass(frozen=True)
class Arrhenius(ViscosityLaw):
    """η = A exp((E + p V) / (n R (T + T_offset))) [Pa s], clipped to [minimum, maximum].

    ``prefactor`` A [Pa s], ``activation_energy`` E [J/mol], ``activation_volume`` V [m³/mol],
    ``exponent`` n (the stress exponent of a dislocation-creep law written as an effective viscosity
    at a fixed strain rate; 1 for diffusion creep; :class:`PowerLaw` takes the strain rate),
    ``temperature_offset`` [K] added to the marker temperature (273.15 for temperatures in °C),
    R = 8.314 J/(mol K). T + T_offset ≤ 0 has no value.
    """

    prefactor: float
    activation_energy: float
    activation_volume: float = 0.0
    exponent: float = 1.0
    temperature_offset: float = 0.0
    minimum: float = 0.0
    maximum: float = math.inf
    kind = K.ARRHENIUS

    def __post_init__(self) -> None:
        object.__setattr__(self, "prefactor", _positive("Arrhenius prefactor", self.prefactor))
        object.__setattr__(self, "activation_energy", _positive("Arrhenius activation_energy", self.activation_energy, allow_zero=True))
        object.__setattr__(self, "activation_volume", _positive("Arrhenius activation_volume", self.activation_volume, allow_zero=True))
        object.__setattr__(self, "exponent", _positive("Arrhenius exponent", self.exponent))
        object.__setattr__(self, "temperature_offset", _finite("Arrhenius temperature_offset", self.temperature_offset))
        self._bounds()

    def parameters(self) -> tuple[float, ...]:
        return (self.prefactor, self.activation_energy, self.activation_volume, self.exponent,
                self.minimum, self.maximum, self.temperature_offset, 0.0)


@dataclass(frozen=True)
class PowerLaw(ViscosityLaw):
    """η = F A^(−1/n) ε̇_II^((1−n)/n) exp((E + p V) / (n R (T + T_offset))) [Pa s], clipped to
    [minimum, maximum]: dislocation creep (n > 1) or, with n = 1, linear diffusion creep.

    ``A`` the prefactor [``stress_unit``^−n s^−1, default MPa^−n s^−1], ``n`` the stress exponent (≥ 1
    for creep; any positive value is accepted), ``E`` activation energy [J/mol] (≥ 0), ``V``
    activation volume [m³/mol] (≥ 0), ``geometry`` the experiment A comes from and so the factor F
    (module doc: ``"uniaxial"``, ``"simple_shear"``, ``"invariant"``), ``temperature_offset`` [K]
    added to the marker temperature. With E = V = 0 the law needs no temperature (isothermal
    models). η → ∞ as ε̇_II → 0 for n > 1: give ``maximum`` where parts of a model can be at rest.
    """

    A: float
    n: float = 1.0
    E: float = 0.0
    V: float = 0.0
    stress_unit: str = "MPa"
    geometry: str = "uniaxial"
    temperature_offset: float = 0.0
    minimum: float = 0.0
    maximum: float = math.inf
    kind = K.POWER_LAW

    def __post_init__(self) -> None:
        object.__setattr__(self, "A", _positive("PowerLaw prefactor A", self.A))
        object.__setattr__(self, "n", _positive("PowerLaw stress exponent n", self.n))
        object.__setattr__(self, "E", _positive("PowerLaw activation energy E [J/mol]", self.E, allow_zero=True))
        object.__setattr__(self, "V", _positive("PowerLaw activation volume V [m³/mol]", self.V, allow_zero=True))
        object.__setattr__(self, "temperature_offset", _finite("PowerLaw temperature_offset", self.temperature_offset))
        if self.stress_unit not in ("MPa", "Pa"):
            raise ValueError(f"PowerLaw stress_unit must be 'MPa' or 'Pa', got {self.stress_unit!r}")
        if self.geometry not in GEOMETRIES:
            raise ValueError(f"PowerLaw geometry must be one of {GEOMETRIES}, got {self.geometry!r}")
        self._bounds()

    @property
    def correction(self) -> float:
        """F of the module doc."""
        n = self.n
        if self.geometry == "uniaxial":
            return 1.0 / (2.0 ** ((n - 1.0) / n) * 3.0 ** ((n + 1.0) / (2.0 * n)))
        if self.geometry == "simple_shear":
            return 2.0 ** (1.0 / n) / 2.0
        return 0.5

    @property
    def strain_rate_dependent(self) -> bool:
        return self.n != 1.0

    @property
    def needs_temperature(self) -> bool:
        return self.E != 0.0 or self.V != 0.0

    def parameters(self) -> tuple[float, ...]:
        log_a = math.log(self.A) - (6.0 * self.n * math.log(10.0) if self.stress_unit == "MPa" else 0.0)
        return (math.log(self.correction) - log_a / self.n, self.n, self.E, self.V, self.minimum, self.maximum,
                self.temperature_offset, 0.0)


@dataclass(frozen=True, init=False)
class Composite(ViscosityLaw):
    """1/η = Σ_k 1/η_k [Pa s]: creep mechanisms in parallel (diffusion + dislocation creep: their
    strain rates add at one stress), each law clipped to its own bounds, the sum to [minimum, maximum].

    ``laws``: up to three of :class:`PowerLaw`, :class:`Arrhenius`, :class:`FrankKamenetskii` or a
    number (a constant viscosity)."""

    laws_: tuple = field(default=())
    minimum: float = 0.0
    maximum: float = math.inf

    def __init__(self, *laws, minimum: float = 0.0, maximum: float = math.inf) -> None:
        items = []
        for law in laws:
            if isinstance(law, Composite):
                raise ValueError("a Composite law cannot hold another Composite: list its laws instead")
            if not isinstance(law, ViscosityLaw):
                law = PowerLaw(A=0.5 / _positive("a constant viscosity in a Composite law", law), n=1.0,
                               stress_unit="Pa", geometry="invariant")
            items.append(law)
        if not 1 <= len(items) <= K.MAX_LAWS:
            raise ValueError(f"a Composite law takes 1 to {K.MAX_LAWS} laws, got {len(items)}")
        object.__setattr__(self, "laws_", tuple(items))
        object.__setattr__(self, "minimum", minimum)
        object.__setattr__(self, "maximum", maximum)
        self._bounds()

    def laws(self) -> tuple[ViscosityLaw, ...]:
        return self.laws_

    @property
    def strain_rate_dependent(self) -> bool:
        return any(law.strain_rate_dependent for law in self.laws_)

    @property
    def needs_temperature(self) -> bool:
        return any(law.needs_temperature for law in self.laws_)


@dataclass(frozen=True)
class Softening:
    """Linear strain softening of the Drucker–Prager parameters with the accumulated plastic strain
    ε_p (marker field ``plastic_strain``): from ``cohesion[0]`` [Pa] and ``friction_angle[0]`` [°] at
    ε_p ≤ ``strain[0]`` to ``cohesion[1]``, ``friction_angle[1]`` at ε_p ≥ ``strain[1]``, linear
    between. A parameter not given keeps the material's value."""

    strain: tuple[float, float] = (0.0, 1.0)
    cohesion: tuple[float, float] | None = None
    friction_angle: tuple[float, float] | None = None

    def __post_init__(self) -> None:
        strain = tuple(_positive("softening strain", s, allow_zero=True) for s in self.strain)
        if len(strain) != 2 or not strain[1] > strain[0]:
            raise ValueError(f"Softening strain must be (start, end) with end > start ≥ 0, got {self.strain!r}")
        object.__setattr__(self, "strain", strain)
        if self.cohesion is not None:
            object.__setattr__(self, "cohesion", tuple(_positive("softening cohesion [Pa]", c, allow_zero=True)
                                                       for c in self.cohesion))
        if self.friction_angle is not None:
            angles = tuple(float(a) for a in self.friction_angle)
            for a in angles:
                if not 0.0 <= a < 90.0:
                    raise ValueError(f"Softening friction_angle must lie in [0, 90) degrees, got {a!r}")
            object.__setattr__(self, "friction_angle", angles)
        for name in ("cohesion", "friction_angle"):
            if getattr(self, name) is not None and len(getattr(self, name)) != 2:
                raise ValueError(f"Softening {name} must be a pair (start, end)")


def law_table(materials, grid) -> tuple[wp.array, wp.array, wp.array]:
    """(law kinds, law parameters, material parameters) per material id as device arrays (the layout
    of :mod:`warpmic._kernels.rheology_kernels`); a number is a constant law."""
    nmat = len(materials)
    kinds = np.full((nmat, K.MAX_LAWS), K.NONE, dtype=np.int32)
    laws = np.zeros((nmat, K.MAX_LAWS, 8))
    laws[:, :, 4], laws[:, :, 5] = 0.0, np.inf
    params = np.zeros((nmat, 16))
    for c, m in enumerate(materials):
        law = m.viscosity
        if isinstance(law, ViscosityLaw):
            for k, item in enumerate(law.laws()):
                kinds[c, k] = item.kind
                laws[c, k] = item.parameters()
            params[c, K.ETA_MIN], params[c, K.ETA_MAX] = law.minimum, law.maximum
        else:
            kinds[c, 0] = K.CONSTANT
            laws[c, 0, 0] = float(law)
            params[c, K.ETA_MIN], params[c, K.ETA_MAX] = 0.0, np.inf
        shear_modulus = getattr(m, "shear_modulus", None)
        params[c, K.INV_G] = 0.0 if shear_modulus is None else 1.0 / shear_modulus
        if getattr(m, "plastic", False):
            soft = m.softening
            c0, phi0 = m.cohesion or 0.0, m.friction_angle or 0.0
            cohesion = soft.cohesion if soft is not None and soft.cohesion is not None else (c0, c0)
            phi = soft.friction_angle if soft is not None and soft.friction_angle is not None else (phi0, phi0)
            strain = soft.strain if soft is not None else (0.0, 0.0)
            params[c, K.PLASTIC] = 1.0
            params[c, K.STRAIN_0], params[c, K.STRAIN_1] = strain
            params[c, K.COHESION_0], params[c, K.COHESION_1] = cohesion
            params[c, K.PHI_0], params[c, K.PHI_1] = np.radians(phi)
            params[c, K.ETA_VP] = m.plastic_viscosity or 0.0
            params[c, K.TAU_MIN] = m.minimum_yield_stress or 0.0
    device = grid.device
    return (wp.array(kinds, dtype=K.KINDS, device=device), wp.array(laws, dtype=K.LAW_PARAMETERS, device=device),
            wp.array(params, dtype=K.MATERIAL_PARAMETERS, device=device))


def marker_viscosity(markers, materials, temperature: wp.array, pressure: wp.array, table, *,
                     out: wp.array | None = None, strain_rate: tuple | None = None, reference_rate: float = 1.0,
                     stress: tuple | None = None, plastic_strain: wp.array | None = None, elastic_dt: float = 1.0,
                     plastic_rate: wp.array | None = None, yielded: wp.array | None = None) -> wp.array:
    """η_eff [Pa s] of each marker from its material (device arrays; :mod:`~warpmic._kernels.rheology_kernels`).

    ``strain_rate``: the marker's deviatoric strain-rate components (xx, yy, zz, xy, xz, yz; 2D: xx,
    yy, xy) from the last solve, or None: the creep laws then see ε̇_II = ``reference_rate`` [1/s];
    ``stress`` the old stress components (same order) and ``elastic_dt`` Δt_e [s] for the
    visco-elastic materials; ``plastic_strain`` for the plastic ones (their λ̇/2 goes to
    ``plastic_rate``, the count of yielding markers is added to ``yielded``).
    Raises ValueError naming the material and the temperature range where a law has no finite value
    and no bound catches it (one int read per call)."""
    grid = markers.grid
    n = markers.count
    if out is None or out.shape != (n,):
        out = wp.empty(n, dtype=grid.scalar, device=grid.device)
    nmat = len(materials)
    bad = wp.zeros(nmat, dtype=wp.int32, device=grid.device)
    bad_range = wp.array(np.tile([np.inf, -np.inf], (nmat, 1)), dtype=wp.float64, device=grid.device)
    limit = float(np.finfo(grid.dtype).max)
    if n:
        zero = markers._scratch("zero_marker_field", grid.scalar, n)
        rates = _components(grid.dim, strain_rate, zero)
        taus = _components(grid.dim, stress, zero)
        elastic = int(stress is not None)
        plastic = int(plastic_strain is not None)
        if plastic_rate is None:
            plastic_rate = markers._scratch("plastic_rate", grid.scalar, n)
        if yielded is None:
            yielded = markers._scratch("yielded_count", wp.int32, 1)
        kernel = K.marker_rheology_kernels(grid.dim, grid.scalar).viscosity
        wp.launch(kernel, dim=n, inputs=[
            markers.material, temperature, pressure, *rates, *taus, plastic_strain if plastic else zero, elastic, plastic,
            float(reference_rate) if strain_rate is None else 0.0, float(elastic_dt), *table, limit,
            out, plastic_rate, yielded, bad, bad_range], device=grid.device)
    _check_overflow(materials, bad, bad_range, grid.dtype, "marker(s)")
    return out


def _check_overflow(materials, bad: wp.array, bad_range: wp.array, dtype, where: str) -> None:
    """Raise ValueError naming the first material whose law overflowed (``bad`` counts per material, with the
    temperature range in ``bad_range``) at ``where`` (one host read)."""
    counts = bad.numpy()
    if counts.any():
        c = int(np.argmax(counts > 0))
        lo, hi = bad_range.numpy()[c]
        law = materials[c].viscosity
        raise ValueError(
            f"material {materials[c].name!r}: the viscosity law {law!r} overflows or has no value (beyond the "
            f"{np.dtype(dtype).name} range, or none) at {int(counts[c])} {where} with temperatures in "
            f"[{lo:g}, {hi:g}]; give it bounds (minimum=, maximum=) or check the temperature units "
            "(a power law at rest needs a maximum)")


def _components(dim: int, values: tuple | None, zero: wp.array) -> list[wp.array]:
    """(xx, yy, zz, xy, xz, yz) for the kernel from 2D (xx, yy, xy) or 3D six; zeros where absent."""
    if values is None:
        return [zero] * 6
    values = list(values)
    if dim == 2:
        return [values[0], values[1], zero, values[2], zero, zero]
    return values


def marker_pressure(markers, materials, pressure, *, always: bool = False) -> wp.array:
    """The pressure [Pa] a law reads at each marker: the last Stokes pressure (a GridField at the
    centres) gathered into the marker field ``"_pressure"`` where some law has an activation volume
    (or ``always``: plasticity), else zeros (also before the first solve)."""
    from ..interpolation import gather

    if pressure is not None and (always or any(getattr(law, "activation_volume", getattr(law, "V", 0.0))
                                              for m in materials if isinstance(m.viscosity, ViscosityLaw)
                                              for law in m.viscosity.laws())):
        return gather(pressure, markers, "_pressure")
    grid = markers.grid
    return markers._scratch("zero_pressure", grid.scalar, markers.count)  # zeroed when made, never written


class GridLawViscosity:
    """The materials' viscosity laws evaluated at the Stokes viscosity locations from the grid temperature
    (``wm.Model(..., viscosity_laws_at="nodes")``), instead of on the markers and then averaged.

    At each location x (cell centres and basic nodes in 2D; centres and the edges ``xy``, ``xz``, ``yz`` in 3D)

        T(x) = the mean of the 2^k basic-node temperatures around x (k: the axes along which x is centred; a
               basic node takes its own value, a 2D cell centre its 4 corners), fixed-temperature nodes at
               their boundary value,
        η_c(x) = the law of material c at T(x), clipped to its bounds as on the markers,
        η(x) = the materials combined by their marker fractions f_c(x) (the arithmetic scatter of each
               material's indicator) with the location's ``viscosity_average``:
               harmonic 1/η = Σ f_c/η_c, geometric log η = Σ f_c log η_c, arithmetic η = Σ f_c η_c
               (one material: f = 1, nothing is scattered).

    Why (benchmarks/results/README.md, session 10): averaged from the markers, a location beside a
    fixed-temperature wall sees only markers inside (the tent reaches past the wall), so in a lid with a
    steep T the top-row centres of Blankenbach 2a at 64² were ~10 % too soft and the wall nodes 30 %; the
    Eulerian reference evaluates the law from the grid T, with the wall temperature exact.

    Supported: constant viscosities, :class:`FrankKamenetskii`, :class:`Arrhenius` and :class:`PowerLaw` with
    n = 1 (and :class:`Composite` of those) without an activation volume (P is not read). Refused, by name:
    strain-rate-dependent laws (n ≠ 1: the Picard loop evaluates them on the markers), pressure-dependent ones
    (an activation volume), and elastic, plastic or compressible materials. A law whose value overflows
    raises ValueError naming the material and the temperature range, as on the markers (one int read a call).
    """

    def __init__(self, grid, materials, fixed: wp.array, fixed_value: wp.array) -> None:
        refused = []
        for m in materials:
            law = m.viscosity
            laws = law.laws() if isinstance(law, ViscosityLaw) else ()
            if any(item.strain_rate_dependent for item in laws):
                refused.append(f"{m.name!r} (a strain-rate-dependent law: evaluated on the markers by the Picard loop)")
            elif any(getattr(item, "activation_volume", getattr(item, "V", 0.0)) for item in laws):
                refused.append(f"{m.name!r} (an activation volume: the law would need the pressure at the nodes)")
            for what, on in (("elastic", m.elastic), ("plastic", m.plastic), ("compressible", m.compressible)):
                if on:
                    refused.append(f"{m.name!r} ({what}: its stress lives on the markers)")
        if refused:
            raise ValueError("viscosity_laws_at='nodes' evaluates temperature-dependent laws at the grid nodes; "
                             f"not supported for material(s) {', '.join(refused)}: use viscosity_laws_at='markers'")
        self.grid, self.materials = grid, materials
        self.table = law_table(materials, grid)
        self.fixed, self.fixed_value = fixed, fixed_value
        shape = grid.shape("nodes")
        self._stride = [int(np.prod(shape[d + 1:])) for d in range(grid.dim)]
        device = grid.device
        nmat = len(materials)
        self._bad = wp.zeros(nmat, dtype=wp.int32, device=device)
        self._bad_range = wp.zeros((nmat, 2), dtype=wp.float64, device=device)
        self._range_start = wp.array(np.tile([np.inf, -np.inf], (nmat, 1)), dtype=wp.float64, device=device)
        self._indicators = [wp.array(np.eye(nmat)[c].astype(grid.dtype), dtype=grid.scalar, device=device)
                            for c in range(nmat)] if nmat > 1 else []
        self._fractions: dict[str, wp.array] = {}
        self._fraction_fields: dict[str, GridField] = {}
        self._no_fractions = wp.zeros((1, 1), dtype=grid.scalar, device=device)
        self._unknown = wp.zeros(3, dtype=wp.int32, device=device)

    def fractions(self, markers, at: str) -> wp.array:
        """f_c at the nodes of ``at`` as an (materials, nodes) array: the arithmetic scatter of each material's
        indicator (a node no marker reaches keeps its last fractions)."""
        from .._kernels.material_kernels import property_kernel
        from ..interpolation import scatter

        grid = self.grid
        size = int(np.prod(grid.shape(at)))
        fractions = self._fractions.get(at)
        if fractions is None:
            fractions = self._fractions[at] = wp.zeros((len(self.materials), size), dtype=grid.scalar, device=grid.device)
        indicator = markers._scratch("_material_indicator", grid.scalar, markers.count)
        unknown = self._unknown  # ids outside the table: the model counts them (not read here)
        flat = fractions.flatten()
        for c, table in enumerate(self._indicators):
            if markers.count:
                wp.launch(property_kernel(grid.scalar), dim=markers.count, inputs=[markers.material, table, indicator, unknown],
                          device=grid.device)
            key = f"{at}/{c}"
            field = self._fraction_fields[key] = scatter(markers, indicator, at=at, average="arithmetic",
                                                         out=self._fraction_fields.get(key), check=False)
            wp.copy(flat, field.data.flatten(), dest_offset=c * size, count=size)
        return fractions

    def evaluate(self, temperature: GridField, markers, *, average, out: dict | None = None) -> dict[str, GridField]:
        """η [Pa s] at every viscosity location (class doc) from the nodal ``temperature``; ``average`` one mode
        or one per location, as :meth:`~warpmic.Materials.grid_viscosity` takes it; ``out`` fields to update
        (a location no marker reaches keeps its value when there are several materials)."""
        from .._kernels.interpolation_kernels import ARITHMETIC, GEOMETRIC, HARMONIC
        from ..materials import _averages
        from ..stokes.system import viscosity_locations

        grid = self.grid
        if temperature.grid is not grid or temperature.at != "nodes":
            raise ValueError("the temperature must be a field at 'nodes' on the model's grid")
        modes = {"arithmetic": ARITHMETIC, "harmonic": HARMONIC, "geometric": GEOMETRIC}
        locations = viscosity_locations(grid.dim)
        averages = _averages(average, locations)
        out = dict(out or {})
        wp.copy(self._bad_range, self._range_start)
        self._bad.zero_()
        _, veci, _, _, _ = K.types(grid.dim, grid.scalar)
        kernel = K.grid_law_kernel(grid.dim, grid.scalar)
        nmat = len(self.materials)
        limit = float(np.finfo(grid.dtype).max)
        result = {}
        for at in locations:
            field = out.get(at)
            if not isinstance(field, GridField) or field.at != at:
                field = GridField(grid, at)
            fractions = self.fractions(markers, at) if nmat > 1 else self._no_fractions
            field.empty_count = self._fraction_fields[f"{at}/0"].empty_count if nmat > 1 else None
            centred = [int(o != 0.0) for o in grid.offset(at)]
            shape = grid.shape(at)
            launch = tuple(shape) + ((1,) if grid.dim == 2 else ())
            wp.launch(kernel, dim=launch, device=grid.device, inputs=[
                temperature.data, self.fixed, self.fixed_value, veci(*self._stride), veci(*centred), fractions, nmat,
                modes[averages[at]], *self.table, limit, field.data, self._bad, self._bad_range])
            result[at] = field
        _check_overflow(self.materials, self._bad, self._bad_range, grid.dtype, "grid location(s)")
        return result
