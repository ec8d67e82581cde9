"""Discrete-time quantised simulation of the closed loop, batched over scenarios.

The controller runs the same discretised blocks as the frequency analysis
(``Loop.blocks``): one linear system from ``[theta_m, theta_cmd, theta_cmd',
theta_cmd'', u_dob]`` to the torque reference over the common denominator
``v_den*q_den``, realised in transposed direct form II. The observer's
algebraic loop (Tustin gives its low-pass a direct feed-through) is solved
exactly each step; with ``dob_input="previous"`` the ``z^-1`` is in the block
and there is no loop to solve. Between samples the plant is updated exactly
(its ZOH discretisation); the torque reference is held, saturated at the
torque limit and applied after the computation delay; the encoder is a floor
quantiser. The load torque is sampled and held, as in the frequency analysis.

Many scenarios (designs x disturbances x plants) run as one call of a compiled
kernel (``dobopt.kernels``: numba, cached on disk, compiled once), shared among numba's threads
with the serial kernel's results bit for bit; a diverging scenario is stopped
and reported with its time, so NaN or overflow never reaches a result. A batch
too small for the threads to pay for numba's load (``SERIAL_WORK``) runs in
the same kernel compiled ahead of time (``dobopt.ahead``), without numba.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from . import ahead as _ahead
from ._verbs import callable_module
from .checks import check_int, check_range, check_type
from .loop import Loop, feedback_numerator
from .poly import pmul, pscale

__all__ = [
    "Reference",
    "Disturbance",
    "Windows",
    "Scenario",
    "SimResult",
    "Series",
    "controller_realisation",
    "plant_matrices",
    "tdf2",
    "simulate",
    "prepare",
    "runs_ahead",
    "SERIAL_WORK",
    "DIVERGENCE_RAD",
    "MAX_STEPS",
    "duration_steps",
]

DIVERGENCE_RAD = 1e3  # |theta - theta_cmd| beyond this, or non-finite, is divergence
MAX_STEPS = 10_000_000  # plant steps per simulated scenario: bounds the work (memory does not grow with it)
# One threaded batch at a time per process: numba's workqueue threading layer (used where neither TBB nor
# OpenMP is present) aborts on concurrent launches; a batch that finds it taken runs serially (same results).
_THREADED = threading.Lock()
# Scenario-steps (about a second of one core) below which a batch runs serially by default: numba's import and
# set-up for its threads (~1 s of CPU) would cost more than the threads save. Serially, the kernel compiled ahead
# of time (``dobopt.ahead``) runs without numba; the results are the same either way.
SERIAL_WORK = 10_000_000


def duration_steps(name: str, duration: float, ts: float, substeps: int = 1) -> int:
    """Samples of ``duration`` seconds at ``ts``; ValueError naming the field and its range.

    ``substeps`` plant steps per sample count against ``MAX_STEPS``.
    """
    limit = MAX_STEPS // substeps * ts
    check_range(name, duration, 0, math.inf, lo_open=True, hi_open=True)
    if duration > limit:
        raise ValueError(
            f"{name} = {duration:g} s is out of range: allowed (0, {limit:g}] s "
            f"(at most {MAX_STEPS} plant steps of {ts / substeps:g} s)"
        )
    return int(round(duration / ts))


@dataclass(frozen=True)
class Reference:
    """Position command ``theta_cmd = offset + amplitude*cos(omega*t)`` [rad, rad/s].

    Its velocity and acceleration are fed forward exactly (acceleration
    feedforward and the velocity reference of the PD).
    """

    offset: float = 0.0
    amplitude: float = 0.0
    omega: float = 0.0

    def __post_init__(self):
        for name in ("offset", "amplitude", "omega"):
            check_range(f"reference.{name}", getattr(self, name), -math.inf, math.inf, lo_open=True, hi_open=True)


@dataclass(frozen=True)
class Disturbance:
    """Load torque tau_l [Nm]: a pulse, a step and a sinusoid, summed.

    ``pulse`` is ``(amplitude, first_step, end_step)`` (on for
    ``first <= k < end``), ``step`` is ``(amplitude, first_step)``, ``sine``
    is ``(amplitude, omega [rad/s], phase [rad])``. Steps are sample indices.
    """

    pulse: tuple[float, int, int] = (0.0, 0, 0)
    step: tuple[float, int] = (0.0, 0)
    sine: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def __post_init__(self):
        if len(self.pulse) != 3 or len(self.step) != 2 or len(self.sine) != 3:
            raise ValueError("disturbance: pulse = (amp, first, end), step = (amp, first), sine = (amp, omega, phase)")
        for name, part in (("pulse", self.pulse), ("step", self.step), ("sine", self.sine)):
            for v in part:
                check_range(f"disturbance.{name}", v, -math.inf, math.inf, lo_open=True, hi_open=True)
        if self.pulse[1] < 0 or self.pulse[2] < self.pulse[1] or self.step[1] < 0:
            raise ValueError(f"disturbance: step indices must satisfy 0 <= first <= end; got {self.pulse}, {self.step}")


@dataclass(frozen=True)
class Windows:
    """Metric windows as half-open step ranges ``(first, end)``.

    ``error``: peak and RMS position error; ``chatter``: RMS torque noise;
    ``steady``: steady-state error.
    """

    error: tuple[int, int]
    chatter: tuple[int, int]
    steady: tuple[int, int]

    def check(self, steps: int) -> None:
        for name in ("error", "chatter", "steady"):
            a, b = getattr(self, name)
            if not (isinstance(a, (int, np.integer)) and isinstance(b, (int, np.integer)) and 0 <= a < b <= steps):
                raise ValueError(f"windows.{name} = ({a}, {b}) must be integer steps with 0 <= first < end <= {steps}")


@dataclass(frozen=True)
class Scenario:
    """One simulation: a design's loop, a command, a load, windows.

    Parameters
    ----------
    loop : Loop
        The design (its problem gives plant, Ts, delay, encoder, torque limit).
    steps : int
        Number of samples, >= 1.
    reference, disturbance : Reference, Disturbance
    windows : Windows
    quantise : bool
        Floor-quantise the encoder (False: ideal sensing).
    theta0 : float
        Initial angle [rad]: plant and controller start at rest there (the
        plant's state is its offset from theta0, for any plant).
    """

    loop: Loop
    steps: int
    reference: Reference = field(default_factory=Reference)
    disturbance: Disturbance = field(default_factory=Disturbance)
    windows: Windows | None = None
    quantise: bool = True
    theta0: float = 0.0

    def __post_init__(self):
        if not isinstance(self.loop, Loop) or not self.loop.discrete:
            raise ValueError("scenario.loop must be a discrete dobopt.Loop")
        object.__setattr__(self, "steps", check_int("scenario.steps", self.steps, 1, MAX_STEPS))
        if self.windows is None:
            object.__setattr__(self, "windows", Windows((0, self.steps), (0, self.steps), (0, self.steps)))
        self.windows.check(self.steps)
        check_range("scenario.theta0", self.theta0, -math.inf, math.inf, lo_open=True, hi_open=True)


@dataclass(frozen=True)
class SimResult:
    """Metrics of one scenario, on the true angle theta (not the quantised one).

    ``peak_error_rad`` and ``rms_error_rad``: |theta - theta_cmd| in the error
    window; ``chatter_nm``: RMS of the sample-to-sample change of the torque
    reference in the chatter window, divided by sqrt(2) (for white noise, its
    RMS); ``steady_error_rad``: mean of theta - theta_cmd in the steady
    window; ``diverged`` and ``diverged_at_s``: whether and when
    |theta - theta_cmd| exceeded ``DIVERGENCE_RAD`` or stopped being finite
    (metrics are then None).

    What the encoder causes, measured against the same run with ideal
    sensing (``simulate(..., twins=True)``; None otherwise), over the chatter
    window: ``encoder_chatter_nm`` = RMS(u(quantised) - u(ideal)) [N m],
    ``encoder_offset_rad`` and ``encoder_jitter_rad`` the mean and the RMS
    fluctuation about it of theta(quantised) - theta(ideal) [rad]: the
    figures ``dobopt.noise`` predicts and ``Spec.chatter_bound`` /
    ``Spec.jitter_bound`` limit.
    """

    peak_error_rad: float | None
    rms_error_rad: float | None
    chatter_nm: float | None
    steady_error_rad: float | None
    diverged: bool
    diverged_at_s: float | None
    encoder_chatter_nm: float | None = None
    encoder_offset_rad: float | None = None
    encoder_jitter_rad: float | None = None

    def to_dict(self) -> dict:
        """Every figure; the encoder's only when measured."""
        return {k: v for k, v in self.__dict__.items() if not (k.startswith("encoder_") and v is None)}


@dataclass(frozen=True)
class Series:
    """Time series of a scenario [s, rad, rad, Nm, Nm]; rows after a divergence are NaN."""

    time: np.ndarray
    theta: np.ndarray
    theta_m: np.ndarray
    theta_cmd: np.ndarray
    u: np.ndarray
    tau_l: np.ndarray


def tdf2(den: Sequence[float], nums: Sequence[Sequence[float]]) -> tuple[np.ndarray, ...]:
    """State-space ``(A, B, C, D)`` of ``y = sum_i nums[i](x)/den(x) * u_i``, x = z^-1.

    Transposed direct form II: ``y = D u + C s``,
    ``s_j' = s_{j+1} + (b_ij - q_j*b_i0) u_i - q_j*(C s)``. Numerators may be
    longer than the denominator (extra delays).
    """
    n = max(len(den), *(len(p) for p in nums)) - 1
    d0 = float(den[0])
    q = np.zeros(n + 1)
    q[: len(den)] = np.asarray(den, float) / d0
    bn = np.zeros((len(nums), n + 1))
    for i, p in enumerate(nums):
        bn[i, : len(p)] = np.asarray(p, float) / d0
    a = np.zeros((n, n))
    c = np.zeros((1, n))
    if n:  # n = 0: a static gain (the PD loop's empty observer), no states
        a[:, 0] = -q[1:]
        a[: n - 1, 1:] = np.eye(n - 1)
        c[0, 0] = 1.0
    return a, (bn[:, 1:] - np.outer(bn[:, 0], q[1:])).T, c, bn[:, 0][None, :].copy()


def controller_realisation(loop: Loop) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """State-space ``(A, B, C, D)`` of the controller, from the loop's discrete blocks.

    Inputs ``[theta_m, theta_cmd, theta_cmd', theta_cmd'', u_dob]``, output the
    torque reference before the observer's algebraic loop is closed: the
    multi-input transfer function over ``v_den*q_den`` (``tdf2``). Closing
    ``u_dob = u`` gives exactly ``u = -K*theta_m`` plus feedforward, K as in
    ``Loop.k_polys``.
    """
    b = loop.blocks
    outer, jn = loop.problem.controller, loop.problem.nominal.jn
    den = pmul(b.v_den, b.q_den)
    theta = pscale(feedback_numerator(loop.problem, b), -1.0)
    nums = [theta, pscale(den, jn * outer.kp), pscale(den, jn * outer.kv), pscale(den, jn), pmul(b.a_num, b.v_den)]
    a, bmat, c, d = tdf2(den, nums)
    return a, bmat, c[0], d[0]


def _controller_key(loop: Loop):
    """What ``controller_realisation`` depends on: the design, the nominal model, the PD and the discretisation.

    Not the plant, the delay, the encoder or the torque limit, so machines that differ only there share one.
    """
    p, im = loop.problem, loop.problem.implementation
    return (loop.family.name, tuple(loop.params.items()), p.nominal, p.controller, im.ts, im.method, im.dob_input)


def plant_matrices(problem) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(A, B, C)`` of ``problem.plant_realisation(True)``: the exact ZOH at the sampling period."""
    sys = problem.plant_realisation(True)
    return sys.A, sys.B, sys.C


def _stack(mats: Sequence[np.ndarray], shape: tuple[int, ...]) -> np.ndarray:
    out = np.zeros((len(mats), *shape))
    for i, m in enumerate(mats):
        out[(i, *tuple(slice(0, k) for k in m.shape))] = m
    return out


def simulate(
    scenarios: Sequence[Scenario],
    series: Sequence[int] = (),
    progress=None,
    chunk: int = 256,
    threads: int | None = None,
    twins: bool = False,
) -> tuple[list[SimResult], dict[int, Series]]:
    """Run scenarios in one compiled batch.

    With ``twins`` every quantised scenario also runs with ideal sensing, and
    its result carries what the encoder caused (``SimResult.encoder_*``).

    Parameters
    ----------
    scenarios : sequence of Scenario
        All with the same number of steps and sampling period.
    series : sequence of int
        Indices of scenarios whose time series to return.
    progress : callable, optional
        ``progress(done, total)`` after each chunk of ``chunk`` scenarios;
        without it the batch is one call of the kernel.
    chunk : int
        Scenarios per call of the kernel when ``progress`` is given, >= 1.
    threads : int, optional
        numba threads the scenarios are shared among, 1 ..
        ``numba.config.NUMBA_NUM_THREADS``; default ``numba.get_num_threads()``
        (every core unless set lower) for a batch of ``SERIAL_WORK``
        scenario-steps or more, else 1. One thread runs the kernel compiled
        ahead of time where it is built (``dobopt.ahead``: no numba loaded).
        The results do not depend on it.

    Returns
    -------
    results : list of SimResult
        One per scenario, in order.
    series : dict
        ``{index: Series}`` for the requested indices.

    Examples
    --------
    A 0.05 Nm load step at 0.1 s on the paper's axis, ideal sensing:

    >>> import dobopt
    >>> from dobopt.simulate import Disturbance, Scenario
    >>> loop = dobopt.Loop(dobopt.Problem(), "first-order", {"g_v": 767.2, "g_dis": 1034.0})
    >>> run = Scenario(loop, 2500, disturbance=Disturbance(step=(0.05, 500)), quantise=False)
    >>> (result,), series = dobopt.simulate([run], series=[0])
    >>> print(f"peak error {result.peak_error_rad * 1e3:.2f} mrad, diverged: {result.diverged}")
    peak error 16.08 mrad, diverged: False
    >>> series[0].theta.shape
    (2500,)
    """
    scenarios = list(check_type("scenarios", scenarios, Sequence, "a sequence of dobopt.simulate.Scenario"))
    for i, sc in enumerate(scenarios):
        check_type(f"scenarios[{i}]", sc, Scenario, "a dobopt.simulate.Scenario")
    check_type("series", series, (Sequence, set, frozenset, np.ndarray), "a sequence of scenario indices")
    check_type("twins", twins, bool, "True or False")
    if twins:
        return _with_twins(scenarios, series, progress, chunk, threads)
    chunk = check_int("chunk", chunk, 1, 2**31)
    if threads is not None and threads != 1:
        import numba  # here, not at import: the commands that never simulate do without it

        threads = check_int("threads", threads, 1, numba.config.NUMBA_NUM_THREADS)
    if not scenarios:
        return [], {}
    steps, ts = scenarios[0].steps, scenarios[0].loop.problem.implementation.ts
    for sc in scenarios:
        if sc.steps != steps or sc.loop.problem.implementation.ts != ts:
            raise ValueError("simulate: every scenario of a batch needs the same steps and sampling period")
    wanted = sorted({check_int("series index", i, 0, len(scenarios) - 1) for i in series})

    realised, discretised = {}, {}  # one realisation per distinct controller, one exact ZOH per distinct problem
    for sc in scenarios:
        key = _controller_key(sc.loop)
        if key not in realised:
            realised[key] = controller_realisation(sc.loop)
        if sc.loop.problem not in discretised:
            discretised[sc.loop.problem] = plant_matrices(sc.loop.problem)
    real = [realised[_controller_key(sc.loop)] for sc in scenarios]
    plants = [discretised[sc.loop.problem] for sc in scenarios]
    nc = max(r[0].shape[0] for r in real)
    npl = max(p[0].shape[0] for p in plants)
    ac = _stack([r[0] for r in real], (nc, nc))
    bc = _stack([r[1] for r in real], (nc, 5))
    cc = _stack([r[2] for r in real], (nc,))
    dc = np.array([r[3] for r in real])
    ap = _stack([p[0] for p in plants], (npl, npl))
    bp = _stack([p[1] for p in plants], (npl, 2))
    cp = _stack([p[2].ravel() for p in plants], (npl,))
    impl = [sc.loop.problem.implementation for sc in scenarios]
    delay = np.array([i.delay for i in impl], dtype=np.int64)
    quantum = np.array([i.quantum if sc.quantise else 0.0 for i, sc in zip(impl, scenarios, strict=True)], float)
    limit = np.array([i.torque_limit for i in impl], float)
    ref = np.array([[sc.reference.offset + 0.0, sc.reference.amplitude, sc.reference.omega] for sc in scenarios], float)
    dist = np.array([[*sc.disturbance.pulse, *sc.disturbance.step, *sc.disturbance.sine] for sc in scenarios], float)
    win = np.array([[*sc.windows.error, *sc.windows.chatter, *sc.windows.steady] for sc in scenarios], np.int64)
    theta0 = np.array([sc.theta0 for sc in scenarios], float)
    metrics = np.zeros((len(scenarios), 5))
    index = np.full(len(scenarios), -1, dtype=np.int64)
    for row, i in enumerate(wanted):
        index[i] = row
    buf = np.full((len(wanted), 5, steps), np.nan)
    arrays = (ac, bc, cc, dc, ap, bp, cp, delay, quantum, limit, ref, dist)
    step = len(scenarios) if progress is None else chunk
    parts = [slice(first, min(first + step, len(scenarios))) for first in range(0, len(scenarios), step)]
    # fmt: off
    calls = [(*(x[part] for x in arrays), int(steps), float(ts), win[part], theta0[part], float(DIVERGENCE_RAD),
              metrics[part], buf, index[part]) for part in parts]
    # fmt: on
    if threads is None and len(scenarios) * steps < SERIAL_WORK:
        threads = 1
    ahead = _ahead.kernel() if threads == 1 and all(_ahead.fits(args) for args in calls) else None
    if ahead is not None:  # no numba in this process
        for part, args in zip(parts, calls, strict=True):
            ahead(args)
            if progress is not None:
                progress(part.stop, len(scenarios))
    else:
        _run_numba(calls, parts, threads, progress, len(scenarios))

    results = []
    for m in metrics:
        k = int(m[4])
        if k >= 0:
            results.append(SimResult(None, None, None, None, True, k * ts))
        else:
            results.append(SimResult(float(m[0]), float(m[1]), float(m[2]), float(m[3]), False, None))
    t = np.arange(steps) * ts if wanted else None  # memory grows with the steps only for a series
    out = {i: Series(t, *buf[row]) for row, i in enumerate(wanted)}
    return results, out


def _run_numba(calls: list[tuple], parts: list[slice], threads: int | None, progress, total: int) -> None:
    """The batch's kernel calls in numba's kernel, shared among ``threads`` threads (default: numba's)."""
    import numba

    from .kernels import kernel, kernel_parallel

    previous = numba.get_num_threads()
    threads = previous if threads is None else threads
    threaded = threads > 1 and max(p.stop - p.start for p in parts) > 1 and _THREADED.acquire(blocking=False)
    run = kernel_parallel if threaded else kernel
    numba.set_num_threads(threads)  # this thread's setting, restored below
    try:
        for part, args in zip(parts, calls, strict=True):
            run(args)
            if progress is not None:
                progress(part.stop, total)
    finally:
        numba.set_num_threads(previous)
        if threaded:
            _THREADED.release()


def runs_ahead(kind, problem, designs: int) -> bool:
    """Validating ``designs`` designs in scenario ``kind`` (each with its ideal-sensing twin, ``validate``) loads
    no numba here: the kernel compiled ahead of time serves them.

    ``kind`` is one of ``dobopt.scenarios.SCENARIOS`` at ``problem``'s
    sampling period; true when it is a one-axis scenario (the bilateral one has
    its own kernel, numba's), the batch is below ``SERIAL_WORK`` and the
    module is built (``dobopt.ahead``). Then no thread starts in this process
    either, so no standby child need simulate the runs.
    """
    if not hasattr(kind, "scenarios"):
        return False
    per_design = sum(sc.steps for _, sc in kind.scenarios(Loop(problem, "first-order", {"g_v": 1.0, "g_dis": 1.0})))
    return 2 * designs * per_design < SERIAL_WORK and _ahead.compiled()


def prepare(problem) -> None:
    """Get ready the compiled kernel a small simulation of ``problem`` runs: its first run's fixed cost.

    The kernel compiled ahead of time, built if it is not (~10 s, once), or
    else numba and its cached kernel (~1 s), whatever the scenario;
    ``dobopt.parallel.standby`` pays it in a child beside other work.
    """
    loop = Loop(problem, "first-order", {"g_v": 1.0, "g_dis": 1.0})
    simulate([Scenario(loop, 2), Scenario(loop, 2, quantise=False)])


def _with_twins(
    scenarios: list[Scenario], series, progress, chunk: int, threads: int | None
) -> tuple[list[SimResult], dict[int, Series]]:
    """``simulate`` with an ideal-sensing twin of every quantised scenario; the encoder's figures from the pair."""
    import dataclasses

    pairs = [i for i, sc in enumerate(scenarios) if sc.quantise]
    batch = scenarios + [dataclasses.replace(scenarios[i], quantise=False) for i in pairs]
    wanted = sorted({*series, *pairs, *range(len(scenarios), len(batch))})
    results, runs = simulate(batch, wanted, progress, chunk, threads)
    for k, i in enumerate(pairs):
        if results[i].diverged or results[len(scenarios) + k].diverged:
            continue
        c0, c1 = scenarios[i].windows.chatter
        quantised, ideal = runs[i], runs[len(scenarios) + k]
        du = quantised.u[c0:c1] - ideal.u[c0:c1]
        dtheta = quantised.theta[c0:c1] - ideal.theta[c0:c1]
        offset = float(np.mean(dtheta))
        results[i] = dataclasses.replace(
            results[i],
            encoder_chatter_nm=float(np.sqrt(np.mean(du * du))),
            encoder_offset_rad=offset,
            encoder_jitter_rad=float(np.sqrt(np.mean((dtheta - offset) ** 2))),
        )
    return results[: len(scenarios)], {i: runs[i] for i in series}


_KERNELS = {"_run_scenario": "run_scenario", "_kernel": "kernel", "_kernel_parallel": "kernel_parallel"}


def __getattr__(name: str):
    """The compiled kernels under their former names (``dobopt.kernels``, imported on first use)."""
    if name in _KERNELS:
        from . import kernels

        return getattr(kernels, _KERNELS[name])
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


callable_module(__name__, simulate)  # dobopt.simulate(...) is simulate(...)
