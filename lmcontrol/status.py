"""The one set of statuses every answer of lmcontrol carries, and what each one promises.

A backend's own status (HiGHS's ``kOptimal``, cvxpy's ``"optimal"``, ...) is only a *claim*.
lmcontrol maps it into :class:`Status` and then checks it itself:

* ``OPTIMAL`` needs lmcontrol's certificate (primal and dual feasibility, zero duality gap,
  complementary slackness, the extracted policy's closed-loop Lyapunov measure and its cost) to
  pass at strict tolerances; ``OPTIMAL_INACCURATE`` means it passed at loose tolerances only.
* ``INFEASIBLE`` (the measure LP) and ``UNBOUNDED`` (the value LP) need a *Farkas vector* that
  lmcontrol verified: ``w`` with ``m' w > 0`` and ``gamma P^1_a w >= w`` for every control a.
  A backend claim that lmcontrol could not prove is ``INFEASIBLE_INACCURATE`` or
  ``UNBOUNDED_INACCURATE``.

:class:`Status` is a ``str`` enum, so ``solution.status == "optimal"`` reads as it should.
"""

from __future__ import annotations

from enum import StrEnum

__all__ = ["Status", "STATUS_MEANING"]


class Status(StrEnum):
    """Outcome of a solve; see :data:`STATUS_MEANING` for what each value promises."""

    OPTIMAL = "optimal"
    OPTIMAL_INACCURATE = "optimal_inaccurate"
    INFEASIBLE = "infeasible"
    INFEASIBLE_INACCURATE = "infeasible_inaccurate"
    UNBOUNDED = "unbounded"
    UNBOUNDED_INACCURATE = "unbounded_inaccurate"
    TIME_LIMIT = "time_limit"
    ERROR = "error"

    @property
    def meaning(self) -> str:
        """One sentence on what this status promises."""
        return STATUS_MEANING[self]

    @property
    def is_optimal(self) -> bool:
        """``OPTIMAL``: certified at strict tolerances."""
        return self is Status.OPTIMAL

    @property
    def has_solution(self) -> bool:
        """``OPTIMAL`` or ``OPTIMAL_INACCURATE``: V, theta and a policy are usable."""
        return self in (Status.OPTIMAL, Status.OPTIMAL_INACCURATE)

    @property
    def is_infeasibility_claim(self) -> bool:
        """One of the four infeasible / unbounded statuses (proved or not)."""
        return self in (Status.INFEASIBLE, Status.INFEASIBLE_INACCURATE, Status.UNBOUNDED,
                        Status.UNBOUNDED_INACCURATE)

    @property
    def proved(self) -> bool:
        """Whether lmcontrol proved the statement: ``OPTIMAL``, ``INFEASIBLE``, ``UNBOUNDED``."""
        return self in (Status.OPTIMAL, Status.INFEASIBLE, Status.UNBOUNDED)

    @classmethod
    def parse(cls, value: object) -> Status:
        """The status named by ``value`` (a :class:`Status` or its string value)."""
        if isinstance(value, Status):
            return value
        try:
            return cls(str(value))
        except ValueError:
            names = ", ".join(s.value for s in cls)
            raise ValueError(f"unknown status {value!r}; the statuses are {names}") from None


STATUS_MEANING: dict[Status, str] = {
    Status.OPTIMAL: "certified optimal: lmcontrol's own certificate passed at strict "
                    "tolerances",
    Status.OPTIMAL_INACCURATE: "approximately optimal: lmcontrol's certificate passed only at "
                               "loose tolerances",
    Status.INFEASIBLE: "proved infeasible: lmcontrol verified a Farkas vector w (m'w > 0, "
                       "gamma P^1_a w >= w for every control), so no policy on this partition "
                       "makes gamma P^1_u transient; lower gamma (see lmc.gamma_max)",
    Status.INFEASIBLE_INACCURATE: "the backend reported the measure LP infeasible, but "
                                  "lmcontrol could not verify a Farkas vector: the claim is "
                                  "NOT proved",
    Status.UNBOUNDED: "proved unbounded: lmcontrol verified a Farkas vector w (m'w > 0, "
                      "gamma P^1_a w >= w for every control) along which the value LP grows "
                      "without bound, i.e. no stabilizing policy exists; lower gamma (see "
                      "lmc.gamma_max)",
    Status.UNBOUNDED_INACCURATE: "the backend reported the value LP unbounded, but lmcontrol "
                                 "could not verify a Farkas vector: the claim is NOT proved",
    Status.TIME_LIMIT: "the solver stopped at its time or iteration limit before reaching a "
                       "certified answer",
    Status.ERROR: "the solver failed, or its answer failed lmcontrol's checks",
}
