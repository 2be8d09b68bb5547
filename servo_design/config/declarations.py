"""Declarations of the keys that are not component parameters.

Design, specs, robustness, sensor, scenarios, simulation and identification keys in the ParamSpec
form of servo_design.components, and the key tables the schema and the resolved config share.
"""
from __future__ import annotations

from ..components import ParamSpec


FLUID_KEYS = {"temperature": "temperature", "density": "density", "kinematic_viscosity": "kinematic_viscosity",
              "vapour_pressure": "vapour_pressure", "cavitation_width": "cavitation_width"}
BULK_KEYS = {"model": "bulk_modulus_model", "value": "bulk_modulus", "E_max": "E_max", "a1": "lee_a1",
             "a2": "lee_a2", "a3": "lee_a3", "p_max": "lee_p_max", "air_fraction": "air_fraction",
             "reference_pressure": "air_reference_pressure", "polytropic_exponent": "polytropic_exponent"}
#: Values a config must state: they define the system (no sensible default).
REQUIRED = {"supply": ("pressure",), "cylinder": ("bore", "rod", "stroke"), "load": ("mass",)}

# Declarations of the non-component parameters, in the same ParamSpec form.
DESIGN_PARAMS = {
    "sample_time": ParamSpec("Controller sample time", "s", 1e-3, 0.0, 1.0, low_open=True, display="ms"),
}
SPEC_PARAMS = {
    "phase_margin": ParamSpec("Least phase margin of the loop (Skogestad & Postlethwaite: > 30 deg; 45-60 "
                              "common)", "deg", 45.0, 0.0, 90.0, high_open=True, display="deg"),
    "gain_margin": ParamSpec("Least gain margin (> 6 dB, i.e. a factor 2, is the usual rule)", "dB", 6.0, 0.0,
                             60.0, display="dB"),
    "bandwidth": ParamSpec("Least closed-loop bandwidth (-3 dB of the reference response); none: no demand",
                           "Hz", None, 0.0, 1e4, low_open=True, display="Hz"),
    "crossover": ParamSpec("Least open-loop gain crossover frequency; none: no demand", "Hz", None, 0.0, 1e4,
                           low_open=True, display="Hz"),
    "overshoot": ParamSpec("Largest step overshoot", "", 0.05, 0.0, 1.0, display="%"),
    "settling_time": ParamSpec("Largest 2 % settling time of a step; none: no demand", "s", None, 0.0, 100.0,
                               low_open=True, display="s"),
    "sensitivity_peak": ParamSpec("Largest peak of the sensitivity |S| (Ms < 2 is the usual rule)", "", 2.0,
                                  1.0, 100.0),
    "steady_state_error": ParamSpec("Largest error at the end of a nonlinear step, as a fraction of the step size "
                                    "(default: the 2 % settling band)", "", 0.02, 0.0, 1.0, display="%"),
    "load_step_deviation": ParamSpec("Largest peak deviation of the controlled signal after a nonlinear load step, "
                                     "a plain number in the SI unit of the loop's signal (m; m/s, rad/s for a "
                                     "motor's speed; N; Pa); none: no demand", "", None, 0.0, 1e12, low_open=True),
    "load_step_recovery": ParamSpec("Longest time from a nonlinear load step until the deviation stays within the "
                                    "recovery band (load_step_recovery_band); none: the settling_time spec (no "
                                    "demand if that is none)", "s", None, 0.0, 100.0, low_open=True, display="s"),
    "load_step_recovery_band": ParamSpec("Recovery band of a nonlinear load step, as a fraction of its peak "
                                         "deviation (recovered once the deviation stays within it)", "", 0.1, 0.0,
                                         1.0, low_open=True, high_open=True, display="%"),
    "valve_command_limit": ParamSpec("Largest valve command |u_v| the step may demand", "", 1.0, 0.0, 1.0,
                                     low_open=True, display="%"),
}
#: ``design.robustness``: the box of plant variations whose corners every design must also pass
#: (servo_design.analysis.robust); 0 leaves a parameter out.
ROBUSTNESS_PARAMS = {
    "bulk_modulus": ParamSpec("Relative variation of the effective bulk modulus E'(p), in every bulk-modulus "
                              "model (corners E' x (1 -+ x))", "", 0.3, 0.0, 0.9, display="%"),
    "mass": ParamSpec("Relative variation of the moving mass (a motor: its inertia)", "", 0.2, 0.0, 0.9,
                      display="%"),
    "valve_frequency": ParamSpec("Relative variation of the valve's natural frequency", "", 0.2, 0.0, 0.9,
                                 display="%"),
}
SENSOR_PARAMS = {
    "position_noise": ParamSpec("Standard deviation of the position measurement noise", "m", 0.0, 0.0, 0.1,
                                display="um"),
    "position_resolution": ParamSpec("Quantization step of the position sensor (0: none)", "m", 0.0, 0.0, 0.1,
                                     display="um"),
    "pressure_noise": ParamSpec("Standard deviation of the pressure measurement noise", "Pa", 0.0, 0.0, 1e7,
                                display="bar"),
    "velocity_noise": ParamSpec("Standard deviation of the velocity measurement noise", "m/s", 0.0, 0.0, 10.0,
                                display="mm/s"),
}
_T0 = ParamSpec("Time of the step or start of the signal", "s", None, 0.0, 1e3, display="s")
_DUR = ParamSpec("Simulated time", "s", None, 0.0, 1e3, low_open=True, display="s")
_POS = ParamSpec("Initial piston position (default: each grid position)", "m", None, 0.0, 50.0, display="mm")
#: Verification scenarios: type -> {key: (ParamSpec, required)}. Values go to simulate.make_scenario.
SCENARIOS: dict[str, dict[str, tuple[ParamSpec, bool]]] = {
    "step": {"size": (ParamSpec("Position step of the reference", "m", None, -50.0, 50.0, display="mm"), True),
             "time": (_T0, False), "duration": (_DUR, False), "position": (_POS, False)},
    "load_step": {"force": (ParamSpec("Step of the external force (positive opposes extension)", "N", None,
                                      -1e9, 1e9, display="kN"), True),
                  "time": (_T0, False), "duration": (_DUR, False), "position": (_POS, False)},
    "ramp": {"velocity": (ParamSpec("Reference velocity", "m/s", None, -100.0, 100.0, display="mm/s"), True),
             "distance": (ParamSpec("Travel of the ramp", "m", None, -50.0, 50.0, display="mm"), True),
             "time": (_T0, False), "duration": (_DUR, False), "position": (_POS, False)},
    "sine": {"amplitude": (ParamSpec("Amplitude of the position reference", "m", None, 0.0, 50.0,
                                     low_open=True, display="mm"), True),
             "frequency": (ParamSpec("Frequency of the reference", "Hz", None, 0.0, 1e4, low_open=True,
                                     display="Hz"), True),
             "time": (_T0, False), "duration": (_DUR, False), "position": (_POS, False)},
    "velocity_step": {"size": (ParamSpec("Step of the velocity reference (cylinder velocity loops)", "m/s", None,
                                         -100.0, 100.0, display="mm/s"), True),
                      "time": (_T0, False), "duration": (_DUR, False), "position": (_POS, False)},
    "speed_step": {"size": (ParamSpec("Step of the shaft-speed reference (motor velocity loops)", "1/s", None,
                                      -1e4, 1e4, display="rpm"), True),
                   "time": (_T0, False), "duration": (_DUR, False)},
    "force_step": {"size": (ParamSpec("Step of the force reference (force loops: F_L, or A_A p_L)", "N", None,
                                      -1e9, 1e9, display="kN"), True),
                   "time": (_T0, False), "duration": (_DUR, False), "position": (_POS, False)},
    "pressure_step": {"size": (ParamSpec("Step of the load-pressure reference (pressure loops)", "Pa", None,
                                         -1e9, 1e9, display="bar"), True),
                      "time": (_T0, False), "duration": (_DUR, False), "position": (_POS, False)},
    "hold": {"duration": (_DUR, False), "position": (_POS, False)},
    "end_stop": {"overtravel": (ParamSpec("Command beyond the stroke end", "m", 0.02, 0.0, 50.0, low_open=True,
                                          display="mm"), False),
                 "direction": (ParamSpec("Stroke end to run into", "", "extend", choices=("extend", "retract")),
                               False),
                 "duration": (_DUR, False), "position": (_POS, False)},
}
CONTROLLERS = ("pid", "pi", "p", "lqi", "lqr", "state_feedback")
LINE_SIDES = ("a", "b", "p", "t")
#: Loop -> the signal it controls, the default design.measured (servo_design.design.specs.LOOPS,
#: kept here so that reading a config needs no design package; tests/test_config.py holds them equal).
LOOP_SIGNALS = {"position": "x_p", "velocity": "v_p", "force": "F_L", "pressure": "p_L"}
#: Signals that may carry a loop's controlled quantity (force: the load cell F_L, or p_L as the simpler variant).
LOOP_FEEDBACK = {"position": ("x_p",), "velocity": ("v_p",), "force": ("F_L", "p_L"), "pressure": ("p_L",)}
#: The step scenario type of each loop (the reference is in the loop's signal).
LOOP_STEP = {"position": "step", "velocity": "velocity_step", "force": "force_step", "pressure": "pressure_step"}
LOOPS = tuple(LOOP_SIGNALS)
MEASURED = ("x_p", "v_p", "p_A", "p_B", "p_L", "x_v", "v_v", "F_L")
FORMATS = ("html", "pdf")

SCENARIOS["chirp"] = {
    "amplitude": (ParamSpec("Amplitude of the position reference", "m", None, 0.0, 50.0, low_open=True,
                            display="mm"), True),
    "f0": (ParamSpec("Frequency at the start of the sweep", "Hz", None, 0.0, 1e4, low_open=True, display="Hz"),
           True),
    "f1": (ParamSpec("Frequency at the end of the sweep (linear in time)", "Hz", None, 0.0, 1e4, low_open=True,
                     display="Hz"), True),
    "duration": (ParamSpec("Sweep time from f0 to f1 (the whole run)", "s", None, 0.0, 1e3, low_open=True,
                           display="s"), True),
    "position": (_POS, False)}
#: ``simulation.initial``: the start of ``servo-design simulate`` (each key alone overrides the trimmed rest).
SIMULATION_INITIAL = {
    "x_p": ParamSpec("Initial piston position (default: the reference's first value in a position loop, else "
                     "mid-stroke)", "m", None, 0.0, 50.0, display="mm"),
    "p_A": ParamSpec("Initial pressure in chamber A, gauge (default: the trimmed rest at x_p)", "Pa", None, -1e5,
                     1e9, display="bar"),
    "p_B": ParamSpec("Initial pressure in chamber B, gauge (default: the trimmed rest at x_p)", "Pa", None, -1e5,
                     1e9, display="bar"),
}

#: Sections whose numeric keys are plant parameters (what ``identification.parameters`` may name).
PLANT_SECTIONS = ("fluid", "supply", "valve", "cylinder", "lines", "load", "friction", "motor", "environment",
                  "power_unit", "options")
#: Measured signals of an identification experiment -> SI unit and display unit.
ID_SIGNALS = {"x_p": ("m", "um", 0.1), "v_p": ("m/s", "mm/s", 10.0), "p_A": ("Pa", "bar", 1e7),
              "p_B": ("Pa", "bar", 1e7), "p_S": ("Pa", "bar", 1e7)}
IDENTIFICATION_NOISE = {s: ParamSpec(f"Standard deviation of the measurement noise of {s} (default: estimated "
                                     "from each file's second differences)", u, None, 0.0, hi, low_open=True,
                                     display=d) for s, (u, d, hi) in ID_SIGNALS.items()}
IDENTIFICATION_WEIGHTS = {s: ParamSpec(f"Extra weight of {s} in the fit, multiplying 1/noise (0: not fitted)", "",
                                       1.0, 0.0, 1e6) for s in ID_SIGNALS}
INTERVAL_METHODS = ("profile", "bootstrap", "jacobian")
IDENTIFICATION_PARAMS = {
    "intervals": ParamSpec("How the recommended 95 % intervals (ci95) are made: profile likelihood, residual "
                           "bootstrap, or the Jacobian (linearized) alone", "", "profile", choices=INTERVAL_METHODS),
    "bootstrap_samples": ParamSpec("Refits of the residual bootstrap", "", 40, 5, 10000),
    "segments": ParamSpec("Multiple shooting: segments per experiment, each with its own initial state (1: "
                          "single shooting)", "", 1, 1, 100),
    "max_evaluations": ParamSpec("Most simulations of the fit (least_squares max_nfev per parameter set)", "",
                                 200, 5, 100000),
}

#: fluid.bulk_modulus keys -> the bulk-modulus models that read them (Fluid.bulk_modulus_args).
BULK_KEY_MODELS = {"value": ("constant", "air"), "E_max": ("lee", "hoffmann"), "a1": ("lee",), "a2": ("lee",),
                   "a3": ("lee",), "p_max": ("lee",), "air_fraction": ("air",), "reference_pressure": ("air",),
                   "polytropic_exponent": ("air",)}
