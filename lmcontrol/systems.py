"""``lmcontrol.systems``: the systems of :mod:`lmcontrol.model.systems` under the path users write
(``from lmcontrol.systems import cart_pendulum``, ``lmc.systems.cart_pendulum(...)``)."""

from .model import systems as _systems
from .model.systems import *  # noqa: F403  (the same names, under the documented path)

__all__ = list(_systems.__all__)
