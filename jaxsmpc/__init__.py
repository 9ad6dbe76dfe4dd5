"""jaxsmpc: a JAX-vectorised batch Monte Carlo evaluator for stochastic MPC on the HyQ quadruped."""

__version__ = "0.1.0"
