"""No orphaned processes, through the CLI as a user runs it.

Each end-to-end test starts ``servo-design sweep`` or ``run`` with its stdout
and stderr on pipes, waits until the workers exist, records every descendant
(pool workers, the multiprocessing resource tracker, Dask workers), sends the
tool SIGKILL and checks that 5 s later none of the recorded processes is
alive and both pipes have reached EOF (no descendant still holds them, so a
script waiting on the tool does not hang). Any process a failing test leaves
is killed in its cleanup.
"""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import psutil
import pytest
import yaml

from servo_design import procs
from test_hardening_base import mutated

pytestmark = pytest.mark.skipif(os.name != "posix", reason="SIGKILL of the parent: POSIX")

GRACE_S = 5.0             # the promise: gone within 5 s of the parent's death
START_TIMEOUT_S = 120.0   # generous: the CI machine may be loaded


def _sweep_config(folder: Path, variants: int = 6) -> Path:
    """The small hardening config (one point, one PID, one step) with a study over the load mass."""
    cfg = mutated({"report.detail_points": "none"})
    cfg["sweep"] = {"study": {"parameters": {"load.mass": [f"{300 + 100 * i} kg" for i in range(variants)]}}}
    p = folder / "sweep.yaml"
    p.write_text(yaml.safe_dump(cfg, sort_keys=False))
    return p


class _Drain:
    """Read a pipe to its end in a thread (so that it never fills); ``eof`` is set at EOF."""

    def __init__(self, pipe):
        self.eof = threading.Event()
        self.data = bytearray()
        threading.Thread(target=self._read, args=(pipe,), daemon=True).start()

    def _read(self, pipe):
        for chunk in iter(lambda: pipe.read1(65536), b""):
            self.data += chunk
        self.eof.set()


class _Tool:
    """The CLI in a subprocess with piped stdout/stderr, and the processes it started."""

    def __init__(self, args: list[str], cwd: Path, env: dict[str, str] | None = None):
        """``args``: the CLI's arguments, or a full command line when it starts with sys.executable."""
        argv = args if args[:1] == [sys.executable] else [sys.executable, "-m", "servo_design.cli", *args]
        self.proc = subprocess.Popen(argv, cwd=cwd,
                                     stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                     env={**os.environ, **(env or {})})
        self.out, self.err = _Drain(self.proc.stdout), _Drain(self.proc.stderr)
        self.seen: dict[int, psutil.Process] = {}

    def descendants(self) -> list[psutil.Process]:
        """Every live descendant now; each is also recorded in ``seen``."""
        try:
            kids = psutil.Process(self.proc.pid).children(recursive=True)
        except psutil.NoSuchProcess:
            return []
        for k in kids:
            self.seen.setdefault(k.pid, k)
        return kids

    def wait_for(self, what: str, ready) -> None:
        """Poll until ``ready()``; fail (with the tool's stderr) if the tool ends or time runs out."""
        t0 = time.monotonic()
        while not ready():
            if self.proc.poll() is not None:
                pytest.fail(f"the tool ended (rc {self.proc.returncode}) before {what}: "
                            f"{self.err.data.decode(errors='replace')[-2000:]}")
            if time.monotonic() - t0 > START_TIMEOUT_S:
                pytest.fail(f"no {what} within {START_TIMEOUT_S} s")
            time.sleep(0.1)
        self.descendants()

    def kill_and_check(self) -> None:
        """SIGKILL the tool; assert that within GRACE_S no recorded descendant lives and both pipes hit EOF."""
        assert self.seen, "no descendant was recorded"
        deadline = self.killed_at() + GRACE_S
        while time.monotonic() < deadline and (_alive(self.seen.values()) or not self.eof()):
            time.sleep(0.1)
        alive = [f"{p.pid} {' '.join(p.cmdline())[:120]}" for p in _alive(self.seen.values())]
        assert not alive, f"alive {GRACE_S} s after the parent's SIGKILL: {alive}"
        assert self.eof(), "a descendant still holds the caller's stdout or stderr"

    def killed_at(self) -> float:
        """SIGKILL the tool now; the monotonic time of the kill."""
        os.kill(self.proc.pid, signal.SIGKILL)
        self.proc.wait()
        return time.monotonic()

    def eof(self) -> bool:
        return self.out.eof.is_set() and self.err.eof.is_set()

    def cleanup(self) -> None:
        """Kill whatever a failing test left behind (only the processes recorded here)."""
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait()
        for p in _alive(self.seen.values()):
            try:
                p.kill()
            except psutil.Error:
                pass


def _alive(processes) -> list[psutil.Process]:
    out = []
    for p in processes:
        try:
            # is_running also compares the start time: a reused pid is not ours
            if p.is_running() and p.status() != psutil.STATUS_ZOMBIE:
                out.append(p)
        except psutil.NoSuchProcess:
            pass
    return out


def _cmdlines(processes) -> list[str]:
    out = []
    for p in processes:
        try:
            out.append(" ".join(p.cmdline()))
        except psutil.Error:
            pass
    return out


@pytest.fixture
def tools():
    started: list[_Tool] = []
    yield lambda *a, **k: started.append(_Tool(*a, **k)) or started[-1]
    for t in started:
        t.cleanup()


def _sweep_ready(tool: _Tool, out: Path, workers: int):
    """Ready when the pool workers and the tracker exist and a first task is stored (the others compute)."""
    from servo_design.sweep import task_store
    store = task_store(out)

    def ready() -> bool:
        lines = _cmdlines(tool.descendants())
        spawned = sum("spawn_main" in c for c in lines)
        tracker = any("resource_tracker" in c for c in lines)
        return spawned >= workers and tracker and store.is_dir() and any(store.glob("*.json"))
    return ready


# ---------------------------------------------------------------------------
# The mechanism itself
# ---------------------------------------------------------------------------
def _pool_pdeathsig() -> int:
    with procs.worker_pool(1, "spawn") as pool:
        return pool.submit(procs.get_pdeathsig).result(timeout=120)


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="PR_SET_PDEATHSIG is Linux only")
def test_pool_workers_get_pdeathsig_only_from_the_main_thread():
    """A pool made in the main thread sets SIGKILL as its workers' parent-death signal; one made in
    another thread does not (that thread's exit would kill the workers). Budget: about 5 s."""
    assert _pool_pdeathsig() == signal.SIGKILL
    got = []
    t = threading.Thread(target=lambda: got.append(_pool_pdeathsig()))
    t.start()
    t.join(120)
    assert got == [0]


def hold_gil(seconds: int, marker: str) -> int:
    """A task stuck in a compiled call that holds the GIL (libc ``sleep`` through ``ctypes.PyDLL``)."""
    import ctypes
    Path(marker).touch()
    return ctypes.PyDLL(None).sleep(seconds)


# a parent that keeps one spawn worker inside hold_gil (argv: the tests folder, seconds, marker)
_GIL_PARENT = """
import sys, time
sys.path.insert(0, sys.argv[1])
from servo_design.procs import worker_pool
from test_reliability_procs import hold_gil
with worker_pool(1, "spawn") as pool:
    pool.submit(hold_gil, int(sys.argv[2]), sys.argv[3])
    time.sleep(300)
"""


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="PR_SET_PDEATHSIG is Linux only")
@pytest.mark.parametrize("mechanism", ["pdeathsig", "fallback"])
def test_a_worker_in_a_gil_holding_call_dies_with_the_parent(tmp_path, tools, mechanism):
    """A worker inside a compiled call that holds the GIL for CALL_S. PR_SET_PDEATHSIG kills it at
    once. The fallback alone (a Python thread) cannot run until the call returns: the worker is
    still alive 5 s after the kill and exits only after the call (the limit documented in
    docs/hardening.md). Budget: about 5 s (pdeathsig), 15 s (fallback)."""
    call_s, marker = 10, tmp_path / "in-call"
    env = {procs.NO_PDEATHSIG_ENV: "1"} if mechanism == "fallback" else {}
    tool = tools([sys.executable, "-c", _GIL_PARENT, str(Path(__file__).parent), str(call_s), str(marker)],
                 tmp_path, env)
    tool.wait_for("the worker inside the call", marker.exists)
    started = time.monotonic()
    if mechanism == "pdeathsig":
        tool.kill_and_check()
        return
    killed = tool.killed_at()
    while time.monotonic() < killed + GRACE_S:
        time.sleep(0.1)
    if time.monotonic() < started + call_s - 1:        # the call has not returned yet
        assert _alive(tool.seen.values()), "the fallback acted inside a GIL-holding call"
    deadline = started + call_s + GRACE_S
    while time.monotonic() < deadline and (_alive(tool.seen.values()) or not tool.eof()):
        time.sleep(0.1)
    assert not _alive(tool.seen.values()), "the fallback did not act once the call returned"
    assert tool.eof()


# ---------------------------------------------------------------------------
# Through the CLI
# ---------------------------------------------------------------------------
@pytest.mark.parametrize("mechanism", ["pdeathsig", "fallback"])
def test_sweep_processes_kill9_leaves_no_process(tmp_path, tools, mechanism):
    """``sweep --executor processes``: the spawn workers and the resource tracker die with the
    parent, and the caller's pipes reach EOF. ``fallback`` switches PR_SET_PDEATHSIG off to
    test the portable watchdog alone. Budget: about 15 s each (a first task must finish)."""
    cfg, out = _sweep_config(tmp_path), tmp_path / "out"
    env = {procs.NO_PDEATHSIG_ENV: "1"} if mechanism == "fallback" else {}
    tool = tools(["sweep", str(cfg), "--executor", "processes", "--workers", "2", "--out", str(out),
                  "--quiet", "--formats", "html"], tmp_path, env)
    tool.wait_for("pool workers with a finished task", _sweep_ready(tool, out, 2))
    assert any("resource_tracker" in c for c in _cmdlines(tool.seen.values()))
    tool.kill_and_check()


def test_sweep_dask_kill9_leaves_no_process(tmp_path, tools):
    """``sweep --executor dask`` (LocalCluster): the scheduler and the nannies run in the parent, so
    they die with it; its worker processes and the resource tracker must follow, and the caller's
    pipes reach EOF. Budget: about 20 s (a first task must finish)."""
    pytest.importorskip("dask.distributed")
    cfg, out = _sweep_config(tmp_path), tmp_path / "out"
    tool = tools(["sweep", str(cfg), "--executor", "dask", "--workers", "2", "--out", str(out),
                  "--quiet", "--formats", "html"], tmp_path)
    tool.wait_for("Dask workers with a finished task", _sweep_ready(tool, out, 2))
    tool.kill_and_check()


@pytest.mark.parametrize("stage", ["figures", "design"])
def test_run_workers_kill9_leaves_no_process(tmp_path, tools, stage):
    """``run`` killed while its two forked workers work, drawing figures or tuning the design's
    candidates (the other stage serial): they die with the parent and the caller's pipes reach
    EOF. The test hook SERVO_DESIGN_TEST_WORKER_SLEEP holds the workers in their stage so that
    the kill lands there. Budget: about 15 s each (the run's compute first)."""
    cfg = tmp_path / "cfg.yaml"
    # four positions: with the eight robustness corners the design is large enough to fork
    grid = {"operating_grid.positions": ["100 mm", "200 mm", "300 mm", "400 mm"]} if stage == "design" else {}
    cfg.write_text(yaml.safe_dump(mutated(grid), sort_keys=False))
    env = {"SERVO_DESIGN_FIGURE_WORKERS": "2" if stage == "figures" else "1",
           "SERVO_DESIGN_DESIGN_WORKERS": "2" if stage == "design" else "1", procs.SLEEP_ENV: "120"}
    tool = tools(["run", str(cfg), "--out", str(tmp_path / "out"), "--quiet"], tmp_path, env)
    tool.wait_for(f"two {stage} workers", lambda: len(tool.descendants()) >= 2)
    time.sleep(0.5)     # let them reach their initializer (a kill before it is covered by getppid)
    assert len(tool.descendants()) == 2
    if stage == "design":
        assert not (tmp_path / "out" / "timings.json").exists()     # killed before the run ended
    tool.kill_and_check()
