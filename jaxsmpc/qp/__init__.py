"""Batched dense ADMM QP solver (OSQP family) in JAX: ``solve``, ``Settings``, ``Status``, ``BlockRows``.

Problem: min ½xᵀPx + qᵀx s.t. l <= Ax <= u, for one problem or a batch along leading axes
(Stellato et al. 2020, OSQP). ``A`` is a dense (..., m, n) array or a :class:`BlockRows`
(block-diagonal rows on groups of k consecutive variables, then dense rows), which the solver
uses in Ax, Aᵀy and AᵀρA.

Precision: the working dtype is the inputs' dtype. float32 suffices to 1e-3 (absolute and
relative residuals): 97 % of the mpc_qpbenchmark set and every HyQ MPC QP we generated solve
there; in float32 the step is solved from the residuals (``Settings.residual_rhs``) so rounding
does not floor the residuals near ε·1e3·ρ‖z‖. For 1e-6 and tighter use float64 (100 % of the
set at 1e-6 and 1e-9). See ``jaxsmpc bench qp`` for the figures. Every contraction runs at
``lax.Precision.HIGHEST``, so float32 means float32 on a GPU too, where JAX's default for float32
products is TF32 (about 5e-4 relative rounding, the size of a 1e-3 tolerance).

Each problem shape compiles its own program; ``solve_padded`` (or ``pad``/``unpad`` by hand) pads a
set of problems to power-of-two buckets so that it compiles once per bucket (docs/qp.md).
"""

from jaxsmpc.qp.admm import solve
from jaxsmpc.qp._types import PLAIN_ADMM, BlockRows, Settings, Solution, Status
from jaxsmpc.qp.padding import bucket, pad, solve_padded, unpad

__all__ = [
    "PLAIN_ADMM",
    "BlockRows",
    "Settings",
    "Solution",
    "Status",
    "bucket",
    "pad",
    "solve",
    "solve_padded",
    "unpad",
]
