"""Data types of the QP solver: status codes, settings, structured constraint rows, solution."""

from __future__ import annotations

import dataclasses
import enum
from typing import Any, NamedTuple

import jax.numpy as jnp

from jaxsmpc.validation import field_checker


class Status(enum.IntEnum):
    """Per-problem outcome of :func:`jaxsmpc.qp.solve` (an int32 array in the solution)."""

    UNSOLVED = 0  #: never checked (only seen if ``max_iter`` < ``check_every``)
    SOLVED = 1  #: unscaled primal, dual residual (OSQP eq. 24) and duality gap within tolerance
    MAX_ITER = 2  #: iteration cap reached before convergence
    PRIMAL_INFEASIBLE = 3  #: certificate y with Aᵀy ≈ 0, uᵀy₊ + lᵀy₋ < 0 (or some l > u)
    DUAL_INFEASIBLE = 4  #: certificate x with Px ≈ 0, qᵀx < 0, Ax in the recession cone
    NON_FINITE = 5  #: NaN/inf in P, q, A, NaN in l, u, or a non-finite iterate
    NON_CONVEX = 6  #: P has a negative eigenvalue below −max(``sigma``, 10nε)·‖P‖∞ (P as given, unscaled)


class BlockRows(NamedTuple):
    """Constraint matrix with block-diagonal rows followed by dense rows.

    ``x`` (length n = G·k) is split into G consecutive groups of k variables. Row order:
    first the G·r block rows (group g's r rows act only on ``x[g*k:(g+1)*k]``, with
    coefficients ``blocks[..., g, :, :]``), then the m_d dense rows ``dense[..., :, :]``.
    ``l`` and ``u`` of a problem using it have shape ``(..., G*r + m_d)``.

    blocks: (..., G, r, k)
    dense:  (..., m_d, n)
    """

    blocks: Any
    dense: Any

    @property
    def shape(self) -> tuple[int, ...]:
        *batch, g, r, k = jnp.shape(self.blocks)
        m_d = jnp.shape(self.dense)[-2]
        return (*batch, g * r + m_d, g * k)

    def todense(self):
        """The same matrix as a dense array of shape (..., G·r + m_d, G·k)."""
        blocks = jnp.asarray(self.blocks)
        *batch, g, r, k = blocks.shape
        eye = jnp.eye(g, dtype=blocks.dtype)
        # (..., g, r, h, k): row block g, column block h. A broadcast product, not an einsum, so
        # that no backend rounds the entries (a float32 einsum may run in TF32 on a GPU).
        full = eye[:, None, :, None] * blocks[..., :, :, None, :]
        full = full.reshape(*batch, g * r, g * k)
        return jnp.concatenate([full, jnp.asarray(self.dense, blocks.dtype)], axis=-2)


_KKT_SOLVERS = ("cholesky", "inverse")


@dataclasses.dataclass(frozen=True)
class Settings:
    """Static hyper-parameters of the ADMM (OSQP, Stellato et al. 2020, Algorithm 1).

    The defaults of ρ, σ, α, the tolerances, ``max_iter``, ``scaling`` (Ruiz passes) and the
    adaptive-ρ rule are OSQP's; the batch options below default to plain OSQP behaviour
    (why: docs/design.md#qp-settings-osqp-defaults).

    Termination (OSQP eq. 24): the unscaled residuals satisfy
    ``‖Ax − z‖∞ ≤ eps_abs + eps_rel·max(‖Ax‖∞, ‖z‖∞)`` and
    ``‖Px + q + Aᵀy‖∞ ≤ eps_abs + eps_rel·max(‖Px‖∞, ‖Aᵀy‖∞, ‖q‖∞)``, and (``check_gap``) the
    duality gap, checked every ``check_every`` iterations.

    ``kkt_solver``: "cholesky" keeps the Cholesky factor of P + σI + Aᵀdiag(ρ)A and does two
    triangular solves per iteration; "inverse" forms that matrix's inverse from the same factor
    (once per ρ) and does one matrix-vector product per iteration, which is much faster for
    large batches on a GPU.

    ``residual_rhs``: solve for the step d = x̃ − x from the current residual
    r = −(Px + q + Aᵀy) + Aᵀρ(z − Ax) instead of for x̃ itself. The right-hand side then shrinks
    to zero at convergence, so rounding no longer floors the residuals near ε_mach·1e3·ρ‖z‖
    (equality rows); None means on for float32 and off for float64, where the plain form is
    accurate enough. Each chunk of ``check_every`` iterations starts from the exact r, which the
    check before it computes from its own products with P and A (for whatever ρ it picks); within
    the chunk r and Ax are carried (r⁺ = (1 − α)r + ασd + Aᵀ(ρΔz − Δy), from K d = r), so an
    iteration reads K⁻¹ and A twice, as the plain form does (`jaxsmpc.bench.qp.iteration_bytes`)
    (why: docs/design.md#residual_rhs-on-in-float32).

    ``adaptive_rho_interval``: iterations between the checks at which ρ may change (Section
    5.2's update interval); 0 means every check (every ``check_every`` iterations). Otherwise a
    multiple of ``check_every``. A batch refactorises whenever any of its elements changes ρ, so
    on a small GPU batch, where each batched factorisation costs about the same whatever the
    batch, a longer interval bounds the number of factorisations per solve.

    ``refactor_fraction``: how many elements a check factorises when some change ρ. With 1.0 (the
    default) a check where any element changes ρ (Section 5.2) factorises the whole batch and
    keeps the new factors of the changed elements. Below 1, a check where at most
    k = ⌈refactor_fraction·B⌉ elements change gathers those into a batch of k, factorises it and
    scatters the factors back; a check with more changes factorises the whole batch as with 1.0.
    Every change takes effect at its check either way, so the iterates (and the solution) are the
    same for every value: it only moves work. It pays where a whole-batch factorisation costs
    about B times one (the CPU, a large GPU batch) and few elements change ρ per check (warm ρ);
    B is the size of the loop running (a compacted tail has its own k).

    ``warm_rho``: start from the ρ of a warm start given as (x, y, z, ρ) (per element, the scaled
    problem's ρ as in `Solution.rho`; non-finite or non-positive entries fall back to ``rho``)
    instead of ``rho``. Off, a fourth element is ignored. For a sequence of similar problems (MPC
    ticks) it saves the ρ changes, and their factorisations, that each solve would redo.

    ``compact_fraction``: the tail of a batched solve on a compacted batch. A batch's loop runs
    until its slowest element is done, and every pass costs the whole batch's work even when most
    elements are frozen. Below 1, once at most ⌈compact_fraction·B⌉ elements are still running,
    they are gathered (with their problem data, factors and iterates) into a batch of that size,
    which alone iterates on; the results are scattered back. Every element runs the same
    iteration as without it (shapes stay fixed; only the work per pass of the tail shrinks):
    bit-identical on the CPU; on a GPU the smaller batch's kernels may round differently. 1.0: off
    (one loop over the whole batch; why the loop uses it: docs/design.md#compact_fraction-compacted-tail).
    ``compact_levels``: how many times the tail is compacted again by the same fraction (batch
    sizes B, ⌈fB⌉, ⌈f²B⌉, ...; each level is one more ``while_loop`` in the compiled program).

    ``group_size``: solve the batch as consecutive groups of this many elements, one group after
    the other (``lax.map`` over groups; the last group is padded with copies of the batch's first
    element, whose results are dropped), instead of all at once; 0 (the default): all at once.
    Each group's loop ends when its own slowest element is done, so an element waits only for
    its group, and a small group's working set stays in cache. The iterates are the same for every
    value (each element runs its own iteration; the compacted tail and ``refactor_fraction``
    apply within a group). It pays on a CPU, where a batch costs about the sum of its elements'
    work; on a GPU, where a batch's pass costs about the same whatever its size, keep 0
    (why: docs/design.md#group_size-0).

    ``check_gap`` (on by default, as OSQP 1.x's ``check_dualgap``): SOLVED also needs the duality gap
    |xᵀPx + qᵀx + uᵀy₊ + lᵀy₋| <= eps_gap + eps_rel·max(|xᵀPx|, |qᵀx|, |uᵀy₊ + lᵀy₋|), the third
    optimality condition that mpc_qpbenchmark checks; ``eps_gap`` None means eps_abs. Off, a
    point with small residuals but a large gap (possible far from the solution on LP-like
    problems) is reported SOLVED.

    ``polish``: once the ADMM iterate is accurate enough to guess the active set, solve the
    equality-constrained QP on that set (OSQP's solution polishing, Section 5.3): the reduced
    KKT system with a small regularisation ``polish_delta`` and ``polish_refine_iter`` steps of
    iterative refinement. The polished point replaces the iterate only if its residuals and gap
    are no worse; it makes an element SOLVED as soon as it meets the tolerances, so 1e-6 and
    1e-9 are reached from iterates of modest accuracy (``jaxsmpc.qp.polish``).

    ``check_convexity``: factor P + τI once per problem (P as given, before equilibration; τ =
    max(σ, 10·n·ε)·‖P‖∞, ε the working precision's rounding unit) and report Status.NON_CONVEX where that fails,
    instead of letting the ADMM run on a non-convex problem.

    ``merge_parallel_rows``: rows of the dense part of A that are multiples of each other
    (duplicates, or pairs a x <= b, −a x <= −b + w enclosing a thin slab) are solved as one
    two-sided row and their multipliers split back afterwards (`jaxsmpc.qp.presolve`), once per
    problem at setup (an m × m product of the rows).

    ``certificate_checks``: an infeasibility certificate (eq. 25-26) is reported once it has held
    at this many consecutive checks (1: at the first, as OSQP), and only where polishing at that
    check (which is tried first) did not find a point within tolerance.
    """

    max_iter: int = 4000
    check_every: int = 10
    eps_abs: float = 1e-3
    eps_rel: float = 1e-3
    eps_prim_inf: float = 1e-5
    eps_dual_inf: float = 1e-5
    rho: float = 0.1
    sigma: float = 1e-6
    alpha: float = 1.6
    scaling: int = 10
    adaptive_rho: bool = True
    adaptive_rho_tolerance: float = 5.0
    adaptive_rho_interval: int = 0
    rho_eq_scale: float = 1e3
    rho_min: float = 1e-6
    rho_max: float = 1e6
    infinity: float = 1e20
    kkt_solver: str = "cholesky"
    residual_rhs: bool | None = None
    eps_gap: float | None = None
    check_gap: bool = True
    polish: bool = True
    polish_refine_iter: int = 3
    polish_delta: float = 1e-6
    check_convexity: bool = True
    merge_parallel_rows: bool = True
    certificate_checks: int = 2
    refactor_fraction: float = 1.0
    warm_rho: bool = False
    compact_fraction: float = 1.0
    compact_levels: int = 1
    group_size: int = 0

    def __post_init__(self):
        need = field_checker(self)

        for f in ("max_iter", "check_every"):
            need(isinstance(getattr(self, f), int) and getattr(self, f) >= 1, f, "an integer >= 1")
        for f in ("scaling",):
            need(isinstance(getattr(self, f), int) and getattr(self, f) >= 0, f, "an integer >= 0")
        for f in ("eps_abs", "eps_rel"):
            need(0.0 <= getattr(self, f) < 1.0, f, "in [0, 1)")
        need(self.eps_abs > 0.0 or self.eps_rel > 0.0, "eps_abs", "> 0 when eps_rel is 0")
        for f in ("eps_prim_inf", "eps_dual_inf"):
            need(0.0 < getattr(self, f) < 1.0, f, "in (0, 1)")
        need(0.0 < self.sigma < 1.0, "sigma", "in (0, 1)")
        need(0.0 < self.alpha < 2.0, "alpha", "in (0, 2)")
        need(0.0 < self.rho_min <= self.rho_max, "rho_min", "in (0, rho_max]")
        need(self.rho_min <= self.rho <= self.rho_max, "rho", "in [rho_min, rho_max]")
        need(self.rho_eq_scale >= 1.0, "rho_eq_scale", ">= 1")
        need(self.adaptive_rho_tolerance >= 1.0, "adaptive_rho_tolerance", ">= 1")
        need(self.infinity >= 1.0, "infinity", ">= 1")
        need(self.residual_rhs in (None, True, False), "residual_rhs", "None, True or False")
        need(self.eps_gap is None or 0.0 < self.eps_gap < 1.0, "eps_gap", "None or in (0, 1)")
        for f in ("check_gap", "polish", "check_convexity", "merge_parallel_rows"):
            need(isinstance(getattr(self, f), bool), f, "True or False")
        need(
            isinstance(self.polish_refine_iter, int) and 0 <= self.polish_refine_iter <= 100,
            "polish_refine_iter",
            "an integer in [0, 100]",
        )
        need(0.0 < self.polish_delta < 1.0, "polish_delta", "in (0, 1)")
        need(
            isinstance(self.certificate_checks, int) and self.certificate_checks >= 1,
            "certificate_checks",
            "an integer >= 1",
        )
        need(self.kkt_solver in _KKT_SOLVERS, "kkt_solver", f"one of {_KKT_SOLVERS}")
        need(0.0 < self.refactor_fraction <= 1.0, "refactor_fraction", "in (0, 1]")
        need(0.0 < self.compact_fraction <= 1.0, "compact_fraction", "in (0, 1]")
        need(isinstance(self.compact_levels, int) and self.compact_levels >= 1, "compact_levels", "an integer >= 1")
        need(isinstance(self.warm_rho, bool), "warm_rho", "True or False")
        need(isinstance(self.group_size, int) and self.group_size >= 0, "group_size", "an integer >= 0")
        need(
            isinstance(self.adaptive_rho_interval, int)
            and self.adaptive_rho_interval >= 0
            and self.adaptive_rho_interval % self.check_every == 0,
            "adaptive_rho_interval",
            f"0 or a multiple of check_every ({self.check_every})",
        )


# The general-purpose checks off (duality gap, polishing, convexity, merged parallel rows) and a
# certificate after one check: the plain OSQP-type ADMM that the closed loop's QPs (the MPC's and
# the trunk controller's) run, `Settings(**PLAIN_ADMM, ...)`
# (why: docs/design.md#the-loops-qp-settings-keep-the-plain-admm).
PLAIN_ADMM = dict(check_gap=False, polish=False, check_convexity=False, merge_parallel_rows=False, certificate_checks=1)


class Solution(NamedTuple):
    """Result of :func:`jaxsmpc.qp.solve`; every field has the problem's batch shape in front.

    x: (..., n) primal solution; y: (..., m) multipliers of l <= Ax <= u (y_i > 0 at an active
    upper bound, < 0 at an active lower bound, so Px + q + Aᵀy = 0); z: (..., m) = Ax projected
    on [l, u]. status: (...) int32 :class:`Status`; iterations: (...) int32; prim_res, dual_res:
    (...) unscaled ∞-norm residuals ‖Ax − z‖∞ and ‖Px + q + Aᵀy‖∞ (P: its symmetric part) of the
    returned x, y, z, the ones the termination test saw; objective: ½xᵀPx + qᵀx;
    rho: (...) final scalar ρ; refactorizations: (...) number of KKT factorisations. On a
    certificate status, x (dual infeasible) or y (primal infeasible) holds the certificate.
    """

    x: Any
    y: Any
    z: Any
    status: Any
    iterations: Any
    prim_res: Any
    dual_res: Any
    objective: Any
    rho: Any
    refactorizations: Any
