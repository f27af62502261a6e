"""Parameter sets of the full car and its electro-hydraulic actuators.

Every parameter is a field of a frozen dataclass.  Each field carries its unit, its allowed
range and its source in the field metadata, so that validation, error messages and the
printed representation all come from one place.  Presets follow docs/theory/parameters.md:

- ``"seed"``: the vehicle of the seed paper (Table 3) with the hydraulic constants that the
  paper omits taken from Alleyne & Hedrick (IEEE TCST 3(1), 1995).
- ``"alleyne-hedrick"``: the seed vehicle with the actuator of Alleyne & Hedrick
  (A_p = 3.35e-4 m², P_s = 10.3425 MPa).
- ``"seed-consistent"``: the seed vehicle and the seed's own cylinder made consistent: its
  A_p = 1.3e-3 m² and P_s = 21 MPa, α = 4β_e/V_t = 8.56e12 N/m⁵ from its β_e = 750 MPa and
  V_t = 3.504e-4 m³ (not the 4.515e13 its Table 3 also lists), and a servo valve sized for
  that piston by :func:`sized_valve_gamma` (γ = 8.2e8: rated flow 2.24 × the flow of the
  largest passive stroke velocity of the bump and ISO-C runs, 1.51 m/s, so that it still
  passes it at 0.8 P_s of load) with the spool corner at 5 × the 11.7 Hz wheel hop
  (τ = 2.72 ms).

:data:`DEFAULT_PRESET`, the base of every configuration that names none (the command line,
:class:`~ehas.studies.StudyConfig`), is ``"alleyne-hedrick"``: the seed car with an
actuator that can follow a force demand.  The seed preset's actuator cannot, measured with
zero force demand through the tuned force loop (``ehas check`` prints the same figures):
on the default bump its tyre unloads to 1.75 × the static load against the passive car's
1.15, on ISO-C at 72 km/h to 1.19 against 0.99, so every force law fails the road-holding
limits through it.  Its hydraulic set is also not one source's: A_p and P_s are the seed's,
α and γ (the valve) Alleyne & Hedrick's, made for a 4× smaller piston; the valve passes the
flow, but its 33 ms spool lag against the 7.6e7 N/m hydraulic stiffness locks the
cylinder on a sharp bump.  With the Alleyne–Hedrick set the same zero-demand runs give
1.15 and 0.99, the passive car's.

Configuration files are TOML::

    preset = "alleyne-hedrick" # optional base set, default DEFAULT_PRESET
    [vehicle]
    sprung_mass = 1600.0       # kg
    [hydraulics]
    supply_pressure = 2.0e7    # Pa

An unknown key, a value of the wrong type or a value out of range raises
:class:`~ehas.errors.ParameterError` naming the key, the value and what is allowed.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ehas.errors import ParameterError
from ehas.validation import bounded, validate_fields

__all__ = [
    "VehicleParams",
    "HydraulicParams",
    "SuspensionParams",
    "PRESETS",
    "DEFAULT_PRESET",
    "GRAVITY",
    "load_preset",
    "load_params",
    "params_from_mapping",
    "describe",
    "sized_valve_gamma",
    "SEED_BULK_MODULUS",
    "SEED_TOTAL_VOLUME",
]

GRAVITY = 9.80665
"""Standard gravity [m/s²]; used only for the static tyre loads (the model is written in
deviations from static equilibrium, where gravity cancels against the spring preload)."""


def _p(unit: str, low: float, high: float, source: str, *, corners: bool = False) -> Any:
    """Field metadata: unit, open/closed range (low, high], and the source of the default."""
    return field(metadata=bounded(unit, low, high, source=source, corners=corners,
                                  length=4 if corners else None))


class _Validated:
    """Mixin: validate every field against its metadata, normalise corner tuples."""

    def __post_init__(self) -> None:
        owner = type(self).__name__
        for f in dataclasses.fields(self):  # type: ignore[arg-type]
            value = getattr(self, f.name)
            if f.metadata.get("corners"):
                if isinstance(value, int | float) and not isinstance(value, bool):
                    object.__setattr__(self, f.name, (value,) * 4)
                elif not isinstance(value, tuple | list) or len(value) != 4:
                    raise ParameterError(
                        f"{owner}.{f.name} must be one number or four (one per corner, "
                        f"FL, FR, RL, RR) in {f.metadata['unit']}, got {value!r}")
        validate_fields(self)


@dataclass(frozen=True)
class VehicleParams(_Validated):
    """Rigid body and corners of the 7-DOF full car (paper eqs. 1–7).

    Corner order is FL, FR, RL, RR.  A per-corner field accepts one number (all corners) or
    four.
    """

    sprung_mass: float = _p("kg", 10.0, 1e5, "[seed] Table 3")
    """Body (sprung) mass m [kg]."""
    pitch_inertia: float = _p("kg m^2", 1.0, 1e6, "[seed] Table 3 (J_y)")
    """Moment of inertia about the lateral (Y) axis, J_y [kg·m²]."""
    roll_inertia: float = _p("kg m^2", 1.0, 1e6, "[seed] Table 3 (J_x)")
    """Moment of inertia about the longitudinal (X) axis, J_x [kg·m²]."""
    front_distance: float = _p("m", 0.05, 10.0, "[seed] Table 3 (a)")
    """Distance a from the centre of mass to the front axle [m]."""
    rear_distance: float = _p("m", 0.05, 10.0, "[seed] Table 3 (b)")
    """Distance b from the centre of mass to the rear axle [m]."""
    track_width: float = _p("m", 0.8, 3.0, "[choice] seed omits it; cars have 1.45-1.58 m")
    """Track width l [m]; the corners sit at ±l/2."""
    unsprung_mass: tuple[float, ...] = _p("kg", 1.0, 1e4, "[seed] Table 3", corners=True)
    """Unsprung (wheel) masses m_ui [kg]."""
    spring_stiffness: tuple[float, ...] = _p("N/m", 1.0, 1e8, "[seed] Table 3", corners=True)
    """Suspension spring stiffness k_i [N/m]."""
    damping: tuple[float, ...] = _p("N s/m", -1e-12, 1e7, "[seed] Table 3", corners=True)
    """Passive damper coefficient c_i [N·s/m]; zero is allowed."""
    tyre_stiffness: tuple[float, ...] = _p("N/m", 1.0, 1e9, "[seed] Table 3", corners=True)
    """Tyre vertical stiffness k_ti [N/m]."""

    @property
    def wheelbase(self) -> float:
        """Wheelbase a + b [m]."""
        return self.front_distance + self.rear_distance

    def static_tyre_loads(self) -> tuple[float, ...]:
        """Static vertical tyre loads at the four corners [N] (body share + wheel weight)."""
        a, b = self.front_distance, self.rear_distance
        front = self.sprung_mass * GRAVITY * b / (2.0 * (a + b))
        rear = self.sprung_mass * GRAVITY * a / (2.0 * (a + b))
        body = (front, front, rear, rear)
        return tuple(body[i] + self.unsprung_mass[i] * GRAVITY for i in range(4))


@dataclass(frozen=True)
class HydraulicParams(_Validated):
    """Valve-controlled cylinder with its servo valve (paper eqs. 8–10,
    docs/theory/equations.md §2).

    Load-pressure form, with the force U = A_p P_L:

    .. math::

        \\dot U = -\\beta U - \\alpha A_p^2 (\\dot z_i - \\dot z_{ui})
                  + \\gamma A_p x_v \\sqrt{P_s - \\mathrm{sgn}(x_v) U / A_p}

        \\dot x_v = (-x_v + k_v i_v) / \\tau

    Note on the seed values: Table 3 of the paper lists β_e = 750 MPa and
    V_t = 3.504e-4 m³, which give 4β_e/V_t = 8.56e12 N/m⁵, not the α = 4.515e13 N/m⁵ it
    also lists.  The seed preset keeps α = 4.515e13 N/m⁵ (the value of Alleyne & Hedrick);
    use :meth:`from_physical` to derive (α, β, γ) from a datasheet.
    """

    piston_area: float = _p("m^2", 1e-6, 1.0, "[seed] Table 3 (A_p)")
    """Effective piston area A_p [m²]."""
    supply_pressure: float = _p("Pa", 1e4, 1e9, "[seed] Table 3 (P_s)")
    """Supply pressure P_s [Pa]."""
    alpha: float = _p("N/m^5", 1e6, 1e18, "[seed]/[lit] Alleyne & Hedrick 1995")
    """Hydraulic compliance coefficient α = 4β_e/V_t [N/m⁵]."""
    beta: float = _p("1/s", -1e-12, 1e6, "[lit] Alleyne & Hedrick 1995")
    """Leakage coefficient β = α C_tp [1/s]."""
    gamma: float = _p("N/(m^2.5 kg^0.5)", 1.0, 1e15, "[lit] Alleyne & Hedrick 1995")
    """Valve flow coefficient γ = α C_d w √(1/ρ) [N/(m^{5/2}·kg^{1/2})]."""
    spool_time_constant: float = _p("s", 1e-6, 10.0, "[seed] Table 3 (tau)")
    """Servo-valve spool time constant τ [s]."""
    valve_gain: float = _p("m/A", 1e-9, 1.0, "[choice] k_v = spool limit / rated command")
    """Valve gain k_v [m per unit command]: spool position per unit of valve command."""
    spool_limit: float = _p("m", 1e-6, 0.1, "[choice] ±0.01 m passes ~1 m/s at full P_s")
    """Spool travel limit |x_v| ≤ spool_limit [m]."""
    command_limit: float = _p("A", 1e-9, 1e3, "[choice] rated command, normalised to 1")
    """Valve command limit |i_v| ≤ command_limit [A, or normalised]."""
    area_ratio: float = _p("-", 1.0 - 1e-12, 10.0, "[choice] two-chamber model only")
    """Head to rod-side area ratio r = A_1/A_2 of the two-chamber cylinder [-]."""
    mean_pressure: float = _p("Pa", 0.0, 1e9, "[choice] two-chamber model only")
    """Chamber pressure level of the two-chamber model at zero force [Pa] (P_s/2 default)."""
    clip_smoothing: float = _p("Pa", 0.0, 1e8, "[choice] smooth clip of the orifice drop")
    """Width of the smooth clip of the orifice pressure difference at zero [Pa]."""

    @property
    def max_force(self) -> float:
        """Stall force A_p P_s [N] of the load-pressure model."""
        return self.piston_area * self.supply_pressure

    @property
    def hydraulic_stiffness(self) -> float:
        """Hydraulic stiffness α A_p² [N/m] of the closed cylinder."""
        return self.alpha * self.piston_area**2

    @classmethod
    def from_physical(cls, *, bulk_modulus: float, total_volume: float,
                      leakage_coefficient: float, discharge_coefficient: float,
                      area_gradient: float, fluid_density: float,
                      **others: float) -> HydraulicParams:
        """Derive (α, β, γ) from physical constants of a valve datasheet.

        Parameters
        ----------
        bulk_modulus : float
            Effective bulk modulus β_e [Pa].
        total_volume : float
            Total volume V_t of both chambers and lines [m³].
        leakage_coefficient : float
            Total leakage coefficient C_tp [m⁵/(N·s)].
        discharge_coefficient : float
            Orifice discharge coefficient C_d [-].
        area_gradient : float
            Spool valve area gradient w [m].
        fluid_density : float
            Fluid density ρ [kg/m³].
        **others
            Any other field of :class:`HydraulicParams` (piston_area, supply_pressure, …);
            the rest keep the seed defaults.

        Returns
        -------
        HydraulicParams
            With α = 4β_e/V_t, β = α C_tp and γ = α C_d w √(1/ρ).
        """
        for name, value in (("bulk_modulus", bulk_modulus), ("total_volume", total_volume),
                            ("discharge_coefficient", discharge_coefficient),
                            ("area_gradient", area_gradient), ("fluid_density", fluid_density)):
            if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
                raise ParameterError(f"from_physical: {name} must be a positive number, "
                                     f"got {value!r}")
        if not (math.isfinite(leakage_coefficient) and leakage_coefficient >= 0):
            raise ParameterError("from_physical: leakage_coefficient must be >= 0, got "
                                 f"{leakage_coefficient!r}")
        alpha = 4.0 * bulk_modulus / total_volume
        base = dataclasses.asdict(PRESETS["seed"].hydraulics)
        base.update(others)
        base.update(alpha=alpha, beta=alpha * leakage_coefficient,
                    gamma=alpha * discharge_coefficient * area_gradient
                    * math.sqrt(1.0 / fluid_density))
        return _build(cls, base, "hydraulics")


@dataclass(frozen=True)
class SuspensionParams:
    """The whole parameter set: vehicle, hydraulics and the name it came from."""

    vehicle: VehicleParams
    """Body and corner parameters."""
    hydraulics: HydraulicParams
    """Actuator parameters (one actuator type, used at all four corners)."""
    name: str = "custom"
    """Name of the preset or file the set was built from."""

    def replace(self, *, vehicle: Mapping[str, Any] | None = None,
                hydraulics: Mapping[str, Any] | None = None,
                name: str | None = None) -> SuspensionParams:
        """A copy with some fields changed (validated as on construction)."""
        v = dataclasses.asdict(self.vehicle)
        h = dataclasses.asdict(self.hydraulics)
        _merge(v, vehicle or {}, "vehicle", VehicleParams)
        _merge(h, hydraulics or {}, "hydraulics", HydraulicParams)
        return SuspensionParams(_build(VehicleParams, v, "vehicle"),
                                _build(HydraulicParams, h, "hydraulics"),
                                name if name is not None else self.name)


_SEED_VEHICLE = VehicleParams(
    sprung_mass=1500.0, pitch_inertia=2100.0, roll_inertia=450.0, front_distance=1.4,
    rear_distance=1.7, track_width=1.5, unsprung_mass=45.0, spring_stiffness=14000.0,
    damping=1600.0, tyre_stiffness=240000.0)

_SEED_HYDRAULICS = HydraulicParams(
    piston_area=1.3e-3, supply_pressure=21e6, alpha=4.515e13, beta=1.0, gamma=1.545e9,
    spool_time_constant=1.0 / 30.0, valve_gain=0.01, spool_limit=0.01, command_limit=1.0,
    area_ratio=2.0, mean_pressure=10.5e6, clip_smoothing=1e4)

SEED_BULK_MODULUS = 750e6
"""Effective bulk modulus β_e of the seed's Table 3 [Pa]."""
SEED_TOTAL_VOLUME = 3.504e-4
"""Total chamber volume V_t of the seed's Table 3 [m³]."""
SIZING_STROKE_VELOCITY = 1.51
"""Largest stroke velocity |ż_i − ż_ui| of the passive car on the sizing runs [m/s]:
1.44 on ``bump``, 1.51 on ``bump-paper`` (20 km/h), 1.00 on ISO-C at 72 km/h (20 s, seed 0),
measured with the simulator (the passive car does not depend on the actuator)."""
SIZING_FORCE_FRACTION = 0.8
"""Load pressure, as a fraction of P_s, at which the valve must still pass the sizing flow:
the force laws saturate at 0.8 A_p P_s."""
WHEEL_HOP_HZ = 11.7
"""Wheel-hop frequency of the seed car [Hz] (the passive car's 11.7 Hz mode)."""
SPOOL_BANDWIDTH_RATIO = 5.0
"""Spool corner frequency over the wheel-hop frequency: the spool lag then costs at most
atan(1/5) = 11° of phase at wheel hop."""


def sized_valve_gamma(*, alpha: float, piston_area: float, supply_pressure: float,
                      spool_limit: float, stroke_velocity: float = SIZING_STROKE_VELOCITY,
                      force_fraction: float = SIZING_FORCE_FRACTION) -> float:
    r"""Flow coefficient γ of a servo valve sized for a piston (the sizing rule).

    In the load-pressure model the valve's flow is
    :math:`Q = (\gamma/\alpha)\, x_v \sqrt{P_s - \mathrm{sgn}(x_v) P_L}`.  The valve must
    pass the flow :math:`A_p\,v_{max}` of the largest stroke velocity of the sizing runs at
    full opening while the cylinder holds the largest load pressure the laws command,
    :math:`P_L = f P_s`:

    .. math::

        \frac{\gamma}{\alpha}\, x_{v,max} \sqrt{(1 - f) P_s} = A_p v_{max}
        \quad\Rightarrow\quad
        \gamma = \frac{\alpha A_p v_{max}}{x_{v,max}\sqrt{(1 - f) P_s}}.

    The rated (no-load) flow is then :math:`1/\sqrt{1-f}` (2.24 for f = 0.8) times the
    stroke flow: that is the margin.

    Parameters
    ----------
    alpha : float
        4β_e/V_t [N/m⁵].
    piston_area : float
        A_p [m²].
    supply_pressure : float
        P_s [Pa].
    spool_limit : float
        x_v,max [m].
    stroke_velocity : float
        v_max [m/s].
    force_fraction : float
        f in [0, 1).

    Returns
    -------
    float
        γ [N/(m^{5/2}·kg^{1/2})].
    """
    for name, value in (("alpha", alpha), ("piston_area", piston_area),
                        ("supply_pressure", supply_pressure), ("spool_limit", spool_limit),
                        ("stroke_velocity", stroke_velocity)):
        if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
            raise ParameterError(f"sized_valve_gamma: {name} must be a positive number, got "
                                 f"{value!r}")
    if not (isinstance(force_fraction, int | float) and 0.0 <= force_fraction < 1.0):
        raise ParameterError(f"sized_valve_gamma: force_fraction must be in [0, 1), got "
                             f"{force_fraction!r}")
    return alpha * piston_area * stroke_velocity / (
        spool_limit * math.sqrt((1.0 - force_fraction) * supply_pressure))


_SEED_CONSISTENT_ALPHA = 4.0 * SEED_BULK_MODULUS / SEED_TOTAL_VOLUME
_SEED_CONSISTENT_HYDRAULICS = dataclasses.replace(
    _SEED_HYDRAULICS, alpha=_SEED_CONSISTENT_ALPHA,
    gamma=sized_valve_gamma(alpha=_SEED_CONSISTENT_ALPHA, piston_area=1.3e-3,
                            supply_pressure=21e6, spool_limit=0.01),
    spool_time_constant=1.0 / (2.0 * math.pi * SPOOL_BANDWIDTH_RATIO * WHEEL_HOP_HZ))

PRESETS: Mapping[str, SuspensionParams] = {
    "seed": SuspensionParams(_SEED_VEHICLE, _SEED_HYDRAULICS, "seed"),
    "alleyne-hedrick": SuspensionParams(
        _SEED_VEHICLE,
        dataclasses.replace(_SEED_HYDRAULICS, piston_area=3.35e-4, supply_pressure=10.3425e6,
                            mean_pressure=10.3425e6 / 2),
        "alleyne-hedrick"),
    "seed-consistent": SuspensionParams(_SEED_VEHICLE, _SEED_CONSISTENT_HYDRAULICS,
                                        "seed-consistent"),
}
"""Named parameter sets (docs/theory/parameters.md)."""

DEFAULT_PRESET = "alleyne-hedrick"
"""The preset of a configuration that names none (module docstring: why not ``"seed"``)."""


def load_preset(name: str) -> SuspensionParams:
    """Return a named preset: ``"seed"``, ``"alleyne-hedrick"`` or ``"seed-consistent"``."""
    if name not in PRESETS:
        raise ParameterError(f"preset {name!r} is unknown; allowed: {sorted(PRESETS)}")
    return PRESETS[name]


def _merge(target: dict[str, Any], updates: Mapping[str, Any], section: str,
           cls: type) -> None:
    allowed = {f.name for f in dataclasses.fields(cls)}
    for key, value in updates.items():
        if key not in allowed:
            raise ParameterError(f"unknown key {section}.{key} (value {value!r}); allowed keys "
                                 f"are {sorted(allowed)}")
        target[key] = tuple(value) if isinstance(value, list) else value


def _build(cls: type, values: Mapping[str, Any], section: str) -> Any:
    try:
        return cls(**values)
    except TypeError as exc:  # pragma: no cover - guarded by _merge
        raise ParameterError(f"[{section}]: {exc}") from exc


def params_from_mapping(data: Mapping[str, Any], *, source: str = "mapping") -> SuspensionParams:
    """Build a parameter set from a nested mapping (the parsed TOML document).

    Parameters
    ----------
    data : Mapping
        Optional ``preset`` (str) plus optional tables ``vehicle`` and ``hydraulics``.
    source : str
        Used in error messages and, with the preset, as the result's name
        (``"<source> (preset <name>)"``).
    """
    allowed_top = {"preset", "vehicle", "hydraulics"}
    for key in data:
        if key not in allowed_top:
            raise ParameterError(f"{source}: unknown key {key!r}; allowed top-level keys are "
                                 f"{sorted(allowed_top)}")
    preset = data.get("preset", DEFAULT_PRESET)
    if not isinstance(preset, str):
        raise ParameterError(f"{source}: preset must be a string, got {preset!r}")
    base = load_preset(preset)
    for section in ("vehicle", "hydraulics"):
        if section in data and not isinstance(data[section], Mapping):
            raise ParameterError(f"{source}: [{section}] must be a table, got "
                                 f"{data[section]!r}")
    # the name says which preset the file builds on: without a ``preset`` key that is
    # DEFAULT_PRESET, which reports then show
    return base.replace(vehicle=data.get("vehicle"), hydraulics=data.get("hydraulics"),
                        name=f"{source} (preset {preset})")


def load_params(path: str | Path) -> SuspensionParams:
    """Load a parameter set from a TOML file (see the module docstring for the format)."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise ParameterError(f"cannot read parameter file {str(path)!r}: {exc.strerror}") from exc
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ParameterError(f"parameter file {str(path)!r} is not valid TOML: {exc}") from exc
    return params_from_mapping(data, source=path.name)


def describe(params: VehicleParams | HydraulicParams) -> str:
    """A table of every field with its value, unit and source."""
    lines = []
    for f in dataclasses.fields(params):
        value = getattr(params, f.name)
        lines.append(f"{f.name:22s} {value!s:>40s} {f.metadata['unit']:18s} "
                     f"{f.metadata['source']}")
    return "\n".join(lines)
