"""The import graph of gp3jax and data_gen, read from the source with `ast` (imports inside functions included):
every name is imported from the module that defines it, and, by stage, no import cycle and no import from a later
stage."""

import ast
import os

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
PACKAGES = ("gp3jax", "data_gen")
SURFACES = ("gp3jax", "gp3jax.nets")
"""The public API and the networks' package: the only modules whose names are others' (they re-export them)."""


def _modules() -> dict[str, str]:
    out = {}
    for pkg in PACKAGES:
        for folder, _, files in os.walk(os.path.join(ROOT, pkg)):
            for f in files:
                if f.endswith(".py"):
                    rel = os.path.relpath(os.path.join(folder, f), ROOT)[:-3].split(os.sep)
                    out[".".join(rel[:-1] if rel[-1] == "__init__" else rel)] = os.path.join(folder, f)
    return out


MODULES = _modules()


def _trees() -> dict[str, ast.Module]:
    out = {}
    for name, path in MODULES.items():
        with open(path) as f:
            out[name] = ast.parse(f.read(), path)
    return out


TREES = _trees()


def _module_level(tree: ast.Module) -> set[int]:
    """ids of the statements that run on import (the body, and the bodies of its if / try blocks)."""
    out, todo = set(), list(tree.body)
    while todo:
        n = todo.pop()
        out.add(id(n))
        if isinstance(n, (ast.If, ast.Try)):
            todo += n.body + n.orelse + getattr(n, "finalbody", []) + [s for h in getattr(n, "handlers", [])
                                                                      for s in h.body]
    return out


def imports(name: str) -> list[tuple[str, int, bool]]:
    """(imported module, line, inside a function) of every first-party import of module `name`: `from a import b`
    counts as an import of a.b where that is a module, else of a."""
    tree = TREES[name]
    top = _module_level(tree)
    out = []
    for n in ast.walk(tree):
        if isinstance(n, ast.Import):
            targets = [a.name for a in n.names]
        elif isinstance(n, ast.ImportFrom):
            assert n.level == 0, f"{name}:{n.lineno}: relative import"
            targets = [f"{n.module}.{a.name}" if f"{n.module}.{a.name}" in MODULES else n.module for a in n.names]
        else:
            continue
        for t in targets:
            if t.split(".")[0] in PACKAGES:
                while t not in MODULES:
                    t = t.rsplit(".", 1)[0]
                out.append((t, n.lineno, id(n) not in top))
    return out


def _defined(tree: ast.Module) -> set[str]:
    """Names a module binds itself (not by importing them)."""
    out = set()
    for n in ast.walk(tree):
        if isinstance(n, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
            out.add(n.name)
        elif isinstance(n, ast.Name) and isinstance(n.ctx, ast.Store):
            out.add(n.id)
    return out


DEFINED = {name: _defined(tree) for name, tree in TREES.items()}


def test_every_name_is_imported_from_its_home():
    """`from m import x` takes x from the module that defines it (or x is a submodule of m): no module but the
    public surfaces passes on another's names, and no caller reaches a name through one that does."""
    files = dict(MODULES)
    for folder in ("tests", "benchmarks"):
        for f in sorted(os.listdir(os.path.join(ROOT, folder))):
            if f.endswith(".py"):
                files[f"{folder}/{f}"] = os.path.join(ROOT, folder, f)
    wrong = []
    for where, path in files.items():
        tree = TREES.get(where) or ast.parse(open(path).read(), path)
        shown = os.path.relpath(path, ROOT)
        bound = {}  # name -> module, for names bound to a gp3jax module
        for n in ast.walk(tree):
            if isinstance(n, ast.Import):
                bound.update({a.asname: a.name for a in n.names if a.asname and a.name in MODULES})
            if not (isinstance(n, ast.ImportFrom) and n.module and n.module.split(".")[0] == "gp3jax"):
                continue
            for a in n.names:
                if f"{n.module}.{a.name}" in MODULES:
                    bound[a.asname or a.name] = f"{n.module}.{a.name}"
                elif n.module not in SURFACES and a.name not in DEFINED[n.module]:
                    wrong.append(f"{shown}:{n.lineno}: {a.name} is not defined in {n.module}")
        # module.attr, where the name is nothing but the module in this file
        other = {n.id for n in ast.walk(tree) if isinstance(n, ast.Name) and not isinstance(n.ctx, ast.Load)}
        other |= {n.arg for n in ast.walk(tree) if isinstance(n, ast.arg)}
        for n in ast.walk(tree):
            if isinstance(n, ast.Attribute) and isinstance(n.value, ast.Name) and n.value.id in bound:
                module = bound[n.value.id]
                if n.value.id in other or module in SURFACES:
                    continue
                if f"{module}.{n.attr}" not in MODULES and n.attr not in DEFINED[module]:
                    wrong.append(f"{shown}:{n.lineno}: {n.value.id}.{n.attr}: {n.attr} is not defined in {module}")
    assert not wrong, "\n".join(wrong)


FLOORS = {
    "gp3jax.types": 0, "gp3jax.runtime": 0,
    "gp3jax.world": 1,
    "gp3jax.perception": 2,
    "gp3jax.nets": 3, "gp3jax.execution": 3,
    "gp3jax.planning": 4, "data_gen": 4,
    "gp3jax.evaluation": 5, "gp3jax.training": 5,
    "gp3jax.viewer": 6,
    "gp3jax.cli": 7, "gp3jax": 7,
}
"""The stages in pipeline order. A module imports from its own stage (without a cycle) or from a stage on a lower
floor; stages on one floor are independent of each other. The viewer stands above evaluation: it replays episodes
with the closed loop."""

KNOWN_CYCLES: dict[frozenset, str] = {}
"""Cycles left to cut, each with why it is still there."""


def stage_of(module: str) -> str:
    parts = module.split(".")
    for k in range(len(parts), 0, -1):
        if ".".join(parts[:k]) in FLOORS:
            return ".".join(parts[:k])
    raise AssertionError(f"{module} is in no stage of FLOORS")


def graph() -> dict[str, set[str]]:
    return {m: {t for t, _, _ in imports(m) if t != m} for m in MODULES}


def cycles(g: dict[str, set[str]]) -> list[set[str]]:
    """The strongly connected components of more than one module (Tarjan)."""
    index, low, stack, on, out = {}, {}, [], set(), []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in sorted(g[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = set()
            while True:
                w = stack.pop()
                on.discard(w)
                comp.add(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(comp)

    for v in sorted(g):
        if v not in index:
            visit(v)
    return out


def test_every_module_has_a_stage():
    for m in MODULES:
        stage_of(m)


def test_no_import_cycle():
    found = [c for c in cycles(graph()) if frozenset(c) not in KNOWN_CYCLES]
    assert not found, found


def test_no_import_from_a_later_stage():
    backward = []
    for m in MODULES:
        for t, line, inner in imports(m):
            a, b = stage_of(m), stage_of(t)
            if a != b and FLOORS[b] >= FLOORS[a]:
                where = "in a function" if inner else "at module level"
                backward.append(f"{MODULES[m]}:{line}: {m} ({a}) imports {t} ({b}) {where}")
    assert not backward, "\n".join(backward)


def test_imports_inside_functions_say_why():
    """An import inside a function (an optional dependency, or start-up time) has a comment saying why: on its line
    or just above its group of imports. data_gen's are its own engineers' to review."""
    silent = []
    for m, tree in TREES.items():
        if not m.startswith("gp3jax"):
            continue
        with open(MODULES[m]) as f:
            lines = f.read().split("\n")
        top = _module_level(tree)
        for n in ast.walk(tree):
            if not isinstance(n, (ast.Import, ast.ImportFrom)) or id(n) in top:
                continue
            k = n.lineno - 1  # up through the imports of its group to a comment
            while "#" not in lines[k] and lines[k - 1].lstrip().startswith(("import ", "from ", "#")):
                k -= 1
            if "#" not in lines[k]:
                silent.append(f"{MODULES[m]}:{n.lineno}: {lines[n.lineno - 1].strip()}")
    assert not silent, "\n".join(silent)
