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

Each format writes its type's arrays and reads them back beside each other (``model_arrays``
and its reader, ``solution_arrays`` and its reader); the certificate's own dictionary form
stays with the certificate (:meth:`lmcontrol.mdp.Certificate.to_dict` and ``from_dict``).

Where it sits: the container imports nothing of lmcontrol at import time, so every layer may use
it (the model encodes its parameters with :func:`~lmcontrol.io.container.to_jsonable`). The
formats import the data classes they store (model, mdp, solution); nothing below them imports a
format at import time: ``TransferModel.save``, ``load`` and ``digest`` and ``Solution.save`` and
``load`` import theirs when called. This ``__init__`` therefore imports no format: the names
below are loaded on first use.
"""

from __future__ import annotations

from importlib import import_module
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:  # pragma: no cover
    from .chunked import is_chunked, load_chunked, save_chunked
    from .model_file import load_model, save_model
    from .solution_file import load_solution, save_solution

__all__ = ["save_model", "load_model", "save_chunked", "load_chunked", "is_chunked",
           "save_solution", "load_solution"]

_HOME = {"save_model": "model_file", "load_model": "model_file", "save_chunked": "chunked",
         "load_chunked": "chunked", "is_chunked": "chunked", "save_solution": "solution_file",
         "load_solution": "solution_file"}


def __getattr__(name: str) -> Any:
    """Import a format's module when one of its names is first used."""
    if name in _HOME:
        return getattr(import_module(f".{_HOME[name]}", __name__), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
