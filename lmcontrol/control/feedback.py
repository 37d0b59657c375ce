"""The discrete feedback law ``u = K(x)``: the box policy outside the target, a local law inside.

This is the one place where a policy computed on the partition becomes a controller of the true
(continuous-state) system: :func:`lmcontrol.simulate` and :func:`lmcontrol.trajectory` use it,
and so can your own simulator: ``ctrl = lmc.controller(model, sol)`` is a callable, ``u =
ctrl(x)`` maps an ``(n, q)`` array of states to the ``(n, d)`` controls (a single ``(q,)`` state
gives ``(1, d)``). It works as well with a solution loaded from a file
(``lmc.Solution.load("sol.lmc")``) and the model it solves.

Example: python-control
-----------------------
The pendulum as a discrete-time ``control.nlsys`` driven by ``u = ctrl(x)`` (python-control is
the optional extra ``lmcontrol[control]``; the full script is ``examples/python_control.py``)::

    import control
    import numpy as np
    import lmcontrol as lmc

    system = lmc.systems.cart_pendulum(noise="damping", sigma=0.1)
    model = lmc.discretize(system, boxes=(40, 40), samples_per_box=10)
    ctrl = lmc.controller(model, lmc.solve(model))        # u = ctrl(x), x of shape (n, 2)

    plant = lmc.systems.cart_pendulum(noise="none")        # the noise-free sampled map
    def update(t, x, u, params):                           # x[k+1] = T(x[k], u[k]), wrapped
        dom = plant.domain
        return dom.confine(dom.wrap(plant(x, u, 0.0)))[0]

    pend = control.nlsys(update, lambda t, x, u, params: x, dt=plant.dt, name="plant",
                         inputs=["u[0]"], outputs=["y[0]", "y[1]"], states=["x", "xdot"])
    law = control.nlsys(None, lambda t, x, y, params: ctrl(y[None, :])[0], dt=plant.dt,
                        name="feedback", inputs=["y[0]", "y[1]"], outputs=["u[0]"])
    loop = control.interconnect([pend, law], inplist=[], outlist=["plant.y[0]", "plant.y[1]"],
                                connections=[["plant.u[0]", "feedback.u[0]"],
                                             ["feedback.y[0]", "plant.y[0]"],
                                             ["feedback.y[1]", "plant.y[1]"]], dt=plant.dt)
    resp = control.input_output_response(loop, np.arange(101) * plant.dt, 0, X0=[2.0, 0.0])

``resp.states`` are the states :func:`lmcontrol.trajectory` computes for the same law
(``tests/test_feedback.py`` checks it, and that :func:`lmcontrol.simulate` applies exactly
``ctrl(x)`` along its trajectories).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..errors import InputError
from ..model.partition import Partition, model_partition
from ..model.policy import full_policy
from ..model.systems.base import ControlledSystem
from ..model.transfer import TransferModel
from ..solution import check_same_model
from ..validation import check_radius
from .lqr import check_system, format_vector, lqr_controller

__all__ = ["FeedbackLaw", "LocalController", "controller", "local_controller", "check_radius"]

#: A local controller: ``controller(x) -> u`` with ``x`` of shape ``(n, q)`` and ``u`` ``(n, d)``.
LocalController = Callable[[np.ndarray], np.ndarray]


def local_controller(spec: str | LocalController | None, system: ControlledSystem | None,
                     controls: np.ndarray, argument: str = "local"
                     ) -> tuple[LocalController, str]:
    """The local law named by ``spec`` (``"lqr"``, ``"zero"``/None, or a callable);
    ``argument`` is the parameter name used in error messages."""
    d = controls.shape[1]
    if spec is None or (isinstance(spec, str) and spec.lower() == "zero"):
        def zero(x: np.ndarray) -> np.ndarray:
            return np.zeros((np.asarray(x).shape[0], d))

        return zero, "zero (u = 0)"
    if isinstance(spec, str):
        if spec.lower() != "lqr":
            raise InputError(argument, spec, "Use 'lqr', 'zero' or a callable "
                             "controller(x (n, q)) -> u (n, d).")
        if system is None:
            raise InputError("system", None, "The LQR local law needs the system's "
                             "linearization: pass system=... (the model was loaded from a file "
                             "or built from matrices, so it does not know its system), or "
                             "local='zero' or a callable.")
        ctrl = lqr_controller(system, controls=controls)
        return ctrl, ctrl.description
    if not callable(spec):
        raise InputError(argument, spec, "Use 'lqr', 'zero' or a callable "
                         "controller(x (n, q)) -> u (n, d).")
    text = getattr(spec, "description", None) or getattr(spec, "__name__", None) or repr(spec)
    return spec, f"user callable {text}"


@dataclass(frozen=True)
class FeedbackLaw:
    """``u = K(x)`` for states ``x`` of shape ``(n, q)``: call it.

    Outside the target, the control of the state's box, ``controls[policy[box]]``; inside the
    target set (and in boxes whose policy entry is -1), the local law.

    Attributes
    ----------
    grid
        The partition the policy lives on (a :class:`~lmcontrol.model.grid.BoxGrid` or a
        :class:`~lmcontrol.model.partition.TreePartition`).
    controls
        ``(M, d)`` control values.
    policy
        ``(N,)`` control indices, -1 where the local law acts.
    target
        ``(N,)`` boolean mask of the target boxes.
    local
        The local law (a callable).
    radius
        Optional half-widths: states with ``|x - x_eq| <= radius`` (componentwise, periodic
        coordinates with wrap-around) also count as in the target and get the local law.
    equilibrium
        ``(q,)`` the equilibrium (used with ``radius``).
    description
        The local law in words.
    """

    grid: Partition
    controls: np.ndarray
    policy: np.ndarray
    target: np.ndarray
    local: LocalController
    radius: np.ndarray | None = None
    equilibrium: np.ndarray | None = None
    description: str = ""

    def __post_init__(self) -> None:
        # without the equilibrium, |x - x_eq| <= radius compared NaNs: no state was in the target
        if self.radius is not None and self.equilibrium is None:
            raise InputError("equilibrium", None, "A target radius is measured from the "
                             "equilibrium: pass equilibrium= (q,) with radius=.",
                             problem="radius without equilibrium")

    @property
    def control_dim(self) -> int:
        """d, the dimension of u."""
        return int(self.controls.shape[1])

    def in_target(self, x: np.ndarray) -> np.ndarray:
        """Whether each state is in the target neighbourhood (the target boxes, or the radius)."""
        if self.radius is not None:
            assert self.equilibrium is not None  # __post_init__ refuses a radius without it
            e = self.grid.domain.difference(np.asarray(x, dtype=float), self.equilibrium)
            return np.all(np.abs(e) <= self.radius, axis=1)
        box = self.grid.index(x)
        return self.target[box] & (box >= 0)

    def states(self, x: Any) -> np.ndarray:
        """``x`` as an ``(n, q)`` float array of finite states (a ``(q,)`` state gives
        ``(1, q)``); anything else raises :class:`~lmcontrol.errors.InputError` naming ``x``.

        A state outside the domain gets the control of the boundary box it saturates onto (the
        discretization's rule); a NaN or infinite state has no box and is refused.
        """
        q = self.grid.dim
        fix = f"Give states as a numeric (n, {q}) array (one state of shape ({q},) also works)."
        if isinstance(x, str | bytes):
            raise InputError("x", x, fix + " Parse text first, e.g. np.fromstring(s, sep=',').",
                             problem="text, not numbers")
        try:
            raw = np.asarray(x)
            if raw.dtype.kind not in "iufO":  # not bools, complex numbers, text or bytes
                raise TypeError(raw.dtype)
            arr = np.atleast_2d(np.asarray(raw, dtype=float))
        except (TypeError, ValueError):
            raise InputError("x", type(x).__name__, fix + " Ragged lists and arrays of objects, "
                             "booleans, complex numbers or text are not states.",
                             problem="not an array of real numbers") from None
        if arr.ndim != 2 or arr.shape[1] != q:
            raise InputError("x", arr, fix, problem="wrong shape")
        bad = ~np.all(np.isfinite(arr), axis=1)
        if bad.any():
            k = int(np.argmax(bad))
            raise InputError("x", arr, f"Give finite states of shape (n, {q}): state {k} is "
                             f"{arr[k].tolist()} ({int(bad.sum())} of {arr.shape[0]} are not "
                             "finite); a NaN or infinite state lies in no box, so it has no "
                             "control.", problem="non-finite state")
        return arr

    def __call__(self, x: Any) -> np.ndarray:
        x = self.states(x)
        q, d = self.grid.dim, self.control_dim
        box = self.grid.index(x)
        if np.any(box < 0):  # saturate gives every finite state a box; never read policy[-1]
            raise InputError("x", x, f"Give finite states of shape (n, {q}).",
                             problem="a state in no box")
        a = self.policy[box]
        local = self.target[box] | (a < 0)
        if self.radius is not None:
            local |= self.in_target(x)
        u = self.controls[np.where(local, 0, a)].copy()
        if local.any():
            k = int(local.sum())
            ul = np.asarray(self.local(x[local]), dtype=float)
            if ul.size != k * d:
                raise InputError("local", ul.shape,
                                 f"The local controller must map states (n, {q}) to controls "
                                 f"(n, {d}); it returned shape {ul.shape} for n = {k}.")
            u[local] = ul.reshape(k, d)
        return u

    def __repr__(self) -> str:
        return (f"FeedbackLaw({self.grid.n_boxes} boxes, {self.controls.shape[0]} controls; "
                f"local: {self.description})")


def controller(
    model: TransferModel,
    solution: Any,
    local: str | LocalController | None = "lqr",
    *,
    system: ControlledSystem | None = None,
    target_radius: float | Sequence[float] | None = None,
    allow_unproved: bool = False,
    local_name: str = "local",
) -> FeedbackLaw:
    """The feedback law ``u = ctrl(x)`` of a solution (or a policy) on ``model``'s partition.

    Parameters
    ----------
    model
        The :class:`~lmcontrol.TransferModel` the policy was computed on (it needs a
        partition: a grid, or the tree of :func:`lmcontrol.model.tree_build.discretize_partition`,
        :func:`lmcontrol.model.partition.model_partition`).
    solution
        A :class:`~lmcontrol.Solution` of ``model`` (one whose ``model_digest`` is another
        model's, or empty, is refused: :func:`lmcontrol.solution.check_same_model`) or an
        ``(N,)`` policy array (-1 on target boxes, and wherever the local law should act).
    local
        The law inside the target: ``"lqr"`` (saturated LQR of the system's linearization),
        ``"zero"`` or a callable ``u = f(x)`` on ``(n, q)`` arrays.
    system
        The system, for ``local="lqr"``; default the one the model was discretized from.
    target_radius
        Also treat states within these half-widths of the equilibrium as in the target.
    allow_unproved
        Accept a Solution whose status is not certified (``"optimal"`` or
        ``"optimal_inaccurate"``); by default that raises, since its policy is not proved
        to stabilize anything.
    local_name
        The name of the ``local`` argument in error messages (for callers that call it
        differently, such as :func:`lmcontrol.simulate`'s ``local_controller``).

    The law refuses (:class:`~lmcontrol.errors.InputError` naming ``x``) states that are
    not a real ``(n, q)`` array and NaN or infinite states (see :meth:`FeedbackLaw.states`).

    Examples
    --------
    >>> ctrl = lmc.controller(model, sol)                        # doctest: +SKIP
    >>> u = ctrl(np.array([[0.3, 0.0], [-1.0, 2.0]]))           # (2, 1) controls
    """
    if not isinstance(model, TransferModel):
        raise InputError("model", type(model).__name__, "Pass the lmcontrol.TransferModel the "
                         "policy was computed on.")
    boxes = model_partition(model)
    if boxes is None:
        raise InputError("model", "model without a grid",
                         "A feedback law needs the box grid to read the policy; build the model "
                         "with lmcontrol.discretize (TransferModel.from_matrices has no grid).",
                         problem="the model has no grid")
    status = getattr(solution, "status", None)
    if status is not None and not allow_unproved:
        has = getattr(status, "has_solution", None)
        if has is False or (has is None and str(status) not in ("optimal",
                                                                 "optimal_inaccurate")):
            raise InputError("solution", f"status {status}",
                             "This solution has no certified policy (its status is not "
                             "'optimal'); solve again, or pass allow_unproved=True to use its "
                             "policy anyway.", problem="no certified policy")
    check_same_model(model, solution)
    policy = full_policy(model, solution, "policy", allow_unset=True)
    sys_ = system if system is not None else model.system
    if sys_ is not None:
        check_system(sys_)
        if sys_.state_dim != boxes.dim or sys_.control_dim != model.controls.shape[1]:
            raise InputError("system", sys_.name, f"The system has state dimension "
                             f"{sys_.state_dim} and control dimension {sys_.control_dim}; the "
                             f"model {boxes.dim} and {model.controls.shape[1]}.")
    law, text = local_controller(local, sys_, np.asarray(model.controls), local_name)
    radius = check_radius(target_radius, boxes.dim)
    eq = None
    if radius is not None:
        if sys_ is None:
            raise InputError("system", None, "target_radius needs the system's equilibrium: "
                             "pass system=...")
        eq = np.asarray(sys_.equilibrium)
        text += f"; target: |x - x_eq| <= {format_vector(radius)}"
    target = np.zeros(model.n_boxes, dtype=bool)
    target[model.target] = True
    return FeedbackLaw(boxes, np.asarray(model.controls), policy, target, law, radius, eq,
                       text)
