"""A design as dobopt reports it: family, parameters, certified figures, status.

``Design`` wraps one result of the certified search (``dobopt.solve``) or one
fixed setting with its name, its problem and, once validated, its simulation.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

from .certify import Evaluation, evaluation_dict
from .loop import Loop
from .model import Problem
from .solve import SolverStats

if TYPE_CHECKING:
    import control

__all__ = ["Design"]


@dataclass(frozen=True)
class Design:
    """One design: parameters, certified figures, status.

    ``evaluation`` holds the certified figures (None when there is no design
    to evaluate); ``achievable_noise_db`` is set for an infeasible family: the
    tightest noise bound it reaches under the margin and stability limits.

    Examples
    --------
    >>> import dobopt
    >>> report = dobopt.design(spec=dobopt.Spec(noise_bound_db=-15.0), families=[])  # the paper's fixed designs
    >>> d = report.get("paper-conventional")
    >>> str(d.status), d.meets_spec, d.params
    ('fixed', True, {'g_v': 1000.0, 'g_dis': 600.0})
    >>> d.closed_loop(reference="exact").input_labels
    ['theta_cmd', 'theta_cmd_dot', 'theta_cmd_ddot', 'tau_l', 'eps']
    >>> round(d.to_dict()["disturbance_db"], 2)
    -2.5
    """

    name: str
    family: str
    kind: str
    status: str
    params: dict[str, float]
    evaluation: Evaluation | None
    problem: Problem = field(repr=False)
    solve_time_s: float = 0.0
    stats: SolverStats | None = None
    message: str = ""
    achievable_noise_db: float | None = None
    simulation: Any = None  # SimResult or BilateralResult

    @property
    def meets_spec(self) -> bool:
        return self.evaluation is not None and self.evaluation.meets_spec

    def loop(self, discrete: bool = True) -> Loop:
        """The closed loop of this design."""
        if not self.params:
            raise ValueError(f"design {self.name!r} has no parameters ({self.status})")
        return Loop(self.problem, self.family, self.params, discrete)

    def controller(self, reference: str | None = None) -> control.TransferFunction | control.StateSpace:
        """Discrete controller as a python-control system.

        Parameters
        ----------
        reference : str, optional
            None: K(z), ``u = -K*theta_m``. ``"exact"``, ``"backward"`` or
            ``"position"``: the controller as it runs, ``[theta_m, theta_cmd,
            ...] -> u`` (see ``Loop.controller`` and ``dobopt.tracking``).
        """
        return self.loop().controller(reference)

    def closed_loop(self, reference: str | None = None) -> control.StateSpace:
        """Discrete closed loop ``[theta_cmd, ..., tau_l, eps] -> [theta, u]`` as a python-control system.

        Parameters
        ----------
        reference : str, optional
            None: ``[tau_l, eps] -> [theta, u]``; ``"exact"``: the reference
            and its two derivatives are inputs; ``"backward"`` or
            ``"position"``: ``theta_cmd`` only, its derivatives formed by
            backward differences or zero (see ``Loop.closed_loop``).
        """
        return self.loop().closed_loop(reference)

    def to_dict(self) -> dict:
        ev = self.evaluation
        out: dict[str, Any] = {
            "name": self.name,
            "family": self.family,
            "kind": self.kind,
            "status": self.status,
            "params": dict(self.params),
            **evaluation_dict(ev),
            "meets_spec": self.meets_spec,
            "solve_time_s": self.solve_time_s,
            "message": self.message,
        }
        sim = self.simulation
        out.update(
            {
                "sim_peak_error_rad": sim.peak_error_rad if sim else None,
                "sim_rms_error_rad": sim.rms_error_rad if sim else None,
                "sim_chatter_nm": sim.chatter_nm if sim else None,
                "sim_diverged": sim.diverged if sim else None,
                "sim_diverged_at_s": sim.diverged_at_s if sim else None,
            }
        )
        if self.achievable_noise_db is not None:
            out["achievable_noise_db"] = self.achievable_noise_db
        if self.stats is not None:
            out["solver"] = self.stats.to_dict()
        return out
