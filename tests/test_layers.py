"""The layer rule: tao/ and effects/ import and run with bpy and mathutils unavailable."""
import pathlib
import subprocess
import sys

ROOT = pathlib.Path(__file__).resolve().parents[1]


def test_pure_packages_import_without_bpy():
    code = f"""
import sys, importlib, importlib.util, pkgutil
sys.modules['bpy'] = None
sys.modules['mathutils'] = None
root = {str(ROOT)!r}
spec = importlib.util.spec_from_file_location('motion_effects', root + '/__init__.py',
                                              submodule_search_locations=[root])
m = importlib.util.module_from_spec(spec); sys.modules['motion_effects'] = m; spec.loader.exec_module(m)
count = 0
for pkg in ('tao', 'effects'):
    p = importlib.import_module('motion_effects.' + pkg)
    for info in pkgutil.walk_packages(p.__path__, p.__name__ + '.'):
        importlib.import_module(info.name)
        count += 1
print('imported', count)
"""
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    assert "imported" in out.stdout


def test_no_bpy_import_statements_in_pure_packages():
    offenders = []
    for pkg in ("tao", "effects"):
        for path in (ROOT / pkg).rglob("*.py"):
            for line in path.read_text().splitlines():
                s = line.strip()
                if s.startswith(("import bpy", "from bpy", "import mathutils", "from mathutils")):
                    offenders.append(f"{path.relative_to(ROOT)}: {s}")
    assert not offenders, offenders


def _import_graph():
    """Imports between the package's modules: {module path: {imported module paths}}, paths relative
    to the repository root (tao/kernel/driver.py).  Imports inside functions count too: a lazy import
    that closes a cycle is still a cycle (it only moves the failure to run time)."""
    import ast
    files = {p.relative_to(ROOT).as_posix(): p for pkg in ("tao", "effects", "engine", "ui")
             for p in (ROOT / pkg).rglob("*.py")}
    files["__init__.py"] = ROOT / "__init__.py"

    def module_file(parts):
        for cand in ("/".join(parts) + ".py", "/".join(parts) + "/__init__.py"):
            if cand.lstrip("/") in files:
                return cand.lstrip("/")
        return None

    graph = {}
    for rel, path in files.items():
        package = rel.split("/")[:-1]
        edges = set()
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom) and node.level >= 1:
                base = package[:len(package) - (node.level - 1)]
                mod = base + (node.module.split(".") if node.module else [])
                targets = [module_file(mod + [a.name]) for a in node.names]
                if any(targets) and not node.module:
                    edges.update(t for t in targets if t)
                else:
                    edges.add(module_file(mod) or "?" + ".".join(mod))
        graph[rel] = edges
    return graph


def test_import_graph_follows_the_layers():
    """tao imports only tao; effects only tao and effects; ui not engine; engine may import all."""
    allowed = {"tao": {"tao"}, "effects": {"tao", "effects"}, "ui": {"tao", "effects", "ui"},
               "engine": {"tao", "effects", "ui", "engine"}}
    bad = []
    for src, targets in _import_graph().items():
        layer = src.split("/")[0]
        for dst in targets:
            assert not dst.startswith("?"), f"{src} imports {dst[1:]}, which is not a module of the package"
            if layer in allowed and dst.split("/")[0] not in allowed[layer] | {"__init__.py"}:
                bad.append(f"{src} -> {dst}")
    assert not bad, bad


def test_no_import_cycles():
    """No module imports itself through others (a cycle makes the import order matter and needs lazy
    imports or find_spec scaffolding to work at all)."""
    graph = _import_graph()
    cycles = []
    state = {}

    def visit(node, stack):
        state[node] = 1
        stack.append(node)
        for nxt in sorted(graph.get(node, ())):
            if state.get(nxt) == 1:
                cycles.append(stack[stack.index(nxt):] + [nxt])
            elif nxt not in state:
                visit(nxt, stack)
        stack.pop()
        state[node] = 2

    for node in sorted(graph):
        if node not in state:
            visit(node, [])
    assert not cycles, [" -> ".join(c) for c in cycles]
    # the graph is real: the engine reaches the kernel through the effects
    assert "tao/kernel/__init__.py" in graph["effects/render.py"]
    assert "engine/nodes.py" in graph["engine/depsgraph.py"]
