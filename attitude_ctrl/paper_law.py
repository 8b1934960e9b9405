"""The paper's law as a law of the one host (``laws.KernelLaw``): ``PaperLaw``.

The equations are ``law_kernels.paper_update`` (one source: the controller node, the scalar
loop and the compiled campaign loop run it); the discretization and the parameters are in
``attitude_ctrl.controller`` (``ControllerParams``) and ``docs/algorithms.md``. Like every
law, it is flown inside ``laws.HostedController``, which does the input stage (either MRP
set, refusals), the output stage (a non-finite torque refused, the per-axis torque limit)
and the counters; ``paper_controller`` builds that host from a ``ControllerParams``.

``known_inertia`` and ``nominal_inertia`` (``attitude_ctrl.registry``) are this law with
``adaptation`` off: θ̂ stays θ̂(0), the true or the nominal inertia, and eq. 30 is not
computed.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, ClassVar

from attitude_common.params import ParamSpec
from attitude_ctrl.controller import ControllerParams, paper_params
from attitude_ctrl.law_kernels import (
    P_THETA0,
    paper_estimate,
    paper_gap_ns,
    paper_signals,
    paper_state0,
    paper_update,
)
from attitude_ctrl.laws import HostedController, HostParams, KernelLaw

__all__ = ["PAPER_PARAMS", "PaperLaw", "paper_controller"]

#: the paper law's parameters (the controller node's with ``law: paper``)
PAPER_PARAMS = (
    ParamSpec("k_s", 49.0, "extra gain k_s > 0; filter and feedback gain k = 1 + k_s "
              "(paper: k = 50)", "-", low=1e-12),
    ParamSpec("gamma", [5e4, 5e4, 5e4, 1e5, 1e5, 1e5],
              "diagonal of the adaptation gain Gamma, order J11 J22 J33 J12 J13 J23, all > 0",
              "kg*m^2 per (unit error * s)"),
    ParamSpec("theta_hat0", [0.0] * 6,
              "initial inertia estimate, order J11 J22 J33 J12 J13 J23", "kg*m^2"),
    ParamSpec("discretization", "foh", "filter discretization", choices=("foh", "zoh")),
    ParamSpec("integration", "trapezoid", "integration of the eq. 30 integrals",
              choices=("trapezoid", "rectangular")),
    ParamSpec("max_step_s", 0.5, "a sample interval longer than this restarts the filter "
              "(p = k e); the estimate is kept", "s", low=1e-6),
    ParamSpec("adaptation", True, "false: theta_hat stays theta_hat0 (the law with a known "
              "or nominal inertia, no adaptation; gamma is then unused)"),
)


def _init(prm: tuple) -> tuple:
    return paper_state0(prm[P_THETA0])


class PaperLaw(KernelLaw):
    """The paper's velocity-free adaptive law (module docstring)."""

    name = "paper"
    adaptive = True
    PARAMS: ClassVar[tuple[ParamSpec, ...]] = PAPER_PARAMS
    init = staticmethod(_init)
    update = staticmethod(paper_update)
    estimate = staticmethod(paper_estimate)
    signals_of = staticmethod(paper_signals)
    gap_of = staticmethod(paper_gap_ns)

    @classmethod
    def controller_params(cls, params: Mapping[str, Any]) -> ControllerParams:
        """The frozen ``ControllerParams`` of checked parameter values (ValueError naming
        the field)."""
        return ControllerParams(
            k_s=params["k_s"], gamma=tuple(params["gamma"]),
            theta_hat0=tuple(params["theta_hat0"]), discretization=params["discretization"],
            integration=params["integration"], max_step_s=params["max_step_s"],
            adaptation=params["adaptation"])

    def check(self, params: Mapping[str, Any]) -> None:
        """``ControllerParams``' own rules (Γ > 0, six values...)."""
        type(self).controller_params(params)

    @classmethod
    def pack(cls, params: Mapping[str, Any]) -> tuple:
        """``controller.paper_params`` of the parameters (``law_kernels.PAPER_PARAMS``)."""
        return paper_params(cls.controller_params(params))

    @classmethod
    def from_params(cls, p: ControllerParams) -> PaperLaw:
        """The law with the gains and options of ``p`` (its limit and bound are the host's:
        ``paper_controller``)."""
        return cls({"k_s": p.k_s, "gamma": list(p.gamma), "theta_hat0": list(p.theta_hat0),
                    "discretization": p.discretization, "integration": p.integration,
                    "max_step_s": p.max_step_s, "adaptation": p.adaptation})


def paper_controller(params: ControllerParams | None = None) -> HostedController:
    """The paper's law in the one host, with the torque limit and input bound of ``params``
    (default: the paper's gains, no limit, no bound)."""
    p = params if params is not None else ControllerParams()
    return HostedController(PaperLaw.from_params(p),
                            HostParams(max_attitude_norm=p.max_attitude_norm,
                                       torque_limit_N_m=p.torque_limit_N_m))
