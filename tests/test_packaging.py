"""The wheel ships every subpackage: pyproject's explicit package list (needed for the
factors/ and datasets/ mapping) must name each folder that has an __init__.py."""

from __future__ import annotations

import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_every_subpackage_is_in_the_wheel() -> None:
    setuptools = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    listed = set(setuptools["packages"])
    dirs = {"rfgraph": ROOT / "rfgraph"}
    dirs.update({name: ROOT / path for name, path in setuptools["package-dir"].items()})
    found = set()
    for name, base in dirs.items():
        for init in base.rglob("__init__.py"):
            rel = init.parent.relative_to(base).parts
            found.add(".".join((name, *rel)))
    assert found - listed == set()
