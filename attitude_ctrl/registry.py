"""The one registry of controllers: every name a scenario, a campaign, the stack engine or
the controller node accepts, with its law class, what it needs and what it fixes.

A *controller* here is a law (``attitude_ctrl.laws``: its parameter schema ``PARAMS``, its
telemetry, its ``NEEDS``) under a name, with the parameters that name fixes and the inputs it
needs from the trial. Every tool asks this module (the scenario resolver through
``laws.load_law``, the campaign's controller list, the campaign engines, the stack engine,
the controller node and the docs), so the kind of a controller is decided here once:

* ``paper``: the paper's velocity-free adaptive law (``paper_law.PaperLaw``).
* ``known_inertia``: the same law with adaptation off and θ̂ held at the *true* inertia of
  the trial (needs ``theta_true``): what adaptation buys at best; no one can fly it.
* ``nominal_inertia``: the same with θ̂ held at the *nominal* inertia (the base scenario's
  ``plant.J_B``, or the option ``nominal_inertia_B``; needs ``nominal_inertia``) while the
  plant's J is dispersed: what adaptation buys against the uncertainty a user really has.
* ``mrp_feedback``: Basilisk's ``mrpFeedback`` with a measured rate (``mrp_feedback.
  MrpFeedbackLaw``; needs ``rate``, which the stack has no sensor for, and its [I]: the
  trial's true inertia unless the options give one).
* ``filtered_pd``: a velocity-free PD on filtered differences of e (``filtered_pd``), the
  worked example of a hosted law.
* any other name: a user's law, named by the options' ``law`` (``laws.load_law``: an entry
  point, ``module:Class`` or ``file.py:Class``).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from attitude_ctrl.laws import ControlLaw, load_law

__all__ = ["BUILTIN", "Controller", "lookup", "names", "stack_flies"]


@dataclass(frozen=True)
class Controller:
    """One registry entry (module docstring)."""

    name: str  #: the controller's name in a campaign or a report
    law: str  #: the law spec ``laws.load_law`` loads
    description: str  #: one line for ``--help``, ``attitude-campaign list`` and the docs
    #: the law parameters this entry fixes (e.g. adaptation off)
    fixed: Mapping[str, Any] = field(default_factory=dict)
    #: what the trial must give beyond the law's own NEEDS: ``theta_true`` (θ̂(0) = the
    #: true inertia), ``nominal_inertia`` (θ̂(0) = the nominal one), ``inertia`` (the law's
    #: [I] = the true inertia unless the options give one)
    inputs: tuple[str, ...] = ()
    builtin: bool = True  #: False for a user's law named by the options
    #: a campaign's options of this controller are its law's parameters (``PARAMS``)
    law_options: bool = False

    def law_class(self) -> type[ControlLaw]:
        """The law's class (loaded once per process: ``laws.load_law``)."""
        return load_law(self.law)

    @property
    def needs(self) -> tuple[str, ...]:
        """Everything the controller needs: the law's ``NEEDS`` and this entry's inputs."""
        return (*self.law_class().NEEDS, *self.inputs)


BUILTIN: dict[str, Controller] = {c.name: c for c in (
    Controller("paper", "paper", "the paper's velocity-free adaptive law (eqs. 18-20, 29-30)"),
    Controller("known_inertia", "paper", "the paper's law, adaptation off, theta_hat held at "
               "the true inertia (an upper bound no one can fly)",
               fixed={"adaptation": False}, inputs=("theta_true",)),
    Controller("nominal_inertia", "paper", "the paper's law, adaptation off, theta_hat held "
               "at the nominal inertia (what a user believes)", fixed={"adaptation": False},
               inputs=("nominal_inertia",)),
    Controller("mrp_feedback", "attitude_ctrl.mrp_feedback:MrpFeedbackLaw",
               "Basilisk's mrpFeedback with a measured rate (campaigns only: the stack has "
               "no rate sensor)", inputs=("inertia",)),
    Controller("filtered_pd", "filtered_pd", "a velocity-free PD on filtered differences of "
               "e (the worked example of a hosted law)", law_options=True),
)}


def names() -> tuple[str, ...]:
    """The built-in controllers' names, in the registry's order."""
    return tuple(BUILTIN)


def lookup(name: str, options: Mapping[str, Any] | None = None) -> Controller:
    """The controller ``name``: a built-in entry, or the user's law the options' ``law``
    names (options of ``campaign.engine_options``). ValueError for a name that is neither.

    Parameters
    ----------
    name : str
        The controller's name.
    options : mapping, optional
        Its engine options; ``law`` names a user's law.

    Returns
    -------
    Controller
    """
    law = (options or {}).get("law")
    if isinstance(law, str) and law:
        base = BUILTIN.get(law)
        if base is not None and name == law:
            return base
        return Controller(name, law, f"the law {law}", builtin=False, law_options=True)
    if name in BUILTIN:
        return BUILTIN[name]
    raise ValueError(f"controller: {name!r} is not one of {', '.join(BUILTIN)} and names no "
                     f"law (law: module:Class or file.py:Class)")


def stack_flies(controller: Controller) -> bool:
    """True when the stack's controller node can fly ``controller``: every law but one that
    needs a rate measurement (the stack has no rate sensor)."""
    return "rate" not in controller.law_class().NEEDS
