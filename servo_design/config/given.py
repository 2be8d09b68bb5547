"""``design.controllers`` entries that give a controller, and ``design.valve_command``.

An entry of ``design.controllers`` is either the name of a controller to design (``pid``,
``lqi``, ...) or a mapping that gives one::

    - {name: site_pid, type: pid, gains: {Kp: 40 1/m, Ki: 5 1/(m*s)}, pressure_feedback: {K_pL: 1e-8 1/Pa}}
    - {name: site_table, type: pid, schedule: {x_p: [50 mm, 250 mm, 450 mm], Kp: [30 1/m, 40 1/m, 30 1/m]}}
    - {name: plc_ss, type: state_space, file: controllers.npz, controller: pid}

The schema checks the structure (:func:`controller_entry`); :func:`resolve_given` converts the
quantities (their units depend on the loop and on ``design.valve_command``), reads the files
(relative to the config) and returns the :mod:`servo_design.design.given` objects. Every problem
is one :class:`~servo_design.config.ConfigError` line naming the key path, the value and what was
expected.
"""
from __future__ import annotations

import hashlib
import math
import re
from pathlib import Path
from typing import Any

import numpy as np

from .base import ConfigError, _Problem
from .declarations import CONTROLLERS
from .quantities import _did_you_mean, _raw, expected, parse_quantity

TYPES = ("pid", "state_space")
PID_KEYS = ("name", "type", "gains", "pressure_feedback", "schedule")
SS_KEYS = ("name", "type", "file", "controller", "sha256")
#: Gains whose unit is the valve command's per unit of a signal (scaled by design.valve_command).
COMMAND_GAINS = ("Kp", "Ki", "Kd", "K_pL")
PRESSURE_KEYS = ("K_pL", "w_hp")
#: Largest file a state_space entry may name [bytes].
MAX_FILE_BYTES = 50_000_000
_NAME = r"[A-Za-z][A-Za-z0-9_-]{0,63}"


# --------------------------------------------------------------------------- schema level
def controller_entry(v: Any) -> str | dict:
    """A ``design.controllers`` entry: a method name, or a mapping giving a controller (structure only)."""
    if isinstance(v, str):
        if v not in CONTROLLERS:
            raise _Problem(f"{_raw(v)[:60]} is not a controller: {', '.join(CONTROLLERS)}, or a mapping "
                           "{name, type: pid|state_space, ...}" + _did_you_mean(v, CONTROLLERS))
        return v
    if not isinstance(v, dict):
        raise _Problem(f"{_raw(v)[:60]} is neither a controller to design ({', '.join(CONTROLLERS)}) nor a "
                       "mapping {name, type: pid|state_space, ...}")
    kind = v.get("type")
    if not isinstance(kind, str) or kind not in TYPES:
        raise _Problem(f"{_raw(kind)[:60]} is not a given controller type: {', '.join(TYPES)}"
                       + _did_you_mean(kind, TYPES), ("type",))
    keys = PID_KEYS if kind == "pid" else SS_KEYS
    for key in v:
        if key not in keys:
            raise _Problem(f"unknown key for a {kind} controller" + _did_you_mean(key, keys), (str(key),))
    name = v.get("name")
    if not isinstance(name, str) or not re.fullmatch(_NAME, name):
        raise _Problem(f"{_raw(name)[:60]} is not a controller name, expected a letter, then letters, digits, "
                       "- and _ (at most 64)", ("name",))
    if name in CONTROLLERS:
        raise _Problem(f"{name!r} is the name of a designed controller, expected another name", ("name",))
    if kind == "state_space" and not isinstance(v.get("file"), str):
        raise _Problem(f"{_raw(v.get('file'))[:60]} is not a file name, expected the path of a .npz or .mat "
                       "file (relative to the config)", ("file",))
    if kind == "pid":
        for key in ("gains", "pressure_feedback", "schedule"):
            if key in v and not isinstance(v[key], dict):
                raise _Problem(f"{_raw(v[key])[:60]} is not a mapping", (key,))
    return {"name": name, **{k: x for k, x in v.items() if k != "name"}}


def _valve_command(v: Any) -> dict:
    """``design.valve_command: {unit: mA, range: [-10 mA, 10 mA]}`` -> ``{"unit", "range"}``."""
    if not isinstance(v, dict):
        raise _Problem(f"{_raw(v)[:60]} is not a mapping, expected {{unit: mA, range: [-10 mA, 10 mA]}}")
    for key in v:
        if key not in ("unit", "range"):
            raise _Problem("unknown key" + _did_you_mean(key, ("unit", "range")), (str(key),))
    unit = v.get("unit")
    if not isinstance(unit, str) or not unit.strip():
        raise _Problem(f"{_raw(unit)[:60]} is not a unit, expected e.g. mA, V or %", ("unit",))
    try:
        parse_quantity(f"1 {unit}", unit)
    except _Problem:
        raise _Problem(f"cannot read the unit {unit!r}, expected e.g. mA, V or %", ("unit",)) from None
    rng = v.get("range")
    if not isinstance(rng, list) or len(rng) != 2:
        raise _Problem(f"{_raw(rng)[:60]} is not a pair [low, high], expected e.g. [-10 {unit}, 10 {unit}]",
                       ("range",))
    lo_hi = []
    for i, item in enumerate(rng):
        try:
            lo_hi.append(parse_quantity(item, unit, f"10 {unit}"))
        except _Problem as e:
            raise _Problem(e.text, ("range", i)) from None
    if not lo_hi[1] > lo_hi[0]:
        raise _Problem(f"{_raw(rng[1])} is not above {_raw(rng[0])}, expected low < high (the commands of full "
                       "opening, retracting and extending)", ("range", 1))
    return {"unit": unit, "range": (lo_hi[0], lo_hi[1])}


# --------------------------------------------------------------------------- resolution
def resolve_given(entries: list, design: dict, motor: bool, source: str) -> tuple[list[str], dict, list[str]]:
    """(controller names in order, name -> GivenPID / GivenStateSpace, SHA-256 of each file read) of
    ``design.controllers``.

    Parameters
    ----------
    entries : list
        What :func:`controller_entry` returned for each entry.
    design : dict
        The resolved ``design`` section (loop, measured, sample_time, valve_command).
    motor : bool
        The plant is a hydraulic motor (angles instead of lengths).
    source : str
        The config's path (state_space files are relative to its folder).
    """
    names, given, shas = [], {}, []
    for i, e in enumerate(entries):
        where = f"design.controllers[{i}]"
        name = e if isinstance(e, str) else e["name"]
        if name in names:
            raise ConfigError(f"{where}.name" if isinstance(e, dict) else where,
                              f"{where}{'.name' if isinstance(e, dict) else ''}: {name!r} is listed twice, "
                              "expected each controller once")
        names.append(name)
        if isinstance(e, dict):
            if e["type"] == "pid":
                given[name] = _pid(e, where, design, motor)
            else:
                given[name], sha = _state_space(e, where, design, source)
                shas.append(sha)
    return names, given, shas


def _signal_unit(design: dict, motor: bool) -> str:
    from ..linearization import signal_unit
    return signal_unit(_controlled(design), motor)


def gain_unit(key: str, u: str, y: str) -> str:
    """The unit of gain ``key`` for valve-command unit ``u`` ("" for u_v [-]) and controlled-signal unit ``y``."""
    yy = y if re.fullmatch(r"\w+", y) else f"({y})"
    num = u or "1"
    return {"Kp": f"{num}/{yy}", "Ki": f"{num}/({y}*s)", "Kd": f"{u}*s/{yy}" if u else f"s/{yy}",
            "K_pL": f"{num}/Pa", "Tf": "s", "w_hp": "rad/s"}.get(key, "")


def _gain(key: str, value: Any, path: str, design: dict, motor: bool) -> float:
    """One gain in SI per valve command u_v [-] (a given valve_command unit divided by its half range)."""
    vc = design.get("valve_command")
    unit = gain_unit(key, vc["unit"] if vc else "", _signal_unit(design, motor))
    if key == "w_hp" and isinstance(value, str) and "Hz" in value:
        raise ConfigError(path, f"{path}: {value!r} is a frequency in Hz, expected an angular frequency "
                                "(rad/s), e.g. '300 rad/s'")
    try:
        x = parse_quantity(value, unit)
    except _Problem as err:
        raise ConfigError(path, f"{path}: {err.text}") from None
    if key == "Tf" and x < 0:
        raise ConfigError(path, f"{path}: {_raw(value)} is negative, expected a filter time constant >= 0 s")
    if key in ("w_hp", "integral_cap") and not x > 0:
        raise ConfigError(path, f"{path}: {_raw(value)} is not positive, expected {expected(unit)} > 0")
    if vc and key in COMMAND_GAINS:
        x /= 0.5 * (vc["range"][1] - vc["range"][0])
    return x


def _pid(e: dict, where: str, design: dict, motor: bool):
    from ..design.given import PID_GAINS, TABLE_AXES, GivenPID
    gains: dict[str, float] = {}
    for sec in ("gains", "pressure_feedback"):
        allowed = PID_GAINS if sec == "gains" else PRESSURE_KEYS
        for key, value in (e.get(sec) or {}).items():
            path = f"{where}.{sec}.{key}"
            if key not in allowed:
                raise ConfigError(path, f"{path}: unknown gain, expected one of {', '.join(allowed)}"
                                  + _did_you_mean(key, allowed))
            if key in gains:
                raise ConfigError(path, f"{path}: {key} is also given in {where}.gains, expected it once")
            gains[key] = _gain(key, value, path, design, motor)
    axes, tables = _tables(e.get("schedule"), f"{where}.schedule", gains, design, motor, PID_GAINS, TABLE_AXES)
    if "Kp" not in gains and "Kp" not in tables:
        raise ConfigError(f"{where}.gains.Kp", f"{where}.gains.Kp: missing required value, expected the "
                                               "proportional gain (in gains or schedule)")
    kd = [gains.get("Kd", 0.0)] + list(np.ravel(tables.get("Kd", [])))
    tf = [gains.get("Tf", 0.0)] if "Tf" not in tables else list(np.ravel(tables["Tf"]))
    if any(v != 0 for v in kd) and not all(v > 0 for v in tf):
        path = f"{where}.{'schedule' if 'Tf' in tables else 'gains'}.Tf"
        raise ConfigError(path, f"{path}: {min(tf):g} s with a derivative gain Kd, expected a derivative filter "
                                "time constant > 0 s")
    if (gains.get("K_pL", 0.0) != 0 or np.any(tables.get("K_pL", 0.0) != 0)) and not (
            "p_L" in design["measured"] or {"p_A", "p_B"} <= set(design["measured"])):
        raise ConfigError(f"{where}.pressure_feedback.K_pL",
                          f"{where}.pressure_feedback.K_pL: pressure feedback needs p_L, or p_A and p_B, among "
                          f"design.measured = [{', '.join(design['measured'])}]")
    return GivenPID(name=e["name"], gains=gains, axes=axes, tables=tables)


def _tables(sched, where, constant, design, motor, keys, axis_names):
    """``schedule: {x_p: [...], p_L: [...], <gain>: values}`` -> (axes, tables) in SI."""
    if sched is None:
        return {}, {}
    axis_units = {"x_p": ("rad" if motor else "m"), "p_L": "Pa"}
    axes: dict[str, np.ndarray] = {}
    for a in axis_names:
        if a not in sched:
            continue
        v = sched[a]
        if not isinstance(v, list) or not v:
            raise ConfigError(f"{where}.{a}", f"{where}.{a}: {_raw(v)[:60]} is not a non-empty list of "
                                              f"{expected(axis_units[a])} values")
        vals = []
        for k, item in enumerate(v):
            try:
                vals.append(parse_quantity(item, axis_units[a]))
            except _Problem as err:
                raise ConfigError(f"{where}.{a}[{k}]", f"{where}.{a}[{k}]: {err.text}") from None
            if k and not vals[-1] > vals[-2]:
                raise ConfigError(f"{where}.{a}[{k}]", f"{where}.{a}[{k}]: {_raw(item)} is not above the value "
                                                       "before, expected increasing values")
        axes[a] = np.array(vals)
    if not axes:
        raise ConfigError(where, f"{where}: no table axis, expected {' and/or '.join(axis_names)} with the "
                                 "gains over them")
    shape = tuple(len(x) for x in axes.values())
    tables: dict[str, np.ndarray] = {}
    for key, v in sched.items():
        if key in axes:
            continue
        path = f"{where}.{key}"
        if key not in keys:
            raise ConfigError(path, f"{path}: unknown key, expected a table axis ({', '.join(axis_names)}) or a "
                                    f"gain ({', '.join(keys)})" + _did_you_mean(key, tuple(keys) + axis_names))
        if key in constant:
            raise ConfigError(path, f"{path}: {key} is also given as a constant, expected it once")
        arr = np.empty(shape)
        rows = v if len(shape) == 2 else [v]
        ok = isinstance(v, list) and len(rows) == (shape[0] if len(shape) == 2 else 1) and all(
            isinstance(r, list) and len(r) == shape[-1] for r in rows)
        if not ok:
            dims = " x ".join(str(n) for n in shape)
            raise ConfigError(path, f"{path}: {_raw(v)[:60]} does not have the shape of the axes, expected "
                                    f"{dims} values ({', '.join(axes)})" + (" as a list of lists, one row per x_p"
                                                                             if len(shape) == 2 else ""))
        for idx in np.ndindex(*shape):
            item = rows[idx[0]][idx[1]] if len(shape) == 2 else v[idx[0]]
            sub = "".join(f"[{k}]" for k in idx)
            arr[idx] = _gain(key, item, f"{path}{sub}", design, motor)
        tables[key] = arr
    if not tables:
        raise ConfigError(where, f"{where}: no gain table, expected at least one gain ({', '.join(keys)}) over "
                                 f"the axes")
    return axes, tables


def _state_space(e: dict, where: str, design: dict, source: str):
    """A state_space entry: the arrays of a controllers.npz / linear_models.mat export (prefix
    ``controller``, default the only one) or plain ``A, B, C, D, dt, inputs``."""
    from ..design.given import GivenStateSpace
    path = f"{where}.file"
    f = file_path(e["file"], source)
    raw = read_file(f, path)
    sha = hashlib.sha256(raw).hexdigest()
    if "sha256" in e and sha != str(e["sha256"]).lower():
        raise ConfigError(f"{where}.sha256", f"{where}.sha256: {str(e['sha256'])[:16]}... is not the SHA-256 of "
                                             f"{e['file']} ({sha[:16]}...), expected the file the config was "
                                             "written for")
    arrays = _read_arrays(raw, f, path)
    prefixes = sorted({k[:-len("_inputs")] for k in arrays if k.endswith("_inputs")})
    want = e.get("controller")
    if want is not None:
        if str(want) not in prefixes:
            raise ConfigError(f"{where}.controller", f"{where}.controller: {_raw(want)} is not in {e['file']}, "
                                                     f"expected one of: {', '.join(prefixes) or '(none)'}")
        pre = f"{want}_"
    elif prefixes and "inputs" not in arrays:
        if len(prefixes) > 1:
            raise ConfigError(f"{where}.controller", f"{where}.controller: missing, {e['file']} holds "
                                                     f"{', '.join(prefixes)}: expected which one to use")
        pre = f"{prefixes[0]}_"
    else:
        pre = ""
    get = lambda k: arrays.get(pre + k)  # noqa: E731
    for k in ("A", "B", "C", "D", "dt", "inputs"):
        if get(k) is None:
            raise ConfigError(path, f"{path}: {e['file']} has no array {pre}{k}, expected {pre}A, {pre}B, {pre}C, "
                                    f"{pre}D, {pre}dt and {pre}inputs (docs/results.md, controllers.npz)")
    inputs = tuple(str(s).strip() for s in np.ravel(get("inputs")))
    meas = design["measured"]
    if not inputs or inputs[0] != "r" or not all(s in meas for s in inputs[1:]) or len(inputs) < 2:
        raise ConfigError(path, f"{path}: inputs [{', '.join(inputs)}] of {e['file']}, expected r, then signals of "
                                f"design.measured = [{', '.join(meas)}]")
    ctl = _controlled(design)
    if ctl not in inputs[1:]:
        raise ConfigError(path, f"{path}: inputs [{', '.join(inputs)}] of {e['file']} lack the controlled signal "
                                f"{ctl}, expected it among them")
    mats = [np.asarray(get(k), float) for k in ("A", "B", "C", "D")]
    cont = [get(f"cont_{k}") for k in ("A", "B", "C", "D")]
    cont = None if any(c is None for c in cont) else [np.asarray(c, float) for c in cont]
    for M_, k in zip(mats + (cont or []), ("A", "B", "C", "D", "cont_A", "cont_B", "cont_C", "cont_D")):
        if not np.all(np.isfinite(M_)):
            raise ConfigError(path, f"{path}: {pre}{k} of {e['file']} has a value that is not finite")
    _check_shapes(mats, len(inputs), path, pre, e["file"])
    if cont is not None:
        _check_shapes(cont, len(inputs), path, pre + "cont_", e["file"])
    dt = float(np.asarray(get("dt"), float).reshape(-1)[0])
    if not math.isclose(dt, design["sample_time"], rel_tol=1e-12):
        raise ConfigError(path, f"{path}: {pre}dt = {dt:g} s in {e['file']}, expected design.sample_time = "
                                f"{design['sample_time']:g} s (the law is sampled)")
    aw = get("anti_windup")
    inside = get("computation_delay")
    return GivenStateSpace(delay_inside=0 if inside is None else int(np.asarray(inside).reshape(-1)[0]),
                           name=e["name"], inputs=inputs, dt=dt, Ad=mats[0], Bd=mats[1], Cd=mats[2], Dd=mats[3],
                           A=None if cont is None else cont[0], B=None if cont is None else cont[1],
                           C=None if cont is None else cont[2], D=None if cont is None else cont[3],
                           anti_windup=None if aw is None else np.asarray(aw, float).reshape(-1),
                           source=str(f)), sha


def _controlled(design: dict) -> str:
    """The controlled signal of the resolved ``design`` section (the rule of DesignSpecs.controlled)."""
    from ..design.specs import controlled_signal
    return controlled_signal(design["loop"], design["measured"])


def _check_shapes(mats, m, path, pre, name):
    A, B, C, D = mats
    nk = A.shape[-1] if A.ndim >= 2 else -1
    lead = A.shape[:-2]
    want = {"A": lead + (nk, nk), "B": lead + (nk, m), "C": lead + (1, nk), "D": lead + (1, m)}
    for M_, k in zip(mats, "ABCD"):
        if A.ndim not in (2, 4) or M_.shape != want[k]:
            raise ConfigError(path, f"{path}: {pre}{k} of {name} has shape {M_.shape}, expected "
                                    f"{want[k] if A.ndim in (2, 4) else '(nk, nk) or (n1, n2, nk, nk)'} "
                                    f"(nk = {nk} states, {m} inputs)")


def file_path(name: str, source: str) -> Path:
    """A file named in a config: relative to the config's folder (the working folder for a config without one)."""
    p = Path(name)
    if p.is_absolute():
        return p
    src = Path(source)
    base = src.parent if src.suffix.lower() in (".yaml", ".yml") or src.is_file() else Path.cwd()
    return base / p


def read_file(f: Path, path: str) -> bytes:
    """The bytes of a file a config names (at most :data:`MAX_FILE_BYTES`), or a one-line ConfigError."""
    try:
        size = f.stat().st_size
        if size > MAX_FILE_BYTES:
            raise ConfigError(path, f"{path}: {f} is {size / 1e6:.1f} MB, expected at most "
                                    f"{MAX_FILE_BYTES / 1e6:g} MB")
        return f.read_bytes()
    except ConfigError:
        raise
    except IsADirectoryError:
        raise ConfigError(path, f"{path}: {f} is a directory, expected a .npz or .mat file") from None
    except OSError as err:
        raise ConfigError(path, f"{path}: cannot read {f} ({err.strerror or err})") from None


def _read_arrays(raw: bytes, f: Path, path: str) -> dict:
    import io
    suffix = f.suffix.lower()
    try:
        if suffix == ".npz":
            with np.load(io.BytesIO(raw), allow_pickle=False) as z:
                return {k: z[k] for k in z.files}
        if suffix == ".mat":
            from scipy.io import loadmat
            d = loadmat(io.BytesIO(raw), squeeze_me=False, chars_as_strings=True)
            out = {k: v for k, v in d.items() if not k.startswith("__")}
            for k, v in out.items():
                if k.endswith("inputs"):
                    out[k] = np.array([str(np.ravel(s)[0]) if np.size(s) else "" for s in np.ravel(v)]
                                      if v.dtype == object else [str(s) for s in np.ravel(v)])
                elif k.endswith("dt") or v.shape == (1, 1):
                    out[k] = np.asarray(v, float).reshape(()) if v.dtype != object and v.size == 1 else v
            return out
    except Exception as err:  # noqa: BLE001 - any unreadable file is one config error
        raise ConfigError(path, f"{path}: cannot read {f.name} as {suffix[1:]} ({type(err).__name__})") from None
    raise ConfigError(path, f"{path}: {f.name} is not a .npz or .mat file, expected one of those (the format of "
                            "controllers.npz, docs/results.md)")
