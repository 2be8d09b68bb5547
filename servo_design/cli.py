"""The ``servo-design`` command: argument parsing, exit codes, messages.

Exit codes: 0 done (also when specs fail; the report says so), 2 bad config
or usage, 1 a run-time failure (one-line message), 3 with ``--strict`` when
any spec fails, 130 on SIGINT (Ctrl-C), 143 on SIGTERM, 129 on SIGHUP. Bad input never prints a traceback.
"""
from __future__ import annotations

import argparse
import difflib
import sys
from importlib import resources
from pathlib import Path
from typing import Sequence

EXIT_OK, EXIT_FAILURE, EXIT_USAGE, EXIT_SPECS = 0, 1, 2, 3
DEFAULT_EXAMPLE = "industrial-63-36"


def example_names() -> list[str]:
    """Names of the bundled example configs (``servo-design init --example NAME``)."""
    folder = resources.files("servo_design") / "examples"
    return sorted(p.name[:-5] for p in folder.iterdir() if p.name.endswith(".yaml"))


def example_text(name: str) -> str:
    """The commented YAML text of a bundled example config."""
    if name not in example_names():
        close = difflib.get_close_matches(name, example_names(), n=1)
        hint = f" (did you mean {close[0]!r}?)" if close else ""
        raise ValueError(f"--example: unknown example {name!r}{hint}, expected one of: {', '.join(example_names())}")
    return (resources.files("servo_design") / "examples" / f"{name}.yaml").read_text(encoding="utf-8")


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="servo-design", description="Control design for electro-hydraulic servo "
                                "axes: from a YAML config to a signed-off design report.")
    from . import __version__
    p.add_argument("--version", action="version", version=f"servo-design {__version__}")
    sub = p.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    c = sub.add_parser("check", help="validate a config; print resolved SI parameters and derived figures")
    c.add_argument("config", help="YAML config file")
    c.add_argument("--json", action="store_true", help="print parameters, derived figures and warnings as JSON")
    i = sub.add_parser("init", help="write a commented example config")
    i.add_argument("--example", default=DEFAULT_EXAMPLE, metavar="NAME",
                   help=f"example to write (default {DEFAULT_EXAMPLE}; one of: {', '.join(example_names())})")
    i.add_argument("--list", action="store_true", help="list the examples and exit")
    i.add_argument("path", nargs="?", help="file or folder to write (default ./NAME.yaml); never overwritten")
    r = sub.add_parser("run", help="design, verify and report (default output reports/<name>/)")
    r.add_argument("config", help="YAML config file")
    r.add_argument("--out", metavar="DIR", help="output folder (default reports/<name>)")
    r.add_argument("--formats", metavar="LIST", help="report formats, comma separated: html,pdf (default: "
                                                     "report.formats of the config)")
    r.add_argument("--quiet", action="store_true", help="no progress output")
    r.add_argument("--strict", action="store_true", help="exit 3 when any spec fails")
    w = sub.add_parser("sweep", help="parameter study or Monte-Carlo robustness (the config's sweep: section)")
    w.add_argument("config", help="YAML config file with a sweep: section")
    w.add_argument("--executor", choices=("serial", "processes", "dask"), default="processes",
                   help="where the variants run (default processes)")
    w.add_argument("--scheduler", metavar="ADDRESS", help="Dask scheduler, e.g. tcp://host:8786 (default: a "
                                                          "LocalCluster on loopback)")
    w.add_argument("--workers", type=int, metavar="N", help="number of workers")
    w.add_argument("--out", metavar="DIR", help="output folder (default reports/<name>-sweep)")
    w.add_argument("--resume", action="store_true", help="reuse the finished tasks of an interrupted sweep")
    w.add_argument("--formats", metavar="LIST", help="summary report formats: html,pdf (default both)")
    w.add_argument("--quiet", action="store_true", help="no progress output")
    m = sub.add_parser("simulate", help="simulate a valve command (open loop) or a reference with a designed "
                                        "controller (default output reports/<name>-simulate/)")
    m.add_argument("config", help="YAML config file")
    src = m.add_mutually_exclusive_group(required=True)
    src.add_argument("--command", dest="command_file", metavar="FILE.csv",   # dest: "command" is the subcommand
                     help="valve command over time, columns t [s], u_v [-] (optional F_ext [kN]); an open-loop run")
    src.add_argument("--reference", metavar="FILE.csv", help="reference over time, columns t [s], r [mm] (the "
                                                              "loop's unit; optional F_ext [kN])")
    src.add_argument("--profile", metavar="ENTRY", help="one verification.scenarios entry as YAML, e.g. "
                                                         "\"{type: step, size: 5 mm}\"")
    how = m.add_mutually_exclusive_group()
    how.add_argument("--controller", metavar="NAME", help="one of design.controllers (default the first)")
    how.add_argument("--open-loop", action="store_true", help="no controller (implied by --command)")
    m.add_argument("--out", metavar="DIR", help="output folder (default reports/<name>-simulate)")
    d = sub.add_parser("identify", help="fit plant parameters to measured data and/or estimate a frequency "
                                        "response (default output reports/<name>-identify/)")
    d.add_argument("config", help="YAML config file")
    d.add_argument("--data", metavar="EXP.csv", action="append", required=True,
                   help="experiment: t [s], u_v [-] (or r with a controller), measured x_p, v_p, p_A, p_B, p_S; "
                        "optional F_ext (repeat for several)")
    d.add_argument("--fit", metavar="KEY[=MIN..MAX]", nargs="+", help="plant keys to fit, e.g. friction.viscous="
                                                                     "500..5000 N*s/m valve.rated_flow")
    d.add_argument("--frf", metavar="SIGNAL", help="estimate the frequency response SIGNAL/u_v (x_p, v_p, p_L, "
                                                   "p_A, p_B) from the first --data file")
    d.add_argument("--validate", metavar="EXP.csv", action="append", help="held-out experiment to validate on")
    d.add_argument("--controller", metavar="NAME", help="controller of closed-loop logs (r without u_v); "
                                                        "default the first of design.controllers")
    d.add_argument("--out", metavar="DIR", help="output folder (default reports/<name>-identify)")
    d.add_argument("--formats", metavar="LIST", help="report formats: html,pdf (default report.formats)")
    d.add_argument("--quiet", action="store_true", help="no progress output")
    return p


def _err(message: str) -> None:
    print(f"servo-design: error: {message}", file=sys.stderr)


def _load(path: str):
    from .config import load_config
    return load_config(path)


def _print_parameters(cfg) -> None:
    from .config import _SCHEMA, ParamSpec, show

    def walk(prefix: str, d: dict):
        for k, v in d.items():
            path = f"{prefix}.{k}" if prefix else k
            if isinstance(v, dict):
                walk(path, v)
                continue
            entry = _SCHEMA.get(path, (None,))[0]
            if isinstance(entry, ParamSpec) and isinstance(v, float):
                si = f"{v:.6g} {entry.unit}".rstrip()
                disp = show(v, entry)
                text = si if disp == si else f"{si}  ({disp})"
            elif isinstance(v, list) and v and all(isinstance(x, float) for x in v) and prefix == "operating_grid":
                unit = {"positions": ("m", "mm"), "load_pressures": ("Pa", "bar"), "load_forces": ("N", "kN")}[k]
                spec = ParamSpec("", unit[0], 0.0, display=unit[1])
                text = "[" + ", ".join(show(x, spec).split()[0] for x in v) + f"] {unit[1]}"
            else:
                text = "none" if v is None else str(v)
            if path in unstated:          # not in the file: say where the value came from
                text += f"  [{unstated[path]}]"
            print(f"  {path:<44} {text}")

    params = cfg.resolved_parameters()
    params.pop("name"), params.pop("description")
    unstated = {u["path"]: u["source"] for u in cfg.unstated()}
    print("Resolved parameters (SI, display unit in parentheses; [default], [oil ...], [valve preset ...]: not "
          "stated in the file and read by the models):")
    walk("", params)


def _print_derived(cfg) -> None:
    d = cfg.derived()
    print("Derived figures:")
    rows = [
        ("piston areas A_A, A_B", f"{d['area_a_m2'] * 1e4:.4g} cm^2, {d['area_b_m2'] * 1e4:.4g} cm^2"),
        ("area ratio alpha = A_B/A_A", f"{d['alpha']:.4g}"),
        ("edge coefficients k1..k4 (P-A, A-T, P-B, B-T)",
         ", ".join(f"{k:.4g}" for k in d["edge_coefficients"]) + " m^3/(s Pa^0.5)"),
        ("chamber volumes at their end (dead + line)",
         f"{d['base_volumes_m3'][0] * 1e3:.4g} l, {d['base_volumes_m3'][1] * 1e3:.4g} l"),
        ("chamber pressures at rest p_A, p_B",
         f"{d['p_A_rest_pa'] / 1e5:.4g} bar, {d['p_B_rest_pa'] / 1e5:.4g} bar"),
        ("hydraulic natural frequency over the stroke",
         f"{d['f_h_min_hz']:.4g} ... {d['f_h_max_hz']:.4g} Hz; minimum at x_p = "
         f"{d['f_h_min_position_m'] * 1e3:.4g} mm"),
        ("largest no-load velocity extend / retract",
         f"{d['v_max_extend'] * 1e3:.4g} / {d['v_max_retract'] * 1e3:.4g} mm/s"),
        ("force a resting piston can hold",
         f"{d['force_limits_n'][0] / 1e3:.4g} ... {d['force_limits_n'][1] / 1e3:.4g} kN"),
    ]
    if d.get("is_motor"):        # a motor: displacement per radian, speeds and torques
        rpm = 60.0 / (2.0 * 3.141592653589793)
        rows[0] = ("displacement per radian D/(2 pi)", f"{d['area_a_m2'] * 1e6:.4g} cm^3/rad")
        rows[5] = ("hydraulic natural frequency", f"{d['f_h_min_hz']:.4g} Hz (independent of the shaft angle)")
        rows[6] = ("largest no-load speed", f"{d['v_max_extend'] * rpm:.4g} rpm")
        rows[7] = ("torque the motor can hold at rest",
                   f"{d['force_limits_n'][0]:.4g} ... {d['force_limits_n'][1]:.4g} N m")
    for side, r in d["line_rule"]["lines"].items():
        if r["length_m"] == 0 and side in ("p", "t"):
            continue
        model = (f"distributed, {r['segments']} segments ({2 * r['segments']} states)" if r["distributed"]
                 else "lumped into the volume it joins")
        rows.append((f"line {side}: l vs c/(10 f_max) = {r['limit_m']:.4g} m",
                     f"{r['length_m']:.4g} m: {model}; {r['reason']} (c = {d['wave_speed_m_s']:.4g} m/s, "
                     f"f_max = {d['f_max_hz']:.4g} Hz)"))
    if d.get("power_unit"):
        rows.append(("power unit", d["power_unit"]))
    rows.append(("plant states", f"{d['n_states']}"))
    n, k = cfg.grid_shape
    axis = "load pressures" if cfg.grid_load_pressures is not None else (
        "load forces" if cfg.grid_load_forces is not None else "load point (load.force)")
    rows.append(("operating grid", f"{n} positions x {k} {axis} = {n * k} points"))
    for name, value in rows:
        print(f"  {name:<44} {value}")


def _check_sweep(path: str) -> str:
    """Validate the sweep: section with the sweep layer (its errors are ConfigErrors: exit 2); a summary line."""
    try:
        from .sweep import load_sweep, make_variants
    except ImportError:
        return "sweep: section present (not checked: servo_design.sweep unavailable)"
    _, base, spec, _ = load_sweep(path)
    n = len(make_variants(spec, base))
    return f"sweep: {spec.kind.replace('_', '-')} with {n} {'samples' if spec.kind == 'monte_carlo' else 'variants'}"


def cmd_check(args) -> int:
    cfg = _load(args.config)
    sweep_line = _check_sweep(args.config) if cfg.has_sweep else None  # validate before printing anything
    if args.json:
        import json
        doc = {"config": str(args.config), "config_sha256": cfg.config_sha256,
               "parameters": cfg.resolved_parameters(), "derived": cfg.derived(), "warnings": list(cfg.warnings)}
        print(json.dumps(doc, indent=2, allow_nan=False))
        return EXIT_OK
    print(f"config: {args.config}  (sha256 {cfg.config_sha256[:16]}...)")
    print(f"name: {cfg.name}")
    if cfg.description:
        print(f"description: {cfg.description.splitlines()[0]}")
    _print_parameters(cfg)
    _print_derived(cfg)
    if sweep_line:
        print(sweep_line)
    if cfg.warnings:
        print(f"Warnings ({len(cfg.warnings)}):")
        for w in cfg.warnings:
            print(f"  warning: {w}")
    print("config OK")
    return EXIT_OK


def cmd_init(args) -> int:
    if args.list:
        width = max(26, *(len(n) for n in example_names()))
        for name in example_names():
            first = example_text(name).splitlines()[0].lstrip("# ").removeprefix("servo-design run config: ")
            print(f"{name:<{width}} {first.replace('servo-design sweep config: ', 'sweep: ')}")
        return EXIT_OK
    text = example_text(args.example)
    path = Path(args.path) if args.path else Path(f"{args.example}.yaml")
    if path.is_dir():
        path = path / f"{args.example}.yaml"
    if not path.parent.is_dir():
        raise ValueError(f"{path}: folder {path.parent} does not exist")
    try:
        with path.open("x", encoding="utf-8") as fh:  # "x": never overwrite an existing file
            fh.write(text)
    except FileExistsError:
        raise ValueError(f"{path}: file exists, not overwritten (choose another PATH or remove it)") from None
    print(f"wrote {path} (example {args.example}); check it with: servo-design check {path}")
    return EXIT_OK


def _formats(text: str | None, default: list[str]) -> list[str]:
    from .config import FORMATS
    if text is None:
        return list(default)
    out = [f.strip().lower() for f in text.split(",") if f.strip()]
    for f in out:
        if f not in FORMATS:
            raise ValueError(f"--formats: {f!r} is not a report format, expected a comma separated list of "
                             f"{', '.join(FORMATS)}")
    if not out:
        raise ValueError(f"--formats: empty, expected a comma separated list of {', '.join(FORMATS)}")
    return list(dict.fromkeys(out))


def check_out_dir(out_dir: Path, config_path: str, option: str = "--out") -> Path:
    """Refuse an output folder whose replacement would lose anything servo-design did not write.

    The run replaces ``out_dir`` as a whole once it is complete, so it must be
    new, empty, or an unchanged earlier output (every entry in its manifest),
    and must contain neither the config nor the working folder
    (:func:`servo_design.outputs.check_target`).
    """
    from .outputs import check_target
    return check_target(out_dir, option=option, protect=(config_path,))


def _failure_code(e: Exception, what: str) -> int:
    """The CLI boundary for a failed command: a config or output-folder problem is one line and exit 2,
    anything else one line ``<what> failed: <Type>: <message>`` and exit 1; never a traceback."""
    from .config import ConfigError
    from .outputs import OutputFolderError
    if isinstance(e, (ConfigError, OutputFolderError)):
        _err(str(e))
        return EXIT_USAGE
    msg = str(e).strip().splitlines()[0] if str(e).strip() else ""
    _err(f"{what} failed: {type(e).__name__}{': ' + msg if msg else ''}")
    return EXIT_FAILURE


def _locked(out_dir: Path, option: str, what: str, work):
    """``work()`` holding the lock of ``out_dir`` (one writer per folder); (None, its result) or (exit code, None).

    An interruption is 130/143/129, other failures as :func:`_failure_code`.
    """
    from .outputs import output_lock
    existed = out_dir.is_dir()
    try:
        with output_lock(out_dir, option):
            return None, work()
    except KeyboardInterrupt as e:
        _err(_interrupted_run(e, out_dir, existed))
        return _interrupt_code(e), None
    except Exception as e:  # noqa: BLE001 - the CLI boundary: one line, no traceback
        return _failure_code(e, what), None


def _folder_job(args, cfg, what: str, protect: list, work, folder: str | None = None, result_warnings: bool = True):
    """``work(out_dir, option)`` into ``--out`` (default ``reports/<folder>``, ``folder`` by default
    ``<name>-<what>``), checked, then under its lock.

    Returns (exit code or None, the result, out_dir); with ``result_warnings`` the result's warnings are
    printed to stderr.
    """
    out_dir = Path(args.out) if args.out else Path("reports") / (folder or f"{cfg.name}-{what}")
    option = "--out" if args.out else "output folder (default)"
    from .outputs import check_target
    check_target(out_dir, option=option, protect=protect)
    # the folder was checked above; the writer checks it again under the lock, before the swap
    code, result = _locked(out_dir, option, what, lambda: work(out_dir, option))
    if code is None and result_warnings:
        for w in result.warnings:
            print(f"warning: {w}", file=sys.stderr)
    return code, result, out_dir


def cmd_run(args) -> int:
    cfg = _load(args.config)
    formats = _formats(args.formats, cfg.report_formats)
    try:
        from .workflow import run
    except ImportError as e:
        _err(f"the run workflow is not available ({e})")
        return EXIT_FAILURE

    def work(out_dir, option):
        if not args.quiet:         # the config's warnings before the run (its progress follows)
            for w in cfg.warnings:
                print(f"warning: {w}", file=sys.stderr)
        return run(cfg, out_dir=out_dir, formats=formats, progress=not args.quiet)
    code, result, out_dir = _folder_job(args, cfg, "run", [args.config], work, folder=cfg.name,
                                        result_warnings=False)
    if code is not None:
        return code
    met = bool(getattr(result, "all_specs_met", True))
    if not args.quiet:
        print(f"done: {out_dir}" + ("" if met else " (some specs are not met; see the report)"))
    if args.strict and not met:
        return EXIT_SPECS
    return EXIT_OK


def cmd_sweep(args) -> int:
    if args.workers is not None and args.workers < 1:
        raise ValueError(f"--workers: {args.workers} is not a positive number of workers")
    if args.scheduler is not None and args.executor != "dask":
        raise ValueError("--scheduler: only with --executor dask")
    formats = _formats(args.formats, ["html", "pdf"])
    if args.out:  # the default reports/<name>-sweep needs the config's name: the sweep layer checks it
        check_out_dir(Path(args.out), args.config)
    try:
        from .sweep import run_sweep
    except ImportError as e:
        _err(f"sweeps are not available ({e})")
        return EXIT_FAILURE
    try:
        run_sweep(args.config, executor=args.executor, scheduler=args.scheduler, workers=args.workers,
                  out=args.out, resume=args.resume, progress=not args.quiet, formats=formats,
                  option="--out" if args.out else "output folder (default)")
    except KeyboardInterrupt as e:
        _err(f"{_interruption(e)}; finished tasks are kept, continue with --resume")
        return _interrupt_code(e)
    except Exception as e:  # noqa: BLE001 - the CLI boundary
        return _failure_code(e, "sweep")
    return EXIT_OK


def cmd_simulate(args) -> int:
    cfg = _load(args.config)
    from .simulation import error_text, prepare_simulation, run_simulation, write_simulation
    inputs = prepare_simulation(cfg, command=args.command_file, reference=args.reference, profile=args.profile,
                                controller=args.controller, open_loop=args.open_loop)   # all input checked here

    def work(out_dir, option):
        sim = run_simulation(cfg, inputs)
        write_simulation(sim, out_dir, option)
        return sim
    code, sim, out_dir = _folder_job(args, cfg, "simulate",
                                     [args.config] + [f for f in (args.command_file, args.reference) if f], work)
    if code is not None:
        return code
    text = error_text(sim)
    if text:
        print(text)
    print(f"done: {out_dir}")
    return EXIT_OK


def cmd_identify(args) -> int:
    cfg = _load(args.config)
    formats = _formats(args.formats, cfg.report_formats)
    from .identification.workflow import prepare_identification, run_identification, summary, write_identification
    inputs = prepare_identification(cfg, args.config, args.data, fit=args.fit, frf=args.frf,
                                    validate=args.validate, controller=args.controller)   # all input checked here

    def work(out_dir, option):
        run = run_identification(inputs, progress=not args.quiet)
        write_identification(run, out_dir, option, formats=tuple(formats))
        return run
    code, run, out_dir = _folder_job(args, cfg, "identify", [args.config, *args.data, *(args.validate or [])], work)
    if code is not None:
        return code
    for line in summary(run):          # the result (--quiet silences the progress only)
        print(line)
    print(f"done: {out_dir}")
    return EXIT_OK


class Terminated(KeyboardInterrupt):
    """SIGTERM or SIGHUP, raised in the main thread so that the run unwinds as on Ctrl-C."""

    def __init__(self, signum: int):
        super().__init__(signum)
        self.signum = signum


def _interruption(e: BaseException) -> str:
    import signal
    signum = e.signum if isinstance(e, Terminated) else signal.SIGINT
    return "interrupted" if signum == signal.SIGINT else f"interrupted by {signal.Signals(signum).name}"


def _interrupted_run(e: BaseException, out_dir: Path, existed: bool) -> str:
    """The one line of an interrupted run: whether the new output was already in place."""
    from .outputs import COMMITTED
    try:
        done = out_dir.resolve() in COMMITTED
    except (OSError, RuntimeError):
        done = False
    if done:
        return f"{_interruption(e)} after the new output was in place at {out_dir}"
    return f"{_interruption(e)}; no output written" + (f", {out_dir} is as it was" if existed else "")


def _interrupt_code(e: BaseException) -> int:
    """128 + the signal number: 130 for SIGINT, 143 for SIGTERM, 129 for SIGHUP."""
    return 128 + (e.signum if isinstance(e, Terminated) else 2)


def _install_signal_handlers() -> None:
    import signal
    import threading
    if threading.current_thread() is not threading.main_thread():
        return

    from .outputs import defer_signal

    def handler(signum, frame):
        if defer_signal(signum):      # the output swap is under way: raised right after it
            return
        # once is enough: a second signal while unwinding must not break the clean-up
        for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
            signal.signal(sig, signal.SIG_IGN)
        raise Terminated(signum)
    for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
        signal.signal(sig, handler)


COMMANDS = {"check": cmd_check, "init": cmd_init, "run": cmd_run, "sweep": cmd_sweep, "simulate": cmd_simulate,
            "identify": cmd_identify}


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``servo-design``; returns the exit code."""
    parser = _parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as e:  # argparse: usage error (2) or --help/--version (0)
        return int(e.code) if isinstance(e.code, int) else EXIT_USAGE
    from .config import ConfigError
    import signal
    previous = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)}
    _install_signal_handlers()
    try:
        return COMMANDS[args.command](args)
    except ConfigError as e:
        _err(str(e))
        return EXIT_USAGE
    except ValueError as e:  # bad usage or a value the config layer did not catch
        _err(str(e).splitlines()[0] if str(e) else type(e).__name__)
        return EXIT_USAGE
    except OSError as e:  # e.g. init into a read-only folder
        _err(f"{getattr(e, 'filename', '') or ''}: {e.strerror or e}".lstrip(": "))
        return EXIT_FAILURE
    except KeyboardInterrupt as e:
        _err(_interruption(e))
        return _interrupt_code(e)
    finally:          # main() is also called in-process (tests): give the caller its handlers back
        import threading
        if threading.current_thread() is threading.main_thread():
            for sig, h in previous.items():
                signal.signal(sig, h if h is not None else signal.SIG_DFL)


if __name__ == "__main__":
    sys.exit(main())
