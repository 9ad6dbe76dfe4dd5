"""Course scenes (flat ground, the pallet course) as data, their exact terrain, and their MJCF.

    from sims.scenes import course, terrain, terrain_height, terrain_height_normal
    t = terrain("pallets")                       # arrays, pass into jit
    h, n = terrain_height_normal(t, xy)          # xy (..., 2) -> (...,), (..., 3)
    h = terrain_height(t, xy)                    # height only, fused (for many points)
    top = terrain_height(dilate(t, 0.02), xy)    # the highest terrain within 2 cm of each point
    course("pallets").goal_x                     # goal line [m]

Regenerate the stored XML after editing the course data: ``python -m sims.scenes``.
"""

from sims.scenes.courses import (
    COURSES,
    Box,
    Course,
    Terrain,
    course,
    dilate,
    scene_xml,
    terrain,
    terrain_height,
    terrain_height_normal,
    write_scenes,
)

__all__ = [
    "COURSES",
    "Box",
    "Course",
    "Terrain",
    "course",
    "dilate",
    "scene_xml",
    "terrain",
    "terrain_height",
    "terrain_height_normal",
    "write_scenes",
]
