"""HyQ's visual meshes for rendering: which mesh each link carries, and the converter that made them.

The four meshes in ``meshes/`` (trunk, hip assembly, upper leg, lower leg; binary STL, metres,
in the link frames of ``hyq_no_sensors.urdf``) are converted from the COLLADA files of the PyPI
package example-robot-data 6.0.0 (``robots/hyq_description/meshes``, upstream
iit-DLSLab/hyq-description, Apache-2.0; see ``meshes/README.md``). They serve only the render
model of `jaxsmpc.physics.render`; the simulation model (`hyq.xml`) never loads them.

Regenerate them with ``python -m sims.hyq.visual WHEEL`` (WHEEL: the downloaded
``example_robot_data-6.0.0-*.whl``, e.g. from ``pip download --no-deps example-robot-data==6.0.0``).
"""

from __future__ import annotations

import importlib.resources
import pathlib
import struct
import sys
import xml.etree.ElementTree as ET
import zipfile

import numpy as np

from sims.hyq import constants as C

MESHES = ("trunk", "hipassembly", "upperleg", "lowerleg")
_SOURCES = {
    "trunk": "trunk/trunk.dae",
    "hipassembly": "leg/hipassembly.dae",
    "upperleg": "leg/upperleg.dae",
    "lowerleg": "leg/lowerleg.dae",
}
_WHEEL_DIR = "cmeel.prefix/share/example-robot-data/robots/hyq_description/meshes/"

# The URDF's <visual> of each link: (mesh, roll about x [rad] of the visual origin). Every origin
# has xyz = 0 and only a roll of 0 or π (hyq_no_sensors.urdf; tests/test_render.py checks it).
_PI = 3.14159265359
_ROLLS = {"LF": (0.0, 0.0, 0.0), "RF": (_PI, 0.0, 0.0), "LH": (_PI, _PI, 0.0), "RH": (0.0, _PI, 0.0)}
VISUALS: dict[str, tuple[str, float]] = {
    C.TRUNK_BODY: ("trunk", 0.0),
    **{
        body: (mesh, roll)
        for leg in C.LEGS
        for body, mesh, roll in zip(C.LEG_BODIES[leg], MESHES[1:], _ROLLS[leg], strict=True)
    },
}


def mesh_path(name: str) -> pathlib.Path:
    """Path of the shipped STL of mesh ``name`` (one of `MESHES`)."""
    if name not in MESHES:
        raise ValueError(f"mesh {name!r}: unknown; allowed: {', '.join(MESHES)}")
    return pathlib.Path(str(importlib.resources.files("sims") / "hyq" / "meshes" / f"{name}.stl"))


def _floats(text: str | None) -> np.ndarray:
    return np.array((text or "").split(), dtype=float)


def collada_triangles(xml: bytes) -> np.ndarray:
    """The triangles (n, 3, 3) of a COLLADA 1.4 document, in metres and in the document's root
    frame: every <instance_geometry> of the visual scene with its nodes' <matrix> transforms, the
    <unit> scale applied, polygons fanned into triangles, and the winding reversed under a
    mirroring transform so that the faces keep pointing outwards. Only what HyQ's files use is read
    (<polylist>/<triangles> with VERTEX inputs, <matrix> nodes, Z_UP)."""
    ns = {"c": "http://www.collada.org/2005/11/COLLADASchema"}
    root = ET.fromstring(xml)
    unit = root.find("c:asset/c:unit", ns)
    scale = float(unit.get("meter", "1")) if unit is not None else 1.0
    up = root.find("c:asset/c:up_axis", ns)
    if up is not None and up.text.strip() != "Z_UP":
        raise ValueError(f"COLLADA up_axis {up.text.strip()}: only Z_UP is handled")
    geoms = {g.get("id"): g for g in root.iterfind("c:library_geometries/c:geometry", ns)}
    out = []

    def walk(node, parent):
        m = parent
        for mat in node.findall("c:matrix", ns):
            m = m @ _floats(mat.text).reshape(4, 4)
        for inst in node.findall("c:instance_geometry", ns):
            out.append(_geometry_triangles(geoms[inst.get("url").lstrip("#")], ns, m))
        for child in node.findall("c:node", ns):
            walk(child, m)

    for scene in root.iterfind("c:library_visual_scenes/c:visual_scene", ns):
        for node in scene.findall("c:node", ns):
            walk(node, np.eye(4))
    if not out:
        raise ValueError("COLLADA document without geometry instances")
    return scale * np.concatenate(out)


def _geometry_triangles(geom, ns, m: np.ndarray) -> np.ndarray:
    mesh = geom.find("c:mesh", ns)
    sources = {s.get("id"): _floats(s.find("c:float_array", ns).text) for s in mesh.findall("c:source", ns)}
    verts = mesh.find("c:vertices", ns)
    pos_id = next(i.get("source") for i in verts.findall("c:input", ns) if i.get("semantic") == "POSITION")
    pos = sources[pos_id.lstrip("#")].reshape(-1, 3)
    pos = pos @ m[:3, :3].T + m[:3, 3]
    mirror = np.linalg.det(m[:3, :3]) < 0
    tris = []
    for prim in [*mesh.findall("c:polylist", ns), *mesh.findall("c:triangles", ns)]:
        inputs = prim.findall("c:input", ns)
        stride = 1 + max(int(i.get("offset", 0)) for i in inputs)
        voff = next(int(i.get("offset", 0)) for i in inputs if i.get("semantic") == "VERTEX")
        idx = _floats(prim.find("c:p", ns).text).astype(int).reshape(-1, stride)[:, voff]
        vc = prim.find("c:vcount", ns)
        counts = _floats(vc.text).astype(int) if vc is not None else np.full(len(idx) // 3, 3)
        start = 0
        for n in counts:  # fan triangulation of each polygon
            poly = idx[start : start + n]
            start += n
            for k in range(1, n - 1):
                t = (poly[0], poly[k + 1], poly[k]) if mirror else (poly[0], poly[k], poly[k + 1])
                tris.append(t)
    return pos[np.array(tris, int)]


def write_stl(path: str | pathlib.Path, triangles: np.ndarray, header: str = "") -> None:
    """Write triangles (n, 3, 3) as a binary STL (float32, facet normals from the winding)."""
    t = np.asarray(triangles, np.float64)
    n = np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0])
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-30)
    rec = np.zeros(len(t), dtype=[("n", "<f4", 3), ("v", "<f4", (3, 3)), ("a", "<u2")])
    rec["n"], rec["v"] = n, t
    with open(path, "wb") as f:
        f.write(header.encode()[:80].ljust(80, b" "))
        f.write(struct.pack("<I", len(t)))
        f.write(rec.tobytes())


def read_stl(path: str | pathlib.Path) -> np.ndarray:
    """Triangles (n, 3, 3) of a binary STL."""
    data = pathlib.Path(path).read_bytes()
    (n,) = struct.unpack("<I", data[80:84])
    rec = np.frombuffer(data[84 : 84 + 50 * n], dtype=[("n", "<f4", 3), ("v", "<f4", (3, 3)), ("a", "<u2")])
    return rec["v"].astype(np.float64)


def convert_wheel(wheel: str | pathlib.Path, out: str | pathlib.Path | None = None) -> dict[str, int]:
    """Convert the four HyQ meshes of an example-robot-data wheel to STL in ``out`` (default: this
    package's ``meshes/``); returns the triangle count of each."""
    out = pathlib.Path(out) if out else mesh_path("trunk").parent
    out.mkdir(parents=True, exist_ok=True)
    counts = {}
    with zipfile.ZipFile(wheel) as z:
        for name in MESHES:
            tris = collada_triangles(z.read(_WHEEL_DIR + _SOURCES[name]))
            write_stl(out / f"{name}.stl", tris, f"HyQ {name}, from example-robot-data hyq_description (Apache-2.0)")
            counts[name] = len(tris)
    return counts


if __name__ == "__main__":
    if len(sys.argv) != 2:
        raise SystemExit("usage: python -m sims.hyq.visual EXAMPLE_ROBOT_DATA_WHEEL")
    for k, v in convert_wheel(sys.argv[1]).items():
        print(f"{k}: {v} triangles")
