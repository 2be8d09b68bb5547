"""Benchmark: our compiled closed-loop simulator vs ``control.input_output_response``.

The same 1 s, 10 mm closed-loop position step of the default plant (P control,
Kp = 30 /m, valve command saturated at |u| <= 1), simulated three ways:

* ours: :func:`servo_design.sim.closed_loop.simulate` (compiled Rosenbrock 2(3), 1 kHz
  sampled controller with zero-order hold), default settings (rtol 1e-3,
  Jacobian every 3 steps), also with the Jacobian every step and with rtol 1e-2;
* python-control: the ``NonlinearIOSystem`` closed loop (``plant.to_iosystem``
  interconnected with a static saturated P controller) through
  ``control.input_output_response`` with its default solver (RK45). It is a
  continuous-time loop: python-control cannot interconnect a sampled
  controller with the continuous plant;
* a tight-tolerance reference of *our* sampled loop (SciPy Radau, rtol 1e-10).

Prints wall times, the speed ratio, our real-time factor end to end through
``simulate()`` (best and median wall time of the repeats, and the median CPU
time per simulated second, which a busy machine disturbs less), the split
between the compiled kernel and the Python around it, and the agreements:
ours vs the reference (same sampled model: final position within 1 um), and
ours vs python-control (different controller timing: continuous vs 1 ms ZOH,
so they differ by a fraction of the step; the run with a 0.1 ms sample time
shows that the gap is the sampling, not the integrators).

    python benchmarks/simulate_closed_loop.py                 # 1 s
    python benchmarks/simulate_closed_loop.py --duration 0.05 # CI smoke size
"""
from __future__ import annotations

import argparse
import time

import numpy as np

KP = 30.0          # [1/m] P gain: Kp * K_v ~ 0.06 omega_h, well damped for the lightly damped plant
STEP = 0.01        # [m]
X_START = 0.25     # [m]
TS = 1e-3          # [s] controller sample time

#: Stated agreement tolerances (checked by the CI smoke test).
TOL_FINAL_VS_REFERENCE = 1e-6          # [m] final position, ours vs tight reference (same sampled loop), settled run
TOL_REF_REL_STEP = 2e-3                # max |x_ours - x_ref| / step over the run (also mid-transient)
TOL_CT_REL_STEP = 0.05                 # max |x_ours - x_ct| / step, 1 ms ZOH vs continuous P
TOL_CT_REL_STEP_FAST = 0.01            # same with a 0.1 ms sample time


def p_controller(ts: float):
    from servo_design.controller import DiscreteController
    return DiscreteController("P", ts, ("r", "x_p"), np.zeros((0, 0)), np.zeros((0, 2)), np.zeros((1, 0)),
                              np.array([[KP, -KP]]))


def ct_closed_loop(plant):
    """Continuous closed loop as a python-control NonlinearIOSystem: u = sat(Kp (r - x_p))."""
    import control as ct
    plant_sys = plant.to_iosystem(name="plant", outputs=("x_p",))
    ctrl = ct.nlsys(None, lambda t, x, u, params: np.clip(KP * (u[0] - u[1]), -1.0, 1.0),
                    inputs=["r", "y"], outputs=["u_v"], name="ctrl")
    return ct.interconnect([plant_sys, ctrl], connections=[["plant.u_v", "ctrl.u_v"], ["ctrl.y", "plant.x_p"]],
                           inplist=["ctrl.r", "plant.F_ext"], outlist=["plant.x_p"], name="closed_loop")


def timings(fn, repeat: int):
    """(wall times, CPU times) [s] of ``repeat`` calls of ``fn``, and the last result."""
    wall, cpu, out = [], [], None
    for _ in range(repeat):
        t0, c0 = time.perf_counter(), time.process_time()
        out = fn()
        wall.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    return np.array(wall), np.array(cpu), out


def best_time(fn, repeat: int, clock=time.perf_counter):
    best, out = np.inf, None
    for _ in range(repeat):
        t0 = clock()
        out = fn()
        best = min(best, clock() - t0)
    return best, out


def run(duration: float = 1.0, repeat: int = 20, reference: bool = True) -> dict:
    """Run the benchmark; returns the printed figures as a dict (SI, seconds)."""
    import control as ct

    from servo_design.plant import HydraulicServoPlant
    from servo_design.sim.closed_loop import StepScenario, rest_state, simulate

    plant = HydraulicServoPlant()
    scen = StepScenario(duration=duration, start=X_START, size=STEP, t_step=0.0)
    x0, _, _ = rest_state(plant, X_START)
    t0 = time.perf_counter()
    simulate(plant, p_controller(TS), scen, x0=x0)                    # compile or load the numba cache
    t_compile = time.perf_counter() - t0
    kernel = []

    def ours_run():
        res = simulate(plant, p_controller(TS), scen, x0=x0)
        kernel.append(res.info["wall_time_s"])
        return res
    walls, cpus, ours = timings(ours_run, repeat)
    kernel = np.array(kernel)
    t_ours, t_kernel, t_ours_cpu = float(walls.min()), float(kernel.min()), float(cpus.min())
    fast = simulate(plant, p_controller(TS / 10), scen, x0=x0)
    loose = dict(rtol=1e-2)
    t_loose, ours_loose = best_time(lambda: simulate(plant, p_controller(TS), scen, x0=x0, **loose), repeat)
    t_exactjac, ours_exactjac = best_time(lambda: simulate(plant, p_controller(TS), scen, x0=x0, jac_max_age=1),
                                          repeat)

    cl = ct_closed_loop(plant)
    T = ours.t
    U = np.vstack([np.full(T.size, X_START + STEP), np.zeros(T.size)])
    t_ct, resp = best_time(lambda: ct.input_output_response(cl, T, U, X0=x0), 1)
    t_ct_cpu, _ = best_time(lambda: ct.input_output_response(cl, T, U, X0=x0), 1, time.process_time)
    x_ct = np.asarray(resp.outputs).reshape(-1)

    out = {"duration_s": duration, "repeat": repeat, "compile_or_cache_s": t_compile, "ours_s": t_ours, "ours_kernel_s": t_kernel,
           "ct_s": t_ct, "ratio": t_ct / t_ours, "realtime_factor": duration / t_ours,
           "ours_cpu_s": t_ours_cpu, "ct_cpu_s": t_ct_cpu, "ratio_cpu": t_ct_cpu / max(t_ours_cpu, 1e-9),
           "realtime_factor_cpu": duration / max(t_ours_cpu, 1e-9),
           "ours_median_s": float(np.median(walls)), "ours_cpu_median_s": float(np.median(cpus)),
           "kernel_median_s": float(np.median(kernel)), "python_median_s": float(np.median(walls - kernel)),
           "realtime_factor_median": duration / float(np.median(walls)),
           "realtime_factor_cpu_median": duration / max(float(np.median(cpus)), 1e-9),
           "ratio_cpu_median": t_ct_cpu / max(float(np.median(cpus)), 1e-9),
           "steps": ours.info["n_steps"], "rejected": ours.info["n_rejected"],
           "loose_s": t_loose, "loose_realtime_factor": duration / t_loose, "exactjac_s": t_exactjac,
           "ct_max_rel_step": float(np.max(np.abs(ours.x[:, 0] - x_ct)) / STEP),
           "ct_fast_max_rel_step": float(np.max(np.abs(np.interp(T, fast.t, fast.x[:, 0]) - x_ct)) / STEP),
           "final_ours_m": float(ours.x[-1, 0]), "final_ct_m": float(x_ct[-1])}
    if reference:
        t_ref, ref = best_time(lambda: simulate(plant, p_controller(TS), scen, x0=x0, method="radau",
                                                rtol=1e-10, atol=1e-10 * np.array([1, 1, 1e8, 1e8, 1, 1e3])), 1)
        out.update(ref_s=t_ref, final_vs_ref_m=float(abs(ours.x[-1, 0] - ref.x[-1, 0])),
                   max_vs_ref_m=float(np.max(np.abs(ours.x[:, 0] - ref.x[:, 0]))),
                   loose_final_vs_ref_m=float(abs(ours_loose.x[-1, 0] - ref.x[-1, 0])),
                   loose_max_vs_ref_m=float(np.max(np.abs(ours_loose.x[:, 0] - ref.x[:, 0]))),
                   exactjac_max_vs_ref_m=float(np.max(np.abs(ours_exactjac.x[:, 0] - ref.x[:, 0]))))
    return out


def report(r: dict) -> None:
    print(f"closed-loop step {STEP * 1e3:g} mm, {r['duration_s']:g} s simulated, sample time {TS * 1e3:g} ms")
    print(f"  numba compile / cache load       {r['compile_or_cache_s']:9.3f} s")
    print(f"  ours (simulate, best)            {r['ours_s'] * 1e3:9.3f} ms  (kernel {r['ours_kernel_s'] * 1e3:.3f} ms, "
          f"{r['steps']} steps, {r['rejected']} rejected)")
    print(f"  ours, Jacobian every step        {r['exactjac_s'] * 1e3:9.3f} ms  "
          "(jac_max_age=1, the plain ode23s scheme)")
    print(f"  ours, rtol 1e-2                  {r['loose_s'] * 1e3:9.3f} ms  (real-time factor "
          f"{r['loose_realtime_factor']:.0f} x)")
    print(f"  control.input_output_response    {r['ct_s'] * 1e3:9.3f} ms")
    print(f"  ratio ct / ours                  {r['ratio']:9.1f} x   (target >= 100; best wall times)")
    print(f"  real-time factor                 {r['realtime_factor']:9.1f} x   (target >= 1000; end to end "
          "through simulate(), best wall time)")
    print(f"    median of {r['repeat']} runs: wall {r['ours_median_s'] * 1e3:.3f} ms per {r['duration_s']:g} s "
          f"simulated (real-time factor {r['realtime_factor_median']:.0f} x), of which kernel "
          f"{r['kernel_median_s'] * 1e3:.3f} ms and Python around it {r['python_median_s'] * 1e3:.3f} ms")
    print(f"    CPU time (process_time) per {r['duration_s']:g} s simulated: median {r['ours_cpu_median_s'] * 1e3:.3f} ms "
          f"(real-time factor {r['realtime_factor_cpu_median']:.0f} x), best {r['ours_cpu_s'] * 1e3:.3f} ms "
          f"({r['realtime_factor_cpu']:.0f} x); ct {r['ct_cpu_s'] * 1e3:.1f} ms: ratio {r['ratio_cpu_median']:.0f} x "
          "(CPU time is less sensitive to a busy machine)")
    if "ref_s" in r:
        print(f"  tight reference (Radau 1e-10)    {r['ref_s']:9.3f} s")
        print(f"  final position vs reference      {r['final_vs_ref_m'] * 1e6:9.4f} um  (tol "
              f"{TOL_FINAL_VS_REFERENCE * 1e6:g} um once settled); max over run {r['max_vs_ref_m'] * 1e6:.3f} um "
              f"(tol {TOL_REF_REL_STEP * STEP * 1e6:g} um)")
        print(f"    Jacobian every step: max over run {r['exactjac_max_vs_ref_m'] * 1e6:.3f} um; rtol 1e-2: final "
              f"{r['loose_final_vs_ref_m'] * 1e6:.4f} um, max {r['loose_max_vs_ref_m'] * 1e6:.3f} um")
    print(f"  max |ours - ct| / step           {r['ct_max_rel_step']:9.4f}     (tol {TOL_CT_REL_STEP:g}; "
          f"1 ms ZOH vs continuous)")
    print(f"  same with 0.1 ms sampling        {r['ct_fast_max_rel_step']:9.4f}     (tol {TOL_CT_REL_STEP_FAST:g})")
    print(f"  final position ours / ct         {r['final_ours_m']:.7f} / {r['final_ct_m']:.7f} m")


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=1.0, help="simulated time [s]")
    ap.add_argument("--repeat", type=int, default=20, help="repeats of our simulator (best time)")
    ap.add_argument("--no-reference", action="store_true", help="skip the tight-tolerance reference")
    a = ap.parse_args(argv)
    report(run(a.duration, a.repeat, not a.no_reference))


if __name__ == "__main__":
    main()
