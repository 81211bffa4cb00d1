"""The package's layering (STYLE.md, "Habits"): the estimation core imports numpy and the standard
library only, and never reaches up into the front end, the I/O or the command line.

Read from the sources with ``ast`` (no import is executed), so an import added inside a function
counts as well.
"""
from __future__ import annotations

import ast
import sys
from pathlib import Path

import pytest

PKG = Path(__file__).resolve().parents[1] / "emse3_cli"

#: the core: pure, batched math on typed data (pipeline stages 2-5 and the metrics)
CORE = ["types.py", "checks.py", "errors.py", "geometry", "stereo.py", "hypotheses.py", "select",
        "offset.py", "trajectory.py", "metrics"]
#: third-party packages the core may import
CORE_THIRD_PARTY = {"numpy", "scipy"}
#: the one named exception: the PnP peer of the registry *is* OpenCV's solver (imported inside
#: its functions, so importing the registry loads no OpenCV)
CORE_EXCEPTIONS = {"select/pnp.py": {"cv2"}}


def _core_files() -> list[Path]:
    out = []
    for name in CORE:
        p = PKG / name
        out += sorted(p.rglob("*.py")) if p.is_dir() else [p]
    return out


def _module_of(path: Path, pkg: Path = PKG) -> str:
    rel = path.relative_to(pkg.parent).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def _imports(path: Path, pkg: Path = PKG) -> list[str]:
    """Absolute names of every module ``path`` (a file of the package folder ``pkg``) imports,
    relative imports resolved."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    mod = _module_of(path, pkg)
    package = mod if path.name == "__init__.py" else mod.rpartition(".")[0]
    names = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names += [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[:len(base) - (node.level - 1)]
                names.append(".".join(base + ([node.module] if node.module else [])))
            elif node.module != "__future__":
                names.append(node.module)
    return names


def _in_core(name: str) -> bool:
    if not name.startswith("emse3_cli."):
        return False
    first = name.split(".")[1]
    return any(first == c.removesuffix(".py") for c in CORE)


def test_the_core_list_names_real_files():
    assert all((PKG / name).exists() for name in CORE)
    assert len(_core_files()) >= 15


@pytest.mark.parametrize("path", _core_files(), ids=lambda p: str(p.relative_to(PKG)))
def test_core_modules_import_numpy_and_the_core_only(path):
    bad = []
    for name in _imports(path):
        top = name.split(".")[0]
        if top == "emse3_cli":
            if not _in_core(name):
                bad.append(name)
        elif (top not in CORE_THIRD_PARTY and top not in sys.stdlib_module_names
              and top not in CORE_EXCEPTIONS.get(str(path.relative_to(PKG)), ())):
            bad.append(name)
    assert not bad, f"{path.relative_to(PKG)} imports {bad}: the core keeps to numpy and itself"


def test_the_check_would_catch_a_front_end_import(tmp_path):
    """The walker resolves relative imports and sees imports inside functions: a copy of a core
    module that reaches into the front end and imports cv2 in a function is caught."""
    src = (PKG / "select" / "em.py").read_text(encoding="utf-8")
    src += "\n\ndef _x():\n    import cv2\n    from ..features import extract_frame\n"
    fake = tmp_path / "emse3_cli" / "select" / "em.py"
    fake.parent.mkdir(parents=True)
    fake.write_text(src, encoding="utf-8")
    names = _imports(fake, tmp_path / "emse3_cli")
    assert "cv2" in names and "emse3_cli.features" in names
    assert "emse3_cli.geometry" in names and "emse3_cli.select.config" in names
    assert not _in_core("emse3_cli.features") and _in_core("emse3_cli.select.em")
