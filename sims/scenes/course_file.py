"""Course files: a TOML description of a course (boxes on flat ground, goal line, friction), with
fixed values or per-trial ranges, validated field by field; format in ``sweeps/README.md``.

    spec = load_spec("sweeps/courses/random_pallets.toml")   # or a built-in name, or a dict
    spec.is_random                                            # some value is a range
    course, drawn = spec.draw(seed)                           # a concrete `Course`, the drawn values
    spec.nominal()                                            # the course at the ranges' midpoints

A value is a number or ``{uniform = [lo, hi]}``, drawn per trial from a generator seeded by the
trial's seed (`draw`), in a fixed order: box by box, each box's fields in `BOX_FIELDS` order, then
the course's fields. Angles are in degrees in the file and radians in `Box`.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from sims.scenes.courses import Box, Course, Terrain, course_terrain

_DEG = math.pi / 180.0
BUILTIN_DIR = Path(__file__).parent


class CourseError(ValueError):
    """A course file or table that cannot be used; the message names the field and the allowed range."""


@dataclasses.dataclass(frozen=True)
class Uniform:
    """A value drawn per trial, uniformly in [lo, hi]."""

    lo: float
    hi: float

    @property
    def mid(self) -> float:
        return 0.5 * (self.lo + self.hi)


Value = float | Uniform | None

# box field -> (lo, hi, unit, doc); ranges are closed unless the rule says otherwise
BOX_FIELDS: dict[str, tuple[float, float, str, str]] = {
    "x": (-50.0, 100.0, "m", "x of the top face's centre (or `spacing`)"),
    "spacing": (0.0, 20.0, "m", "x of the top face's centre = the previous box's x + spacing"),
    "y": (-10.0, 10.0, "m", "y of the top face's centre"),
    "top": (0.005, 1.0, "m", "height of the top face's centre above the ground"),
    "length": (0.05, 20.0, "m", "size along the box's own x (before yaw): size[0]"),
    "width": (0.05, 20.0, "m", "size along the box's own y: size[1]"),
    "yaw": (-180.0, 180.0, "deg", "rotation about z"),
    "pitch": (-30.0, 30.0, "deg", "rotation about the box's own y (after yaw)"),
    "roll": (-30.0, 30.0, "deg", "rotation about the box's own x (after yaw and pitch)"),
    "depth": (0.01, 2.0, "m", "how far the box reaches below the ground"),
    "friction": (0.05, 5.0, "", "sliding friction of this box (default: the course's)"),
}
BOX_DEFAULTS = {"y": 0.0, "length": 0.8, "width": 1.2, "yaw": 0.0, "pitch": 0.0, "roll": 0.0, "depth": 0.1}
COURSE_KEYS = {
    "name": "course name (letters, digits, _ . -)",
    "description": "free text",
    "goal_x": "goal line x [m], a number in (0, 200] (or goal_after_last)",
    "goal_after_last": "goal line this far past the last box's x [m], in [0, 50]",
    "friction": "sliding friction of the ground and boxes, in [0.05, 5] (default 1)",
    "ground": "table: friction of the ground (default: the course's)",
    "boxes": "array of tables [[boxes]]: " + ", ".join(BOX_FIELDS) + ", size = [length, width]",
}
MAX_BOXES = 32


def _rule(lo: float, hi: float, unit: str) -> str:
    return f"a number in [{lo:g}, {hi:g}]{(' ' + unit) if unit else ''} or {{uniform = [lo, hi]}}"


def _value(where: str, v: Any, lo: float, hi: float, unit: str = "") -> float | Uniform:
    """A number or {uniform = [lo, hi]} within [lo, hi], or CourseError naming ``where``."""

    def num(w, x):
        if not isinstance(x, (int, float)) or isinstance(x, bool) or not math.isfinite(float(x)):
            raise CourseError(f"{w}: expected {_rule(lo, hi, unit)}, got {x!r}")
        if not lo <= x <= hi:
            raise CourseError(f"{w}: {x!r} out of range, allowed {_rule(lo, hi, unit)}")
        return float(x)

    if isinstance(v, Mapping):
        if set(v) != {"uniform"}:
            raise CourseError(f"{where}: a range is {{uniform = [lo, hi]}}, got keys {sorted(v)}")
        r = v["uniform"]
        if not isinstance(r, (list, tuple)) or len(r) != 2:
            raise CourseError(f"{where}.uniform: expected [lo, hi], got {r!r}")
        a, b = num(f"{where}.uniform[0]", r[0]), num(f"{where}.uniform[1]", r[1])
        if a > b:
            raise CourseError(f"{where}.uniform: lo {a:g} above hi {b:g}")
        return Uniform(a, b) if a < b else a
    return num(where, v)


@dataclasses.dataclass(frozen=True)
class BoxSpec:
    """One box of a course file: each field a number, a `Uniform` range or None (not given)."""

    x: Value = None
    spacing: Value = None
    y: Value = 0.0
    top: Value = None
    length: Value = 0.8
    width: Value = 1.2
    yaw: Value = 0.0  # degrees
    pitch: Value = 0.0
    roll: Value = 0.0
    depth: Value = 0.1
    friction: Value = None


@dataclasses.dataclass(frozen=True)
class CourseSpec:
    """A validated course file: concrete values or per-trial ranges (`Uniform`)."""

    name: str
    boxes: tuple[BoxSpec, ...]
    goal_x: Value = None
    goal_after_last: Value = None
    friction: Value = 1.0
    ground_friction: Value = None
    description: str = ""

    @property
    def is_random(self) -> bool:
        """Some value is a range (the course differs between trials)."""
        vals = [getattr(b, f) for b in self.boxes for f in BOX_FIELDS]
        vals += [self.goal_x, self.goal_after_last, self.friction, self.ground_friction]
        return any(isinstance(v, Uniform) for v in vals)

    def nominal(self) -> Course:
        """The course with every range at its midpoint."""
        return self._build(lambda v: v.mid)

    def draw(self, seed: int) -> tuple[Course, dict[str, float]]:
        """The course of the trial with ``seed``, and its values as columns (`course_columns`;
        none for a course without ranges)."""
        rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0x636F75]))  # stream "cou"
        c = self._build(lambda v: float(rng.uniform(v.lo, v.hi)))
        return c, (course_columns(c) if self.is_random else {})

    def _build(self, pick) -> Course:
        def get(v):
            return pick(v) if isinstance(v, Uniform) else v

        boxes, prev_x = [], None
        for i, b in enumerate(self.boxes):
            v = {f: get(getattr(b, f)) for f in BOX_FIELDS}
            x = v["x"] if v["spacing"] is None else prev_x + v["spacing"]
            prev_x = x
            box = Box(
                x=x,
                y=v["y"],
                top=v["top"],
                length=v["length"],
                width=v["width"],
                yaw=v["yaw"] * _DEG,
                pitch=v["pitch"] * _DEG,
                roll=v["roll"] * _DEG,
                depth=v["depth"],
                friction=v["friction"],
            )
            _check_resting(f"course.boxes[{i}]", box)
            boxes.append(box)
        goal = get(self.goal_x) if self.goal_x is not None else prev_x + get(self.goal_after_last)
        return Course(
            self.name, tuple(boxes), goal_x=goal, friction=get(self.friction), ground_friction=get(self.ground_friction)
        )


# what each summary column of `course_columns` is, with its unit (axis labels of the report's plots)
COURSE_SUMMARY_LABELS = {
    "course_top_max": "highest pallet top [m]",
    "course_yaw_absmax": "largest |yaw| of a pallet [°]",
    "course_tilt_absmax": "largest |roll| or |pitch| of a pallet [°]",
    "course_spacing_min": "smallest pallet spacing [m]",
}


def course_columns(c: Course) -> dict[str, float]:
    """A drawn course as parquet columns: per box ``course_box<i>_{x,y,top,yaw,pitch,roll}``
    (angles in degrees), ``course_goal_x``, ``course_friction``, and summaries over the boxes:
    ``course_top_max``, ``course_yaw_absmax``, ``course_tilt_absmax`` (largest |roll| or |pitch|),
    ``course_spacing_min`` (smallest x distance between neighbouring boxes)."""
    cols: dict[str, float] = {}
    for i, b in enumerate(c.boxes):
        cols.update(
            {
                f"course_box{i}_x": b.x,
                f"course_box{i}_y": b.y,
                f"course_box{i}_top": b.top,
                f"course_box{i}_yaw": b.yaw / _DEG,
                f"course_box{i}_pitch": b.pitch / _DEG,
                f"course_box{i}_roll": b.roll / _DEG,
            }
        )
    cols["course_goal_x"] = c.goal_x
    cols["course_friction"] = c.friction
    if c.boxes:
        cols["course_top_max"] = max(b.top for b in c.boxes)
        cols["course_yaw_absmax"] = max(abs(b.yaw) for b in c.boxes) / _DEG
        cols["course_tilt_absmax"] = max(max(abs(b.roll), abs(b.pitch)) for b in c.boxes) / _DEG
        xs = sorted(b.x for b in c.boxes)
        cols["course_spacing_min"] = min((b - a for a, b in zip(xs, xs[1:])), default=float("nan"))
    return cols


def _check_resting(where: str, b: Box) -> None:
    """A box must sit in the ground: every corner of its bottom face at or below z = 0 (so no foot
    finds a gap under a tilted box's raised side)."""
    corners = np.array([[sx, sy, -1.0] for sx in (-1, 1) for sy in (-1, 1)]) * b.half_size
    z = (corners @ b.rotation.T + b.center)[:, 2]
    if z.max() > 1e-9:
        raise CourseError(
            f"{where}: with this tilt a corner of its bottom lifts {z.max():.3f} m off the ground; "
            "make depth larger or the tilt smaller"
        )


def parse_course(doc: Mapping[str, Any], *, default_name: str = "course", where: str = "course") -> CourseSpec:
    """Validate a parsed course table (a file's document, or a study's inline [course] table)."""
    if not isinstance(doc, Mapping):
        raise CourseError(f"{where}: expected a table of course fields, got {doc!r}")
    for k in doc:
        if k not in COURSE_KEYS:
            raise CourseError(
                f"{where}.{k}: unknown key; allowed: " + "; ".join(f"{a} ({b})" for a, b in COURSE_KEYS.items())
            )
    name = doc.get("name", default_name)
    if not isinstance(name, str) or not name or not all(c.isalnum() or c in "_.-" for c in name):
        raise CourseError(f"{where}.name: {name!r} must be letters, digits, '_', '.', '-'")
    description = doc.get("description", "")
    if not isinstance(description, str):
        raise CourseError(f"{where}.description: expected a string")
    if ("goal_x" in doc) == ("goal_after_last" in doc):
        raise CourseError(
            f"{where}: give exactly one of goal_x (a number in (0, 200] m) and goal_after_last "
            "(in [0, 50] m past the last box)"
        )
    goal_x = _value(f"{where}.goal_x", doc["goal_x"], 0.01, 200.0, "m") if "goal_x" in doc else None
    after = (
        _value(f"{where}.goal_after_last", doc["goal_after_last"], 0.0, 50.0, "m") if "goal_after_last" in doc else None
    )
    friction = _value(f"{where}.friction", doc.get("friction", 1.0), *BOX_FIELDS["friction"][:2])
    ground = doc.get("ground", {})
    if not isinstance(ground, Mapping) or set(ground) - {"friction"}:
        raise CourseError(f"{where}.ground: expected a table with only 'friction', got {ground!r}")
    ground_friction = (
        _value(f"{where}.ground.friction", ground["friction"], *BOX_FIELDS["friction"][:2])
        if "friction" in ground
        else None
    )
    boxes = doc.get("boxes", [])
    if not isinstance(boxes, list) or not all(isinstance(b, Mapping) for b in boxes):
        raise CourseError(f"{where}.boxes: expected an array of tables [[boxes]]")
    if len(boxes) > MAX_BOXES:
        raise CourseError(f"{where}.boxes: {len(boxes)} boxes, allowed at most {MAX_BOXES}")
    specs = [_parse_box(f"{where}.boxes[{i}]", b, i) for i, b in enumerate(boxes)]
    if after is not None and not specs:
        raise CourseError(f"{where}.goal_after_last: the course has no boxes; give goal_x")
    spec = CourseSpec(name, tuple(specs), goal_x, after, friction, ground_friction, description)
    spec.nominal()  # the midpoints must make a valid course too (resting boxes)
    return spec


def _parse_box(where: str, b: Mapping[str, Any], i: int) -> BoxSpec:
    allowed = set(BOX_FIELDS) | {"size"}
    for k in b:
        if k not in allowed:
            raise CourseError(f"{where}.{k}: unknown key; allowed: " + ", ".join(sorted(allowed)))
    b = dict(b)
    if "size" in b:
        if "length" in b or "width" in b:
            raise CourseError(f"{where}.size: give size = [length, width] or length/width, not both")
        s = b.pop("size")
        if not isinstance(s, list) or len(s) != 2:
            raise CourseError(f"{where}.size: expected [length, width] in m, got {s!r}")
        b["length"], b["width"] = s
    if ("x" in b) == ("spacing" in b) or ("spacing" in b and i == 0):
        raise CourseError(
            f"{where}: give exactly one of x and spacing (spacing: x past the previous box's x; not for the first box)"
        )
    if "top" not in b:
        raise CourseError(f"{where}.top: missing; expected {_rule(*BOX_FIELDS['top'][:3])}")
    vals = {k: _value(f"{where}.{k}", v, *BOX_FIELDS[k][:3]) for k, v in b.items()}
    return BoxSpec(**{**BOX_DEFAULTS, **vals})


def read_course_file(path: str | Path) -> CourseSpec:
    """Read and validate a course TOML file (its name defaults to the file's stem)."""
    path = Path(path)
    if not path.is_file():
        raise CourseError(f"course file {str(path)!r}: not found")
    try:
        doc = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as e:
        raise CourseError(f"{path}: not valid TOML: {e}") from None
    try:
        return parse_course(doc, default_name=path.stem)
    except CourseError as e:
        raise CourseError(f"{path}: {e}") from None


def builtin_names() -> tuple[str, ...]:
    """The built-in courses: the course files shipped in this package."""
    return tuple(sorted(p.stem for p in BUILTIN_DIR.glob("*.toml")))


def load_spec(course: str | Path | Mapping | CourseSpec | Course) -> CourseSpec:
    """A `CourseSpec` from a built-in name, a path to a course file, a parsed table, or a spec."""
    if isinstance(course, CourseSpec):
        return course
    if isinstance(course, Course):
        raise CourseError("load_spec: got a concrete Course; use it directly")
    if isinstance(course, Mapping):
        return parse_course(course)
    if isinstance(course, (str, Path)):
        s = str(course)
        if s in builtin_names():
            return read_course_file(BUILTIN_DIR / f"{s}.toml")
        if s.endswith(".toml") or Path(s).is_file():
            return read_course_file(s)
        raise CourseError(f"course {s!r}: unknown; allowed: {', '.join(builtin_names())} or a course file (*.toml)")
    raise CourseError(f"course: expected a name, a course file path or a table, got {course!r}")


def spec_table(spec: CourseSpec) -> dict[str, Any]:
    """The spec as a TOML/JSON-able table that `parse_course` reads back to the same spec."""

    def out(v):
        return {"uniform": [v.lo, v.hi]} if isinstance(v, Uniform) else v

    doc: dict[str, Any] = {"name": spec.name}
    if spec.description:
        doc["description"] = spec.description
    doc["goal_x" if spec.goal_x is not None else "goal_after_last"] = out(
        spec.goal_x if spec.goal_x is not None else spec.goal_after_last
    )
    doc["friction"] = out(spec.friction)
    if spec.ground_friction is not None:
        doc["ground"] = {"friction": out(spec.ground_friction)}
    doc["boxes"] = [{f: out(getattr(b, f)) for f in BOX_FIELDS if getattr(b, f) is not None} for b in spec.boxes]
    return doc


def course(c: str | Path | Mapping | CourseSpec | Course) -> Course:
    """The concrete course of a built-in name, a course file, a table or a spec without ranges."""
    if isinstance(c, Course):
        return c
    spec = load_spec(c)
    if spec.is_random:
        raise CourseError(f"course {spec.name!r}: has ranges; draw a course per trial (CourseSpec.draw)")
    return spec.nominal()


def terrain(c: Course | str, dtype=None) -> Terrain:
    """Arrays of a course, or of a built-in course's name or a course file, for
    `terrain_height_normal` (dtype: JAX's default float unless given)."""
    return course_terrain(c if isinstance(c, Course) else course(c), dtype)
