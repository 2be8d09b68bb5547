"""Benchmark: the report stages of the main job, seconds per figure and per PDF page.

Computes the result of the main-job config once (``workflow.compute``, cached
as a pickle for the later rounds), then times, on that result:

- ``plots.make_figures`` (the two forked workers of a normal run): wall time
  and CPU time (this process and its children) per figure;
- ``render.render_report(..., formats=("html", "pdf"))`` (HTML, then WeasyPrint
  render + write of the PDF): wall and CPU time per PDF page.

With ``--baseline REV`` the same measurement runs on a checkout of REV
(``git worktree add``) in alternating rounds with the working tree, and the
ratios baseline / current are printed. Then the PDF step alone is compared
A/B in this one process: WeasyPrint renders and writes each version's
PDF input (the HTML its PDF is made from, with that version's PNG handling)
in turn, render and write timed apart, which cancels most of the load of a
shared machine. ``--whole`` adds one whole run (``workflow.run``, YAML to
report) per version and prints its stage times. Timings on a loaded machine are
noisy: the CPU times and the ratio of alternating rounds are the steadier
figures. No assertion: this is a measurement.

Usage::

    python benchmarks/report_speed.py [CONFIG] [--rounds N] [--baseline REV] [--whole] [--keep DIR]
"""
from __future__ import annotations

import argparse
import json
import os
import pickle
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DEFAULT = ROOT / "configs" / "industrial-63-36.yaml"


def _cpu() -> float:
    t = os.times()
    return t.user + t.system + t.children_user + t.children_system


def measure(config: str, cache: str | None, out: str | None) -> dict:
    """One round in this process: figures and PDF of the (cached) result of ``config``."""
    from servo_design.config import load_config
    from servo_design.report import plots, render
    from servo_design.workflow import compute
    if cache and Path(cache).exists():
        with open(cache, "rb") as fh:
            result = pickle.load(fh)
    else:
        result = compute(load_config(config))
        if cache:
            with open(cache, "wb") as fh:
                pickle.dump(result, fh)
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(out) if out else Path(tmp)
        figdir = folder / "figures"
        figdir.mkdir(parents=True, exist_ok=True)
        w0, c0 = time.perf_counter(), _cpu()
        figs = plots.make_figures(result, figdir)
        w1, c1 = time.perf_counter(), _cpu()
        render.render_report(result, figs, folder, formats=("html", "pdf"))
        w2, c2 = time.perf_counter(), _cpu()
        try:        # the HTML the PDF is made from (a version whose PDF links the figure files)
            pdf_html = render.render_html(result, figs, folder, inline=False)
        except TypeError:                   # an older version: the PDF comes from report.html
            pdf_html = (folder / "report.html").read_text(encoding="utf-8")
        (folder / "pdf_input.html").write_text(pdf_html, encoding="utf-8")
        from pypdf import PdfReader
        pages = len(PdfReader(str(folder / "report.pdf")).pages)
        png_bytes = sum((folder / f.file).stat().st_size for f in figs)
        pdf_bytes = (folder / "report.pdf").stat().st_size
    return {"n_figures": len(figs), "n_pages": pages, "fig_wall": w1 - w0, "fig_cpu": c1 - c0,
            "pdf_wall": w2 - w1, "pdf_cpu": c2 - c1, "png_MB": png_bytes / 1e6, "pdf_MB": pdf_bytes / 1e6}


def _pdf_context(src: Path):
    """The PNG pass-through of the version at ``src`` (report/pdf.py), or a no-op for a version without."""
    import contextlib
    import importlib.util
    f = Path(src) / "servo_design" / "report" / "pdf.py"
    if not f.exists():
        return contextlib.nullcontext
    spec = importlib.util.spec_from_file_location(f"_pdf_{abs(hash(str(src)))}", f)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return getattr(mod, "png_passthrough", contextlib.nullcontext)


def pdf_ab(htmls: dict[str, Path], srcs: dict[str, Path], n: int) -> dict[str, dict]:
    """WeasyPrint render, then write, of each version's PDF input in turn (with that version's PNG
    handling), ``n`` times: best CPU and wall times of render, write and both, pages."""
    import logging

    import weasyprint
    logging.getLogger("weasyprint").setLevel(logging.ERROR)
    logging.getLogger("fontTools").setLevel(logging.ERROR)
    weasyprint.HTML(string="<p>warm-up</p>").write_pdf()
    texts = {k: p.read_text(encoding="utf-8") for k, p in htmls.items()}
    ctx = {k: _pdf_context(srcs[k]) for k in htmls}
    keys = ("cpu", "wall", "render_cpu", "render_wall", "write_cpu", "write_wall")
    out: dict[str, dict] = {k: {q: float("inf") for q in keys} for k in htmls}
    for _ in range(n):
        for k, html in texts.items():
            with ctx[k]():
                w0, c0 = time.perf_counter(), _cpu()
                doc = weasyprint.HTML(string=html, base_url=str(htmls[k].parent)).render()
                w1, c1 = time.perf_counter(), _cpu()
                doc.write_pdf()
                w2, c2 = time.perf_counter(), _cpu()
            got = {"cpu": c2 - c0, "wall": w2 - w0, "render_cpu": c1 - c0, "render_wall": w1 - w0,
                   "write_cpu": c2 - c1, "write_wall": w2 - w1}
            out[k] = {**{q: min(out[k][q], got[q]) for q in keys}, "pages": len(doc.pages)}
    return out


def whole_run(config: str) -> dict:
    """One whole run of ``config`` (YAML to report) in this process: its stage times and total."""
    from servo_design.config import load_config
    from servo_design.workflow import run
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        res = run(load_config(config), out_dir=Path(tmp) / "out", progress=False)
        total = time.perf_counter() - t0
    return {"total": total, **{k: float(v) for k, v in res.timings.items()}}


def _worker(src: Path, config: str, cache: str, out: str | None = None, whole: bool = False) -> dict:
    env = dict(os.environ, PYTHONPATH=str(src))
    cmd = [sys.executable, str(Path(__file__).resolve()), config, "--worker", "--cache", cache]
    if out:
        cmd += ["--keep", out]
    if whole:
        cmd += ["--whole"]
    r = subprocess.run(cmd, env=env, cwd=str(src), capture_output=True, text=True)
    if r.returncode:
        raise SystemExit(f"worker on {src} failed:\n{r.stderr[-3000:]}")
    return json.loads(r.stdout.strip().splitlines()[-1])


def _best(rounds: list[dict]) -> dict:
    """Best of the rounds of each time, and (``median_*``) their median."""
    import statistics
    keys = ("fig_wall", "fig_cpu", "pdf_wall", "pdf_cpu")
    return {**rounds[0], **{k: min(r[k] for r in rounds) for k in keys},
            **{f"median_{k}": statistics.median(r[k] for r in rounds) for k in keys}}


def _print(name: str, m: dict) -> None:
    nf, npg = m["n_figures"], m["n_pages"]
    print(f"  {name}: {nf} figures, {npg} PDF pages, PNGs {m['png_MB']:.2f} MB, PDF {m['pdf_MB']:.2f} MB")
    print(f"    figures  {m['fig_wall']:6.2f} s wall = {m['fig_wall'] / nf:.3f} s/figure "
          f"(CPU {m['fig_cpu']:6.2f} s = {m['fig_cpu'] / nf:.3f} s/figure)")
    print(f"    PDF      {m['pdf_wall']:6.2f} s wall = {m['pdf_wall'] / npg:.3f} s/page   "
          f"(CPU {m['pdf_cpu']:6.2f} s = {m['pdf_cpu'] / npg:.3f} s/page)")
    print(f"    medians: figures {m['median_fig_wall'] / nf:.3f} s/figure wall, {m['median_fig_cpu'] / nf:.3f} CPU; "
          f"PDF {m['median_pdf_wall'] / npg:.3f} s/page wall, {m['median_pdf_cpu'] / npg:.3f} CPU")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("config", nargs="?", default=str(DEFAULT))
    ap.add_argument("--rounds", type=int, default=2, help="alternating rounds (best of them is printed)")
    ap.add_argument("--baseline", metavar="REV", help="also measure a checkout of REV, side by side")
    ap.add_argument("--keep", metavar="DIR", help="write the figures and report.pdf of the last round here")
    ap.add_argument("--whole", action="store_true", help="also one whole run (YAML to report) per version")
    ap.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--cache", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    config = str(Path(args.config).resolve())
    if args.worker:
        print(json.dumps(whole_run(config) if args.whole else measure(config, args.cache, args.keep)))
        return 0

    with tempfile.TemporaryDirectory() as tmp:
        versions = {"current": ROOT}
        base_dir = None
        if args.baseline:
            base_dir = Path(tmp) / "base"
            subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "--detach", "-q", str(base_dir),
                            args.baseline], check=True)
            versions = {f"baseline {args.baseline}": base_dir, "current": ROOT}
        try:
            rounds: dict[str, list] = {k: [] for k in versions}
            keeps: dict[str, str] = {}
            for i in range(max(1, args.rounds)):
                for k, src in versions.items():
                    keep = args.keep if (k == "current" and args.keep) else str(Path(tmp) / f"out{list(versions).index(k)}")
                    keeps[k] = keep
                    rounds[k].append(_worker(src, config, str(Path(tmp) / f"{abs(hash(k))}.pkl"), keep))
                    print(f"round {i + 1} {k}: figures {rounds[k][-1]['fig_wall']:.2f} s, "
                          f"PDF {rounds[k][-1]['pdf_wall']:.2f} s", flush=True)
            ab = pdf_ab({k: Path(v) / "pdf_input.html" for k, v in keeps.items()}, versions,
                        max(3, args.rounds)) if len(versions) == 2 else {}
            wholes = {k: _worker(src, config, "", whole=True) for k, src in versions.items()} if args.whole else {}
        finally:
            if base_dir is not None:
                subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", str(base_dir)])
    print(f"{Path(config).name}: best of {args.rounds} round(s) (and their medians)")
    best = {k: _best(v) for k, v in rounds.items()}
    for k, m in best.items():
        _print(k, m)
    if len(best) == 2:
        (kb, b), (_, c) = best.items()
        print(f"  ratio {kb} / current:")
        for what, key, unit in (("figures", "fig", "n_figures"), ("PDF", "pdf", "n_pages")):
            rw = (b[f"{key}_wall"] / b[unit]) / (c[f"{key}_wall"] / c[unit])
            rc = (b[f"{key}_cpu"] / b[unit]) / (c[f"{key}_cpu"] / c[unit])
            print(f"    {what:8s} per {'figure' if key == 'fig' else 'page'}: {rw:5.1f} x wall, {rc:5.1f} x CPU; "
                  f"stage total {b[f'{key}_wall'] / c[f'{key}_wall']:5.1f} x wall")
    if ab:
        print(f"  PDF A/B in one process (WeasyPrint render + write of each version's PDF input, "
              f"alternating, best of {max(3, args.rounds)}):")
        for k, m in ab.items():
            npg = m["pages"]
            print(f"    {k}: {m['cpu']:6.2f} s CPU = {m['cpu'] / npg:.3f} s/page, {m['wall']:6.2f} s wall = "
                  f"{m['wall'] / npg:.3f} s/page ({npg} pages); render {m['render_wall'] / npg:.3f} s/page "
                  f"(CPU {m['render_cpu'] / npg:.3f}), write {m['write_wall'] / npg:.3f} s/page "
                  f"(CPU {m['write_cpu'] / npg:.3f})")
        (kb, b), (_, c) = ab.items()
        print(f"    ratio per page: {(b['cpu'] / b['pages']) / (c['cpu'] / c['pages']):.1f} x CPU, "
              f"{(b['wall'] / b['pages']) / (c['wall'] / c['pages']):.1f} x wall")
    for k, w in wholes.items():
        print(f"  whole run, {k}: " + ", ".join(f"{n} {v:.2f} s" for n, v in w.items() if n != "total")
              + f"; total {w['total']:.2f} s")
    if len(wholes) == 2:
        (kb, b), (_, c) = wholes.items()
        print(f"  whole run ratio {kb} / current: {b['total'] / c['total']:.2f} x "
              f"(figures {b['figures'] / c['figures']:.1f} x, report pdf {b['report pdf'] / c['report pdf']:.1f} x)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
