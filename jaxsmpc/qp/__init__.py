"""Batched dense ADMM QP solver (OSQP family) in JAX: ``solve``, ``Settings``, ``Status``.

Problem: min ½xᵀPx + qᵀx s.t. l <= Ax <= u, for one problem or a batch along leading axes.
``A`` is a dense (..., m, n) array or a :class:`BlockRows` (block-diagonal rows + dense rows).
"""

from jaxsmpc.qp._admm import solve
from jaxsmpc.qp._types import BlockRows, Settings, Solution, Status

__all__ = ["BlockRows", "Settings", "Solution", "Status", "solve"]
