"""The paper's two linear programs as cvxpy problems (see :mod:`lmcontrol.lp.problems`).

``lmc.lp.measure_lp(model, gamma)`` is the primal (Lyapunov-measure) LP, ``lmc.lp.value_lp``
the dual (value-function) LP; both keep gamma as a :class:`cvxpy.Parameter`. This package
imports cvxpy; the rest of lmcontrol does not need it.
"""

try:
    import cvxpy as _cvxpy  # noqa: F401
except ImportError as e:  # pragma: no cover - exercised by the no-cvxpy test
    from ..errors import MissingExtraError

    raise MissingExtraError("cvxpy") from e

from .problems import (
    DEFAULT_CANON_BACKEND,
    MeasureLP,
    ValueLP,
    measure_lp,
    restricted_data,
    value_lp,
)

__all__ = ["DEFAULT_CANON_BACKEND", "MeasureLP", "ValueLP", "measure_lp", "restricted_data",
           "value_lp"]
