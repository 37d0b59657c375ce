"""Stochastic controlled systems: the map, its domain, controls, noise and cost."""

from ..grid import Domain
from .base import (
    ControlledSystem,
    NoiseModel,
    QuadraticCost,
    bernoulli_noise,
    deterministic_noise,
    discrete_noise,
    uniform_noise,
)
from .cartpole import cart_pole_4d
from .integrate import RK4Flow, VectorField, check_vector_field, rk4
from .pendulum import cart_pendulum
from .python_control import from_python_control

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
    "from_python_control",
    "rk4",
    "uniform_noise",
]
