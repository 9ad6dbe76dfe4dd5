"""Static MPC hyper-parameters (`MPCParams`) and per-robot controller settings as array data (`ControllerSettings`)."""

from __future__ import annotations

import dataclasses
import enum
import math
from collections.abc import Sequence
from typing import Any, NamedTuple

import jax
import numpy as np

from jaxsmpc import qp
from jaxsmpc.mpc.chance import Tightening, tightening_kind
from jaxsmpc.presets import PRESETS
from jaxsmpc.validation import field_checker

# Body-frame inertia tensor of the trunk, eq 85 (kg m²), as printed (slightly asymmetric).
INERTIA_EQ85 = (
    (1.5726, 0.0284, -0.2031),
    (0.02838, 8.5016, -0.0045),
    (-0.20314, -0.0045, 9.1955),
)
# State weights of eq 86, for x = [Θ, r, ω, ṙ].
Q_EQ86 = (200.0, 200.0, 50.0, 1.0, 1.0, 50.0, 1.0, 1.0, 1.0, 1.0, 1.0, 50.0)
# Σw of eq 89 (rad²/s²) and the ω bounds of eq 83-84 (rad/s).
SIGMA_W_EQ89 = (10e-3, 5e-3, 0.74e-3)
OMEGA_MAX_EQ83 = (0.5, 0.4)
R_L_EQ86 = 1e-4


def _default_qp_settings() -> qp.Settings:
    # the plain ADMM test, as the loop's presets (docs/design.md#the-loops-qp-settings-keep-the-plain-admm)
    return qp.Settings(
        eps_abs=1e-4,
        eps_rel=1e-4,
        max_iter=4000,
        **qp.PLAIN_ADMM,
    )


@dataclasses.dataclass(frozen=True)
class MPCParams:
    """Static hyper-parameters of the MPC (shapes, physical constants, weights): one compiled program each.

    Defaults follow Table 1 and eq 85-86 of the thesis, except ``mass``: 86.77 kg is the total mass
    of our HyQ model (trunk 60.96 kg + 4 legs); the thesis uses m = 87.404 kg.

    horizon: n_y = n_u (steps of ``ts`` seconds; 12 × 40 ms). gravity: d_g of eq 60-62 (negative).
    inertia: I_B in the body frame (eq 85); the world inertia is R I_B Rᵀ (eq 41).
    mu, f_min, f_max: friction pyramid and normal-force bounds (eq 50), N.
    Q: diagonal of the state weight (eq 86); R: scalar input weight (R·1_12, eq 86).
    R_about_weight: False (eq 75): R weighs the forces u; True: it weighs u − u_g, u_g being each
    stance foot's share of the weight (m|g|/n_stance, vertical), so a large R regularises how the
    wrench is split over the feet without pulling the support below the weight (J_c then carries
    the linear term −R u_gᵀu); off by default (why: docs/design.md#r-eq-86-input-weight-kept).
    R_internal: weight (1/N², like R) on the internal forces of each step's stance forces: the
    part of u_k in the null space of the wrench map G_k = [Σ_i F_i; Σ_i p_i × F_i] (eq 74), i.e.
    ½R_int‖(I − G_k⁺G_k)u_k‖² added to eq 75. The centroidal model (eq 60-62) sees only G_k u_k,
    so this term leaves the wrench, the predicted states and the ω constraints as they are and
    picks, among the force distributions of equal wrench, the least-squares one (G_k⁺G_k u_k).
    With eq 86's R = 1e-10 alone the cost is almost flat along those distributions, the ADMM
    takes many iterations to settle them and the GRFs applied depend on its path. 0: off (eq 75
    as printed), the default (why: docs/design.md#r_internal-off).
    soft_penalty: exact L1 penalty per rad/s of ω-bound slack, in units of the QP objective
    (it must exceed the ω-bound multipliers for the softened problem to equal the hard one when
    that is feasible); soft_weight: small quadratic weight on the slacks (keeps the QP strictly
    convex in them; it does not change the solution when no slack is needed).
    slack_tol: a slack above this (rad/s) marks the tick as softened (`SolvePath.SOFTENED`).
    force_scale: the QP's force unit (N); decision variables are u / force_scale, so they are
    O(1) for float32 (outputs are always in newtons). None: m·|g|/4, one foot's share of the weight.
    fallback: compile the second QP solve used by ``infeasible="fallback"``; with False that mode
    keeps the first solution (and its status) and the program does one solve per tick.
    qp_settings: the ADMM settings (`jaxsmpc.qp.Settings`).
    """

    horizon: int = 12
    ts: float = 0.04
    mass: float = 86.77
    inertia: tuple[tuple[float, float, float], ...] = INERTIA_EQ85
    gravity: float = -9.81
    mu: float = 0.7
    f_min: float = 10.0
    f_max: float = 1000.0
    Q: tuple[float, ...] = Q_EQ86
    R: float = 1e-10
    R_about_weight: bool = False
    R_internal: float = 0.0
    soft_penalty: float = 200.0
    soft_weight: float = 1.0
    slack_tol: float = 1e-3
    force_scale: float | None = None
    fallback: bool = True
    qp_settings: qp.Settings = dataclasses.field(default_factory=_default_qp_settings)

    def __post_init__(self):
        need = field_checker(self)

        need(
            isinstance(self.horizon, int) and not isinstance(self.horizon, bool) and self.horizon >= 1,
            "horizon",
            "an integer >= 1",
        )
        need(_finite(self.ts) and self.ts > 0, "ts", "a finite number > 0 (seconds)")
        need(_finite(self.mass) and self.mass > 0, "mass", "a finite number > 0 (kg)")
        need(_finite(self.gravity) and self.gravity < 0, "gravity", "a finite number < 0 (m/s², d_g of eq 62)")
        need(_finite(self.mu) and self.mu > 0, "mu", "a finite number > 0")
        need(_finite(self.f_min) and self.f_min >= 0, "f_min", "a finite number >= 0 (N)")
        need(_finite(self.f_max) and self.f_max > self.f_min, "f_max", "a finite number > f_min (N)")
        need(_finite(self.R) and self.R > 0, "R", "a finite number > 0 (eq 86: R > 0)")
        need(_finite(self.soft_penalty) and self.soft_penalty > 0, "soft_penalty", "a finite number > 0")
        need(_finite(self.soft_weight) and self.soft_weight > 0, "soft_weight", "a finite number > 0")
        need(_finite(self.slack_tol) and self.slack_tol > 0, "slack_tol", "a finite number > 0 (rad/s)")
        need(
            self.force_scale is None or (_finite(self.force_scale) and self.force_scale > 0),
            "force_scale",
            "None or a finite number > 0 (N)",
        )
        need(isinstance(self.fallback, bool), "fallback", "True or False")
        need(isinstance(self.R_about_weight, bool), "R_about_weight", "True or False")
        need(_finite(self.R_internal) and self.R_internal >= 0, "R_internal", "a finite number >= 0 (1/N², 0: off)")
        need(isinstance(self.qp_settings, qp.Settings), "qp_settings", "a jaxsmpc.qp.Settings")
        inertia = np.asarray(self.inertia, dtype=float)
        need(
            inertia.shape == (3, 3)
            and np.all(np.isfinite(inertia))
            and np.all(np.linalg.eigvalsh(0.5 * (inertia + inertia.T)) > 0),
            "inertia",
            "a 3x3 positive definite matrix (kg m², eq 85)",
        )
        q = np.asarray(self.Q, dtype=float)
        need(q.shape == (12,) and np.all(np.isfinite(q)) and np.all(q >= 0), "Q", "12 finite weights >= 0")
        # Tuples keep the dataclass hashable (it is a static argument of jit).
        object.__setattr__(self, "inertia", tuple(tuple(float(v) for v in row) for row in inertia))
        object.__setattr__(self, "Q", tuple(float(v) for v in q))

    @property
    def unit_force(self) -> float:
        """The QP's force unit in N (``force_scale`` or m·|g|/4)."""
        return float(self.force_scale) if self.force_scale is not None else self.mass * abs(self.gravity) / 4


def _finite(v) -> bool:
    return isinstance(v, (int, float, np.floating, np.integer)) and not isinstance(v, bool) and math.isfinite(v)


class Infeasible(enum.IntEnum):
    """What to do when the hard (tightened) problem has no solution (§4.3.1)."""

    TRUNCATE = 0  # only the thesis's remedy: the truncated tightening; a failed solve is reported
    SOFTEN = 1  # ω bounds softened by slack variables with an exact L1 penalty
    FALLBACK = 2  # if the hard problem fails, solve the nominal (untightened, softened) problem


def infeasible_mode(mode: str | int) -> Infeasible:
    """Parse 'truncate' / 'soften' / 'fallback' (or 0 / 1 / 2)."""
    if isinstance(mode, str):
        try:
            return Infeasible[mode.strip().upper()]
        except KeyError:
            pass
    elif isinstance(mode, (int, np.integer)) and not isinstance(mode, bool) and int(mode) in (0, 1, 2):
        return Infeasible(int(mode))
    raise ValueError(f"infeasible: {mode!r} is not one of 'truncate', 'soften', 'fallback' (or 0, 1, 2)")


class ControllerSettings(NamedTuple):
    """Everything a sweep varies, as arrays (any common leading batch shape; shown unbatched).

    omega_bounds: () bool, angular-velocity bounds of eq 65-69 on (the -C and SMPC presets).
    chance: () bool, chance-constraint tightening of eq 80-81 on (needs omega_bounds).
    R_L: () float ≥ 0, weight of L̇ in the cost (R_L·1_3 of eq 75, 86); 0 = off.
    omega_hi, omega_lo: (2,) [ω_x, ω_y] upper / lower bounds in rad/s (eq 65-66, 83-84).
    sigma_w: (3,) per-axis variance Σw of the ω noise (eq 77, 89), rad²/s².
    p: () violation probability in (0, 1) (eq 79).
    tightening: () int, `Tightening` (0 Gaussian eq 20, 1 Chebyshev eq 21).
    truncation: () int in 1..n_y: the tightening is held after this step (eq 91); n_y = none.
    infeasible: () int, `Infeasible` (0 truncate, 1 soften, 2 fallback).
    """

    omega_bounds: Any
    chance: Any
    R_L: Any
    omega_hi: Any
    omega_lo: Any
    sigma_w: Any
    p: Any
    tightening: Any
    truncation: Any
    infeasible: Any


_VECTOR_FIELDS = {"omega_hi": 2, "omega_lo": 2, "sigma_w": 3}
_FIELD_DTYPES = {
    "omega_bounds": bool,
    "chance": bool,
    "R_L": float,
    "omega_hi": float,
    "omega_lo": float,
    "sigma_w": float,
    "p": float,
    "tightening": np.int32,
    "truncation": np.int32,
    "infeasible": np.int32,
}


def validate_settings(settings: ControllerSettings, horizon: int = 12) -> tuple[int, ...]:
    """Check shapes and values of concrete settings; returns the batch shape. Raises ValueError naming the field."""
    if not isinstance(settings, ControllerSettings):
        raise TypeError(f"settings must be a ControllerSettings, got {type(settings).__name__}")
    batch = None
    vals = {}
    for name in ControllerSettings._fields:
        v = getattr(settings, name)
        if isinstance(v, jax.core.Tracer):
            raise ValueError(f"{name}: settings must be validated outside jit (got a tracer)")
        a = np.asarray(v)
        tail = (_VECTOR_FIELDS[name],) if name in _VECTOR_FIELDS else ()
        if a.ndim < len(tail) or a.shape[a.ndim - len(tail) :] != tail:
            raise ValueError(
                f"{name}: expected shape (..., {', '.join(map(str, tail))}) , got {a.shape}"
                if tail
                else f"{name}: expected a scalar per robot, got shape {a.shape}"
            )
        b = a.shape[: a.ndim - len(tail)]
        if batch is None:
            batch = b
        elif b != batch:
            raise ValueError(f"{name}: batch shape {b} differs from {batch} of {ControllerSettings._fields[0]}")
        if _FIELD_DTYPES[name] is bool:
            if a.dtype != bool:
                raise ValueError(f"{name}: expected booleans, got dtype {a.dtype}")
        elif _FIELD_DTYPES[name] is float:
            if not np.issubdtype(a.dtype, np.number) or np.issubdtype(a.dtype, np.complexfloating):
                raise ValueError(f"{name}: expected real numbers, got dtype {a.dtype}")
            if not np.all(np.isfinite(a)):
                raise ValueError(f"{name}: values must be finite, got {a.tolist()}")
        else:
            if not np.issubdtype(a.dtype, np.integer):
                raise ValueError(f"{name}: expected integers, got dtype {a.dtype}")
        vals[name] = a

    def bad(name, rule):
        raise ValueError(f"{name} = {vals[name].tolist()} is out of range: must be {rule}")

    if np.any(vals["R_L"] < 0):
        bad("R_L", ">= 0 (0 switches the L̇ weighting off)")
    if np.any(vals["sigma_w"] < 0):
        bad("sigma_w", ">= 0 (variances, rad²/s²)")
    if np.any((vals["p"] <= 0) | (vals["p"] >= 1)):
        bad("p", "in the open interval (0, 1)")
    if np.any(vals["omega_lo"] >= vals["omega_hi"]):
        raise ValueError(
            f"omega_lo = {vals['omega_lo'].tolist()} must be < omega_hi = {vals['omega_hi'].tolist()} (eq 65-66)"
        )
    if np.any(~np.isin(vals["tightening"], [int(t) for t in Tightening])):
        bad("tightening", "0 (gaussian) or 1 (chebyshev)")
    if np.any((vals["truncation"] < 1) | (vals["truncation"] > horizon)):
        bad("truncation", f"in 1..{horizon} (the horizon; {horizon} = no truncation)")
    if np.any(~np.isin(vals["infeasible"], [int(m) for m in Infeasible])):
        bad("infeasible", "0 (truncate), 1 (soften) or 2 (fallback)")
    if np.any(vals["chance"] & ~vals["omega_bounds"]):
        raise ValueError("chance: the chance tightening needs omega_bounds=True (it tightens the ω bounds)")
    return tuple(batch)


def _as_field(name: str, value) -> np.ndarray:
    if name == "tightening":
        value = _map_str(value, lambda s: int(tightening_kind(s)))
    elif name == "infeasible":
        value = _map_str(value, lambda s: int(infeasible_mode(s)))
    a = np.asarray(value)
    dt = _FIELD_DTYPES[name]
    if dt is bool:
        if a.dtype != bool and np.issubdtype(a.dtype, np.integer) and np.all(np.isin(a, [0, 1])):
            a = a.astype(bool)
        return a
    if dt is float:
        return a.astype(np.float64) if np.issubdtype(a.dtype, np.number) else a
    if np.issubdtype(a.dtype, np.floating) and np.all(a == np.round(a)):
        a = a.astype(np.int64)
    return a.astype(np.int32) if np.issubdtype(a.dtype, np.integer) else a


def _map_str(value, parse):
    a = np.asarray(value, dtype=object) if not isinstance(value, np.ndarray) else value
    if a.dtype.kind in "OUS":
        return np.vectorize(lambda v: parse(v.decode() if isinstance(v, bytes) else v), otypes=[np.int32])(a)
    return value


def make_settings(
    *,
    omega_bounds,
    chance,
    R_L,
    omega_hi=OMEGA_MAX_EQ83,
    omega_lo=None,
    sigma_w=SIGMA_W_EQ89,
    p=0.01,
    tightening="gaussian",
    truncation=4,
    infeasible="truncate",
    horizon: int = 12,
) -> ControllerSettings:
    """Validating constructor: fields as in `ControllerSettings` (strings allowed for the enums).

    omega_lo defaults to -omega_hi. Raises ValueError naming the field before any compute.
    """
    if omega_lo is None:
        omega_lo = -np.asarray(omega_hi, dtype=np.float64)
    raw = dict(
        omega_bounds=omega_bounds,
        chance=chance,
        R_L=R_L,
        omega_hi=omega_hi,
        omega_lo=omega_lo,
        sigma_w=sigma_w,
        p=p,
        tightening=tightening,
        truncation=truncation,
        infeasible=infeasible,
    )
    s = ControllerSettings(**{k: _as_field(k, v) for k, v in raw.items()})
    validate_settings(s, horizon)
    return s


_OVERRIDES = set(ControllerSettings._fields) - {"omega_bounds", "chance"} | {"omega_max", "sigma_w_scale"}


def preset(name: str, *, horizon: int = 12, **overrides) -> ControllerSettings:
    """Settings of one of the six controllers of §5.2, with the thesis's values, and optional overrides.

    name: MPC, MPC-C, SMPC, MPC-L, MPC-CL, SMPC-L. Overrides: R_L, omega_hi, omega_lo, omega_max
    (symmetric bounds ±omega_max), sigma_w, sigma_w_scale (multiplies sigma_w), p, tightening,
    truncation, infeasible. The variant switches (bounds, chance) are fixed by the name.
    """
    if name not in PRESETS:
        raise ValueError(f"preset: unknown name {name!r}; allowed: {', '.join(PRESETS)}")
    unknown = set(overrides) - _OVERRIDES
    if unknown:
        raise ValueError(f"preset: unknown override(s) {sorted(unknown)}; allowed: {sorted(_OVERRIDES)}")
    bounds, chance, l_dot = PRESETS[name]
    kw: dict[str, Any] = dict(omega_bounds=bounds, chance=chance, R_L=R_L_EQ86 if l_dot else 0.0)
    kw.update({k: v for k, v in overrides.items() if k not in ("omega_max", "sigma_w_scale")})
    if "omega_max" in overrides:
        if "omega_hi" in overrides or "omega_lo" in overrides:
            raise ValueError("preset: give omega_max or omega_hi/omega_lo, not both")
        om = np.asarray(overrides["omega_max"], dtype=np.float64)
        kw["omega_hi"], kw["omega_lo"] = om, -om
    if "sigma_w_scale" in overrides:
        scale = np.asarray(overrides["sigma_w_scale"], dtype=np.float64)
        if scale.ndim or not np.isfinite(scale) or scale < 0:
            raise ValueError(f"sigma_w_scale = {scale.tolist()} is out of range: must be a finite scalar >= 0")
        kw["sigma_w"] = np.asarray(kw.get("sigma_w", SIGMA_W_EQ89), dtype=np.float64) * scale
    return make_settings(horizon=horizon, **kw)


def stack_settings(items: Sequence[ControllerSettings]) -> ControllerSettings:
    """Stack unbatched settings along a new leading batch axis (e.g. a batch mixing presets)."""
    if not items:
        raise ValueError("stack_settings: need at least one ControllerSettings")
    return ControllerSettings(
        *(np.stack([np.asarray(getattr(s, f)) for s in items]) for f in ControllerSettings._fields)
    )
