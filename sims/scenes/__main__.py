"""``python -m sims.scenes COURSE``: print the MJCF of a course (a built-in name or a course file;
with ranges, at their midpoints)."""

import sys

from sims.scenes import load_spec, scene_xml

if __name__ == "__main__":
    if len(sys.argv) != 2:
        sys.exit("usage: python -m sims.scenes COURSE (a built-in name or a course file *.toml)")
    print(scene_xml(load_spec(sys.argv[1]).nominal()), end="")
