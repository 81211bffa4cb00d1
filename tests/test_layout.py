"""The package's layering (STYLE.md, "Habits"): the estimation core imports numpy and the standard
library only, and never reaches up into the front end, the I/O or the command line.

Read from the sources with ``ast`` (no import is executed), so an import added inside a function
counts as well.
"""
from __future__ import annotations

import ast
import re
import sys
from pathlib import Path

import pytest

PKG = Path(__file__).resolve().parents[1] / "emse3_cli"

#: the core: pure, batched math on typed data (pipeline stages 2-5 and the metrics)
CORE = ["types.py", "checks.py", "errors.py", "chi2.py", "geometry", "stereo.py", "hypotheses.py", "select",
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


# --- the house (issue 29): floors, no circles, small modules, every module named in README -------

#: floors, lowest first: a module may import its own floor and the floors below, never above.
#: A package's modules share its floor; the lazy ``__init__`` facade is outside the house.
FLOORS = [
    ["types", "checks", "errors", "chi2", "config", "allocator", "interrupts", "geometry"],
    ["stereo", "hypotheses", "select", "offset", "trajectory", "metrics"],
    ["features", "io", "render", "plots", "cluster"],
    ["pipeline"],
    ["synth", "compare"],
    ["jobs"],
    ["api"],
    ["commands"],
    ["cli", "__main__"],
]
FLOOR = {room: i for i, rooms in enumerate(FLOORS) for room in rooms}
FACADE = PKG / "__init__.py"


def _room(module: str) -> str | None:
    """The top-level room of an absolute module name inside the package, else None."""
    parts = module.split(".")
    return parts[1] if parts[0] == "emse3_cli" and len(parts) > 1 else None


def _package_files() -> list[Path]:
    return [p for p in sorted(PKG.rglob("*.py")) if p != FACADE]


def _targets(path: Path, files: set[str]) -> set[str]:
    """The package modules ``path`` imports: ``from pkg import mod`` is the module ``pkg.mod``
    where that is a file, the package's ``__init__`` otherwise."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    mod = _module_of(path)
    package = mod if path.name == "__init__.py" else mod.rpartition(".")[0]
    out = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[:len(base) - (node.level - 1)]
                src = ".".join(base + ([node.module] if node.module else []))
            else:
                src = node.module or ""
            for a in node.names:
                sub = f"{src}.{a.name}"
                out.add(sub if sub in files else src)
    return {t for t in out if t in files and t != mod}


def _module_graph() -> dict[str, set[str]]:
    """module -> the package modules it imports."""
    files = {_module_of(p): p for p in _package_files()}
    return {mod: _targets(path, set(files)) for mod, path in files.items()}


def _circles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components of more than one module (Tarjan, iterative)."""
    index, low, on, stack, out, counter = {}, {}, set(), [], [], [0]
    for root in graph:
        if root in index:
            continue
        work = [(root, iter(sorted(graph[root])))]
        index[root] = low[root] = counter[0]; counter[0] += 1
        stack.append(root); on.add(root)
        while work:
            v, it = work[-1]
            w = next(it, None)
            if w is None:
                work.pop()
                if work:
                    low[work[-1][0]] = min(low[work[-1][0]], low[v])
                if low[v] == index[v]:
                    comp = []
                    while True:
                        x = stack.pop(); on.discard(x); comp.append(x)
                        if x == v:
                            break
                    if len(comp) > 1:
                        out.append(sorted(comp))
            elif w not in index:
                index[w] = low[w] = counter[0]; counter[0] += 1
                stack.append(w); on.add(w)
                work.append((w, iter(sorted(graph.get(w, ())))))
            elif w in on:
                low[v] = min(low[v], index[w])
    return out


def test_every_room_has_a_floor():
    rooms = {p.relative_to(PKG).parts[0].removesuffix(".py") for p in _package_files()}
    assert rooms <= set(FLOOR), f"rooms without a floor: {sorted(rooms - set(FLOOR))}"


def test_no_import_runs_back_up():
    bad = []
    for path in _package_files():
        mine = _room(_module_of(path))
        for name in _imports(path):
            other = _room(name)
            if other in FLOOR and mine in FLOOR and FLOOR[other] > FLOOR[mine]:
                bad.append(f"{path.relative_to(PKG)} -> {name}")
    assert not bad, "imports that run back up: " + "; ".join(bad)


def test_no_import_circle():
    assert _circles(_module_graph()) == []


def test_the_circle_check_would_catch_one():
    assert _circles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert _circles({"a": {"b"}, "b": set()}) == []


def test_no_module_is_a_giant():
    big = {str(p.relative_to(PKG)): n for p in _package_files()
           if (n := len(p.read_text(encoding="utf-8").splitlines())) > 450}
    assert not big, f"modules over 450 lines: {big}"


def test_commands_are_thin():
    """Every module that defines a click command: parse, call one job, print."""
    fat = {p.name: n for p in sorted((PKG / "commands").glob("*.py"))
           if "@click.command" in (text := p.read_text(encoding="utf-8"))
           and (n := len(text.splitlines())) > 150}
    assert not fat, f"command modules over 150 lines: {fat}"


def test_no_library_module_imports_click():
    bad = [str(p.relative_to(PKG)) for p in _package_files()
           if _room(_module_of(p)) not in ("commands", "cli", "__main__")
           and "click" in {n.split(".")[0] for n in _imports(p)}]
    assert not bad, f"click outside commands/ and cli.py: {bad}"


def test_the_readme_layout_names_every_module():
    readme = (PKG.parent / "README.md").read_text(encoding="utf-8")
    section = readme.split("## Layout", 1)[1].split("\n## ", 1)[0]
    missing = []
    for p in sorted(PKG.rglob("*.py")):
        rel = p.relative_to(PKG)
        if rel.name == "__init__.py" and len(rel.parts) > 1:
            continue                                 # a package is named by its folder
        name = rel.name if len(rel.parts) == 1 else rel.name.removesuffix(".py")
        folder = f"{rel.parts[0]}/" if len(rel.parts) > 1 else None
        if name not in section or (folder and folder not in section):
            missing.append(str(rel))
    assert not missing, f"README's Layout section does not name: {missing}"


def test_the_readme_layout_names_only_real_modules():
    readme = (PKG.parent / "README.md").read_text(encoding="utf-8")
    section = readme.split("## Layout", 1)[1].split("\n## ", 1)[0]
    named = re.findall(r"^  ([\w/]+(?:\.py|/))\s", section, flags=re.M)
    assert len(named) > 40
    gone = [n for n in named if not (PKG / n).exists()]
    assert not gone, f"README's Layout section names what is not in emse3_cli/: {gone}"
