"""Reference tracking: the controller with its reference inputs, and the full closed loop.

The controller runs ``u = jn*a_ref + tau_hat`` with
``a_ref = acc_ref + kp*(pos_ref - theta_m) + kv*(vel_ref - w_hat)``: the
reference enters with its velocity and acceleration, which the controller
takes as given (a trajectory generator's job), as ``dobopt.simulate`` and the
exported ``dobopt_step(s, theta_m, pos_ref, vel_ref, acc_ref)`` do. Its
realisation is the simulator's (``dobopt.simulate.controller_realisation``,
one linear system over ``v_den*q_den``) with the observer's algebraic loop
closed exactly, so the closed loop below steps like the simulator without
quantisation and like the exported header.

How the derivatives relate to ``theta_cmd`` is a choice, named by
``reference`` (``REFERENCES``):

- ``"exact"``: they are inputs, ``[theta_cmd, theta_cmd_dot, theta_cmd_ddot]``
  [rad, rad/s, rad/s^2]; give the trajectory's own derivatives, sampled;
- ``"backward"``: formed from the samples of ``theta_cmd`` by backward
  differences, ``(1 - z^-1)/ts`` and ``(1 - z^-1)^2/ts^2`` (two extra poles at
  ``z = 0``), for smooth trajectories: a step becomes an impulse of velocity
  and a doublet of acceleration, a torque of the order of ``jn/ts^2`` per rad
  (774 Nm in the first sample of a unit step on the default problem with
  ``g_v = 500``, ``g_dis = 1200`` rad/s, and an
  overshoot to 2.26 rad);
- ``"position"``: zero (a set point: only ``theta_cmd`` is fed forward).

A step of ``theta_cmd`` with ``"position"`` (or with ``"exact"`` and zero
derivatives) is the step of a header driven with ``vel_ref = acc_ref = 0``.
"""

from __future__ import annotations

import control
import numpy as np

from .loop import Loop
from .simulate import controller_realisation

__all__ = ["REFERENCES", "REFERENCE_INPUTS", "reference_inputs", "reference_controller"]

REFERENCES = {
    "exact": "theta_cmd, theta_cmd_dot, theta_cmd_ddot are inputs (the trajectory's own derivatives)",
    "backward": "theta_cmd only; derivatives by backward differences (1 - z^-1)/ts, (1 - z^-1)^2/ts^2",
    "position": "theta_cmd only; theta_cmd_dot = theta_cmd_ddot = 0 (a set point)",
}
REFERENCE_INPUTS = ("theta_cmd", "theta_cmd_dot", "theta_cmd_ddot")
_CONTROLLER_REFS = ("pos_ref", "vel_ref", "acc_ref")  # the exported step's names, inside the interconnection


def reference_inputs(reference: str) -> list[str]:
    """Names of the reference inputs for ``reference`` (one of ``REFERENCES``).

    Examples
    --------
    >>> reference_inputs("exact")
    ['theta_cmd', 'theta_cmd_dot', 'theta_cmd_ddot']
    >>> reference_inputs("backward")
    ['theta_cmd']
    >>> reference_inputs("central")
    Traceback (most recent call last):
    ...
    ValueError: reference = 'central' is not allowed: one of None, exact, backward, position
    """
    if not isinstance(reference, str) or reference not in REFERENCES:
        raise ValueError(f"reference = {reference!r} is not allowed: one of None, {', '.join(REFERENCES)}")
    return list(REFERENCE_INPUTS) if reference == "exact" else ["theta_cmd"]


def _generator(reference: str, ts: float) -> control.StateSpace:
    """``theta_cmd -> [pos_ref, vel_ref, acc_ref]`` for ``"backward"`` or ``"position"``."""
    if reference == "position":
        a, b, c = np.zeros((0, 0)), np.zeros((0, 1)), np.zeros((3, 0))
        d = np.array([[1.0], [0.0], [0.0]])
    else:  # states theta_cmd[k-1], theta_cmd[k-2]
        a, b = np.array([[0.0, 0.0], [1.0, 0.0]]), np.array([[1.0], [0.0]])
        c = np.array([[0.0, 0.0], [-1.0 / ts, 0.0], [-2.0 / ts**2, 1.0 / ts**2]])
        d = np.array([[1.0], [1.0 / ts], [1.0 / ts**2]])
    return control.ss(a, b, c, d, ts, inputs=["theta_cmd"], outputs=list(_CONTROLLER_REFS), name="reference")


def reference_controller(loop: Loop, reference: str = "exact") -> control.StateSpace:
    """The controller as it runs: ``[theta_m, reference inputs] -> u``, discrete state space.

    Parameters
    ----------
    loop : Loop
        A discrete observer design.
    reference : str
        How the reference's derivatives are formed: ``"exact"`` (inputs),
        ``"backward"`` or ``"position"`` (see ``REFERENCES``).

    Returns
    -------
    control.StateSpace
        Inputs ``theta_m`` [rad] and ``reference_inputs(reference)``, output
        ``u`` [Nm], ``dt = ts``. Its ``theta_m -> u`` map is ``-K``
        (``loop.controller()``); without saturation and quantiser it is the
        exported ``dobopt_step``.

    Examples
    --------
    >>> import dobopt
    >>> loop = dobopt.Loop(dobopt.Problem(), "first-order", {"g_v": 500.0, "g_dis": 1200.0})
    >>> k = reference_controller(loop, "exact")
    >>> k.input_labels, k.output_labels
    (['theta_m', 'theta_cmd', 'theta_cmd_dot', 'theta_cmd_ddot'], ['u'])
    >>> z = complex(np.exp(1j * 100.0 * loop.dt))  # theta_m -> u is -K, at 100 rad/s as anywhere
    >>> bool(abs(k(z)[0, 0] + loop.controller()(z)) < 1e-9 * abs(k(z)[0, 0]))
    True
    """
    if not isinstance(loop, Loop) or not loop.discrete:
        raise ValueError("loop must be a discrete dobopt.Loop (Loop(problem, family, params, discrete=True))")
    names = reference_inputs(reference)
    a, b, c, d = controller_realisation(loop)
    g = 1.0 / (1.0 - d[4])  # the observer's algebraic loop, u_dob = u, solved exactly
    ck, dk = g * c, g * d[:4]
    ak, bk = a + np.outer(b[:, 4], ck), b[:, :4] + np.outer(b[:, 4], dk)
    inner = ["theta_m", *(REFERENCE_INPUTS if reference == "exact" else _CONTROLLER_REFS)]
    k = control.ss(ak, bk, ck[None, :], dk[None, :], loop.dt, inputs=inner, outputs=["u"], name="controller")
    if reference == "exact":
        return k
    return control.interconnect(
        [_generator(reference, loop.dt), k],
        inplist=["theta_m", *names],
        outlist=["u"],
        inputs=["theta_m", *names],
        outputs=["u"],
        dt=loop.dt,
        name="controller",
    )
