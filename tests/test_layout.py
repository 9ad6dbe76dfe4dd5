"""The package's architecture as rules a change can break: layers import one way, no module uses
another module's underscore names, no source file grows past about 500 lines nor a solver or loop
function past 80, and the sweep format's settings table is the schema's."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SOURCES = sorted([*(ROOT / "jaxsmpc").rglob("*.py"), *(ROOT / "sims").rglob("*.py")])

# Lower layers never import higher ones: solvers < physics < controller < evaluator < commands.
LAYERS = [
    ("jaxsmpc.linalg", "jaxsmpc.validation", "jaxsmpc.presets", "jaxsmpc.qp", "jaxsmpc.mpc", "sims"),
    ("jaxsmpc.physics",),
    ("jaxsmpc.control",),
    ("jaxsmpc.evaluator",),
    ("jaxsmpc.cli", "jaxsmpc.bench", "jaxsmpc.__main__"),
]


def module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def layer(mod: str) -> int | None:
    for i, prefixes in enumerate(LAYERS):
        if any(mod == p or mod.startswith(p + ".") for p in prefixes):
            return i
    return None


def imports(tree: ast.AST):
    """(imported module, names, node) of every import statement of a module, nested ones included."""
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for a in node.names:
                yield a.name, [], node
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            yield node.module, [a.name for a in node.names], node


def package_of(mod: str) -> str:
    return mod.rsplit(".", 1)[0] if "." in mod else mod


@pytest.mark.parametrize("path", SOURCES, ids=lambda p: str(p.relative_to(ROOT)))
def test_layers_import_one_way(path):
    me = module_name(path)
    mine = layer(me)
    tree = ast.parse(path.read_text())
    for mod, names, node in imports(tree):
        for target in [mod] + [f"{mod}.{n}" for n in names]:
            theirs = layer(target)
            if mine is not None and theirs is not None and not target.startswith("jaxsmpc.bench"):
                assert theirs <= mine, f"{me} (layer {mine}) imports {target} (layer {theirs}), line {node.lineno}"


@pytest.mark.parametrize("path", SOURCES, ids=lambda p: str(p.relative_to(ROOT)))
def test_no_module_uses_another_modules_underscore_names(path):
    me = module_name(path)
    tree = ast.parse(path.read_text())
    aliases = {}  # local name -> module it stands for
    for mod, names, node in imports(tree):
        if not mod.startswith(("jaxsmpc", "sims")):
            continue
        if isinstance(node, ast.Import):
            for a in node.names:
                aliases[a.asname or a.name.split(".")[0]] = a.name
            continue
        for a in node.names:
            private = a.name.startswith("_") and not a.name.startswith("__")
            private_mod = any(p.startswith("_") and not p.startswith("__") for p in mod.split("."))
            # a package may use its own private modules and names (jaxsmpc.qp uses jaxsmpc.qp._types)
            inside = me == mod or me.startswith(package_of(mod) + ".") or me == package_of(mod)
            assert inside or not (private or private_mod), f"{me} imports {a.name} from {mod} (line {node.lineno})"
            aliases[a.asname or a.name] = f"{mod}.{a.name}"
    for node in ast.walk(tree):
        if isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name) and node.value.id in aliases:
            if node.attr.startswith("_") and not node.attr.startswith("__"):
                raise AssertionError(f"{me} uses {aliases[node.value.id]}.{node.attr} (line {node.lineno})")


@pytest.mark.parametrize("path", SOURCES, ids=lambda p: str(p.relative_to(ROOT)))
def test_source_files_stay_small(path):
    n = len(path.read_text().splitlines())
    assert n <= 520, f"{path.relative_to(ROOT)} has {n} lines; split it by what its parts are"


def test_solver_and_loop_functions_stay_short():
    """No function of the QP solver or the closed loop is longer than 80 lines: a longer one is
    several steps that read better as functions of their own."""
    long = []
    for path in [*(ROOT / "jaxsmpc" / "qp").rglob("*.py"), *(ROOT / "jaxsmpc" / "control").rglob("*.py")]:
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)) and node.end_lineno - node.lineno + 1 > 80:
                long.append(
                    f"{path.relative_to(ROOT)}:{node.lineno} {node.name} ({node.end_lineno - node.lineno + 1} lines)"
                )
    assert not long, long


def test_sweep_format_lists_the_schemas_settings():
    from jaxsmpc.evaluator.schema import markdown_table

    text = (ROOT / "sweeps" / "README.md").read_text()
    assert markdown_table() in text, "sweeps/README.md's settings table differs from schema.markdown_table()"


def test_no_command_prints_mjx_warp_import_messages():
    # MJX's Warp backend prints two "Failed to import ..." lines when Warp is absent (jaxsmpc/_quiet.py)
    import subprocess
    import sys

    code = "import jaxsmpc.physics.sim"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    assert "Failed to import" not in out.stdout + out.stderr


def _import_graph() -> dict[str, set[str]]:
    """module -> the project modules it imports (nested imports included). ``from pkg import name``
    counts as importing ``pkg.name`` where that is a module, else ``pkg``; an import of one's own
    enclosing package (a package re-exporting its parts) is not an edge."""
    names = {module_name(p): p for p in SOURCES}
    graph = {}
    for me, path in names.items():
        out = set()
        for mod, imported, _ in imports(ast.parse(path.read_text())):
            for target in [f"{mod}.{n}" for n in imported if f"{mod}.{n}" in names] or [mod]:
                if target in names and target != me and not me.startswith(target + "."):
                    out.add(target)
        graph[me] = out
    return graph


def test_no_import_cycles():
    """No two modules import each other, directly or through others, also not from inside a
    function (Tarjan's strongly connected components of the import graph are single modules)."""
    graph = _import_graph()
    index, low, stack, on, cycles = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in graph[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                cycles.append(sorted(comp))

    for v in graph:
        if v not in index:
            visit(v)
    assert not cycles, f"import cycles: {cycles}"


def test_reading_a_study_or_a_report_loads_no_simulator():
    """The settings schema, the results, the statistics and the report (tables and figures) import
    neither MuJoCo nor the closed loop (`jaxsmpc report` and study validation stay light)."""
    import subprocess
    import sys

    code = (
        "import sys\n"
        "import jaxsmpc.evaluator.schema, jaxsmpc.evaluator.results, jaxsmpc.evaluator.stats\n"
        "import jaxsmpc.evaluator.report, jaxsmpc.evaluator.plots, jaxsmpc.cli.report\n"
        "print(sorted(m for m in sys.modules if m == 'mujoco' or m.startswith(('mujoco.', 'jaxsmpc.control', "
        "'jaxsmpc.physics'))))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, check=True)
    assert out.stdout.strip() == "[]", out.stdout
