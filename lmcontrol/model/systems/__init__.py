"""Stochastic controlled systems: the map, its domain, controls, noise and cost."""

from ..grid import Domain
from .base import (
    ControlledSystem,
    NoiseModel,
    bernoulli_noise,
    deterministic_noise,
    discrete_noise,
    uniform_noise,
)
from .integrate import RK4Flow, VectorField, rk4
from .pendulum import cart_pendulum

__all__ = [
    "ControlledSystem",
    "Domain",
    "NoiseModel",
    "RK4Flow",
    "VectorField",
    "bernoulli_noise",
    "cart_pendulum",
    "deterministic_noise",
    "discrete_noise",
    "rk4",
    "uniform_noise",
]
