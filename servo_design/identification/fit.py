"""Output-error fit of the nonlinear plant to measured signals, on the project's compiled simulator.

The residual of experiment e, signal s, sample k is
``w_s (y_sim(t_k) - y_meas(t_k)) / sigma_{e,s}``: the simulated signal of the
plant with the trial parameters, driven by the logged valve command (or, for
a closed-loop log, by the logged reference through the config's controller,
designed once on the initial plant: the controller on the machine did not
change), minus the measurement, in units of its noise level. The fit is
``scipy.optimize.least_squares`` (trf, finite-difference Jacobian) on the
scaled coordinates of :mod:`.model`, all experiments at once. With multiple
shooting (:func:`segmented`) each record is cut into segments whose start
states are fitted too, joined by continuity defects weighted into the residual.

Intervals (95 %): the Jacobian one, ``z +- 1.96 sqrt(diag(s^2 (J^T J)^-1))``
with ``s^2`` the residual variance, which is optimistic when the residuals
are correlated in time; the profile likelihood (each parameter moved and the
others refitted until the sum of squares grows by ``3.84 s^2``, the chi-square
quantile of one degree of freedom); or a residual bootstrap (moving blocks of
the residuals added to the fitted simulation, refitted; percentile interval).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable

import numpy as np
from scipy.optimize import least_squares

from ..config import RunConfig
from .data import Experiment
from .model import Parameter, plant_with

#: Relative tolerance of the simulations inside the fit: far below the finite-difference step (1e-3).
FIT_RTOL = 1e-6
#: Weight of the continuity defects of multiple shooting: a defect of one ``shoot_scale`` costs as much
#: as DEFECT_WEIGHT noise levels of misfit, so that the fitted segments join.
DEFECT_WEIGHT = 1e3
#: chi-square quantile of one degree of freedom at 95 %.
CHI2_95 = 3.841458820694124
Z95 = 1.959963984540054


#: Measured signals whose start value is estimated with the parameters (see Problem.nuisance).
START_SIGNALS = ("x_p", "v_p", "p_A", "p_B")


class SimulationFailed(RuntimeError):
    """The simulator stopped at a trial parameter set (named in the message)."""


@dataclass
class Problem:
    """What a fit needs: the config, the parameters, the experiments, their noise levels and weights.

    ``noise[e][s]`` is the noise level of signal s in experiment e [SI]; ``weights[s]``
    multiplies it (0: the signal is not fitted). ``controller`` runs the closed-loop logs.
    """

    cfg: RunConfig
    parameters: list[Parameter]
    experiments: list[Experiment]
    noise: list[dict[str, float]]
    weights: dict[str, float]
    controller: object | None = None
    fixed: dict[str, float] = field(default_factory=dict)
    _extra_state: dict = field(default_factory=dict, repr=False)
    #: Estimate the measured start (x_p, v_p, p_A, p_B of each experiment) with the parameters: the mean of
    #: noisy rest samples is itself uncertain, and intervals that ignore it are too narrow.
    nuisance: bool = True
    offsets: np.ndarray | None = None
    #: Multiple shooting (:func:`segmented`): per entry of ``experiments``, (the record it is a segment of,
    #: the segment's number); None: single shooting, every entry a whole record.
    shooting: list[tuple[int, int]] | None = None
    #: Start guesses [SI] and scales of the free start states (x_p, v_p, p_A, p_B, x_v, v_v) of the
    #: segments after the first of each record, one row per such segment, and their full guessed states.
    shoot_x0: np.ndarray | None = None
    shoot_scale: np.ndarray | None = None
    shoot_full: np.ndarray | None = None
    shoot_z: np.ndarray | None = None
    _ends: dict = field(default_factory=dict, repr=False)

    def slots(self) -> list[tuple[int, str]]:
        """(experiment, signal) of each start offset estimated with the parameters (in units of its noise)."""
        if not self.nuisance:
            return []
        return [(e, s) for e, exp in enumerate(self.experiments) for s in START_SIGNALS
                if s in exp.signals and self._free_start(e) is None]

    def parent(self, e: int) -> int:
        """The record (index of the unsegmented experiments) that entry ``e`` belongs to."""
        return e if self.shooting is None else self.shooting[e][0]

    def _free_start(self, e: int) -> int | None:
        """Row of ``shoot_x0`` of entry ``e`` (a segment after the first of its record), else None."""
        if self.shooting is None or self.shooting[e][1] == 0:
            return None
        return sum(1 for k in range(e) if self.shooting[k][1] > 0)

    def _last(self, e: int) -> bool:
        """Whether entry ``e`` ends its record (a segment before another holds their shared sample once)."""
        return self.shooting is None or e + 1 == len(self.shooting) or self.shooting[e + 1][1] == 0

    def like(self, **changes) -> "Problem":
        """A copy with some fields changed (the trimmed start states shared)."""
        kw = {f: getattr(self, f) for f in ("cfg", "parameters", "experiments", "noise", "weights", "controller",
                                             "fixed", "_extra_state", "nuisance", "offsets", "shooting",
                                             "shoot_x0", "shoot_scale", "shoot_full", "shoot_z")}
        kw.update(changes)
        return Problem(**kw)

    @property
    def keys(self) -> list[str]:
        return [p.key for p in self.parameters]

    def values(self, z) -> dict[str, float]:
        out = dict(self.fixed)
        out.update({p.key: p.from_z(float(v)) for p, v in zip(self.parameters, z[:len(self.parameters)])})
        return out

    def _offset(self, e: int, s: str) -> float:
        if self.offsets is None or not self.nuisance:
            return 0.0
        for k, slot in enumerate(self.slots()):
            if slot == (e, s):
                return float(self.offsets[k]) * self.noise[e][s]
        return 0.0

    def fitted_signals(self, e: int) -> list[str]:
        exp = self.experiments[e]
        return [s for s in exp.signals if self.weights.get(s, 1.0) > 0]

    # --- the simulation of one experiment ----------------------------------
    def start(self, plant, exp: Experiment, e: int) -> np.ndarray:
        """The initial state: the rest at the first measured samples (trimmed where not measured)."""
        from ..sim.closed_loop import rest_state
        k = self._free_start(e)
        if k is not None:                   # a later segment: its start state is fitted
            x = np.array(self.shoot_full[k], float)
            z = np.zeros(6) if self.shoot_z is None else self.shoot_z[k]
            x[:6] = self.shoot_x0[k] + self.shoot_scale[k] * z
            return x
        x_p = exp.initial("x_p")
        if x_p is None:
            x_p = self.cfg.simulation["initial"]["x_p"]
            x_p = 0.5 * plant.stroke if x_p is None else x_p
        f0 = float(exp.F_ext[0]) if exp.F_ext is not None else plant.load.force
        # the trim of this trial plant (the rest pressures move with a fitted load force, lap or leakage
        # where they are not measured), kept while the parameters stay (the profile and bootstrap refits
        # share it)
        key = (plant.theta.tobytes(), f0, x_p)
        if self._extra_state.get(e, (None,))[0] != key:
            self._extra_state[e] = (key, rest_state(plant, x_p, f0)[0])
        x = np.array(self._extra_state[e][1], float)
        x[0] = x_p
        x[0] += self._offset(e, "x_p")
        x[1] = (exp.initial("v_p") or 0.0) + self._offset(e, "v_p")
        for i, s in ((2, "p_A"), (3, "p_B")):
            v = exp.initial(s)
            if v is not None:
                x[i] = v + self._offset(e, s)
        if exp.u_v is not None:
            x[4] = float(np.clip(plant.valve.gain * exp.u_v[0], -1.0, 1.0))
            x[5] = 0.0
        return x

    def simulate(self, values: dict[str, float], e: int):
        """(SimulationResult, plant) of experiment ``e`` with ``values`` substituted."""
        from ..controller import open_loop
        from ..sim.closed_loop import simulate
        from ..sim.scenarios import make_scenario
        plant = plant_with(self.cfg, values)
        exp = self.experiments[e]
        forces = None if exp.F_ext is None else tuple((exp.F_ext - plant.load.force).tolist())
        if exp.u_v is not None:
            ctrl = open_loop(exp.sample_time, max(1.0, float(np.max(np.abs(exp.u_v)))))
            sc = make_scenario("sampled", times=tuple(exp.t.tolist()), values=tuple(exp.u_v.tolist()),
                               forces=forces, signal="u_v", duration=exp.duration)
        else:
            ctrl = self.controller
            sc = make_scenario("sampled", times=tuple(exp.t.tolist()), values=tuple(exp.r.tolist()),
                               forces=forces, signal=self.cfg.design_specs().controlled, duration=exp.duration)
        res = simulate(plant, ctrl, sc, x0=self.start(plant, exp, e), rtol=FIT_RTOL)
        return res, plant

    def predict(self, values: dict[str, float], e: int) -> dict[str, np.ndarray]:
        """Simulated measured signals of experiment ``e`` at its sample times."""
        res, _ = self.simulate(values, e)
        exp = self.experiments[e]
        if res.solver_failed:
            raise SimulationFailed(f"{exp.file}: the simulation failed at "
                                   + ", ".join(f"{k} = {v:.6g}" for k, v in values.items())
                                   + f" ({res.warnings[-1]})")
        out = {}
        for s in exp.signals:
            y = np.asarray(res.signal(s), float)
            out[s] = y[:exp.t.size] if exp.uniform and y.size >= exp.t.size else np.interp(exp.t, res.t, y)
        if self.shooting is not None:       # the state at the segment's last sample, for the defects
            x = np.asarray(res.x, float)
            self._ends[e] = np.array([np.interp(exp.t[-1], res.t, x[:, i]) for i in range(6)])
        return out

    def defects(self) -> np.ndarray:
        """Continuity of multiple shooting: the state a segment ends in minus the next one's fitted start,
        in units of ``shoot_scale / DEFECT_WEIGHT`` (call after :meth:`residual_blocks`)."""
        out = []
        for e in range(len(self.experiments)):
            k = self._free_start(e)
            if k is not None:
                out.append(DEFECT_WEIGHT * (self._ends[e - 1] - self.start(None, self.experiments[e], e)[:6])
                           / self.shoot_scale[k])
        return np.concatenate(out) if out else np.zeros(0)

    def residual_blocks(self, values: dict[str, float]) -> list[dict[str, np.ndarray]]:
        """Weighted residuals per experiment and signal, ``w (y_sim - y) / sigma``."""
        out = []
        for e, exp in enumerate(self.experiments):
            y = self.predict(values, e)
            n = exp.t.size if self._last(e) else exp.t.size - 1
            out.append({s: self.weights.get(s, 1.0) * (y[s][:n] - exp.signals[s][:n]) / self.noise[e][s]
                        for s in self.fitted_signals(e)})
        return out

    @property
    def n_free(self) -> int:
        """Entries of z after the parameters: start offsets, then the segments' start states."""
        return len(self.slots()) + (0 if self.shoot_x0 is None else self.shoot_x0.size)

    def set_free(self, z) -> None:
        """Take the start offsets and the segments' start states from ``z`` (after the parameters)."""
        n_p, n_o = len(self.parameters), len(self.slots())
        self.offsets = np.asarray(z[n_p:n_p + n_o], float)
        if self.shoot_x0 is not None:
            self.shoot_z = np.asarray(z[n_p + n_o:], float).reshape(-1, 6)

    def jacobian(self, z, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
        """Forward differences of :meth:`residuals` (relative step 1e-3, least_squares' ``diff_step``) that
        simulate again only what a column moves: every segment for a parameter, one for its start."""
        z = np.asarray(z, float)
        n_p, slots = len(self.parameters), self.slots()
        values = self.values(z)
        self.set_free(z)
        blocks = self.residual_blocks(values)
        outs = [np.concatenate(list(b.values())) if b else np.zeros(0) for b in blocks]
        ends = dict(self._ends)
        r0 = np.concatenate(outs + [self.defects()])
        owner = [e for e, _ in slots] + [e for e in range(len(self.experiments)) if self._free_start(e) is not None
                                         for _ in range(6)]
        J = np.zeros((r0.size, z.size))
        for c in range(z.size):
            h = 1e-3 * max(1.0, abs(z[c]))
            if z[c] + h > hi[c]:
                h = -h
            zc = z.copy()
            zc[c] += h
            self.set_free(zc)
            moved = range(len(outs)) if c < n_p else [owner[c - n_p]]
            vals = self.values(zc) if c < n_p else values
            new = list(outs)
            for e in moved:
                y = self.predict(vals, e)
                exp = self.experiments[e]
                n = exp.t.size if self._last(e) else exp.t.size - 1
                new[e] = np.concatenate([self.weights.get(s, 1.0) * (y[s][:n] - exp.signals[s][:n])
                                         / self.noise[e][s] for s in self.fitted_signals(e)])
            J[:, c] = (np.concatenate(new + [self.defects()]) - r0) / h
            self._ends = dict(ends)
        self.set_free(z)
        return J

    def residuals(self, z) -> np.ndarray:
        self.set_free(z)
        blocks = self.residual_blocks(self.values(z))
        r = np.concatenate([r for b in blocks for r in b.values()])
        return r if self.shooting is None else np.concatenate([r, self.defects()])


def segmented(problem: Problem, segments: int) -> Problem:
    """The problem for multiple shooting: each record cut into ``segments`` of equal sample counts.

    Segment j runs from its first sample to the first of segment j + 1 (the
    shared sample is fitted once, by the later segment). The first segment
    starts as a whole record does; each later one from its own start state
    (x_p, v_p, p_A, p_B, x_v, v_v), fitted with the parameters: guessed from
    the data where measured (v_p, if not, from the slope of x_p), else from a
    simulation of the whole record with the initial parameters, and tied to
    where the segment before ends by the continuity defects (:meth:`Problem.defects`).
    A simulation that runs away over a long record, or rings with a wrong
    phase, is restarted from the data at every segment.
    """
    from dataclasses import replace
    if segments <= 1:
        return problem
    exps, shooting, noise, x0, full, scale = [], [], [], [], [], []
    values = problem.values(np.zeros(len(problem.parameters)))
    for e, exp in enumerate(problem.experiments):
        n = exp.t.size
        if n < 4 * segments:
            raise ValueError(f"{exp.file}: {n} samples for {segments} segments, expected at least 4 per segment")
        res, plant = problem.simulate(values, e)
        x_sim = np.asarray(res.x, float)
        edges = np.linspace(0, n - 1, segments + 1).round().astype(int)
        for j in range(segments):
            a, b = int(edges[j]), int(edges[j + 1])
            cut = slice(a, b + 1)
            exps.append(replace(exp, t=exp.t[cut] - exp.t[a], t0=exp.t0 + float(exp.t[a]),
                                u_v=None if exp.u_v is None else exp.u_v[cut], r=None if exp.r is None else exp.r[cut],
                                F_ext=None if exp.F_ext is None else exp.F_ext[cut],
                                signals={s: y[cut] for s, y in exp.signals.items()},
                                rest=exp.rest if j == 0 else 1))
            shooting.append((e, j))
            noise.append(problem.noise[e])              # shared: a re-estimated level applies to the record
            if j == 0:
                continue
            guess = np.array([np.interp(exp.t[a], res.t, x_sim[:, i]) for i in range(x_sim.shape[1])])
            for i, name in enumerate(START_SIGNALS):
                if name in exp.signals:
                    guess[i] = exp.signals[name][a]
            if "v_p" not in exp.signals and "x_p" in exp.signals:
                w = slice(max(a - 5, 0), min(a + 6, n))
                guess[1] = float(np.polyfit(exp.t[w], exp.signals["x_p"][w], 1)[0])
            full.append(guess)
            x0.append(guess[:6])
            scale.append(0.01 * np.asarray(plant.state_scales, float)[:6])
    return problem.like(experiments=exps, noise=noise, shooting=shooting, shoot_x0=np.array(x0),
                        shoot_scale=np.array(scale), shoot_full=np.array(full), shoot_z=None, offsets=None,
                        _extra_state={})


@dataclass
class FitResult:
    """A finished least-squares fit in the scaled coordinates."""

    z: np.ndarray
    cost: float                 # 0.5 * sum of squared weighted residuals
    jac: np.ndarray
    n_residuals: int
    nfev: int
    status: int
    message: str

    @property
    def s2(self) -> float:
        """Residual variance ``sum r^2 / (N - p)`` (1 when the noise levels are right)."""
        return 2.0 * self.cost / max(self.n_residuals - self.z.size, 1)


def _bounds(problem: Problem) -> tuple[np.ndarray, np.ndarray]:
    b = np.array([p.z_bounds for p in problem.parameters] + [(-np.inf, np.inf)] * problem.n_free,
                 float).reshape(-1, 2)
    return b[:, 0], b[:, 1]


def fit(problem: Problem, z0=None, *, max_nfev: int = 200, progress: Callable | None = None) -> FitResult:
    """Minimize the weighted output error over ``problem.parameters`` (trf, finite differences).

    ``progress(iteration, cost, values)`` is called after every iteration.
    """
    lo, hi = _bounds(problem)
    n = len(problem.parameters) + problem.n_free
    z0 = np.zeros(n) if z0 is None else np.clip(np.asarray(z0, float), lo, hi)
    pad_lo = np.where(np.isfinite(lo), 1e-9 * np.maximum(1, np.abs(lo)), 0.0)
    pad_hi = np.where(np.isfinite(hi), 1e-9 * np.maximum(1, np.abs(hi)), 0.0)
    z0 = np.where(z0 <= lo, lo + pad_lo, z0)
    z0 = np.where(z0 >= hi, hi - pad_hi, z0)
    count = [0]

    def callback(intermediate_result):
        count[0] += 1
        if progress is not None:
            progress(count[0], float(intermediate_result.cost), problem.values(intermediate_result.x))

    jac = "2-point" if problem.shooting is None else (lambda z: problem.jacobian(z, lo, hi))
    r = least_squares(problem.residuals, z0, jac=jac, bounds=(lo, hi), method="trf", x_scale=1.0, diff_step=1e-3,
                      max_nfev=max_nfev, callback=callback)
    problem.set_free(r.x)                   # the start of the fitted runs (offsets, segment states) kept
    return FitResult(np.asarray(r.x, float), float(r.cost), np.asarray(r.jac, float), int(r.fun.size), int(r.nfev),
                     int(r.status), str(r.message))


# =============================================================================
# intervals
# =============================================================================
def covariance(res: FitResult, n: int | None = None) -> np.ndarray:
    """Linearized covariance of ``z``: ``s^2 (J^T J)^-1`` (pseudo-inverse where singular); the first ``n``
    rows and columns (the parameters; the start offsets are nuisance parameters, accounted for)."""
    c = res.s2 * np.linalg.pinv(res.jac.T @ res.jac)
    return c if n is None else c[:n, :n]


def correlation(cov: np.ndarray) -> np.ndarray:
    """Correlation matrix of a covariance (the same in z and in SI: the transforms are per parameter)."""
    sd = np.sqrt(np.maximum(np.diag(cov), 0.0))
    with np.errstate(invalid="ignore", divide="ignore"):
        c = cov / np.outer(sd, sd)
    c[~np.isfinite(c)] = 0.0
    np.fill_diagonal(c, 1.0)
    return c


def jacobian_intervals(problem: Problem, res: FitResult) -> list[tuple[float, float]]:
    """95 % intervals [SI] from the linearized covariance, mapped through each transform (clipped to bounds)."""
    sd = np.sqrt(np.maximum(np.diag(covariance(res, len(problem.parameters))), 0.0))
    lo, hi = _bounds(problem)
    out = []
    for i, p in enumerate(problem.parameters):
        a, b = max(res.z[i] - Z95 * sd[i], lo[i]), min(res.z[i] + Z95 * sd[i], hi[i])
        out.append((p.from_z(a), p.from_z(b)))
    return out


def _subproblem(problem: Problem, i: int, zi: float, z_hat: np.ndarray) -> Problem:
    """The problem with parameter i held at ``zi`` (the others free)."""
    p = problem.parameters[i]
    fixed = dict(problem.fixed)
    fixed[p.key] = p.from_z(zi)
    return problem.like(parameters=[q for j, q in enumerate(problem.parameters) if j != i], fixed=fixed,
                        offsets=None)


def _profile_cost(problem: Problem, i: int, zi: float, z_hat: np.ndarray, max_nfev: int) -> float:
    sub = _subproblem(problem, i, zi, z_hat)
    if not sub.parameters and not sub.n_free:
        return 0.5 * float(np.sum(sub.residuals(np.zeros(0)) ** 2))
    return fit(sub, np.delete(z_hat, i), max_nfev=max_nfev).cost


def profile_intervals(problem: Problem, res: FitResult, max_nfev: int = 60, iterations: int = 4
                      ) -> list[tuple[float, float]]:
    """95 % profile-likelihood intervals [SI]: where the refitted cost grows by ``3.84 s^2 / 2``.

    Each side starts at the Jacobian half-width and is refined assuming the
    profile is locally quadratic in ``z`` (a secant on ``sqrt(delta cost)``);
    a side whose profile stays below the threshold up to the bound ends there.
    """
    target = 0.5 * CHI2_95 * res.s2
    sd = np.sqrt(np.maximum(np.diag(covariance(res, len(problem.parameters))), 1e-12))
    lo, hi = _bounds(problem)
    out = []
    for i, p in enumerate(problem.parameters):
        ends = []
        for sign, bound in ((-1.0, lo[i]), (1.0, hi[i])):
            h = Z95 * sd[i]
            z_end = bound
            for _ in range(iterations):
                zi = res.z[i] + sign * h
                if (zi - bound) * sign >= 0:
                    zi = bound
                try:
                    d = _profile_cost(problem, i, zi, res.z, max_nfev) - res.cost
                except (SimulationFailed, ValueError):
                    d = math.inf
                if zi == bound and d < target:
                    z_end = bound
                    break
                z_end = zi
                if not math.isfinite(d) or d <= 0:
                    h *= 0.5 if not math.isfinite(d) else 2.0
                    continue
                h = abs(zi - res.z[i]) * math.sqrt(target / d)     # where the local quadratic crosses
                z_end = res.z[i] + sign * h
                if (z_end - bound) * sign >= 0:
                    z_end = bound
                if abs(d / target - 1.0) < 0.02:
                    break
            ends.append(p.from_z(z_end))
        out.append((min(ends), max(ends)))
    return out


def bootstrap_intervals(problem: Problem, res: FitResult, draws: int, seed: int = 0, max_nfev: int = 60,
                        block: int | None = None) -> tuple[list[tuple[float, float]], int]:
    """95 % residual-bootstrap intervals [SI] and the number of refits that succeeded.

    Moving blocks of ``block`` samples (default: ~sqrt(N) of each record) of
    the residuals, per experiment and signal, are added to the fitted
    simulation; each draw is refitted from the estimate; the interval is the
    2.5 ... 97.5 percentile of the estimates.
    """
    rng = np.random.default_rng(seed)
    values = problem.values(res.z)
    problem.set_free(res.z)
    fitted = [problem.predict(values, e) for e in range(len(problem.experiments))]
    estimates = []
    for _ in range(draws):
        exps = []
        for e, exp in enumerate(problem.experiments):
            new = {}
            for s, y in exp.signals.items():
                r = y - fitted[e][s]
                n = r.size
                b = block or max(1, int(round(math.sqrt(n))))
                starts = rng.integers(0, max(n - b, 0) + 1, size=int(math.ceil(n / b)))
                new[s] = fitted[e][s] + np.concatenate([r[k:k + b] for k in starts])[:n]
            exps.append(exp.with_signals(new))
        pb = problem.like(experiments=exps, offsets=None)
        try:
            estimates.append(fit(pb, res.z, max_nfev=max_nfev).z)
        except (SimulationFailed, ValueError):
            continue
    if len(estimates) < 2:
        return jacobian_intervals(problem, res), len(estimates)
    z = np.array(estimates)
    qlo, qhi = np.percentile(z[:, :len(problem.parameters)], [2.5, 97.5], axis=0)
    return [(p.from_z(a), p.from_z(b)) for p, a, b in zip(problem.parameters, qlo, qhi)], len(estimates)


def fit_percent(y_meas: np.ndarray, y_sim: np.ndarray) -> float:
    """MATLAB ``compare``'s fit: ``100 (1 - ||y - y_sim|| / ||y - mean(y)||)`` [%]."""
    den = float(np.linalg.norm(y_meas - np.mean(y_meas)))
    if den == 0.0:
        return float("nan")
    return 100.0 * (1.0 - float(np.linalg.norm(y_meas - y_sim)) / den)
