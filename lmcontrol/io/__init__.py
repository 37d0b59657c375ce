"""File formats: everything lmcontrol writes and reads, in one package.

=======================================  ========================================================
:mod:`lmcontrol.io.container`            atomic writes and what a write may replace, the JSON
                                         encoding, zips of ``.npy`` arrays read with entry-size
                                         checks, and their checksum
:mod:`lmcontrol.io.model_file`           one :class:`~lmcontrol.TransferModel` in one ``.npz``
                                         (``model.save`` / ``TransferModel.load``)
:mod:`lmcontrol.io.chunked`              a model as a folder of one file per control
:mod:`lmcontrol.io.solution_file`        a :class:`~lmcontrol.Solution` without its model
                                         (``res.save`` / ``Solution.load``)
=======================================  ========================================================

Each stored type turns itself into named arrays and back, beside its own definition
(:meth:`TransferModel.to_arrays <lmcontrol.TransferModel.to_arrays>` and ``from_arrays``,
:meth:`Solution.to_arrays <lmcontrol.Solution.to_arrays>` and ``from_arrays``; the certificate's
dictionary form is :meth:`lmcontrol.mdp.Certificate.to_dict` and ``from_dict``). A format adds
and checks the file's own entries around that plain dict of arrays (format tag, version,
checksum, the known entry names, each entry's size) and knows nothing of the classes.

Where it sits: the container and the three formats import only each other,
:mod:`lmcontrol.errors` and numpy, so they sit below every data class:
``TransferModel.save``, ``load`` and ``digest`` and ``Solution.save`` and ``load`` call them,
imported at module level, with no import circle. The functions below are conveniences over the
classes; this ``__init__`` runs before any of its submodules is imported (the model imports
:mod:`lmcontrol.io.container` while it is itself being imported), so it imports the classes
only when one of them is called.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import TYPE_CHECKING, Any

from . import chunked
from .chunked import is_chunked

if TYPE_CHECKING:  # pragma: no cover
    from ..mdp import Tolerances
    from ..model.transfer import TransferModel
    from ..solution import Solution

__all__ = ["save_model", "load_model", "save_chunked", "load_chunked", "is_chunked",
           "save_solution", "load_solution"]


def save_model(model: TransferModel, path: str | os.PathLike[str]) -> Path:
    """Write ``model`` to ``path`` atomically: :meth:`model.save(path)
    <lmcontrol.TransferModel.save>` (format: :mod:`lmcontrol.io.model_file`)."""
    _check_model(model)
    return model.save(path)


def load_model(path: str | os.PathLike[str]) -> TransferModel:
    """Read a model written by :func:`save_model`: :meth:`lmcontrol.TransferModel.load`."""
    from ..model.transfer import TransferModel

    return TransferModel.load(path)


def save_chunked(model: TransferModel, path: str | os.PathLike[str]) -> Path:
    """Write ``model`` as a folder of one file per control (:mod:`lmcontrol.io.chunked`).

    ``path`` is a folder: new, empty, or a chunked model written before (it is replaced
    atomically). Returns the folder.
    """
    _check_model(model)
    return chunked.write(path, model.to_arrays())


def load_chunked(path: str | os.PathLike[str]) -> TransferModel:
    """Read a folder written by :func:`save_chunked`; refuse anything that is not one
    (:class:`~lmcontrol.errors.ModelFileError`, for the reasons
    :func:`lmcontrol.io.chunked.read` lists)."""
    from ..model.transfer import TransferModel

    return chunked.read(path, TransferModel.from_arrays, _digest)


def save_solution(solution: Solution, path: str | os.PathLike[str]) -> Path:
    """Write ``solution`` to ``path`` atomically: :meth:`solution.save(path)
    <lmcontrol.Solution.save>` (format: :mod:`lmcontrol.io.solution_file`)."""
    from ..errors import InputError
    from ..solution import Solution

    if not isinstance(solution, Solution):
        raise InputError("solution", type(solution).__name__, "Pass an lmcontrol.Solution.")
    return solution.save(path)


def load_solution(path: str | os.PathLike[str], model: TransferModel | None = None, *,
                  tolerances: Tolerances | None = None, bound: bool = True) -> Solution:
    """Read a solution written by :func:`save_solution`: :meth:`lmcontrol.Solution.load`
    (``tolerances`` None: its default, :data:`lmcontrol.mdp.STRICT`)."""
    from ..solution import Solution

    if tolerances is None:
        return Solution.load(path, model, bound=bound)
    return Solution.load(path, model, tolerances=tolerances, bound=bound)


def _check_model(model: Any) -> None:
    from ..errors import InputError
    from ..model.transfer import TransferModel

    if not isinstance(model, TransferModel):
        raise InputError("model", type(model).__name__, "Pass an lmcontrol.TransferModel.")


def _digest(model: TransferModel) -> str:
    return model.digest
