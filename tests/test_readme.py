"""The README's Python example runs as written, and every module, name and file that the README and the docs name
exists where they say."""

import ast
import glob
import importlib
import os
import re

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
PAGES = [os.path.join(ROOT, "README.md"), *sorted(glob.glob(os.path.join(ROOT, "docs", "*.md")))]


def readme_python() -> str:
    """The README's ```python block."""
    with open(os.path.join(ROOT, "README.md")) as f:
        text = f.read()
    blocks = re.findall(r"```python\n(.*?)```", text, re.S)
    assert len(blocks) == 1, "the README has one Python example"
    return blocks[0]


def test_readme_example_names_exist():
    """Its imports work and every attribute it reads of them exists (fast; the example itself runs below)."""
    tree = ast.parse(readme_python())
    env: dict = {}
    for node in tree.body:
        if isinstance(node, (ast.Import, ast.ImportFrom)):
            exec(compile(ast.Module([node], []), "README.md", "exec"), env)
    read = [n for n in ast.walk(tree) if isinstance(n, ast.Attribute) and isinstance(n.value, ast.Name)
            and n.value.id in env]
    assert read
    for n in read:
        assert hasattr(env[n.value.id], n.attr), f"{n.value.id}.{n.attr}"


@pytest.mark.slow
def test_readme_example_runs():
    env: dict = {}
    exec(compile(readme_python(), "README.md", "exec"), env)
    assert env["plan"].found and len(env["plans"]) == 64
    assert env["result"].reason


def _named(text: str) -> tuple[set[str], set[str]]:
    """Dotted names `gp3jax.x.y` and repository paths that a page writes in backticks."""
    spans = re.findall(r"`([^`\n]+)`", text)
    dotted, paths = set(), set()
    for s in spans:
        dotted |= set(re.findall(r"\b(gp3jax(?:\.[A-Za-z_]\w*)+)", s))
        paths |= set(re.findall(r"(?<![\w/.~-])((?:gp3jax|data_gen|benchmarks|tests)/[\w/.-]*\w)", s))
    return dotted, paths


def test_docs_name_modules_and_files_that_exist():
    missing = []
    for page in PAGES:
        with open(page) as f:
            dotted, paths = _named(f.read())
        where = os.path.relpath(page, ROOT)
        for path in sorted(paths):
            if re.search(r"/[A-Z]+(\.\w+)?$", path):  # a placeholder: NAME.json
                continue
            module = re.sub(r"\.\w+$", ".py", path)  # benchmarks/results_io.write_json
            if not any(glob.glob(os.path.join(ROOT, p)) for p in (path, path + "*", module)):
                missing.append(f"{where}: {path}")
        for name in sorted(dotted):
            parts = name.split(".")
            for k in range(len(parts), 0, -1):
                try:
                    obj = importlib.import_module(".".join(parts[:k]))
                except ImportError:
                    continue
                try:
                    for attr in parts[k:]:
                        obj = getattr(obj, attr)
                except AttributeError:
                    missing.append(f"{where}: {name}")
                break
    assert not missing, missing
