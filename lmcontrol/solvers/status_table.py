"""Declarative status tables: each backend's *native* status code -> the shared
:class:`~lmcontrol.status.Status` and one sentence, per LP form.

Every backend keeps one table (as cvxpy keeps one ``STATUS_MAP`` per solver interface), keyed by
the code its solver returns: HiGHS's ``HighsModelStatus`` names, SCS's and OSQP's integer
``status_val``, Clarabel's ``SolverStatus`` names, SciPy ``linprog``'s integer ``status``, GLOP's
``MPSolverResponseStatus`` and PDLP's ``TerminationReason`` values. A stop at a time or iteration
limit is read from that code alone: no solver message is parsed and no wall clock is compared
with the limit.

One native status may mean different things for the two LP forms, because of two structural
facts: ``V = 0`` is feasible for the value (dual) LP (``G >= 0``), and the measure (primal) LP's
objective is bounded below by 0 (``G >= 0``, ``theta >= 0``). So

* "infeasible" is ``INFEASIBLE`` for the measure LP and ``ERROR`` for the value LP
  (:func:`infeasible`);
* "unbounded" (dual infeasible) is ``UNBOUNDED`` for the value LP and ``ERROR`` for the measure
  LP (:func:`unbounded`);
* "infeasible or unbounded" is ``INFEASIBLE`` for the measure LP and ``UNBOUNDED`` for the value
  LP (:func:`infeasible_or_unbounded`).

The registry (:mod:`lmcontrol.solvers.solve`) then certifies every claim.
"""

from __future__ import annotations

from collections.abc import Hashable, Mapping
from dataclasses import dataclass
from typing import Any

from ..status import Status

__all__ = ["Verdict", "StatusTable", "same", "infeasible", "unbounded",
           "infeasible_or_unbounded", "limit", "lookup", "impossible_infeasible",
           "impossible_unbounded", "native_text"]


@dataclass(frozen=True)
class Verdict:
    """What one native status claims: its ``name`` (the solver's constant) and ``(status,
    sentence)`` for each LP form."""

    name: str
    primal: tuple[Status, str]
    dual: tuple[Status, str]

    def for_form(self, form: str) -> tuple[Status, str]:
        """The claim for ``form`` (``"primal"`` or ``"dual"``)."""
        return self.primal if form == "primal" else self.dual


#: A backend's table: native status code -> :class:`Verdict`.
StatusTable = Mapping[Any, Verdict]

_VALUE_LP_FEASIBLE = "V = 0 is feasible since G >= 0"
_MEASURE_LP_BOUNDED = "its objective is >= 0 since G >= 0 and theta >= 0"


def same(name: str, status: Status, sentence: str = "") -> Verdict:
    """The same claim for both forms."""
    return Verdict(name, (status, sentence), (status, sentence))


def limit(name: str, sentence: str) -> Verdict:
    """A stop at a time or iteration limit: ``TIME_LIMIT`` for both forms."""
    return same(name, Status.TIME_LIMIT, sentence)


def infeasible(name: str, primal: str = "", dual: str = "") -> Verdict:
    """"Infeasible": proved later for the measure LP, impossible for the value LP."""
    return Verdict(name, (Status.INFEASIBLE, primal), (Status.ERROR, dual))


def unbounded(name: str, primal: str = "", dual: str = "") -> Verdict:
    """"Unbounded" (dual infeasible): impossible for the measure LP, proved later for the
    value LP."""
    return Verdict(name, (Status.ERROR, primal), (Status.UNBOUNDED, dual))


def infeasible_or_unbounded(name: str, primal: str, dual: str) -> Verdict:
    """"Infeasible or unbounded": the measure LP cannot be unbounded, the value LP cannot be
    infeasible."""
    return Verdict(name, (Status.INFEASIBLE, primal), (Status.UNBOUNDED, dual))


def impossible_infeasible(solver: str, words: str) -> str:
    """The sentence for a value LP that ``solver`` called infeasible (``words``)."""
    return (f"{solver} reported the value LP {words}, which cannot be: "
            f"{_VALUE_LP_FEASIBLE}; a numerical failure")


def impossible_unbounded(solver: str, words: str) -> str:
    """The sentence for a measure LP that ``solver`` called unbounded (``words``)."""
    return (f"{solver} reported the measure LP {words}, which cannot be: "
            f"{_MEASURE_LP_BOUNDED}; a numerical failure")


def lookup(table: StatusTable, native: Hashable, form: str, unknown: str) -> tuple[Status, str]:
    """``(status, sentence)`` of ``native`` in ``table`` for ``form``; a code the table does
    not list is ``ERROR`` with the sentence ``unknown``."""
    verdict = table.get(native)
    if verdict is None:
        return Status.ERROR, unknown
    return verdict.for_form(form)


def native_text(table: StatusTable, native: Hashable, words: str = "") -> str:
    """The native status as recorded in ``Solution.native_status``: the code's name from
    ``table`` (or the code itself), then the solver's own ``words`` in parentheses."""
    verdict = table.get(native)
    name = verdict.name if verdict is not None else str(native)
    return f"{name} ({words})" if words and words != name else name
