"""jaxsmpc: a JAX-vectorised batch Monte Carlo evaluator for stochastic MPC on the HyQ quadruped."""

from jaxsmpc import _quiet

__version__ = "0.1.0"

_quiet.install()  # MJX's "Failed to import warp" lines (why: jaxsmpc/_quiet.py)
