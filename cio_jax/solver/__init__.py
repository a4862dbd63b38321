"""The trajectory optimiser, physics-free: banded window least squares
(`least_squares.py`) and Levenberg–Marquardt on it (`levenberg_marquardt.py`)."""

from cio_jax.solver.least_squares import (
    BandedLeastSquares,
    Linearization,
    Params,
    Step,
    WindowTerm,
    assemble,
    cost,
    gradient_derivative,
    hessian_factor,
    linearize,
    retract_all,
    task_working_set,
    term_costs,
    term_jacobian,
    window_jacobian,
    window_live_jacobian,
)
from cio_jax.solver.levenberg_marquardt import Solution, SolverState, damped, init, iterate, solve

__all__ = [
    "BandedLeastSquares", "Linearization", "Params", "Solution", "SolverState", "Step", "WindowTerm", "assemble", "cost", "damped",
    "gradient_derivative", "hessian_factor", "init", "iterate", "linearize", "retract_all", "solve", "task_working_set",
    "term_costs", "term_jacobian", "window_jacobian", "window_live_jacobian",
]
