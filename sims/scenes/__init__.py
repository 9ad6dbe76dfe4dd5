"""Courses (flat ground, the pallet course, or any course file) as data, their exact terrain, and
their MJCF.

    from sims.scenes import course, load_spec, terrain, terrain_height, terrain_height_normal
    c = course("pallets")                        # a built-in name, a course file path or a table
    t = terrain(c)                               # arrays, pass into jit
    h, n = terrain_height_normal(t, xy)          # xy (..., 2) -> (...,), (..., 3)
    h = terrain_height(t, xy)                    # height only, fused (for many points)
    top = terrain_height(dilate(t, 0.02), xy)    # the highest terrain within 2 cm of each point
    c.goal_x                                     # goal line [m]
    spec = load_spec("my_course.toml")           # values or per-trial ranges
    drawn, columns = spec.draw(seed)             # one trial's course and its drawn values

The built-in courses are the course files ``sims/scenes/<name>.toml``; the format is in
``sweeps/README.md``. ``python -m sims.scenes COURSE`` prints a course's MJCF.
"""

from sims.scenes.course_file import (
    BOX_FIELDS,
    CourseError,
    CourseSpec,
    Uniform,
    builtin_names,
    course,
    COURSE_SUMMARY_LABELS,
    course_columns,
    load_spec,
    parse_course,
    read_course_file,
    spec_table,
    terrain,
)
from sims.scenes.courses import (
    Box,
    Course,
    Terrain,
    dilate,
    scene_xml,
    terrain_arrays,
    terrain_height,
    terrain_height_normal,
)

COURSES: dict[str, Course] = {name: course(name) for name in builtin_names()}

__all__ = [
    "BOX_FIELDS",
    "COURSES",
    "Box",
    "Course",
    "CourseError",
    "CourseSpec",
    "Terrain",
    "Uniform",
    "builtin_names",
    "course",
    "COURSE_SUMMARY_LABELS",
    "course_columns",
    "dilate",
    "load_spec",
    "parse_course",
    "read_course_file",
    "scene_xml",
    "spec_table",
    "terrain",
    "terrain_arrays",
    "terrain_height",
    "terrain_height_normal",
]
