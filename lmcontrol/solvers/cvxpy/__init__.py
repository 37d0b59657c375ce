"""Backends that hand the paper's LPs (built by :mod:`lmcontrol.lp`) to a solver through cvxpy.

One file per backend; :mod:`.runner` holds what they share. Nothing here imports cvxpy until a
backend runs.
"""
