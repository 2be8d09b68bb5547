"""Component parameter sets, each parameter declared once.

Every field is declared with :func:`param`: description, SI unit, default,
bounds and the unit engineers read it in. The config schema
(``servo_design.config``) and docs/config.md are generated from these
declarations; parameter identification will read the same bounds. Classes hold
parameters and validate them; they add no algorithms.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any

from .physics import fluid as _fluid
from .physics import valve as _valve


@dataclass(frozen=True)
class ParamSpec:
    """Declaration of one parameter (cf. Hopsan ``addInputVariable``, Modelica ``SI.Mass(min=0)``)."""

    description: str
    unit: str                       # SI unit of the stored float ("" = dimensionless)
    default: Any
    low: float | None = None
    high: float | None = None
    low_open: bool = False          # True: value must be > low (not >=)
    high_open: bool = False
    display: str | None = None      # unit shown to engineers ("bar", "l/min", "mm")
    choices: tuple | None = None    # for string-valued options

    def check(self, where: str, value: Any) -> None:
        """Raise ``ValueError`` naming ``where`` and ``value`` if out of bounds."""
        if self.choices is not None:
            if value not in self.choices:
                raise ValueError(f"{where} = {value!r}: expected one of {', '.join(map(str, self.choices))}")
            return
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            if isinstance(value, (tuple, list)):
                for i, v in enumerate(value):
                    self.check(f"{where}[{i}]", v)
                return
            raise ValueError(f"{where} = {value!r}: expected a number in {self.unit or 'dimensionless'}")
        if not math.isfinite(value):
            raise ValueError(f"{where} = {value!r}: expected a finite number")
        u = f" {self.unit}" if self.unit else ""
        if self.low is not None and (value < self.low or (self.low_open and value == self.low)):
            rel = ">" if self.low_open else ">="
            raise ValueError(f"{where} = {value:g}{u}: expected {rel} {self.low:g}{u}")
        if self.high is not None and (value > self.high or (self.high_open and value == self.high)):
            rel = "<" if self.high_open else "<="
            raise ValueError(f"{where} = {value:g}{u}: expected {rel} {self.high:g}{u}")


def param(description: str, unit: str, default: Any, low: float | None = None,
          high: float | None = None, *, low_open: bool = False, high_open: bool = False,
          display: str | None = None, choices: tuple | None = None):
    """Declare a dataclass field with its :class:`ParamSpec` in the metadata."""
    spec = ParamSpec(description, unit, default, low, high, low_open, high_open, display, choices)
    return field(default=default, metadata={"spec": spec})


def specs(cls_or_obj) -> dict[str, ParamSpec]:
    """The declared :class:`ParamSpec` of every field of a component, by name."""
    return {f.name: f.metadata["spec"] for f in dataclasses.fields(cls_or_obj) if "spec" in f.metadata}


def _validate(obj) -> None:
    name = type(obj).__name__
    for key, spec in specs(obj).items():
        spec.check(f"{name}.{key}", getattr(obj, key))


class Component:
    """Mixin: validate declared bounds after construction."""

    def __post_init__(self):
        _validate(self)

    def to_dict(self) -> dict[str, Any]:
        """Field values as a plain dict (SI floats)."""
        return dataclasses.asdict(self)


BULK_MODELS = ("constant", "lee", "hoffmann", "eggerth", "air")


@dataclass(frozen=True)
class Fluid(Component):
    """Hydraulic oil."""

    density: float = param("Density at atmospheric pressure", "kg/m^3", 870.0, 500.0, 2000.0, display="kg/m^3")
    temperature: float = param("Oil temperature", "degC", 40.0, -40.0, 150.0, display="degC")
    kinematic_viscosity: float = param("Kinematic viscosity at the oil temperature", "m^2/s", 46e-6, 0.0,
                                       1e-2, low_open=True, display="mm^2/s")
    bulk_modulus_model: str = param("Effective bulk modulus model", "", "lee", choices=BULK_MODELS)
    bulk_modulus: float = param("Bulk modulus: the constant value, or the oil's value for 'air'", "Pa",
                                1.4e9, 1e7, 5e9, low_open=True, display="GPa")
    E_max: float = param("Maximum bulk modulus (Lee, Hoffmann)", "Pa", 1.8e9, 1e7, 5e9, low_open=True,
                         display="GPa")
    lee_a1: float = param("Lee coefficient a1", "", 0.5, 0.0, 10.0, low_open=True)
    lee_a2: float = param("Lee coefficient a2", "", 90.0, 0.0, 1e4, low_open=True)
    lee_a3: float = param("Lee coefficient a3", "", 3.0, 1.0, 100.0, low_open=True)
    lee_p_max: float = param("Lee reference pressure p_max", "Pa", 2.8e7, 0.0, 1e9, low_open=True, display="bar")
    air_fraction: float = param("Free-air volume fraction at the reference pressure ('air')", "", 0.005,
                                0.0, 0.5, display="%")
    air_reference_pressure: float = param("Absolute pressure where the air fraction holds", "Pa", 101325.0,
                                          1e3, 1e8, display="bar")
    polytropic_exponent: float = param("Polytropic exponent of the air", "", 1.4, 1.0, 1.67)
    vapour_pressure: float = param("Absolute vapour/cavitation pressure", "Pa", 2000.0, 0.0, 1e5, display="bar")
    cavitation_width: float = param("Pressure band above the vapour pressure where the bulk modulus collapses",
                                    "Pa", 5e4, 1.0, 1e6, display="bar")
    #: Factor on E'(p) of every bulk-modulus model: the robustness corners of design.robustness
    #: (servo_design.analysis.robust) set it; not a config key, so not a declared parameter.
    bulk_modulus_scale: float = field(default=1.0, metadata={"internal": True})

    def bulk_modulus_args(self) -> tuple[int, float, float, float, float, float]:
        """Model id and its four coefficients, as the plant kernel expects them."""
        m = BULK_MODELS.index(self.bulk_modulus_model)
        if self.bulk_modulus_model == "lee":
            return m, self.lee_a1, self.lee_a2, self.lee_a3, self.E_max, self.lee_p_max
        if self.bulk_modulus_model == "hoffmann":
            return m, self.E_max, 0.0, 0.0, 0.0, 0.0
        if self.bulk_modulus_model == "eggerth":
            k1, k2, lam = _fluid.eggerth_coefficients(self.temperature)
            return m, k1, k2, lam, 1.0e6, 1.0e5
        if self.bulk_modulus_model == "air":
            return m, self.bulk_modulus, self.air_fraction, self.polytropic_exponent, self.air_reference_pressure, 0.0
        return m, self.bulk_modulus, 0.0, 0.0, 0.0, 0.0


#: Named oils. ISO 3448 fixes the kinematic viscosity at 40 degC (VG 32: 32 mm^2/s,
#: VG 46: 46 mm^2/s). Densities at 15 degC and isentropic bulk moduli are typical
#: datasheet values for HLP mineral oils (e.g. Shell Tellus S2 MX 32/46 data sheet:
#: 0.872/0.879 kg/l), and Lee's E_max = 18000 bar (thesis eq. 3.1.12).
OILS: dict[str, dict[str, float]] = {
    "ISO VG 32": {"density": 872.0, "kinematic_viscosity": 32e-6, "E_max": 1.8e9, "bulk_modulus": 1.6e9},
    "ISO VG 46": {"density": 879.0, "kinematic_viscosity": 46e-6, "E_max": 1.8e9, "bulk_modulus": 1.6e9},
    "ISO VG 68": {"density": 882.0, "kinematic_viscosity": 68e-6, "E_max": 1.8e9, "bulk_modulus": 1.6e9},
}


@dataclass(frozen=True)
class Supply(Component):
    """Ideal power supply (constant pressures)."""

    pressure: float = param("Supply pressure p_s (gauge)", "Pa", 2.1e7, 0.0, 1e9, low_open=True, display="bar")
    tank_pressure: float = param("Tank pressure p_T (gauge)", "Pa", 1e5, -1e5, 1e8, display="bar")

    def __post_init__(self):
        super().__post_init__()
        if self.pressure <= self.tank_pressure:
            raise ValueError(f"Supply.pressure = {self.pressure:g} Pa: expected > tank_pressure = {self.tank_pressure:g} Pa")


@dataclass(frozen=True)
class Valve(Component):
    """4/3 servo valve, sized from the catalogue rating (flow per land)."""

    rated_flow: float = param("Rated flow Q_N per land at full command", "m^3/s", 40.0 / 60000.0, 0.0, 1.0,
                              low_open=True, display="l/min")
    rated_pressure_drop: float = param("Rated pressure drop per land", "Pa", 3.5e6, 0.0, 1e8, low_open=True,
                                       display="bar")
    natural_frequency: float = param("Spool natural frequency (90 deg phase)", "Hz", 80.0, 0.0, 1e4,
                                     low_open=True, display="Hz")
    damping: float = param("Spool damping ratio D_v", "", 0.7, 0.0, 10.0, low_open=True)
    gain: float = param("Spool gain K_v (normalised)", "", 1.0, 0.0, 10.0, low_open=True)
    lap: float = param("Lap as a fraction of spool stroke (+ overlap, - underlap)", "", 0.0, -1.0, 1.0,
                       low_open=True, high_open=True, display="%")
    hysteresis: float = param("Hysteresis f_hs as a fraction of stroke", "", 0.0, 0.0, 0.5, display="%")
    edge_factors: tuple = param("Coefficient factors of edges P-A, A-T, P-B, B-T (1 = nominal)", "",
                                (1.0, 1.0, 1.0, 1.0), 0.0, 10.0)
    transition_pressure: float = param("Laminar-turbulent transition pressure of the orifices", "Pa", 1e4,
                                       1.0, 1e6, display="bar")
    opening_smoothing: float = param("Smoothing width of the edge openings", "", 1e-3, 1e-9, 0.1,
                                     display="%")
    hysteresis_smoothing: float = param("Spool velocity scale of the smoothed hysteresis sign", "1/s", 1.0,
                                        1e-3, 1e4)

    def __post_init__(self):
        super().__post_init__()
        if len(self.edge_factors) != 4:
            raise ValueError(f"Valve.edge_factors = {self.edge_factors!r}: expected 4 values")

    @classmethod
    def from_rating(cls, rated_flow: float, rated_pressure_drop: float, **kw) -> "Valve":
        """Datasheet constructor: ``Q_N`` [m^3/s] at ``dp_N`` [Pa] per land, as catalogues state it."""
        return cls(rated_flow=rated_flow, rated_pressure_drop=rated_pressure_drop, **kw)

    @classmethod
    def from_geometry(cls, spool_diameter: float, spool_stroke: float, discharge_coefficient: float = 0.611,
                      density: float = 870.0, rated_pressure_drop: float = 3.5e6, **kw) -> "Valve":
        """Geometric constructor, eq. 3.3.7: a full circumferential port of ``d_v`` [m], stroke [m]."""
        q = _valve.rated_flow_geometric(spool_diameter, spool_stroke, discharge_coefficient, density,
                                        rated_pressure_drop)
        return cls(rated_flow=float(q), rated_pressure_drop=rated_pressure_drop, **kw)


#: Example valves (catalogue values as stated per land; see configs/ for sources).
VALVES: dict[str, dict[str, float]] = {
    "servo-40": {"rated_flow": 40.0 / 60000.0, "rated_pressure_drop": 3.5e6, "natural_frequency": 80.0,
                 "damping": 0.7},
    "servo-10-hr": {"rated_flow": 10.0 / 60000.0, "rated_pressure_drop": 3.5e6, "natural_frequency": 250.0,
                    "damping": 0.7},
    "prop-100": {"rated_flow": 100.0 / 60000.0, "rated_pressure_drop": 3.5e6, "natural_frequency": 40.0,
                 "damping": 0.8},
}

CYLINDER_TYPES = ("differential", "symmetric")


@dataclass(frozen=True)
class Cylinder(Component):
    """Hydraulic cylinder with dead volumes, leakage and end stops."""

    type: str = param("Cylinder type: differential (single rod) or symmetric (double rod)", "",
                      "differential", choices=CYLINDER_TYPES)
    bore: float = param("Piston (bore) diameter D", "m", 0.063, 0.0, 5.0, low_open=True, display="mm")
    rod: float = param("Rod diameter d", "m", 0.036, 0.0, 5.0, low_open=True, display="mm")
    stroke: float = param("Stroke", "m", 0.5, 0.0, 50.0, low_open=True, display="mm")
    dead_volume_a: float = param("Dead volume of chamber A at the retracted end (without lines)", "m^3",
                                 2e-4, 0.0, 10.0, display="l")
    dead_volume_b: float = param("Dead volume of chamber B at the extended end (without lines)", "m^3",
                                 2e-4, 0.0, 10.0, display="l")
    internal_leakage: float = param("Internal (A to B) leakage coefficient", "m^3/(s*Pa)", 0.0, 0.0, 1e-9,
                                    display="l/min/bar")
    external_leakage_a: float = param("External leakage coefficient of chamber A (to drain)", "m^3/(s*Pa)",
                                      0.0, 0.0, 1e-9, display="l/min/bar")
    external_leakage_b: float = param("External leakage coefficient of chamber B (to drain)", "m^3/(s*Pa)",
                                      0.0, 0.0, 1e-9, display="l/min/bar")
    piston_mass: float = param("Mass of piston and rod", "kg", 0.0, 0.0, 1e6, display="kg")
    end_stop_stiffness: float = param("End-stop contact stiffness", "N/m", 1e9, 0.0, 1e13, low_open=True)
    end_stop_damping: float = param("End-stop contact damping", "N*s/m", 1e6, 0.0, 1e10)
    end_stop_width: float = param("End-stop contact transition width", "m", 1e-5, 1e-9, 1e-2,
                                  display="mm")

    def __post_init__(self):
        super().__post_init__()
        if self.rod >= self.bore:
            raise ValueError(f"Cylinder.rod = {self.rod:g} m: expected < bore = {self.bore:g} m")


LINE_MODELS = ("auto", "lumped", "distributed")


@dataclass(frozen=True)
class Line(Component):
    """A hydraulic line: lumped into the volume it joins, or segmented (docs/model_extended.md)."""

    length: float = param("Line length", "m", 0.5, 0.0, 1000.0, display="m")
    diameter: float = param("Inner diameter", "m", 0.01, 0.0, 1.0, low_open=True, display="mm")
    model: str = param("Line model: auto (distributed where the lumping rule l < c/(10 f_max) fails), "
                       "lumped or distributed", "", "auto", choices=LINE_MODELS)
    segments: int = param("Number of segments of a distributed line (0: from the lumping rule per segment)",
                          "", 0, 0, 200)
    friction: str = param("Friction of a distributed line: steady (Hagen-Poiseuille) or first_mode (the laminar "
                          "resistance at the line's quarter-wave frequency, which damps that mode as the exact "
                          "line does)", "", "steady", choices=("steady", "first_mode"))


@dataclass(frozen=True)
class Environment(Component):
    """What the piston rod pushes on: a linear spring and damper (test specimen, press tool).

    ``F_L = k_e (x_p - x_e) + c_e v_p`` opposes extension; F_L is what a load cell
    in the rod reads. Zero stiffness and damping: no environment.
    """

    stiffness: float = param("Environment stiffness k_e", "N/m", 0.0, 0.0, 1e12, display="kN/mm")
    damping: float = param("Environment damping c_e", "N*s/m", 0.0, 0.0, 1e10, display="N*s/m")
    position: float = param("Piston position where the environment force is zero x_e", "m", 0.0, -50.0, 50.0,
                            display="mm")


@dataclass(frozen=True)
class Motor(Component):
    """Hydraulic motor (rotary actuator), mapped onto the chamber equations of a symmetric cylinder.

    The state x_p is the shaft angle [rad], v_p the speed [rad/s]; A_A = A_B = D / (2 pi).
    """

    displacement: float = param("Displacement per revolution D", "m^3", 10e-6, 0.0, 1e-1, low_open=True,
                                display="cm^3")
    inertia: float = param("Moment of inertia of motor and load", "kg*m^2", 0.05, 0.0, 1e6, low_open=True,
                           display="kg*m^2")
    volume_a: float = param("Oil volume of port A side (motor half, ports), without lines", "m^3", 5e-5, 0.0,
                            10.0, display="l")
    volume_b: float = param("Oil volume of port B side, without lines", "m^3", 5e-5, 0.0, 10.0, display="l")
    internal_leakage: float = param("Cross-port leakage coefficient C_im", "m^3/(s*Pa)", 0.0, 0.0, 1e-9,
                                    display="l/min/bar")
    external_leakage: float = param("External (drain) leakage coefficient of each side C_em", "m^3/(s*Pa)", 0.0,
                                    0.0, 1e-9, display="l/min/bar")
    viscous_torque: float = param("Viscous friction coefficient B_m", "N*m*s", 0.01, 0.0, 1e6)
    coulomb_torque: float = param("Coulomb friction torque", "N*m", 0.5, 0.0, 1e6)
    static_torque: float = param("Static excess torque (break-away = coulomb + static)", "N*m", 0.2, 0.0, 1e6)
    stribeck_speed: float = param("Stribeck speed", "1/s", 0.5, 1e-6, 1e3)
    smoothing_speed: float = param("Width of the smooth sign tanh(w / w_e)", "1/s", 0.01, 1e-7, 10.0)
    load_torque: float = param("Constant load torque (positive opposes positive rotation)", "N*m", 0.0, -1e7,
                               1e7)


POWER_UNITS = ("ideal", "fixed_pump", "compensated_pump")


@dataclass(frozen=True)
class PowerUnit(Component):
    """Power unit: ideal constant supply, or a pump with relief valve and gas accumulator (supply a state).

    ``fixed_pump``: constant flow, direct relief valve (cracking pressure, gradient);
    ``compensated_pump``: pressure-compensated variable pump that destrokes over
    ``compensator_band`` below ``supply.pressure`` (the relief valve still guards).
    """

    type: str = param("Power unit model", "", "ideal", choices=POWER_UNITS)
    pump_flow: float = param("Pump flow (fixed pump) or maximum flow (compensated pump)", "m^3/s", 60.0 / 60000.0,
                             0.0, 10.0, low_open=True, display="l/min")
    relief_pressure: float = param("Relief valve cracking pressure", "Pa", 2.3e7, 0.0, 1e9, low_open=True,
                                   display="bar")
    relief_gradient: float = param("Relief valve pressure-flow gradient above cracking", "m^3/(s*Pa)",
                                   (60.0 / 60000.0) / 1e6, 0.0, 1e-3, low_open=True, display="l/min/bar")
    compensator_band: float = param("Pressure band over which the compensator destrokes the pump", "Pa", 5e5,
                                    1e3, 1e8, display="bar")
    node_volume: float = param("Oil volume of the supply node (pump outlet, manifold, hose)", "m^3", 1e-3,
                               0.0, 100.0, low_open=True, display="l")
    accumulator_volume: float = param("Accumulator gas volume at pre-charge (0: no accumulator)", "m^3", 0.0,
                                      0.0, 100.0, display="l")
    accumulator_precharge: float = param("Accumulator gas pre-charge pressure (gauge)", "Pa", 1.4e7, 0.0, 1e9,
                                         low_open=True, display="bar")
    polytropic_exponent: float = param("Polytropic exponent of the gas (1 isothermal, 1.4 adiabatic N2)", "",
                                       1.4, 1.0, 1.67)
    smoothing_pressure: float = param("Smoothing width of relief cracking and pre-charge corners", "Pa", 1e4,
                                      1.0, 1e6, display="bar")


@dataclass(frozen=True)
class Load(Component):
    """Moving load."""

    mass: float = param("Moving mass of the load (piston and rod included unless given separately)", "kg",
                        500.0, 0.0, 1e7, low_open=True, display="kg")
    force: float = param("Constant external force F_ext (positive opposes extension)", "N", 0.0, -1e9, 1e9,
                         display="kN")


@dataclass(frozen=True)
class Friction(Component):
    """Stribeck friction of piston and load guide (eq. 4.3.18)."""

    viscous: float = param("Viscous coefficient sigma", "N*s/m", 2000.0, 0.0, 1e9, display="N*s/m")
    coulomb: float = param("Coulomb force F_c0", "N", 300.0, 0.0, 1e8, display="N")
    static: float = param("Static excess force F_s0 (break-away = F_c0 + F_s0)", "N", 200.0, 0.0, 1e8,
                          display="N")
    stribeck_velocity: float = param("Stribeck velocity c_s", "m/s", 0.01, 1e-6, 10.0,
                                     display="mm/s")
    smoothing_velocity: float = param("Width of the smooth sign tanh(v / v_e)", "m/s", 1e-3, 1e-7, 1.0,
                                      display="mm/s")


@dataclass(frozen=True)
class Options(Component):
    """Model options."""

    include_oil_mass: bool = param("Add the oil mass in chambers and lines to the moving mass (4.3.22)", "",
                                   True, choices=(True, False))
    min_volume: float = param("Floor on a chamber volume (guards against a vanishing dead volume)", "m^3",
                              1e-7, 0.0, 1e-3, low_open=True, display="l")


COMPONENTS = {"fluid": Fluid, "supply": Supply, "valve": Valve, "cylinder": Cylinder, "load": Load,
              "friction": Friction, "options": Options, "environment": Environment, "motor": Motor,
              "power_unit": PowerUnit}
