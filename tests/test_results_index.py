"""The generated results index matches the results files, and the documentation's relative links resolve."""

from __future__ import annotations

import functools
import glob
import os
import re

from benchmarks import results_index

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
LINK = re.compile(r"\]\(([^)\s]+)\)")


@functools.cache
def built() -> str:
    return results_index.build_index()


def test_index_is_up_to_date():
    with open(os.path.join(results_index.RESULTS, results_index.INDEX)) as f:
        committed = f.read()
    assert committed == built(), "run: python benchmarks/results_index.py"


def test_index_names_every_results_file():
    text = built()
    for path in glob.glob(os.path.join(results_index.RESULTS, "*.json")):
        assert f"## [{os.path.basename(path)}]" in text


def test_relative_links_resolve():
    pages = [os.path.join(ROOT, "README.md"), *glob.glob(os.path.join(ROOT, "docs", "*.md")),
             os.path.join(results_index.RESULTS, results_index.INDEX)]
    broken = []
    for page in pages:
        with open(page) as f:
            text = f.read()
        for target in LINK.findall(text):
            if re.match(r"[a-z]+:", target) or target.startswith("#"):
                continue
            path = os.path.normpath(os.path.join(os.path.dirname(page), target.split("#")[0]))
            if not os.path.exists(path):
                broken.append(f"{os.path.relpath(page, ROOT)} -> {target}")
    assert not broken, broken


PLACEHOLDERS = {
    "None": re.compile(r"\bNone\b"),
    "nan": re.compile(r"\b(nan|NaN|inf)\b"),
    "an empty field before a colon": re.compile(r"(^|[^\S\n])[:;,]|[,(]\s*[,:;)]"),
    "empty brackets or code": re.compile(r"\(\s*\)|\[\s*\]|``"),
}


def test_index_has_no_empty_fields():
    """Every headline is filled from its file's fields: none renders a field it lacks as nothing, None or nan."""
    found = []
    for section in built().split("\n## ")[1:]:
        name = section.split("]", 1)[0].lstrip("[")
        for line in section.splitlines()[1:]:
            for what, pattern in PLACEHOLDERS.items():
                if pattern.search(line):
                    found.append(f"{name}: {what}: {line.strip()}")
    assert not found, found
