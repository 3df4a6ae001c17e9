"""The package maps: every module of a package is named in its ``__init__`` docstring."""

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _unnamed(package: str) -> list[str]:
    folder = ROOT / package
    doc = ast.get_docstring(ast.parse((folder / "__init__.py").read_text())) or ""
    modules = sorted(p.stem for p in folder.glob("*.py") if p.stem != "__init__")
    return [m for m in modules if f":mod:`{package}.{m}`" not in doc]


@pytest.mark.parametrize("package", ["expert", "evaluate"])
def test_every_module_is_named_in_its_package_docstring(package):
    assert _unnamed(package) == [], f"{package}/__init__.py's docstring does not name these modules"
