"""Bilateral (master-slave) control with disturbance and reaction-torque observers.

Two identical motors, each with the design's observer (DOB) and a first-order
reaction-torque observer (RTOB) estimating the external torque
``tau_ext`` (positive pushes +theta). The controller of the paper's ref. [8]
(``docs/model.md`` section 6):

    a_com = +kf*(tau_ext_hat_m + tau_ext_hat_s)/jn          force control, common mode
    a_dif = -kp*(theta_m - theta_s) - kv*(w_hat_m - w_hat_s)  position control, differential mode
    a_ref_m = (a_com + a_dif)/2,  a_ref_s = (a_com - a_dif)/2,  u = jn*a_ref + tau_hat

With the opposite common-mode sign the loop diverges. The differential mode is
exactly the single-axis position loop of ``dobopt.loop.Loop`` with the bilateral
gains, so ``dobopt design`` on a bilateral problem optimises it. The operator
(on the master) and the environment (on the slave) are spring-dampers; the
environment pushes only while in contact (penetration > 0) and never pulls.
Their torques are held over substeps of the sample (``substeps``); the plant
is updated exactly over each substep. Both observers' direct feed-throughs make
``u_m`` and ``u_s`` depend on each other within a step: that 2x2 linear system
is solved exactly.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from .checks import check_fields, check_int, check_range
from .loop import Loop, discrete_blocks
from .observers import get_family
from .plants import Plant
from .poly import pscale
from .simulate import DIVERGENCE_RAD, duration_steps, tdf2

__all__ = [
    "BilateralScenario",
    "BilateralResult",
    "BilateralSeries",
    "observer_realisation",
    "simulate_bilateral",
    "linearised_poles",
]


MAX_SUBSTEPS = 100  # plant substeps per sample


@dataclass(frozen=True)
class BilateralScenario:
    """The paper's bilateral contact simulation (section V-C, Table I).

    Stiffness and damping are given as the paper does, in N/m and N s/m at the
    arm's tip, and turned into a torque model with ``K*arm^2`` [Nm/rad].

    Parameters
    ----------
    kf : float
        Force gain Kf (Table I: 1.0), >= 0.
    g_reac : float
        Cut-off of the reaction-torque observers [rad/s].
    arm : float
        Arm length [m] (0.06).
    k_operator, d_operator : float
        Operator spring [N/m] and damper [N s/m] (400, 40).
    k_environment, d_environment : float
        Environment spring [N/m] and damper [N s/m] (12000, 100).
    contact : float
        Slave angle where the object begins [rad].
    target : float
        Operator's target for the master, a step at ``step_time`` [rad].
    step_time, duration : float
        [s].
    window : float
        Length of the window after the contact moment for peak/RMS of the
        position difference [s].
    steady : float
        Final window for steady-state figures [s].
    substeps : int
        Plant/interaction substeps per sample.
    controller : bool
        False runs the motors open loop (u = 0), for checks.
    initial_velocity : (float, float)
        Master, slave [rad/s].
    """

    kf: float = 1.0
    g_reac: float = 1000.0
    arm: float = 0.06
    k_operator: float = 400.0
    d_operator: float = 40.0
    k_environment: float = 12000.0
    d_environment: float = 100.0
    contact: float = 0.1
    target: float = 0.3
    step_time: float = 0.05
    duration: float = 1.0
    window: float = 0.1
    steady: float = 0.2
    substeps: int = 10
    controller: bool = True
    initial_velocity: tuple[float, float] = (0.0, 0.0)

    name = "bilateral"

    def __post_init__(self):
        p = "scenario.bilateral"
        check_fields(self, p)
        for f in ("kf", "k_operator", "d_operator", "k_environment", "d_environment"):
            check_range(f"{p}.{f}", getattr(self, f), 0, math.inf, hi_open=True)
        for f in ("g_reac", "arm", "duration", "window", "steady"):
            check_range(f"{p}.{f}", getattr(self, f), 0, math.inf, lo_open=True, hi_open=True)
        check_range(f"{p}.step_time", self.step_time, 0, self.duration, hi_open=True)
        if self.steady >= self.duration:
            raise ValueError(f"{p}.steady must be shorter than the duration")
        object.__setattr__(self, "substeps", check_int(f"{p}.substeps", self.substeps, 1, MAX_SUBSTEPS))
        if len(self.initial_velocity) != 2:
            raise ValueError(f"{p}.initial_velocity must be [master, slave]")
        at_rest = self.contact > 0 and not any(self.initial_velocity)
        opens = self.step_time if at_rest else 0.0  # from rest short of the object, contact follows the step
        if self.window >= self.duration - opens:
            raise ValueError(
                f"{p}.window = {self.window:g} s must be shorter than the run after the earliest contact,"
                f" {self.duration - opens:g} s (duration {self.duration:g} s"
                + (f" - step_time {self.step_time:g} s)" if opens else ")")
            )

    def steps(self, ts: float) -> int:
        """Samples of the scenario at ``ts``; ValueError naming the duration and its range if too many.

        Also refuses a reaction-observer cut-off at or above the Nyquist frequency ``pi/ts``.
        """
        if self.g_reac >= math.pi / ts:
            raise ValueError(
                f"scenario.bilateral.g_reac = {self.g_reac:g} rad/s must be below the Nyquist frequency"
                f" {math.pi / ts:.1f} rad/s (ts = {ts:g} s)"
            )
        return duration_steps("scenario.bilateral.duration", self.duration, ts, self.substeps)

    def torque_model(self) -> tuple[float, float, float, float]:
        """``(K_h, D_h, K_e, D_e)`` in Nm/rad and Nm s/rad (``K*arm^2``)."""
        a2 = self.arm**2
        return self.k_operator * a2, self.d_operator * a2, self.k_environment * a2, self.d_environment * a2

    def describe(self, quantise: bool = True, twins: bool = False) -> str:
        """One line saying what the figures of a run mean (no ideal-sensing twin runs here: ``twins`` is unused)."""
        sensing = "quantised" if quantise else "ideal-sensing"
        return (
            f"{sensing} bilateral control, operator target {self.target:g} rad, object at {self.contact:g} rad;"
            f" peak/RMS |theta_m - theta_s| over {self.window:g} s after contact;"
            " chatter = RMS torque noise of the master before contact"
        )

    def run(self, loops: Sequence[Loop], quantise: bool = True, series: bool = False):
        """Simulate each loop's design; ``[(index, labels, result)]`` and series."""
        results, ser = simulate_bilateral(loops, self, quantise, series)
        return [(i, {}, r) for i, r in enumerate(results)], ser


@dataclass(frozen=True)
class BilateralResult:
    """Metrics of one bilateral run, on the true angles.

    ``peak_error_rad`` / ``rms_error_rad``: |theta_m - theta_s| over the window
    after the contact moment; ``difference_at_contact_rad`` at that moment;
    ``final_difference_rad``: mean over the steady window; ``force_sum_nm``:
    mean of tau_ext_m + tau_ext_s (true torques) over the steady window, which
    the force control drives to zero; ``contact_torque_nm``: mean torque of the
    object on the slave over the steady window (positive = pushing back);
    ``chatter_nm``: RMS sample-to-sample change of u_m before contact over
    sqrt(2); ``contact_time_s``: None if the slave never touched.
    """

    peak_error_rad: float | None
    rms_error_rad: float | None
    difference_at_contact_rad: float | None
    final_difference_rad: float | None
    force_sum_nm: float | None
    contact_torque_nm: float | None
    chatter_nm: float | None
    contact_time_s: float | None
    diverged: bool
    diverged_at_s: float | None

    def to_dict(self) -> dict:
        return dict(self.__dict__)


@dataclass(frozen=True)
class BilateralSeries:
    """Time series [s, rad, Nm]; rows after a divergence are NaN."""

    time: np.ndarray
    theta_master: np.ndarray
    theta_slave: np.ndarray
    u_master: np.ndarray
    u_slave: np.ndarray
    tau_ext_master: np.ndarray
    tau_ext_slave: np.ndarray


def observer_realisation(loop: Loop, g_reac: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """One motor's observers as one state-space system, from the discrete blocks.

    Inputs ``[theta_m, u]``, outputs ``[w_hat, tau_hat, tau_ext_hat]``: the
    velocity filter, the design's DOB (``tau_hat`` estimates the load
    ``-tau_ext``) and a first-order RTOB of cut-off ``g_reac`` on the same
    ``w_hat`` (``tau_ext_hat = -(Q_r*u - jn*g_reac*s/(s+g_reac)*w_hat)``).
    """
    problem = loop.problem
    b = loop.blocks
    r = discrete_blocks(problem, get_family("first-order"), {"g_v": loop.params["g_v"], "g_dis": g_reac})
    av, bv, cv, dv = tdf2(b.v_den, [b.v_num])  # theta_m -> w_hat
    aq, bq, cq, dq = tdf2(b.q_den, [b.a_num, pscale(b.bt_num, -1.0), pscale(b.bw_num, -1.0)])  # [u, theta_m, w]
    ar, br, cr, dr = tdf2(r.q_den, [pscale(r.a_num, -1.0), r.bw_num])  # [u, w] -> tau_ext_hat
    import control  # its interconnection: only when a bilateral scenario is built

    v = control.ss(av, bv, cv, dv, problem.implementation.ts, inputs=["theta_m"], outputs=["w_hat"])
    q = control.ss(aq, bq, cq, dq, problem.implementation.ts, inputs=["u", "theta_m", "w_hat"], outputs=["tau_hat"])
    rt = control.ss(ar, br, cr, dr, problem.implementation.ts, inputs=["u", "w_hat"], outputs=["tau_ext_hat"])
    sys = control.interconnect(
        [v, q, rt], inplist=["theta_m", "u"], outlist=["w_hat", "tau_hat", "tau_ext_hat"], dt=problem.implementation.ts
    )
    return tuple(np.asarray(m, float) for m in (sys.A, sys.B, sys.C, sys.D))


def _matrices(loops: Sequence[Loop], scenario: BilateralScenario) -> tuple[np.ndarray, ...]:
    """Observer and plant matrices of each loop, stacked for the kernel."""
    problem = loops[0].problem
    ts = problem.implementation.ts
    real = [observer_realisation(lp, scenario.g_reac) for lp in loops]
    nc = max(r[0].shape[0] for r in real)
    ac = np.zeros((len(loops), nc, nc))
    bc = np.zeros((len(loops), nc, 2))
    cc = np.zeros((len(loops), 3, nc))
    dc = np.zeros((len(loops), 3, 2))
    for i, (a, b, c, d) in enumerate(real):
        n = a.shape[0]
        ac[i, :n, :n], bc[i, :n], cc[i, :, :n], dc[i] = a, b, c, d
    plant = problem.plant_realisation(True, ts / scenario.substeps)
    ap, bp, cp = (np.repeat(np.asarray(m, float)[None], len(loops), axis=0) for m in (plant.A, plant.B, plant.C))
    return ac, bc, cc, dc, ap, bp, cp


def _initial_states(n: int, nc: int, npl: int, delay: int, velocity) -> tuple[np.ndarray, ...]:
    xp0 = np.zeros((n, 2, npl))
    xp0[:, 0, 1], xp0[:, 1, 1] = velocity
    return np.zeros((n, 2, nc)), xp0, np.zeros((n, 2, delay + 1))


def linearised_poles(loop: Loop, scenario: BilateralScenario, in_contact: bool) -> np.ndarray:
    """Poles of the bilateral closed loop over one sample, in free space or in steady contact.

    The one-step map of the kernel (ideal sensing, no saturation; the object
    either out of reach or engaged everywhere) is affine in the state; its
    linear part, from the responses to unit states, has these eigenvalues.
    Stable (all |z| < 1) exactly when the simulated loop does not diverge,
    while contact neither begins nor ends.
    """
    if not isinstance(loop.problem.plant, Plant):
        raise ValueError(
            "scenario.bilateral: needs an inertia plant (the kernel reads angle and velocity as its states)"
        )
    impl = loop.problem.implementation
    ac, bc, cc, dc, ap, bp, cp = _matrices([loop], scenario)
    nc, npl, d = ac.shape[1], ap.shape[1], impl.delay
    sizes = (2 * nc, 2 * npl, 2 * (d + 1))
    n = sum(sizes)
    m = n + 1
    xc0, xp0, buf0 = _initial_states(m, nc, npl, d, (0.0, 0.0))
    flat = np.zeros((m, n))
    flat[1:] = np.eye(n)
    xc0[:] = flat[:, : sizes[0]].reshape(m, 2, nc)
    xp0[:] = flat[:, sizes[0] : sizes[0] + sizes[1]].reshape(m, 2, npl)
    buf0[:] = flat[:, sizes[0] + sizes[1] :].reshape(m, 2, d + 1)
    contact = -1e3 if in_contact else 1e9  # engaged for every state near zero, or never
    geometry = np.array([contact, scenario.target, 0.0])
    rep = [np.repeat(x, m, axis=0) for x in (ac, bc, cc, dc, ap, bp, cp)]
    c = loop.problem.controller
    metrics = np.zeros((m, 9))
    from .kernels import bilateral_kernel  # numba: only where a simulation runs

    # fmt: off
    bilateral_kernel(*rep, loop.problem.nominal.jn, c.kp, c.kv, scenario.kf, np.full(m, d, np.int64), np.zeros(m),
            np.full(m, np.inf), np.array(scenario.torque_model()), geometry, 1, scenario.substeps, impl.ts,
            scenario.controller, np.inf, np.array([1, 0], np.int64), xc0, xp0, buf0, metrics,
            np.zeros((0, 6, 1)), np.full(m, -1))
    # fmt: on
    after = np.concatenate([xc0.reshape(m, -1), xp0.reshape(m, -1), buf0.reshape(m, -1)], axis=1)
    phi = (after[1:] - after[0]).T
    return np.linalg.eigvals(phi)


def simulate_bilateral(
    loops: Sequence[Loop], scenario: BilateralScenario, quantise: bool = True, series: bool = False
) -> tuple[list[BilateralResult], dict[int, BilateralSeries]]:
    """Simulate each design (a Loop on the bilateral problem) as master and slave.

    Parameters
    ----------
    loops : sequence of Loop
        Discrete loops of one problem (its controller gives kp and kv, its
        implementation Ts, delay, encoder and torque limit).
    scenario : BilateralScenario
    quantise : bool
        Floor-quantise both encoders.
    series : bool
        Also return every run's time series.
    """
    loops = list(loops)
    if not loops:
        return [], {}
    problem = loops[0].problem
    for lp in loops:
        if lp.problem != problem or not lp.discrete:
            raise ValueError("simulate_bilateral: all loops must be discrete loops of the same problem")
    if not isinstance(problem.plant, Plant):
        raise ValueError(
            "scenario.bilateral: needs an inertia plant (the kernel reads angle and velocity as its states)"
        )
    impl = problem.implementation
    ts = impl.ts
    steps = scenario.steps(ts)
    ac, bc, cc, dc, ap, bp, cp = _matrices(loops, scenario)
    nc = ac.shape[1]
    quantum = np.full(len(loops), impl.quantum if quantise else 0.0)
    geometry = np.array([scenario.contact, scenario.target, round(scenario.step_time / ts)], float)
    windows = np.array([max(int(round(scenario.window / ts)), 1), steps - int(round(scenario.steady / ts))], np.int64)
    metrics = np.zeros((len(loops), 9))
    index = np.arange(len(loops)) if series else np.full(len(loops), -1)
    buf = np.full((len(loops) if series else 0, 6, steps), np.nan)
    c = problem.controller
    from .kernels import bilateral_kernel  # numba: only where a simulation runs

    # fmt: off
    xc0, xp0, buf0 = _initial_states(len(loops), nc, ap.shape[1], impl.delay, scenario.initial_velocity)
    bilateral_kernel(ac, bc, cc, dc, ap, bp, cp, problem.nominal.jn, c.kp, c.kv, scenario.kf,
            np.full(len(loops), impl.delay, np.int64), quantum, np.full(len(loops), impl.torque_limit),
            np.array(scenario.torque_model()), geometry, steps, scenario.substeps, ts, scenario.controller,
            DIVERGENCE_RAD, windows, xc0, xp0, buf0, metrics, buf, index)
    # fmt: on
    out = []
    for m in metrics:
        if m[8] >= 0:
            out.append(BilateralResult(*(None,) * 8, True, m[8] * ts))
            continue
        touched = m[7] >= 0
        out.append(
            BilateralResult(
                float(m[0]) if touched else None,
                float(m[1]) if touched else None,
                float(m[2]) if touched else None,
                float(m[3]),
                float(m[4]),
                float(m[5]),
                float(m[6]),
                float(m[7] * ts) if touched else None,
                False,
                None,
            )
        )
    if not series:  # memory grows with the steps only for a series
        return out, {}
    t = np.arange(steps) * ts
    return out, {i: BilateralSeries(t, *buf[i]) for i in range(len(loops))}
