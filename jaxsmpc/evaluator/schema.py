"""The per-trial settings a study may vary: one schema that every part of the evaluator reads.

`TRIAL_SETTINGS` names each setting with its kind, allowed values or range, default, unit and a
one-line doc. It drives the study-file validation (`validate_setting`), ``jaxsmpc sweep --check``,
the parquet columns of a trial row (`setting_columns`), the report's axis labels (`label`), the
settings table of ``sweeps/README.md`` (`markdown_table`) and the check of named columns before a
batch runs (`trial_inputs`). Every setting is array data with a leading batch axis, so one compiled
program serves a whole grid; ``course`` selects the scene (static), so batches are grouped by it.
A course is a built-in name, a course file or an inline table (`sims.scenes.course_file`); as a
setting it is held as its name (built-in) or the JSON of its validated table (`course_key`).
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from jaxsmpc import mpc
from jaxsmpc.mpc.settings import OMEGA_MAX_EQ83, R_L_EQ86, SIGMA_W_EQ89
from jaxsmpc.presets import PRESETS, STANCE_MAPPINGS
from jaxsmpc.validation import is_finite_number
from sims import scenes

SEED_MAX = 2**31 - 1  # seeds are stored as int32 in a batch and become uint32 PRNG keys


class StudyError(ValueError):
    """A study, or a setting in it, that cannot be run; the message names the key and what is allowed."""


@dataclasses.dataclass(frozen=True)
class Setting:
    """One per-trial setting. kind: 'choice' (one of ``choices``), 'number', 'integer', 'vector'
    (``size`` numbers, each in the range); lo/hi: the range (open where ``lo_open``/``hi_open``);
    ``special``: strings allowed besides the kind's values (e.g. "spread")."""

    name: str
    kind: str
    default: Any
    doc: str
    unit: str = ""
    choices: tuple[str, ...] = ()
    lo: float | None = None
    hi: float | None = None
    lo_open: bool = False
    hi_open: bool = False
    size: int = 0
    special: tuple[str, ...] = ()
    drawable: bool = False  # a value may be a range {uniform = [lo, hi]}, drawn per trial

    def rule(self, horizon: int | None = None) -> str:
        """The allowed values, as an error message and the docs say them."""
        if self.kind == "course":
            return f"{', '.join(self.choices)}, a course file (*.toml) or a table"
        if self.kind == "choice":
            return "one of " + ", ".join(self.choices)
        what = {"number": "a number", "integer": "an integer", "vector": f"a list of {self.size} numbers, each"}[
            self.kind
        ]
        _, rng = self._range(horizon)
        extra = "".join(f" or {s!r}" for s in self.special) + (" or {uniform = [lo, hi]}" if self.drawable else "")
        return what + rng + (f" {self.unit}" if self.unit else "") + extra

    def _range(self, horizon: int | None) -> tuple[float | None, str]:
        """The upper bound (the study's horizon for ``truncation``) and the range as text."""
        hi = horizon if self.name == "truncation" and horizon else self.hi
        lo_b, hi_b = ("(" if self.lo_open else "["), (")" if self.hi_open or hi is None else "]")
        return hi, f" in {lo_b}{'-inf' if self.lo is None else _g(self.lo)}, {'inf' if hi is None else _g(hi)}{hi_b}"

    def check(self, where: str, v: Any, horizon: int | None = None) -> Any:
        """``v`` normalised (float / int / tuple / str), or StudyError naming ``where`` and the rule."""
        if isinstance(v, str) and v in self.special:
            return v
        if self.kind == "course":
            return course_key(where, v)
        if self.kind == "choice":
            if not isinstance(v, str) or v not in self.choices:
                raise StudyError(f"{where}: {v!r} is not one of {', '.join(self.choices)}")
            return v
        if self.kind == "vector":
            if not isinstance(v, (list, tuple)) or len(v) != self.size:
                raise StudyError(f"{where}: expected a list of {self.size} numbers, got {v!r}")
            return tuple(self._one(f"{where}[{i}]", x, horizon) for i, x in enumerate(v))
        return self._one(where, v, horizon)

    def _one(self, where: str, v: Any, horizon: int | None):
        """A number, or with ``drawable`` a range {uniform = [lo, hi]} kept as "uniform(lo, hi)"."""
        if self.drawable and (isinstance(v, Mapping) or (isinstance(v, str) and v.startswith("uniform("))):
            if isinstance(v, str):
                try:
                    v = {"uniform": [float(x) for x in v[len("uniform(") : -1].split(",")]}
                except ValueError:
                    raise StudyError(f"{where}: {v!r} is not a range uniform(lo, hi)") from None
            r = v.get("uniform") if set(v) == {"uniform"} else None
            if not isinstance(r, (list, tuple)) or len(r) != 2:
                raise StudyError(f"{where}: a range is {{uniform = [lo, hi]}}, got {v!r}")
            lo, hi = (self._scalar(f"{where}.uniform[{i}]", x, horizon) for i, x in enumerate(r))
            if lo > hi:
                raise StudyError(f"{where}.uniform: lo {lo:g} above hi {hi:g}")
            return f"uniform({lo!r}, {hi!r})" if lo < hi else lo
        return self._scalar(where, v, horizon)

    def _scalar(self, where: str, v: Any, horizon: int | None):
        hi, rng = self._range(horizon)
        kind = "an integer" if self.kind == "integer" else "a number"
        alt = "".join(f" or {s!r}" for s in self.special)
        if not is_finite_number(v) or (self.kind == "integer" and not isinstance(v, int)):
            raise StudyError(f"{where}: expected {kind}{rng}{alt}, got {v!r}")
        if (self.lo is not None and (v < self.lo or (self.lo_open and v == self.lo))) or (
            hi is not None and (v > hi or (self.hi_open and v == hi))
        ):
            raise StudyError(f"{where}: {v!r} out of range, allowed {kind}{rng}{alt}")
        return int(v) if self.kind == "integer" else float(v)

    def check_column(self, a: np.ndarray, horizon: int | None = None) -> None:
        """Check a (B,) or (B, size) column of values: ValueError naming the setting and the rule."""
        if self.kind == "course":
            for v in dict.fromkeys(str(x) for x in np.asarray(a, dtype=object).ravel()):
                course_key(self.name, v)
            return
        if self.kind == "choice":
            names = {x.decode() if isinstance(x, bytes) else str(x) for x in np.asarray(a, dtype=object).ravel()}
            if not names <= set(self.choices):
                raise ValueError(
                    f"{self.name}: {sorted(names - set(self.choices))} not allowed; expected {self.rule()}"
                )
            return
        a = np.asarray(a)
        ok = (
            np.issubdtype(a.dtype, np.integer)
            if self.kind == "integer"
            else (np.issubdtype(a.dtype, np.number) and not np.issubdtype(a.dtype, np.complexfloating))
        )
        if ok:
            x = a.astype(np.float64)
            hi, _ = self._range(horizon)
            ok = bool(np.all(np.isfinite(x)))
            ok &= self.lo is None or bool(np.all(x > self.lo if self.lo_open else x >= self.lo))
            ok &= hi is None or bool(np.all(x < hi if self.hi_open else x <= hi))
        if not ok:
            raise ValueError(f"{self.name} = {a.tolist()} is out of range: must be {self.rule(horizon)}")

    @property
    def label(self) -> str:
        """Axis label of a plot over this setting: name [unit]."""
        return f"{self.name} [{self.unit}]" if self.unit else self.name


def _g(x: float) -> str:
    return str(x) if isinstance(x, int) else f"{x:g}"


TRIAL_SETTINGS: dict[str, Setting] = {
    s.name: s
    for s in (
        Setting("preset", "choice", "MPC", "controller (thesis §5.2)", choices=tuple(PRESETS)),
        Setting(
            "sigma_w",
            "vector",
            SIGMA_W_EQ89,
            'Σw, per-axis variance of the ω noise (eq 89), or "file:PATH" of a noise estimate',
            "rad²/s²",
            lo=0.0,
            size=3,
        ),
        Setting("sigma_w_scale", "number", 1.0, "multiplies sigma_w", lo=0.0),
        Setting(
            "p",
            "number",
            0.01,
            "chance-constraint violation probability (eq 79)",
            lo=0.0,
            hi=1.0,
            lo_open=True,
            hi_open=True,
        ),
        Setting("R_L", "number", R_L_EQ86, "weight of L̇ in the cost of the -L presets (eq 75, 86)", lo=0.0),
        Setting(
            "tightening",
            "choice",
            "gaussian",
            "quantile factor: gaussian (eq 20) or chebyshev (eq 21)",
            choices=tuple(t.name.lower() for t in mpc.Tightening),
        ),
        Setting(
            "truncation",
            "integer",
            4,
            "tightening held after this prediction step (eq 91); at most the horizon "
            "(12 unless [loop.mpc] sets another), which means no truncation",
            lo=1,
            hi=12,
        ),
        Setting(
            "infeasible",
            "choice",
            "truncate",
            "what to do when the tightened QP is infeasible (§4.3.1)",
            choices=tuple(m.name.lower() for m in mpc.Infeasible),
        ),
        Setting(
            "omega_max", "vector", OMEGA_MAX_EQ83, "[ω_x, ω_y] bounds (eq 83-84)", "rad/s", lo=0.0, lo_open=True, size=2
        ),
        Setting("speed", "number", 0.15, "forward speed command V_f,x (Table 1)", "m/s", lo=0.0, hi=0.5),
        Setting(
            "start_phase",
            "number",
            0.0,
            'gait phase at the start command; "spread": trial i of N starts at i/N',
            lo=0.0,
            hi=1.0,
            hi_open=True,
            special=("spread",),
        ),
        Setting("seed", "integer", 0, "base seed; trial i gets seed + i", lo=0, hi=SEED_MAX),
        Setting(
            "course",
            "course",
            "pallets",
            "the course: a built-in one, a course file or an inline table "
            "(format below; static: trials are batched per course, a course with ranges draws one per trial)",
            choices=tuple(scenes.COURSES),
        ),
        Setting(
            "payload_mass",
            "number",
            0.0,
            "a point mass fixed to the trunk (the simulated robot; the MPC's "
            'model stays nominal unless mpc_model = "drawn")',
            "kg",
            lo=0.0,
            hi=50.0,
            drawable=True,
        ),
        Setting(
            "payload_com",
            "vector",
            (0.0, 0.0, 0.0),
            "where the payload sits: offset from the trunk's CoM, trunk frame",
            "m",
            lo=-0.5,
            hi=0.5,
            size=3,
            drawable=True,
        ),
        Setting(
            "foot_friction",
            "number",
            "course",
            "foot-terrain sliding friction (set on the feet and the terrain); 'course': the course's",
            lo=0.05,
            hi=5.0,
            special=("course",),
            drawable=True,
        ),
        Setting(
            "torque_limit",
            "number",
            150.0,
            "the simulated motors' torque limit (the controller keeps its own 150)",
            "N·m",
            lo=10.0,
            hi=500.0,
            drawable=True,
        ),
        Setting(
            "mpc_model",
            "choice",
            "nominal",
            "the MPC's model: nominal (Table 1's mass, eq 85's inertia) or "
            "drawn (with the trial's payload: its mass, the composite inertia, the CoM measured with it)",
            choices=("nominal", "drawn"),
        ),
        Setting(
            "noise_theta",
            "number",
            0.0,
            "std of the noise on the measured Θ (thesis §3.2; replaces [loop]'s)",
            "rad",
            lo=0.0,
            hi=1.0,
            drawable=True,
        ),
        Setting(
            "noise_omega", "number", 0.0, "std of the noise on the measured ω", "rad/s", lo=0.0, hi=1.0, drawable=True
        ),
        Setting(
            "noise_pos",
            "number",
            0.0,
            "std of the noise on the measured CoM position",
            "m",
            lo=0.0,
            hi=1.0,
            drawable=True,
        ),
        Setting(
            "noise_vel",
            "number",
            0.0,
            "std of the noise on the measured CoM velocity",
            "m/s",
            lo=0.0,
            hi=1.0,
            drawable=True,
        ),
        Setting(
            "noise_tau",
            "number",
            0.0,
            "correlation time of the measurement noise (an estimator's error is "
            "low-pass: a Gauss-Markov process over the ticks); 0: white, a fresh draw per tick",
            "s",
            lo=0.0,
            hi=10.0,
        ),
        Setting(
            "latency",
            "number",
            0.0,
            "MPC computation latency t_c: a tick's GRFs are applied from the first leg "
            "step at or after it, the previous tick's until then (thesis Table 6: 6.5-7.0 ms)",
            "s",
            lo=0.0,
            hi=0.04,
            hi_open=True,
        ),
        Setting(
            "push_force", "number", 0.0, "force of random horizontal pushes on the trunk's CoM", "N", lo=0.0, hi=2000.0
        ),
        Setting("push_duration", "number", 0.1, "duration of each push", "s", lo=0.0, hi=2.0),
        Setting(
            "push_rate",
            "number",
            0.0,
            "pushes per second (a Poisson process, one push at a time)",
            "1/s",
            lo=0.0,
            hi=10.0,
        ),
        Setting(
            "ref_step",
            "number",
            0.05,
            "metric only: an attitude-reference step is |Δφ_d| or |Δθ_d| above this "
            "from one tick to the next (the n_viol_*_after_step columns)",
            "rad",
            lo=0.0,
            lo_open=True,
            hi=1.0,
        ),
        Setting(
            "stance_mapping",
            "choice",
            "jt",
            "stance torques: jt (Jacobian transpose of the MPC's GRFs, §3.4.8) "
            "or wbc (the trunk controller's whole-body QP, eq 59, §3.4.9)",
            choices=STANCE_MAPPINGS,
        ),
    )
}


def course_key(where: str, v: Any) -> str:
    """A course setting normalised: a built-in name as it is, a course file or a table as the JSON of
    its validated table (so a study's config.json holds the course itself); StudyError naming
    ``where`` and the field."""
    if isinstance(v, str) and v in scenes.COURSES:
        return v
    if isinstance(v, str) and v.startswith("{"):
        v = json.loads(v)
    try:
        spec = scenes.load_spec(v)
    except scenes.CourseError as e:
        raise StudyError(f"{where}: {e}") from None
    return json.dumps(scenes.spec_table(spec), sort_keys=True)


def loop_course(key: str):
    """The `LoopConfig.course` of a normalised course setting: the name, or a `sims.scenes.CourseSpec`."""
    return key if key in scenes.COURSES else scenes.parse_course(json.loads(key))


def course_name(key: str) -> str:
    """The name of a normalised course setting (its parquet column)."""
    return key if key in scenes.COURSES else json.loads(key)["name"]


def validate_setting(key: str, value: Any, where: str | None = None, horizon: int | None = None) -> Any:
    """Check one trial-setting value; returns it normalised (tuples for vectors, floats / ints).
    ``sigma_w = "file:PATH"`` is read from a noise estimate (`jaxsmpc estimate-noise`)."""
    where = where or key
    if key not in TRIAL_SETTINGS:
        raise StudyError(f"{where}: unknown setting {key!r}; allowed: {', '.join(TRIAL_SETTINGS)}")
    if key == "sigma_w" and isinstance(value, str):
        value = _sigma_w_file(where, value)
    return TRIAL_SETTINGS[key].check(where, value, horizon)


def _sigma_w_file(where: str, v: str):
    from jaxsmpc.evaluator import results

    if not v.startswith("file:"):
        raise StudyError(f'{where}: expected 3 variances [x, y, z] or "file:PATH", got {v!r}')
    path = Path(v[5:])
    if not path.is_file():
        raise StudyError(f"{where}: noise estimate {str(path)!r} not found (written by jaxsmpc estimate-noise)")
    try:
        return results.read_noise_estimate(path)["sigma_w"]
    except ValueError as e:
        raise StudyError(f"{where}: {e}") from None


def defaults() -> dict[str, Any]:
    """Every setting at its default, normalised."""
    return {k: s.check(f"default {k}", s.default) for k, s in TRIAL_SETTINGS.items()}


FOOT_GEOM_FRICTION = 1.0  # sims/hyq/hyq.xml's foot spheres; MuJoCo takes the larger of two geoms' frictions


def setting_columns(s: Mapping[str, Any], course=None) -> dict[str, Any]:
    """The parquet columns of one trial's settings: vectors split into ``_x/_y/_z`` columns, plus
    the effective ``sigma_w_eff_*`` = sigma_w · sigma_w_scale. ``foot_friction = "course"`` is
    recorded as the foot-ground friction the trial had: the larger of the feet's and the ground's
    of ``course`` (the trial's `sims.scenes.Course`; default the course setting's nominal one)."""
    cols: dict[str, Any] = {}
    for k in TRIAL_SETTINGS:
        v = s[k]
        if isinstance(v, tuple):
            for ax, x in zip("xyz", v):
                cols[f"{k}_{ax}"] = x
        elif k == "course":
            cols[k] = course_name(v)
        elif k == "foot_friction":  # a number in every row: the course's where its friction holds
            if v == "course":
                c = course if course is not None else scenes.load_spec(loop_course(s["course"])).nominal()
                cols[k] = max(
                    FOOT_GEOM_FRICTION, float(c.ground_friction if c.ground_friction is not None else c.friction)
                )
            else:
                cols[k] = float(v)
        else:
            cols[k] = v
    for ax, x in zip("xyz", s["sigma_w"]):
        cols[f"sigma_w_eff_{ax}"] = x * s["sigma_w_scale"]
    return cols


# axis labels of the unitless settings a study sweeps, in words
AXIS_LABELS = {"sigma_w_scale": "Σw scale s (Σw = s · sigma_w)", "p": "violation probability p [%] (eq 79)"}
AXIS_SYMBOLS = {"sigma_w_scale": "s", "p": "p"}  # the same settings in a legend entry ("s = 1.5")
PERCENT_AXES = ("p",)  # drawn in percent, as the thesis and the READMEs write them (p = 1 %)


def label(column: str) -> str:
    """Axis label of a setting's parquet column (``sigma_w_eff_x`` → ``sigma_w_eff_x [rad²/s²]``)."""
    if column in scenes.COURSE_SUMMARY_LABELS:
        return scenes.COURSE_SUMMARY_LABELS[column]
    if column in AXIS_LABELS:
        return AXIS_LABELS[column]
    base = column.removeprefix("sigma_w_eff_").removesuffix("_x").removesuffix("_y").removesuffix("_z")
    if column.startswith("sigma_w_eff_"):
        base = "sigma_w"
    s = TRIAL_SETTINGS.get(column) or TRIAL_SETTINGS.get(base)
    return f"{column} [{s.unit}]" if s is not None and s.unit else column


def markdown_table() -> str:
    """The settings table of ``sweeps/README.md`` (a test keeps the two equal)."""
    lines = ["| key | values | default | meaning |", "| --- | --- | --- | --- |"]
    for s in TRIAL_SETTINGS.values():
        d = s.default if not isinstance(s.default, tuple) else list(s.default)
        lines.append(f"| `{s.name}` | {s.rule()} | `{d}` | {s.doc} |")
    return "\n".join(lines)


# --------------------------------------------------------------------------------------------
# named columns -> the loop's inputs
