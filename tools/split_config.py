"""Split servo_design/config.py (+ config_given.py) into the package servo_design/config/.

A mechanical move: every top-level statement of config.py goes, with the comments right
above it, unchanged and in its order, to the module named in MODULES; the imports each
module needs are worked out from the names it uses. A name not listed in MODULES (a key
or helper added on another branch) goes with the statement before it and is reported.
Re-run it on an edited config.py to re-apply a branch's change to the package:

    python tools/split_config.py servo_design/config.py servo_design/config_given.py servo_design/config
"""
from __future__ import annotations

import ast
import re
import sys
import textwrap
from pathlib import Path

HEAD = '"""{doc}"""\nfrom __future__ import annotations\n'


def _doc(text: str, width: int = 100) -> str:
    """A module docstring: the first sentence as the summary line, the rest wrapped below it."""
    import textwrap
    text = " ".join(text.split())
    first, _, rest = text.partition(". ")
    first = first.rstrip(".") + "."
    if not rest:
        return first
    rest = rest[:1].upper() + rest[1:]
    return first + "\n\n" + "\n".join(textwrap.wrap(rest, width)) + "\n"
MODULES: dict[str, tuple[str, list[str]]] = {
    "base": ("Limits of what a config may hold, and the error types of the config layer.", [
        "MAX_BYTES", "MAX_DEPTH", "MAX_NODES", "MAX_STRING", "MAX_AXIS_POINTS", "MAX_GRID_POINTS",
        "MAX_SIM_SAMPLES", "MAX_STEP_HORIZON_S", "DEFAULT_SCENARIO_S", "ConfigError", "_Problem", "_join"]),
    "quantities": ("Quantities with units: config values -> SI floats, SI floats -> display text. The one "
                   "place that parses units (through the pint registry of servo_design.units).", [
        "_KIND", "_ANGLES", "_NUMBER", "expected", "show", "_raw", "_units_of", "_converted", "parse_quantity",
        "_bound_text", "_did_you_mean", "_example", "convert_param", "_validator"]),
    "reading": ("Reading a config file: bytes, text and YAML. At most MAX_BYTES, strict UTF-8, the YAML safe "
                "loader only, with depth, size and duplicate-key checks of the tree.", ["_check_nodes", "read_yaml", "decode_config", "read_config_bytes"]),
    "declarations": ("Declarations of the keys that are not component parameters. Design, specs, robustness, "
                     "sensor, scenarios, simulation and identification keys in the ParamSpec form of "
                     "servo_design.components, and the key tables the schema and the resolved config share.", [
        "FLUID_KEYS", "BULK_KEYS", "REQUIRED", "DESIGN_PARAMS", "SPEC_PARAMS", "ROBUSTNESS_PARAMS",
        "SENSOR_PARAMS", "_T0", "_DUR", "_POS", "SCENARIOS", "CONTROLLERS", "LINE_SIDES", "LOOP_SIGNALS",
        "LOOP_FEEDBACK", "LOOP_STEP", "LOOPS", "MEASURED", "FORMATS", "SIMULATION_INITIAL", "PLANT_SECTIONS",
        "ID_SIGNALS", "IDENTIFICATION_NOISE", "IDENTIFICATION_WEIGHTS", "INTERVAL_METHODS",
        "IDENTIFICATION_PARAMS", "BULK_KEY_MODELS"]),
    "schema": ("The schema of a config file. Pydantic models generated from the parameter declarations "
               "(RunConfigModel), the validators of the structured keys, and the documented key table "
               "(_SCHEMA, schema_rows, param_spec) that docs/config.md is generated from.", [
        "_Section", "_SCHEMA", "_param_fields", "_component_model", "_choice", "_string", "_list_of", "_axis",
        "_scenario", "_seed", "_detail_points", "_delay", "_measured", "_section", "_v", "_sub",
        "_simulation_model", "plant_key_spec", "_id_parameters", "_identification_model", "_build_schema",
        "RunConfigModel", "schema_rows", "param_spec", "_spec"]),
    "resolve": ("Resolution of a validated schema model into SI values. Components, grid, design, simulation "
                "and identification settings, with their defaults filled in.", [
        "_given", "_build", "_plain", "_resolve_components", "_line_defaults", "_resolve_simulation",
        "_resolve_identification", "_resolve_grid", "_resolve_detail", "_design", "_default_step"]),
    "derived": ("Derived figures of a resolved config. Areas, the hydraulic natural frequency over the "
                "stroke, the pipeline rule, no-load velocities and the forces a resting piston can hold "
                "(servo-design check prints them).", ["_hold_limits", "derived_figures"]),
    "checks": ("Cross-field checks of a resolved config. Valve edges, chamber volumes, the grid against the "
               "stroke and the supply, scenarios against the loop, the stroke and the simulator's step limit, "
               "the sample time against the loop speed: a ConfigError, or a warning.", [
        "_check_edges", "_check_volumes", "_grid_point_path", "_check_grid", "_check_scenario_loop",
        "_check_scenario_stroke", "scenario_horizon", "_check_scenario_samples", "_check_actuator_resolved",
        "_check_timing"]),
    "inert": ("Warnings for keys a user set that the chosen models do not read. One warning per key, "
              "naming it; defaults never count.", [
        "_shown", "_inert", "_inert_keys", "_inert_power_unit", "_inert_line"]),
    "run_config": ("The resolved run configuration, :class:`RunConfig`.", ["RunConfig"]),
    "parse": ("Entry points: a config file, text or mapping -> RunConfig. Parse, resolve and check in "
              "order; one scenario entry given on the command line (parse_scenario).", [
        "_first_error", "parse_config", "load_config_text", "load_config", "parse_scenario"]),
}
ORDER = list(MODULES)
GIVEN = "given"          # config_given.py -> config/given.py (imports rewritten only)


def _defined(node: ast.stmt) -> list[str]:
    if isinstance(node, (ast.FunctionDef, ast.ClassDef, ast.AsyncFunctionDef)):
        return [node.name]
    targets = node.targets if isinstance(node, ast.Assign) else [getattr(node, "target", None)]
    out = []
    for t in targets:
        while isinstance(t, (ast.Subscript, ast.Attribute)):   # SCENARIOS["chirp"] = ...: goes with SCENARIOS
            t = t.value
        if isinstance(t, ast.Name):
            out.append(t.id)
    return out


def _used(node: ast.AST) -> tuple[set[str], set[str]]:
    """(names used in code, names used only inside annotations)."""
    ann: set[str] = set()
    code: set[str] = set()

    def annotations(n):
        for a in ast.walk(n):
            if isinstance(a, (ast.FunctionDef, ast.AsyncFunctionDef)):
                for arg in a.args.args + a.args.kwonlyargs + a.args.posonlyargs + [a.args.vararg, a.args.kwarg]:
                    if arg is not None and arg.annotation is not None:
                        yield arg.annotation
                if a.returns is not None:
                    yield a.returns
            elif isinstance(a, ast.AnnAssign):
                yield a.annotation
    ann_nodes = {id(x) for a in annotations(node) for x in ast.walk(a)}
    for a in ast.walk(node):
        if isinstance(a, ast.Name):
            (ann if id(a) in ann_nodes else code).add(a.id)
        elif isinstance(a, ast.Constant) and isinstance(a.value, str) and id(a) in ann_nodes:
            ann.update(re.findall(r"[A-Za-z_][A-Za-z_0-9]*", a.value))
    return code, ann - code


def _segments(text: str):
    """Top-level statements with their attached comments: (node, source text, blank lines before)."""
    lines = text.splitlines()
    tree = ast.parse(text)
    body = tree.body[1:] if isinstance(tree.body[0], ast.Expr) else tree.body
    doc = ast.get_docstring(tree)
    prev_end = tree.body[0].end_lineno if body is not tree.body else 0
    for node in body:
        start = min([node.lineno] + [d.lineno for d in getattr(node, "decorator_list", [])])
        above = lines[prev_end:start - 1]
        banner = [i for i, ln in enumerate(above) if re.match(r"#\s*-{10,}", ln.strip())]
        if banner:
            above = above[banner[-1] + 1:]
        while above and not above[0].strip():
            above = above[1:]
        k = 0
        while k < len(above) and not above[len(above) - 1 - k].strip():
            k += 1
        comments = above[:len(above) - k] if k < len(above) else []
        gap = len(lines[prev_end:start - 1]) - len(comments)
        yield node, "\n".join(comments + lines[start - 1:node.end_lineno]), gap
        prev_end = node.end_lineno
    return doc


def _wrap(head: str, names: list[str], width: int = 120) -> str:
    line = head + ", ".join(names)
    if len(line) <= width:
        return line
    out, cur = [], head + "("
    for n in names:
        piece = n + ", "
        if len(cur) + len(piece) > width:
            out.append(cur.rstrip())
            cur = " " * len(head + "(")
        cur += piece
    out.append(cur.rstrip(", ") + ")")
    return "\n".join(out)


def _fix_lazy(text: str) -> str:
    text = re.sub(r"from \.(?=[A-Za-z_])", "from ..", text)
    return text.replace("from ..config_given import", "from .given import")


def _imports(module_imports, used: set[str]) -> list[str]:
    """The original top-level imports narrowed to the names ``used`` (relative ones one level up)."""
    std, third, rel = [], [], []
    for node in module_imports:
        if isinstance(node, ast.Import):
            for a in node.names:
                if (a.asname or a.name.split(".")[0]) in used:
                    line = f"import {a.name}" + (f" as {a.asname}" if a.asname else "")
                    (std if a.name in sys.stdlib_module_names else third).append(line)
            continue
        if node.module == "__future__":
            continue
        names = [a for a in node.names if (a.asname or a.name) in used]
        if not names:
            continue
        shown = sorted((a.name + (f" as {a.asname}" if a.asname else "") for a in names), key=str)
        if node.level:
            rel.append(_wrap(f"from {'.' * (node.level + 1)}{node.module or ''} import ".replace(". import", ". import"),
                             shown))
        else:
            root = node.module.split(".")[0]
            (std if root in sys.stdlib_module_names else third).append(_wrap(f"from {node.module} import ", shown))
    return [x for x in (std, third, rel) if x]


def main(src: Path, given_src: Path, out: Path) -> int:
    text = src.read_text()
    tree = ast.parse(text)
    top_imports = [n for n in tree.body if isinstance(n, (ast.Import, ast.ImportFrom))]
    owner = {name: mod for mod, (_, names) in MODULES.items() for name in names}
    placed: dict[str, list] = {m: [] for m in ORDER}
    where: dict[str, str] = {}
    last = ORDER[0]
    for node, seg, gap in _segments(text):
        if isinstance(node, (ast.Import, ast.ImportFrom)):
            continue
        names = _defined(node)
        mods = {owner[n] for n in names if n in owner}
        if len(mods) > 1:
            raise SystemExit(f"one statement defines names of two modules: {names}")
        mod = mods.pop() if mods else last
        for n in names:
            if n not in owner:
                print(f"note: {n} is not listed; placed in {mod}.py with the statement before it", file=sys.stderr)
            where.setdefault(n, mod)
        placed[mod].append((node, seg, gap))
        last = mod
    missing = [n for n in owner if n not in where]
    if missing:
        print(f"note: listed but not in {src}: {', '.join(missing)}", file=sys.stderr)
    out.mkdir(exist_ok=True)
    for mod in ORDER:
        _write(out / f"{mod}.py", MODULES[mod][0], placed[mod], mod, where, top_imports)
    _write_given(given_src, out / f"{GIVEN}.py", where)
    _write_init(out / "__init__.py", ast.get_docstring(tree), where, top_imports)
    return 0


def _body(items) -> str:
    parts = []
    for k, (node, seg, gap) in enumerate(items):
        if k:
            prev = items[k - 1][0]
            big = any(isinstance(n, (ast.FunctionDef, ast.ClassDef)) for n in (prev, node))
            parts.append("\n\n\n" if big else "\n" + "\n" * min(gap, 1))
        parts.append(_fix_lazy(seg))
    return "".join(parts) + "\n"


def _local_imports(used_code, used_ann, mod, where) -> tuple[list[str], list[str]]:
    runtime, typing_only = {}, {}
    for n in sorted(used_code | used_ann):
        m = where.get(n)
        if m is None or m == mod:
            continue
        (runtime if n in used_code else typing_only).setdefault(m, []).append(n)
    fmt = lambda d, ind="": [_wrap(f"{ind}from .{m} import ", sorted(v))
                             for m, v in sorted(d.items())]
    return fmt(runtime), fmt(typing_only, "    ")


def _write(path: Path, doc: str, items, mod, where, top_imports) -> None:
    code, ann = set(), set()
    for node, _, _ in items:
        c, a = _used(node)
        code |= c
        ann |= a
    ann -= code
    groups = _imports(top_imports, code | ann)
    local, typing_only = _local_imports(code, ann, mod, where)
    if typing_only:   # TYPE_CHECKING joins the typing import (or makes one)
        if not groups or groups[0][0].startswith("from .."):
            groups.insert(0, [])
        std = groups[0]
        line = next((x for x in std if x.startswith("from typing import ")), None)
        have = [] if line is None else re.findall(r"[A-Za-z_]\w*", line[len("from typing import "):])
        if line is not None:
            std.remove(line)
        std.append(_wrap("from typing import ", sorted(set(have) | {"TYPE_CHECKING"})))
        std.sort(key=lambda x: (x.startswith("from"), x))
    head = HEAD.format(doc=_doc(doc))
    if groups and groups[-1][0].startswith("from .."):
        groups[-1] = groups[-1] + local
    elif local:
        groups.append(local)
    blocks = ["\n".join(g) for g in groups]
    if typing_only:
        blocks.append("if TYPE_CHECKING:\n" + "\n".join(typing_only))
    path.write_text(head + "\n" + "\n\n".join(blocks) + "\n\n\n" + _body(items))


def _write_given(src: Path, dst: Path, where) -> None:
    text = src.read_text()
    tree = ast.parse(text)
    node = next(n for n in tree.body if isinstance(n, ast.ImportFrom) and n.module == "config" and n.level == 1)
    names = [a.name for a in node.names]
    by_mod: dict[str, list[str]] = {}
    for n in names:
        by_mod.setdefault(where[n], []).append(n)
    new = "\n".join(_wrap(f"from .{m} import ", sorted(v))
                    for m, v in sorted(by_mod.items()))
    lines = text.splitlines()
    text = "\n".join(lines[:node.lineno - 1] + ["@@IMPORT@@"] + lines[node.end_lineno:]) + "\n"
    text = re.sub(r"from \.(?=[A-Za-z_])", "from ..", text).replace("@@IMPORT@@", new)
    dst.write_text(text)


def _write_init(path: Path, doc: str, where, top_imports) -> None:
    layout = "\n".join("\n".join(textwrap.wrap(f"- ``{m}``: " + MODULES[m][0].split(". ")[0].rstrip(".") + ".",
                                                 100, subsequent_indent="  ")) for m in ORDER)
    doc = doc + ("\n\nThe package follows that path, a step a module; every name is re-exported here,\n"
                 "so ``from servo_design.config import ...`` reads as before the split:\n\n" + layout
                 + f"\n- ``{GIVEN}``: given controllers in ``design.controllers``, and ``design.valve_command``.")
    lines = [f'"""{doc}\n"""', "from ..components import ParamSpec"]
    every = ["ParamSpec"]
    for m in ORDER:
        names = sorted(n for n, mm in where.items() if mm == m)
        every += names
        lines.append(_wrap(f"from .{m} import ", names))
    body = ", ".join(f'"{n}"' for n in every)
    lines += ["", "#: Every name of the package, private ones too: importable from servo_design.config as before the split.",
              "\n".join(textwrap.wrap("__all__ = [" + body + "]", 115, subsequent_indent="           "))]
    path.write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    sys.exit(main(Path(sys.argv[1]), Path(sys.argv[2]), Path(sys.argv[3])))
