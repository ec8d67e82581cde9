"""The simulator's batch shared among numba's threads gives the serial kernel's results bit for bit."""

import dataclasses
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest

from dobopt import Implementation, Loop, Problem
from dobopt.scenarios import PositionScenario
from dobopt.simulate import Disturbance, _kernel_parallel, simulate

PROBLEMS = (Problem(), dataclasses.replace(Problem(), implementation=Implementation(delay=2, dob_input="previous")))
DESIGNS = (
    ("first-order", {"g_v": 767.3, "g_dis": 1034.0}),
    ("second-order", {"g_v": 338.2, "k1": 8.248e5, "k2": 683.9}),
    ("conventional", {"g_v": 2000.0, "g_dis": 2000.0}),
    ("first-order", {"g_v": 5000.0, "g_dis": 15000.0}),  # unstable (|z| 1.08-1.16): stopped at divergence
)


def _batch():
    """Quantised position runs over plants, designs and loads: pulse, step and sine torques."""
    batch = []
    for problem in PROBLEMS:
        for family, params in DESIGNS:
            sc = PositionScenario().scenarios(Loop(problem, family, params))[0][1]
            batch.append(sc)
            batch.append(dataclasses.replace(sc, disturbance=Disturbance(step=(0.02, 1000), sine=(0.01, 60.0, 0.3))))
    return batch


def test_parallel_batch_is_the_serial_kernel_bit_for_bit():
    batch = _batch()
    wanted = (0, 5, len(batch) - 1)
    serial, serial_series = simulate(batch, wanted, threads=1)
    parallel, parallel_series = simulate(batch, wanted, threads=2)
    assert _kernel_parallel.signatures  # the threaded kernel ran
    assert any(r.diverged for r in serial) and not all(r.diverged for r in serial)  # both paths covered
    assert parallel == serial  # every metric, the divergence flags and times: exactly equal floats
    for i in wanted:
        for name in ("time", "theta", "theta_m", "theta_cmd", "u", "tau_l"):
            a, b = getattr(serial_series[i], name), getattr(parallel_series[i], name)
            assert np.array_equal(a, b, equal_nan=True), (i, name)


def test_batches_from_two_python_threads_at_once():
    """Concurrent calls (one gets the threaded kernel, the other may run serially) give the serial results."""
    batch = _batch()
    serial = simulate(batch, threads=1)[0]
    with ThreadPoolExecutor(2) as pool:
        runs = list(pool.map(lambda _: simulate(batch, threads=2)[0], range(4)))
    assert all(r == serial for r in runs)


def test_threads_is_checked():
    sc = PositionScenario().scenarios(Loop(Problem(), *DESIGNS[0]))[0][1]
    with pytest.raises(ValueError, match="threads"):
        simulate([sc], threads=0)
