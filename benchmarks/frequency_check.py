"""Benchmark: the sinestream frequency check on our compiled simulator vs ``control.input_output_response``.

The same work both ways: the default plant (``HydraulicServoPlant()``) held at mid-stroke by a
static P position controller (Kp = 30 /m), a sinestream of 1 % valve command added to its
output (the frequencies of :func:`servo_design.analysis.frequency_check.sinestream` from
0.05 to 0.5 f_h, or the highest ``--frequencies`` of them), and the plant's response from the
valve command to x_p estimated by correlation at each frequency:

* ours: :func:`servo_design.analysis.frequency_check.frequency_check` (compiled Rosenbrock,
  1 kHz sampled controller with zero-order hold), the time of its first call (which loads the
  compiled kernel) and the best of the repeats, and the same per detail point of a 4-point run;
* python-control: the ``NonlinearIOSystem`` closed loop (``plant.to_iosystem`` interconnected
  with a static P controller plus the excitation) through ``control.input_output_response``
  (RK45, the excitation interpolated linearly between the samples), correlated the same way.
  It is a continuous loop (python-control cannot interconnect a sampled controller with the
  continuous plant), so its estimate is compared with the continuous linear plant G(jw), ours
  with the ZOH-sampled one, as the check does.

Prints the wall times, the ratio, and both estimates' largest deviations from the linear plant
(they differ by the friction and valve nonlinearity of the default plant, the same in both).

    python benchmarks/frequency_check.py                    # every frequency
    python benchmarks/frequency_check.py --frequencies 3    # CI smoke size
"""
from __future__ import annotations

import argparse
import time

import numpy as np

KP = 30.0          # [1/m] P gain of the controller that holds the operating point
X_START = 0.25     # [m]
TS = 1e-3          # [s] controller sample time


def p_controller(ts: float):
    from servo_design.controller import DiscreteController
    return DiscreteController("P", ts, ("r", "x_p"), np.zeros((0, 0)), np.zeros((0, 2)), np.zeros((1, 0)),
                              np.array([[KP, -KP]]))


def setup():
    """(plant, linear grid, the grid point) at X_START."""
    from servo_design.plant import HydraulicServoPlant
    from servo_design.stages import point_entries, trim_and_linearize
    plant = HydraulicServoPlant()
    lin = trim_and_linearize(plant, np.array([X_START]), np.array([plant.load.force]), "F_ext")
    return plant, lin, point_entries(plant, lin, {}, [], "F_ext")[0]


def ct_estimate(plant, lin, p, freqs, periods, amplitude):
    """The sinestream through python-control's continuous closed loop: (wall time [s], estimate, G(jw))."""
    import control as ct

    from servo_design.analysis.frequency_check import correlate, sinestream_signal
    from servo_design.analysis.loops import plant_for
    from servo_design.sim.closed_loop import rest_state
    d, windows = sinestream_signal(periods, TS, amplitude)
    T = np.arange(d.size) * TS
    x0, u0, _ = rest_state(plant, p.x_p, p.F_ext)
    plant_sys = plant.to_iosystem(name="plant", outputs=("x_p",))
    ctrl = ct.nlsys(None, lambda t, x, u, params: np.clip(u0 + KP * (p.x_p - u[1]) + u[0], -1.0, 1.0),
                    inputs=["d", "y"], outputs=["u_v"], name="ctrl")
    cl = ct.interconnect([plant_sys, ctrl], connections=[["plant.u_v", "ctrl.u_v"], ["ctrl.y", "plant.x_p"]],
                         inplist=["ctrl.d", "plant.F_ext"], outlist=["plant.x_p", "ctrl.u_v"], name="loop")
    U = np.vstack([d, np.full(T.size, p.F_ext)])
    t0 = time.perf_counter()
    resp = ct.input_output_response(cl, T, U, X0=x0)
    wall = time.perf_counter() - t0
    y, u = np.asarray(resp.outputs[0]), np.asarray(resp.outputs[1])
    P = plant_for(lin, p.grid_index, ["x_p"])
    G = np.asarray(ct.ss(P.A, P.B, P.C, P.D)(2j * np.pi * freqs)).ravel()
    return wall, correlate(y, u, windows), G


def run(n_frequencies: int | None = None, repeat: int = 5) -> dict:
    """Run the benchmark; returns the printed figures as a dict (seconds, dB, deg)."""
    from servo_design.analysis import frequency_check as fcm
    plant, lin, p = setup()
    ctrl = p_controller(TS)
    freqs, periods = fcm.sinestream(p.natural_frequency_hz, TS)
    if n_frequencies is not None:
        freqs, periods = freqs[-n_frequencies:], periods[-n_frequencies:]

    def ours():
        if n_frequencies is None:
            return fcm.frequency_check(plant, lin, p, ctrl)
        orig = fcm.sinestream
        fcm.sinestream = lambda *a, **k: (freqs, periods)      # the same reduced set as python-control runs
        try:
            return fcm.frequency_check(plant, lin, p, ctrl)
        finally:
            fcm.sinestream = orig
    t0 = time.perf_counter()
    fc = ours()
    first = time.perf_counter() - t0
    best = np.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        fc = ours()
        best = min(best, time.perf_counter() - t0)
    t_ct, est_ct, G = ct_estimate(plant, lin, p, freqs, periods, fcm.AMPLITUDE)
    dev_ct = est_ct / G
    simulated = sum((max(fcm.SETTLE_CYCLES, int(np.ceil(fcm.MIN_SETTLE_S / (N * TS)))) + fcm.MEASURED_CYCLES)
                    * N * TS for N in periods)
    return {"n_frequencies": int(len(freqs)), "simulated_s": float(simulated), "ours_first_s": first,
            "ours_s": best, "ct_s": t_ct, "ratio": t_ct / best, "four_points_s": 4 * best,
            "ours_max_db": fc.max_db, "ours_max_deg": fc.max_deg,
            "ct_max_db": float(np.max(np.abs(20 * np.log10(np.abs(dev_ct))))),
            "ct_max_deg": float(np.max(np.abs(np.degrees(np.angle(dev_ct))))),
            "estimates_db_apart": float(np.max(np.abs(20 * np.log10(np.abs(fc.estimate / est_ct)))))}


def report(r: dict) -> None:
    print(f"Sinestream frequency check, {r['n_frequencies']} frequencies, {r['simulated_s']:.2f} s simulated")
    print(f"  ours, first call (loads the kernel)   {r['ours_first_s'] * 1e3:9.1f} ms")
    print(f"  ours, best of the repeats            {r['ours_s'] * 1e3:9.1f} ms   (4 detail points: "
          f"{r['four_points_s']:.2f} s)")
    print(f"  control.input_output_response        {r['ct_s'] * 1e3:9.1f} ms")
    print(f"  ratio python-control / ours          {r['ratio']:9.1f} x")
    print(f"  largest deviation from the linear plant: ours {r['ours_max_db']:+.2f} dB, {r['ours_max_deg']:+.1f} deg "
          f"(vs ZOH-sampled); python-control |{r['ct_max_db']:.2f}| dB, |{r['ct_max_deg']:.1f}| deg (vs continuous)")
    print(f"  the two estimates differ by at most {r['estimates_db_apart']:.2f} dB in magnitude")


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frequencies", type=int, default=None, help="only the highest N frequencies")
    ap.add_argument("--repeat", type=int, default=5)
    a = ap.parse_args(argv)
    report(run(a.frequencies, a.repeat))


if __name__ == "__main__":
    main()
