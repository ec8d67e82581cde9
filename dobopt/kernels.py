"""The simulators' compiled inner loops (numba), imported only where a simulation runs.

``dobopt.simulate`` and ``dobopt.bilateral`` set up the arrays and call these;
keeping them apart keeps numba (half a second to import, as much again to load
a cached kernel) out of the commands that never simulate (``tradeoff``,
``bound``). Compiled once and cached on disk (``cache=True``).
"""

from __future__ import annotations

import math

import numba
import numpy as np

__all__ = ["bilateral_kernel", "kernel", "kernel_parallel", "run_scenario"]


@numba.njit(cache=True)
def run_scenario(
    s,
    ac,
    bc,
    cc,
    dc,
    ap,
    bp,
    cp,
    delay,
    quantum,
    limit,
    ref,
    dist,
    steps,
    ts,
    windows,
    theta0,
    div_limit,
    metrics,
    series,
    series_index,
):  # pragma: no cover - compiled
    """Scenario ``s`` of the batch: its metrics into ``metrics[s]``, its series (if asked) into ``series``."""
    nc = ac.shape[1]
    npl = ap.shape[1]
    xc = np.zeros(nc)
    xc_new = np.zeros(nc)
    xp = np.zeros(npl)
    xp_new = np.zeros(npl)
    th0 = theta0[s]  # the plant starts at rest at th0: its state is the offset from there
    d = delay[s]
    buf = np.zeros(d + 1)
    r0, r1, wr = ref[s, 0], ref[s, 1], ref[s, 2]
    p_amp, p_k0, p_k1 = dist[s, 0], dist[s, 1], dist[s, 2]
    s_amp, s_k0 = dist[s, 3], dist[s, 4]
    n_amp, n_w, n_ph = dist[s, 5], dist[s, 6], dist[s, 7]
    e0, e1, c0, c1, t0, t1 = (
        windows[s, 0],
        windows[s, 1],
        windows[s, 2],
        windows[s, 3],
        windows[s, 4],
        windows[s, 5],
    )
    du = dc[s, 4]
    peak = 0.0
    sq = 0.0
    chat = 0.0
    steady = 0.0
    u_prev = 0.0
    diverged_at = -1
    row = series_index[s]
    q = quantum[s]
    for k in range(steps):
        t = k * ts
        theta = th0
        for i in range(npl):
            theta += cp[s, i] * xp[i]
        cmd = r0 + r1 * math.cos(wr * t)
        err = theta - cmd
        if not (abs(err) < div_limit):  # also catches NaN
            diverged_at = k
            break
        theta_m = math.floor(theta / q) * q if q > 0.0 else theta
        vel = -r1 * wr * math.sin(wr * t)
        acc = -r1 * wr * wr * math.cos(wr * t)
        # The controller runs on angles relative to th0: it reacts to differences and
        # derivatives only, so it starts at rest too.
        m_rel, c_rel = theta_m - th0, cmd - th0
        y = dc[s, 0] * m_rel + dc[s, 1] * c_rel + dc[s, 2] * vel + dc[s, 3] * acc
        for i in range(nc):
            y += cc[s, i] * xc[i]
        u = y / (1.0 - du)  # the observer's algebraic loop, exact
        if u > limit[s]:
            u = limit[s]
        elif u < -limit[s]:
            u = -limit[s]
        for i in range(nc):
            acc_i = bc[s, i, 0] * m_rel + bc[s, i, 1] * c_rel + bc[s, i, 2] * vel + bc[s, i, 3] * acc
            acc_i += bc[s, i, 4] * u
            for j in range(nc):
                acc_i += ac[s, i, j] * xc[j]
            xc_new[i] = acc_i
        for i in range(nc):
            xc[i] = xc_new[i]
        # computation delay: u computed now is applied d samples later
        for i in range(d, 0, -1):
            buf[i] = buf[i - 1]
        buf[0] = u
        u_applied = buf[d]
        tau = 0.0
        if p_k0 <= k < p_k1:
            tau += p_amp
        if k >= s_k0:
            tau += s_amp
        if n_amp != 0.0:
            tau += n_amp * math.sin(n_w * t + n_ph)
        for i in range(npl):
            acc_i = bp[s, i, 0] * u_applied + bp[s, i, 1] * tau
            for j in range(npl):
                acc_i += ap[s, i, j] * xp[j]
            xp_new[i] = acc_i
        for i in range(npl):
            xp[i] = xp_new[i]
        if e0 <= k < e1:
            a_err = abs(err)
            if a_err > peak:
                peak = a_err
            sq += err * err
        if c0 < k < c1:
            chat += (u - u_prev) * (u - u_prev)
        if t0 <= k < t1:
            steady += err
        u_prev = u
        if row >= 0:
            series[row, 0, k] = theta
            series[row, 1, k] = theta_m
            series[row, 2, k] = cmd
            series[row, 3, k] = u
            series[row, 4, k] = tau
    metrics[s, 0] = peak
    metrics[s, 1] = math.sqrt(sq / (e1 - e0))
    metrics[s, 2] = math.sqrt(chat / max(c1 - c0 - 1, 1) / 2.0)
    metrics[s, 3] = steady / (t1 - t0)
    metrics[s, 4] = diverged_at


@numba.njit(cache=True)
def kernel(args):  # pragma: no cover - compiled
    """Every scenario of the batch, one after another; ``args`` are ``run_scenario``'s after ``s``."""
    for s in range(args[0].shape[0]):
        run_scenario(s, *args)


@numba.njit(cache=True, parallel=True)
def kernel_parallel(args):  # pragma: no cover - compiled
    """``kernel`` with the scenarios shared among numba's threads.

    Each thread runs the same compiled ``run_scenario`` on its own rows, so
    the results are the serial kernel's bit for bit.
    """
    for s in numba.prange(args[0].shape[0]):
        run_scenario(s, *args)


@numba.njit(cache=True)
def bilateral_kernel(
    ac,
    bc,
    cc,
    dc,
    ap,
    bp,
    cp,
    jn,
    kp,
    kv,
    kf,
    delay,
    quantum,
    limit,
    model,
    geometry,
    steps,
    substeps,
    ts,
    on,
    div_limit,
    windows,
    xc0,
    xp0,
    buf0,
    metrics,
    series,
    series_index,
):  # pragma: no cover - compiled
    # xc0, xp0, buf0: initial states, overwritten with the final ones
    k_h, d_h, k_e, d_e = model[0], model[1], model[2], model[3]
    contact, target, step_k = geometry[0], geometry[1], int(geometry[2])
    n_scen, nc, npl = ac.shape[0], ac.shape[1], ap.shape[1]
    win_len, steady0 = windows[0], windows[1]
    for s in range(n_scen):
        xc = xc0[s]
        xc_new = np.zeros(nc)
        xp = xp0[s]
        xp_new = np.zeros(npl)
        d = delay[s]
        buf = buf0[s]
        a0, r0 = dc[s, 1, 1], dc[s, 2, 1]
        q = quantum[s]
        row = series_index[s]
        contact_k = -1
        diverged_at = -1
        peak = 0.0
        sq = 0.0
        n_sq = 0
        at_contact = 0.0
        fin = 0.0
        fsum = 0.0
        ctorque = 0.0
        chat = 0.0
        n_chat = 0
        u_prev = 0.0
        y = np.zeros((2, 3))
        u = np.zeros(2)
        tau = np.zeros(2)
        meas = np.zeros(2)
        for k in range(steps):
            th_m, th_s = xp[0, 0], xp[1, 0]
            if not (abs(th_m) < div_limit and abs(th_s) < div_limit):
                diverged_at = k
                break
            for i in range(2):
                th = xp[i, 0]
                meas[i] = math.floor(th / q) * q if q > 0.0 else th
                for o in range(3):
                    acc = dc[s, o, 0] * meas[i]
                    for j in range(nc):
                        acc += cc[s, o, j] * xc[i, j]
                    y[i, o] = acc  # without the u feed-through
            if on:
                a_dif = -kp * (meas[0] - meas[1]) - kv * (y[0, 0] - y[1, 0])
                com = 0.5 * kf * (y[0, 2] + y[1, 2])
                rhs_m = com + 0.5 * jn * a_dif + y[0, 1]
                rhs_s = com - 0.5 * jn * a_dif + y[1, 1]
                total = (rhs_m + rhs_s) / (1.0 - a0 - kf * r0)  # the observers' algebraic loop, exact
                diff = (rhs_m - rhs_s) / (1.0 - a0)
                u[0] = min(max(0.5 * (total + diff), -limit[s]), limit[s])
                u[1] = min(max(0.5 * (total - diff), -limit[s]), limit[s])
            else:
                u[0] = 0.0
                u[1] = 0.0
            for i in range(2):
                for r in range(nc):
                    acc = bc[s, r, 0] * meas[i] + bc[s, r, 1] * u[i]
                    for j in range(nc):
                        acc += ac[s, r, j] * xc[i, j]
                    xc_new[r] = acc
                for r in range(nc):
                    xc[i, r] = xc_new[r]
                for j in range(d, 0, -1):
                    buf[i, j] = buf[i, j - 1]
                buf[i, 0] = u[i]
            goal = target if k >= step_k else 0.0
            for _ in range(substeps):
                # operator on the master, environment on the slave (pushes only, never pulls)
                tau[0] = k_h * (goal - xp[0, 0]) - d_h * xp[0, 1]
                pen = xp[1, 0] - contact
                tau[1] = 0.0
                if pen > 0.0:
                    tau[1] = min(0.0, -(k_e * pen + d_e * xp[1, 1]))
                for i in range(2):
                    for r in range(npl):
                        acc = bp[s, r, 0] * buf[i, d] - bp[s, r, 1] * tau[i]  # plant input tau_l = -tau_ext
                        for j in range(npl):
                            acc += ap[s, r, j] * xp[i, j]
                        xp_new[r] = acc
                    for r in range(npl):
                        xp[i, r] = xp_new[r]
            diff_true = xp[0, 0] - xp[1, 0]
            if contact_k < 0 and xp[1, 0] > contact:
                contact_k = k
                at_contact = diff_true
            if contact_k < 0:
                if k > 0:
                    chat += (u[0] - u_prev) ** 2
                    n_chat += 1
            elif k < contact_k + win_len:
                if abs(diff_true) > peak:
                    peak = abs(diff_true)
                sq += diff_true * diff_true
                n_sq += 1
            if k >= steady0:
                fin += diff_true
                fsum += tau[0] + tau[1]
                ctorque += -tau[1]
            u_prev = u[0]
            if row >= 0:
                series[row, 0, k] = xp[0, 0]
                series[row, 1, k] = xp[1, 0]
                series[row, 2, k] = u[0]
                series[row, 3, k] = u[1]
                series[row, 4, k] = tau[0]
                series[row, 5, k] = tau[1]
        n_steady = steps - steady0
        metrics[s, 0] = peak
        metrics[s, 1] = math.sqrt(sq / n_sq) if n_sq > 0 else 0.0
        metrics[s, 2] = at_contact
        metrics[s, 3] = fin / n_steady
        metrics[s, 4] = fsum / n_steady
        metrics[s, 5] = ctorque / n_steady
        metrics[s, 6] = math.sqrt(chat / n_chat / 2.0) if n_chat > 0 else 0.0
        metrics[s, 7] = contact_k
        metrics[s, 8] = diverged_at
