"""Config layer: unit parsing, resolution to SI, derived figures, reading limits, fuzzing.

References are independent of the code under test: closed-form areas and
volumes, unit factors by hand (1 l/min = 1/60000 m^3/s, 1 bar = 1e5 Pa),
numpy's linspace for the grid, and the omega_h formula written out here.
"""
from __future__ import annotations

import copy
import hashlib
import json
import math
import os
from pathlib import Path

import numpy as np
import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from servo_design import components as comp
from servo_design.config import (ConfigError, RunConfig, load_config, load_config_text, parse_config,
                                 parse_quantity, schema_rows)

ROOT = Path(__file__).resolve().parent.parent
EXAMPLES = sorted((ROOT / "servo_design" / "examples").glob("*.yaml"))
INDUSTRIAL = ROOT / "configs" / "industrial-63-36.yaml"
BASE = yaml.safe_load(INDUSTRIAL.read_text())


# --- quantities ---------------------------------------------------------------
@pytest.mark.parametrize("text, unit, expected", [
    ("63 mm", "m", 0.063),
    ("63mm", "m", 0.063),
    ("40 l/min", "m^3/s", 40e-3 / 60),
    ("210 bar", "Pa", 210e5),
    ("1.4 GPa", "Pa", 1.4e9),
    ("80 Hz", "Hz", 80.0),
    ("0.5 l/min/bar", "m^3/(s*Pa)", 0.5e-3 / 60 / 1e5),
    ("2000 N*s/m", "N*s/m", 2000.0),
    ("10 mm/s", "m/s", 0.01),
    ("5 %", "", 0.05),
    ("0 %", "", 0.0),
    ("60 deg", "deg", 60.0),
    ("1 rad", "deg", 180.0 / math.pi),
    ("6 dB", "dB", 6.0),      # pint would give the power ratio 10**0.6
    ("-3 dB", "dB", -3.0),
    ("40 degC", "degC", 40.0),
    ("300 K", "degC", 26.85),
    ("1 ms", "s", 1e-3),
    ("0.2 l", "m^3", 2e-4),
    ("5 kN", "N", 5000.0),
    ("1e-3", "s", 1e-3),       # YAML 1.1 reads 1e-3 as a string: taken in SI
    (12, "m", 12.0),
    (0.5, "", 0.5),
])
def test_parse_quantity(text, unit, expected):
    assert parse_quantity(text, unit) == pytest.approx(expected, rel=1e-12, abs=1e-15)


def test_unit_noise_is_dropped():
    # 36 mm -> 0.036 exactly as written, not 0.036000000000000004
    assert parse_quantity("36 mm", "m") == 0.036


def test_loop_signals_are_the_design_loops():
    """The config's loop table is the design's (kept apart so that reading a config loads no design)."""
    from servo_design.config import LOOP_SIGNALS
    from servo_design.design.specs import LOOPS, DesignSpecs, controlled_signal
    assert LOOP_SIGNALS == LOOPS
    assert controlled_signal("force", ("p_L",)) == "p_L"
    assert controlled_signal("force", ("F_L", "p_L")) == "F_L"
    for loop, sig in LOOPS.items():
        assert DesignSpecs(loop=loop, measured=(sig,)).controlled == controlled_signal(loop, (sig,)) == sig


# --- the example configs ------------------------------------------------------
def test_examples_are_the_configs():
    """configs/*.yaml are byte copies of the packaged examples (init writes the latter)."""
    assert {p.name for p in EXAMPLES} >= {"industrial-63-36.yaml", "symmetric-high-response.yaml",
                                          "heavy-load.yaml"}
    for p in EXAMPLES:
        assert (ROOT / "configs" / p.name).read_bytes() == p.read_bytes()


@pytest.mark.parametrize("path", EXAMPLES, ids=[p.stem for p in EXAMPLES])
def test_examples_load_and_are_commented(path):
    cfg = load_config(path)
    assert cfg.name == path.stem
    text = path.read_text()
    assert "Sources of the values" in text and text.count("#") > 20
    n, k = cfg.grid_shape
    assert n * k <= 15      # the full run must stay fast
    assert cfg.warnings == []
    assert cfg.config_sha256 == hashlib.sha256(path.read_bytes()).hexdigest()


def test_industrial_resolved_values():
    cfg = load_config(INDUSTRIAL)
    c = cfg.components
    assert (c["cylinder"].bore, c["cylinder"].rod, c["cylinder"].stroke) == (0.063, 0.036, 0.5)
    assert c["valve"].rated_flow == pytest.approx(40 / 60000, rel=1e-14)
    assert c["valve"].rated_pressure_drop == 35e5
    assert c["supply"].pressure == 210e5 and c["supply"].tank_pressure == 1e5
    assert c["load"].mass == 500.0
    assert c["fluid"].bulk_modulus_model == "lee"
    # ISO VG 46 from the named-oil table
    assert c["fluid"].density == comp.OILS["ISO VG 46"]["density"]
    assert c["fluid"].kinematic_viscosity == 46e-6
    np.testing.assert_allclose(cfg.grid_positions, np.linspace(0.05, 0.45, 5), rtol=1e-14)
    np.testing.assert_allclose(cfg.grid_load_pressures, [-50e5, 25e5, 100e5], rtol=1e-14)
    assert cfg.grid_load_forces is None
    assert cfg.controllers == ["pid"]
    assert cfg.scenarios == [{"type": "step", "size": 0.005}, {"type": "load_step", "force": 5000.0}]
    assert cfg.report_formats == ["html", "pdf"]
    assert cfg.detail_points == "corners"
    assert cfg.detail_pairs == [(0, 0), (0, 2), (4, 0), (4, 2)]
    d = cfg.design
    assert d["sample_time"] == 1e-3 and d["loop"] == "position" and d["measured"] == ("x_p", "p_A", "p_B")
    assert d["specs"]["phase_margin"] == 60.0 and d["specs"]["gain_margin"] == 6.0
    assert d["specs"]["overshoot"] == 0.05 and d["specs"]["bandwidth"] == 3.0
    assert d["specs"]["settling_time"] == 0.3 and d["specs"]["crossover"] is None


def test_build_plant_matches_direct_construction():
    from servo_design.plant import HydraulicServoPlant, Lines
    cfg = load_config(INDUSTRIAL)
    p = cfg.build_plant()
    ref = HydraulicServoPlant(
        fluid=comp.Fluid(density=879.0, kinematic_viscosity=46e-6, E_max=1.8e9, bulk_modulus=1.6e9,
                         temperature=40.0, bulk_modulus_model="lee"),
        supply=comp.Supply(pressure=210e5, tank_pressure=1e5),
        valve=comp.Valve(rated_flow=40 / 60000, rated_pressure_drop=35e5, natural_frequency=80.0, damping=0.7,
                         lap=-0.005),
        cylinder=comp.Cylinder(bore=0.063, rod=0.036, stroke=0.5, dead_volume_a=2e-4, dead_volume_b=2e-4),
        lines=Lines(a=comp.Line(0.5, 0.01), b=comp.Line(0.5, 0.01)), load=comp.Load(500.0, 0.0),
        friction=comp.Friction(viscous=2000.0, coulomb=300.0, static=200.0, stribeck_velocity=0.01),
    )
    np.testing.assert_allclose(p.theta, ref.theta, rtol=1e-12)


def test_design_specs_keywords():
    specs_mod = pytest.importorskip("servo_design.design.specs")
    s = load_config(INDUSTRIAL).design_specs()
    assert isinstance(s, specs_mod.DesignSpecs)
    assert (s.loop, s.measured, s.phase_margin, s.gain_margin, s.bandwidth, s.overshoot, s.settling_time,
            s.sample_time) == ("position", ("x_p", "p_A", "p_B"), 60.0, 6.0, 3.0, 0.05, 0.3, 1e-3)


def test_load_step_recovery_band_spec():
    # design.specs.load_step_recovery_band: a fraction of the peak deviation, default 10 %, open at 0 and 100 %
    from servo_design.design.specs import LOAD_RECOVERY_BAND, DesignSpecs
    assert load_config(INDUSTRIAL).design_specs().load_step_recovery_band == 0.1 == LOAD_RECOVERY_BAND
    assert DesignSpecs().load_step_recovery_band == 0.1
    d = copy.deepcopy(BASE)
    d["design"]["specs"]["load_step_recovery_band"] = "20 %"
    cfg = parse_config(d)
    assert cfg.design_specs().load_step_recovery_band == 0.2
    assert cfg.resolved_parameters()["design"]["specs"]["load_step_recovery_band"] == 0.2
    for bad, text in (("0 %", "must be > 0 %"), ("100 %", "must be < 100 %"), ("2 mm", "has unit mm")):
        d["design"]["specs"]["load_step_recovery_band"] = bad
        with pytest.raises(ConfigError, match=f"design.specs.load_step_recovery_band: '?{bad}'? {text}"):
            parse_config(d)


def test_resolved_parameters_round_trip():
    """Feeding the resolved SI values back as a config resolves to the same values."""
    cfg = load_config(INDUSTRIAL)
    res = cfg.resolved_parameters()
    json.dumps(res, allow_nan=False)  # JSON-ready, finite

    def strip(d):
        return {k: strip(v) if isinstance(v, dict) else v for k, v in d.items() if v is not None}
    again = copy.deepcopy(strip(res))
    again["report"]["detail_points"] = again["report"].pop("detail_pairs")
    again2 = parse_config(again).resolved_parameters()
    res["report"]["detail_points"] = "list"
    assert again2 == res


def test_symmetric_preset_and_constant_bulk_modulus():
    cfg = load_config(ROOT / "configs" / "symmetric-high-response.yaml")
    v, f = cfg.components["valve"], cfg.components["fluid"]
    for k, val in comp.VALVES["servo-10-hr"].items():
        assert getattr(v, k) == val
    assert f.bulk_modulus_model == "constant" and f.bulk_modulus == 1.4e9
    a_a, a_b = cfg.build_plant().areas
    assert a_a == a_b == pytest.approx(math.pi / 4 * (0.04 ** 2 - 0.028 ** 2), rel=1e-12)


def test_explicit_key_overrides_preset_and_oil():
    d = copy.deepcopy(BASE)
    d["valve"] = {"preset": "prop-100", "natural_frequency": "55 Hz"}
    d["fluid"] = {"oil": "ISO VG 32", "density": "900 kg/m^3", "bulk_modulus": "1.5 GPa"}
    c = parse_config(d).components
    assert c["valve"].natural_frequency == 55.0 and c["valve"].rated_flow == comp.VALVES["prop-100"]["rated_flow"]
    assert c["fluid"].density == 900.0 and c["fluid"].kinematic_viscosity == 32e-6
    assert c["fluid"].bulk_modulus_model == "constant" and c["fluid"].bulk_modulus == 1.5e9


def test_defaults_of_optional_sections():
    d = {"name": "minimal", "supply": {"pressure": "210 bar"}, "valve": {"rated_flow": "40 l/min"},
         "cylinder": {"bore": "63 mm", "rod": "36 mm", "stroke": "500 mm"}, "load": {"mass": "500 kg"}}
    cfg = parse_config(d)
    np.testing.assert_allclose(cfg.grid_positions, np.linspace(0.05, 0.45, 5))
    assert cfg.grid_load_pressures is None and cfg.grid_load_forces is None and cfg.grid_shape == (5, 1)
    assert cfg.controllers == ["pid"] and cfg.report_formats == ["html", "pdf"]
    assert cfg.scenarios == [{"type": "step", "size": 0.01}]   # 2 % of the stroke
    assert cfg.design["sample_time"] == 1e-3 and cfg.design["specs"]["bandwidth"] is None
    assert cfg.components["valve"] == comp.Valve(rated_flow=float(f"{40 / 60000:.15g}"))
    assert cfg.description == ""


def test_grid_forms():
    d = copy.deepcopy(BASE)
    d["operating_grid"] = {"positions": "250 mm", "load_forces": {"start": "-10 kN", "stop": "10 kN", "num": 3}}
    d["report"]["detail_points"] = [[0, 2], [0, 0]]
    cfg = parse_config(d)
    assert cfg.grid_positions.tolist() == [0.25]
    assert cfg.grid_load_forces.tolist() == [-1e4, 0.0, 1e4]
    assert cfg.detail_pairs == [(0, 2), (0, 0)] and cfg.detail_points == [2, 0]


# --- derived figures against closed forms ---------------------------------------
def test_derived_figures_closed_form():
    d = copy.deepcopy(BASE)
    d["fluid"] = {"bulk_modulus": "1.4 GPa"}
    d["options"] = {"include_oil_mass": False}
    cfg = parse_config(d)
    fig = cfg.derived()
    a_a = math.pi / 4 * 0.063 ** 2
    a_b = a_a - math.pi / 4 * 0.036 ** 2
    assert fig["area_a_m2"] == pytest.approx(a_a, rel=1e-12)
    assert fig["alpha"] == pytest.approx(1 - (36 / 63) ** 2, rel=1e-12)
    v_line = math.pi / 4 * 0.01 ** 2 * 0.5
    v0 = 2e-4 + v_line
    x = np.linspace(0, 0.5, 201)
    e = 1.4e9
    w2 = (a_a ** 2 * e / (v0 + a_a * x) + a_b ** 2 * e / (v0 + a_b * (0.5 - x))) / 500.0
    f = np.sqrt(w2) / (2 * math.pi)
    assert fig["f_h_min_hz"] == pytest.approx(f.min(), rel=1e-9)
    assert fig["f_h_min_position_m"] == pytest.approx(x[np.argmin(f)])
    assert fig["f_h_max_hz"] == pytest.approx(f.max(), rel=1e-9)
    # rest pressures: p_A + p_B = p_s + p_T with p_L = 0
    assert fig["p_A_rest_pa"] == pytest.approx(fig["alpha"] * fig["p_B_rest_pa"])
    assert fig["p_A_rest_pa"] + fig["p_B_rest_pa"] == pytest.approx(211e5)
    # pipeline rule, eq. 4.3.19: c = sqrt(E/rho), f_max = max(f_h, f_valve) = 80 Hz
    c = math.sqrt(e / 870.0)
    assert fig["wave_speed_m_s"] == pytest.approx(c, rel=1e-12)
    assert fig["line_a_limit_m"] == pytest.approx(c / 800.0, rel=1e-12)
    # no-load velocity from the flow balance over both lands (differential cylinder):
    # extending Q_N/sqrt(dp_N) sqrt((p_s - alpha p_T)/(1 + alpha^3)) / A_A
    al = fig["alpha"]
    assert fig["v_max_extend"] == pytest.approx(
        40 / 60000 / math.sqrt(35e5) * math.sqrt((210e5 - al * 1e5) / (1 + al ** 3)) / a_a, rel=1e-12)
    assert fig["v_max_retract"] == pytest.approx(
        40 / 60000 / math.sqrt(35e5) * math.sqrt((al * 210e5 - 1e5) / (1 + al ** 3)) / a_a, rel=1e-12)


def test_warnings():
    d = copy.deepcopy(BASE)
    d["valve"]["natural_frequency"] = "20 Hz"           # < 3 x 8 Hz
    d["design"]["specs"]["bandwidth"] = "8 Hz"
    d["verification"]["scenarios"] = [{"type": "step", "size": "20 mm"}]
    d["lines"]["a"]["length"] = "5 m"      # c/(10 f_max) = 1267/(10 f_h,max) < 3 m (f_h,max > 45 Hz)
    d["lines"]["a"]["model"] = "lumped"     # (auto would model it distributed, with no warning)
    cfg = parse_config(d)
    text = "\n".join(cfg.warnings)
    assert "valve.natural_frequency: 20 Hz is below 3 x the requested bandwidth 8 Hz" in text
    # v_max = 40/60000/sqrt(35e5) sqrt((210e5 - 0.673 1e5)/(1 + 0.673^3)) / (pi/4 0.063^2) = 457.8 mm/s
    # < 2 pi 8 Hz 20 mm = 1005.3 mm/s
    assert "moves the piston at most 458 mm/s, a 20 mm step at 8 Hz bandwidth needs 1005 mm/s: the valve " \
           "saturates" in text
    assert "lines.a.length: 5 m is longer than c/(10 f_max)" in text and "but modelled lumped" in text
    assert len(cfg.warnings) == 3


def test_schema_rows_cover_every_declared_parameter():
    paths = {r[0] for r in schema_rows()}
    for section, cls in (("supply", comp.Supply), ("valve", comp.Valve), ("cylinder", comp.Cylinder),
                         ("load", comp.Load), ("friction", comp.Friction), ("options", comp.Options),
                         ("lines.a", comp.Line), ("lines.b", comp.Line)):
        for key in comp.specs(cls):
            assert f"{section}.{key}" in paths
    assert len([p for p in paths if p.startswith("fluid.")]) == len(comp.specs(comp.Fluid)) + 2  # + oil, bm


def test_minimal_config_in_the_docs_is_valid():
    text = (ROOT / "docs" / "config.md").read_text()
    block = text.split("```yaml\n", 1)[1].split("```", 1)[0]
    cfg = load_config_text(block)
    assert cfg.name == "my-axis" and cfg.components["cylinder"].bore == 0.063


def test_docs_config_md_is_up_to_date():
    from servo_design.docgen import DOC_PATH, render
    assert DOC_PATH.read_text(encoding="utf-8") == render(), "run: python -m servo_design.docgen"


# --- reading limits ----------------------------------------------------------
def test_anchors_and_aliases_are_allowed_when_small():
    text = INDUSTRIAL.read_text().replace("  a: {length: 0.5 m, diameter: 10 mm}",
                                          "  a: &line {length: 0.5 m, diameter: 10 mm}")
    text = text.replace("  b: {length: 0.5 m, diameter: 10 mm}", "  b: *line")
    cfg = load_config_text(text)
    assert cfg.components["line_b"] == cfg.components["line_a"]


def test_bytes_and_text_give_the_same_hash():
    raw = INDUSTRIAL.read_bytes()
    assert load_config_text(raw).config_sha256 == load_config_text(raw.decode()).config_sha256 \
        == hashlib.sha256(raw).hexdigest()


# --- fuzzing: the loader accepts or raises ConfigError, nothing else -----------
FUZZ_EXAMPLES = int(os.environ.get("SERVO_DESIGN_FUZZ_EXAMPLES", "300"))


def _paths(d, prefix=()):
    out = []
    if isinstance(d, dict):
        for k, v in d.items():
            out.append(prefix + (k,))
            out += _paths(v, prefix + (k,))
    elif isinstance(d, list):
        for i, v in enumerate(d):
            out.append(prefix + (i,))
            out += _paths(v, prefix + (i,))
    return out


PATHS = _paths(BASE)
UNITS = ["", "mm", "m", "bar", "Pa", "kPa", "l/min", "l", "Hz", "s", "ms", "kg", "N", "kN", "%", "deg", "dB",
         "degC", "K", "GPa", "N*s/m", "mm/s", "m^3/s/Pa", "foo", "1/s", "m/s^2", "rad", "l/min/bar", "bar/s"]
numbers = st.one_of(st.integers(-10 ** 6, 10 ** 6), st.floats(allow_nan=True, allow_infinity=True),
                    st.sampled_from([0, -1, 1e-12, 1e300, 10 ** 400]))
scalars = st.one_of(
    numbers, st.booleans(), st.none(), st.text(max_size=20),
    st.builds(lambda n, u: f"{n} {u}", numbers, st.sampled_from(UNITS)),
    st.sampled_from(["pid", "lqi", "html", "all", "corners", "step", "lee", "symmetric", "ISO VG 46",
                     "servo-40", "x_p", "position"]),
)
values = st.recursive(scalars, lambda inner: st.one_of(st.lists(inner, max_size=4),
                                                      st.dictionaries(st.text(max_size=8), inner, max_size=3)),
                      max_leaves=8)
mutation = st.tuples(st.sampled_from(["set", "delete", "insert"]), st.sampled_from(PATHS), values,
                     st.one_of(st.sampled_from(["bore", "size", "num", "type", "start", "x"]), st.text(max_size=8)))


def _apply(d, op, path, value, key):
    parent = d
    for p in path[:-1]:
        parent = parent[p]
    last = path[-1]
    if op == "set":
        parent[last] = value
    elif op == "delete":
        if isinstance(parent, list):
            parent.pop(last)
        else:
            del parent[last]
    else:
        target = parent[last]
        if isinstance(target, dict):
            target[key] = value
        elif isinstance(target, list):
            target.append(value)
        else:
            parent[last] = {key: value}


@settings(max_examples=FUZZ_EXAMPLES, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(mutation, min_size=1, max_size=3))
def test_fuzz_mutated_configs(mutations):
    d = copy.deepcopy(BASE)
    for op, path, value, key in mutations:
        try:
            _apply(d, op, path, value, key)
        except (KeyError, IndexError, TypeError):
            pass    # an earlier mutation removed the path
    try:
        cfg = parse_config(d)
    except ConfigError as e:
        msg = str(e)
        assert msg and "\n" not in msg and "Traceback" not in msg
        assert msg.startswith(e.path) or e.path == ""
    else:
        assert isinstance(cfg, RunConfig)
        json.dumps(cfg.resolved_parameters(), allow_nan=False)


@settings(max_examples=max(FUZZ_EXAMPLES // 3, 20), deadline=None)
@given(st.data())
def test_fuzz_yaml_text(data):
    """Byte-level damage of the YAML text: still accepted or one ConfigError."""
    raw = bytearray(INDUSTRIAL.read_bytes())
    for _ in range(data.draw(st.integers(1, 4))):
        i = data.draw(st.integers(0, len(raw) - 1))
        op = data.draw(st.sampled_from(["replace", "delete", "insert"]))
        b = data.draw(st.sampled_from(list(b"{}[]:,-&*!|>'\"#% \n\t0123456789.eE") + [0xff, 0x00]))
        if op == "replace":
            raw[i] = b
        elif op == "delete":
            del raw[i]
        else:
            raw.insert(i, b)
    try:
        load_config_text(bytes(raw))
    except ConfigError as e:
        assert "\n" not in str(e)


def test_loop_warnings_of_the_extended_plant():
    """A force loop with nothing to press on, and a cylinder velocity loop with a load step."""
    d = copy.deepcopy(BASE)
    d["design"].update(loop="force", measured=["p_L"])
    d["verification"]["scenarios"] = [{"type": "force_step", "size": "1 kN"}]
    text = "\n".join(parse_config(d).warnings)
    assert "a force loop on a free mass (environment.stiffness = 0)" in text
    d["environment"] = {"stiffness": "10 kN/mm", "position": "249 mm"}      # 10 kN at 250 mm
    d["operating_grid"] = {"positions": ["250 mm"]}
    assert "free mass" not in "\n".join(parse_config(d).warnings)
    d = copy.deepcopy(BASE)
    d["design"].update(loop="velocity", measured=["v_p", "p_A", "p_B"])
    d["verification"]["scenarios"] = [{"type": "velocity_step", "size": "20 mm/s"},
                                      {"type": "load_step", "force": "1 kN"}]
    assert "a velocity loop does not hold position" in "\n".join(parse_config(d).warnings)


def test_unstated_values_name_their_source_and_skip_what_the_models_ignore():
    """A preset valve, a named oil and a constant bulk modulus: the values they fill in are listed with that
    source (the numbers of components.VALVES and OILS), stated keys and keys the models ignore are not."""
    raw = copy.deepcopy(BASE)
    raw["valve"] = {"preset": "servo-40", "lap": "0 %"}
    raw["fluid"] = {"oil": "ISO VG 32", "bulk_modulus": "1.4 GPa"}
    rows = {u["path"]: u for u in parse_config(raw).unstated()}
    assert rows["valve.rated_flow"]["source"] == "valve preset servo-40"
    assert rows["valve.rated_flow"]["value"] == comp.VALVES["servo-40"]["rated_flow"]
    assert rows["valve.gain"]["source"] == "default"
    assert rows["fluid.density"] == {**rows["fluid.density"], "value": comp.OILS["ISO VG 32"]["density"],
                                     "source": "oil ISO VG 32"}
    assert "valve.lap" not in rows and "supply.pressure" not in rows and "cylinder.bore" not in rows
    # the scalar states the whole bulk-modulus block (constant model): no Lee coefficient is listed
    assert not [p for p in rows if p.startswith("fluid.bulk_modulus")]
    assert rows["fluid.temperature"]["shown"] == "40 degC"
