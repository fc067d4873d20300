"""The compiled sources of the package and their digest (pure: no numba, no package imports).

tao/_numba.py names numba's cache by this digest; tools/build_extension.py loads this file on its own
(without importing numba) to name the numba cache it ships.
"""
from __future__ import annotations

import os


def compiled_sources(root: str | None = None) -> list[str]:
    """The package's compiled sources, as paths relative to root: every .py under tao/ and effects/
    that holds compiled code (mentions `njit`), and every package module those import, transitively.
    A compiled function freezes the globals it reads (constants such as soa.CROSS_SAMPLE) and inlines
    what it calls, so a change in any of these can leave a cached function stale; the other modules
    (effects/render.py, need.py, the node graph ...) are plain Python and never reach cached code."""
    import ast
    root = root or os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    texts = {}
    for sub in ("tao", "effects"):
        for folder, dirs, files in os.walk(os.path.join(root, sub)):
            dirs[:] = sorted(d for d in dirs if d != "__pycache__")
            for name in sorted(files):
                if name.endswith(".py"):
                    path = os.path.join(folder, name)
                    with open(path, "rb") as fh:
                        texts[os.path.relpath(path, root).replace(os.sep, "/")] = fh.read()

    def module_file(parts: list) -> str | None:
        for cand in ("/".join(parts) + ".py", "/".join(parts) + "/__init__.py"):
            if cand in texts:
                return cand
        return None

    def imports(rel: str) -> set:
        package = rel.split("/")[:-1]           # tao/kernel/bands.py -> ["tao", "kernel"]
        out = set()
        try:
            tree = ast.parse(texts[rel])
        except SyntaxError:
            return set(texts)   # unparsable: depend on everything (the digest still changes with it)
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom) and node.level >= 1:
                if node.level - 1 > len(package):
                    continue            # above the package root
                base = package[:len(package) - (node.level - 1)]
                mod = base + (node.module.split(".") if node.module else [])
                for cand in [module_file(mod)] + [module_file(mod + [a.name]) for a in node.names]:
                    if cand is not None:
                        out.add(cand)
        return out

    todo = [rel for rel, text in texts.items() if b"njit" in text]
    seen = set(todo)
    while todo:
        for dep in imports(todo.pop()):
            if dep not in seen:
                seen.add(dep)
                todo.append(dep)
    return sorted(seen)


def source_digest(root: str | None = None, sources: list[str] | None = None) -> str:
    """16 hex digits of a SHA-256 over the package's compiled sources (compiled_sources: by relative
    path and content; `sources` when the caller has them already)."""
    import hashlib
    root = root or os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    h = hashlib.sha256()
    for rel in compiled_sources(root) if sources is None else sources:
        h.update(f"{rel}\0".encode())
        with open(os.path.join(root, rel), "rb") as fh:
            h.update(fh.read())
        h.update(b"\0")
    return h.hexdigest()[:16]
