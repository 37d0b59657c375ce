"""``lmcontrol.systems``: the systems of :mod:`lmcontrol.model.systems` under the path users write
(``from lmcontrol.systems import cart_pendulum``, ``lmc.systems.cart_pendulum(...)``)."""

from .model.systems import (
    ControlledSystem,
    Domain,
    NoiseModel,
    QuadraticCost,
    RK4Flow,
    VectorField,
    bernoulli_noise,
    cart_pendulum,
    cart_pole_4d,
    check_vector_field,
    deterministic_noise,
    discrete_noise,
    rk4,
    uniform_noise,
)

__all__ = [
    "ControlledSystem",
    "Domain",
    "NoiseModel",
    "QuadraticCost",
    "RK4Flow",
    "VectorField",
    "bernoulli_noise",
    "cart_pendulum",
    "cart_pole_4d",
    "check_vector_field",
    "deterministic_noise",
    "discrete_noise",
    "rk4",
    "uniform_noise",
]
