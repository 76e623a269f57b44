"""The reference site covers the package: every public name on a reference page, every page in the navigation.

`mkdocs build --strict` itself runs in `.ci/run` (it executes the notebooks, minutes); these checks
run with the tests.
"""

import re
from pathlib import Path

import shimmy_jax as sj

ROOT = Path(__file__).resolve().parent.parent
DOCS = ROOT / "docs"


def _public_names():
    return {n for n in vars(sj) if not n.startswith("_") and not isinstance(getattr(sj, n), type(sj))}


def test_every_public_name_has_a_reference_entry():
    documented = set()
    for page in (DOCS / "reference").glob("*.md"):
        documented |= set(re.findall(r"^::: shimmy_jax\.(\w+)\s*$", page.read_text(encoding="utf-8"), re.M))
    public = _public_names()
    assert public - documented == set(), "public names missing from docs/reference/*.md"
    assert documented - public == set(), "reference entries that are not public names"


def test_every_page_and_notebook_is_in_the_navigation():
    nav = (ROOT / "mkdocs.yml").read_text(encoding="utf-8")
    listed = set(re.findall(r":\s*(\S+\.(?:md|ipynb))\s*$", nav, re.M))
    pages = {p.relative_to(DOCS).as_posix() for p in DOCS.rglob("*.md")}
    notebooks = {f"notebooks/{p.name}" for p in (ROOT / "notebooks").glob("*.ipynb")}
    assert pages | notebooks == listed
