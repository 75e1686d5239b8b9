"""The import rule of the package layers, checked on the real imports of every module.

Layers (``docs/architecture.md``)::

    cli  ->  services  ->  runtime / inference / features  ->  root (hexfault.*)

- ``hexfault.method`` (the offline method) is imported only by ``hexfault.cli`` and the
  simulator (and by ``benchmarks/``, which is not part of the package);
- ``features`` imports only the root; ``inference`` and ``runtime`` import ``features`` and
  the root; ``method`` imports ``features``, ``inference`` and the root;
- a service imports runtime, inference, features and the root, never another service;
- nothing imports ``hexfault.cli`` but entry points: a ``__main__`` module or the body of an
  ``if __name__ == "__main__":`` block (they only hand ``sys.argv`` to ``hexfault.cli.main``);
- no import cycle between modules.

Every import counts: at the top of a module or inside a function (lazy), ``import x`` and
``from x import y``, relative or absolute, and string imports (a module that calls
``importlib.import_module`` is taken to import every hexfault module whose name it spells out,
as ``hexfault.cli.COMMANDS`` does).
"""

from __future__ import annotations

import ast
import re
from collections.abc import Iterator
from pathlib import Path

import pytest
from support import REPO

ROOT_PACKAGE = "hexfault"
# Every folder of services/ is a service (a new one is covered without editing this file).
SERVICES: tuple[str, ...] = tuple(
    sorted(p.parent.name for p in (REPO / "services").glob("*/__init__.py"))
)
SUBPACKAGES: tuple[str, ...] = ("features", "diagnosis", "method", "inference", "runtime",
                                 "cli")

# layer -> the layers it may import (besides itself)
ALLOWED: dict[str, frozenset[str]] = {
    "root": frozenset(),
    "features": frozenset({"root"}),
    "diagnosis": frozenset({"features", "root"}),
    "inference": frozenset({"features", "root"}),
    "runtime": frozenset({"features", "root"}),
    "method": frozenset({"diagnosis", "features", "inference", "root"}),
    "service": frozenset({"runtime", "diagnosis", "inference", "features", "root"}),
    "simulator": frozenset({"runtime", "diagnosis", "inference", "features", "method", "root"}),
    "cli": frozenset({"service", "simulator", "runtime", "diagnosis", "inference", "features",
                      "method", "root"}),
}


def module_files(repo: Path) -> Iterator[tuple[str, Path]]:
    """``(module name, file)`` of every module of the package, as ``pyproject.toml`` maps the
    folders: ``shared/`` is ``hexfault``, ``services/<name>/`` is ``hexfault.<name>``."""
    roots = [(ROOT_PACKAGE, repo / "shared")]
    roots += [(f"{ROOT_PACKAGE}.{s}", repo / "services" / s) for s in SERVICES]
    for package, folder in roots:
        for path in sorted(folder.rglob("*.py")):
            rel = path.relative_to(folder).with_suffix("")
            parts = [p for p in rel.parts if p != "__init__"]
            yield ".".join([package, *parts]), path


def collect(repo: Path) -> dict[str, tuple[str, bool]]:
    """``{module: (source, is_package)}`` for every module under ``repo``."""
    return {name: (path.read_text(), path.name == "__init__.py")
            for name, path in module_files(repo)}


def layer_of(module: str) -> str:
    """The layer a module belongs to (see :data:`ALLOWED`)."""
    parts = module.split(".")
    if len(parts) == 1 or parts[1] not in (*SUBPACKAGES, *SERVICES):
        return "root"
    if parts[1] in SUBPACKAGES:
        return parts[1]
    return "simulator" if parts[1] == "simulator" else "service"


def _is_main_block(node: ast.AST) -> bool:
    if not isinstance(node, ast.If):
        return False
    t = node.test
    return (isinstance(t, ast.Compare) and isinstance(t.left, ast.Name)
            and t.left.id == "__name__" and len(t.comparators) == 1
            and isinstance(t.comparators[0], ast.Constant)
            and t.comparators[0].value == "__main__")


def _resolve(module: str, is_package: bool, node: ast.ImportFrom) -> str:
    if not node.level:
        return node.module or ""
    base = module.split(".")
    if not is_package:
        base = base[:-1]
    base = base[: len(base) - node.level + 1]
    return ".".join(base + ([node.module] if node.module else []))


def imports_of(module: str, source: str, is_package: bool,
               known: set[str]) -> list[tuple[str, int, bool]]:
    """``(imported hexfault module, line, in an entry point)`` for every import in ``source``.

    ``from a import b`` imports ``a.b`` when that is a module, else ``a``.
    """
    tree = ast.parse(source)
    entry_lines: set[int] = set()
    for node in ast.walk(tree):
        if _is_main_block(node):
            entry_lines.update(range(node.lineno, (node.end_lineno or node.lineno) + 1))
    whole_is_entry = module.rsplit(".", 1)[-1] == "__main__"
    found: list[tuple[str, int, bool]] = []

    def add(target: str, line: int) -> None:
        if target == ROOT_PACKAGE or target.startswith(ROOT_PACKAGE + "."):
            found.append((target, line, whole_is_entry or line in entry_lines))

    dynamic = False
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                add(alias.name, node.lineno)
        elif isinstance(node, ast.ImportFrom):
            base = _resolve(module, is_package, node)
            for alias in node.names:
                sub = f"{base}.{alias.name}"
                add(sub if sub in known else base, node.lineno)
        elif isinstance(node, ast.Call):
            func = node.func
            name = func.attr if isinstance(func, ast.Attribute) else getattr(func, "id", "")
            if name in ("import_module", "__import__"):
                dynamic = True
    if dynamic:  # string imports: every known module name spelled out in the source
        for node in ast.walk(tree):
            if isinstance(node, ast.Constant) and node.value in known:
                add(str(node.value), node.lineno)
    return found


def violations(modules: dict[str, tuple[str, bool]]) -> list[str]:
    """Every breach of the import rule among ``modules``, as readable lines."""
    known = set(modules)
    problems: list[str] = []
    graph: dict[str, set[str]] = {m: set() for m in modules}
    for module, (source, is_package) in sorted(modules.items()):
        src_layer = layer_of(module)
        for target, line, entry in imports_of(module, source, is_package, known):
            if target == module or entry:
                continue  # entry points hand argv to hexfault.cli.main: not part of the graph
            if target in graph:
                graph[module].add(target)
            dst_layer = layer_of(target)
            where = f"{module}:{line} imports {target}"
            if dst_layer == "cli" and src_layer != "cli":
                problems.append(f"{where}: only entry points may import hexfault.cli")
                continue
            if src_layer in ("service", "simulator") and dst_layer in ("service", "simulator"):
                if target.split(".")[1] != module.split(".")[1]:
                    problems.append(f"{where}: a service must not import another service")
                continue
            if dst_layer != src_layer and dst_layer not in ALLOWED[src_layer]:
                problems.append(f"{where}: layer {src_layer} may not import layer {dst_layer}")
    problems += [f"import cycle: {' -> '.join(c)}" for c in _cycles(graph)]
    return problems


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """One representative cycle per strongly connected component with more than one module
    (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    out: list[list[str]] = []
    counter = [0]

    def visit(v: str) -> None:
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp) + [sorted(comp)[0]])

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


# ------------------------------------------------------------------------------------- tests
def test_the_walker_maps_the_folders_as_the_install_does() -> None:
    """``pyproject.toml`` installs exactly the packages the walker reads."""
    text = (REPO / "pyproject.toml").read_text()
    mapped = set(re.findall(r'"hexfault\.(\w+)" = "services/(\w+)"', text))
    assert mapped == {(s, s) for s in SERVICES}
    packages = set(re.findall(r'"(hexfault(?:\.\w+)?)"', text.split("packages = [", 1)[1]
                              .split("]", 1)[0]))
    expected = {ROOT_PACKAGE} | {f"hexfault.{p}" for p in (*SUBPACKAGES, *SERVICES)}
    assert packages == expected
    # A new folder of shared/ needs a place in the layers (ALLOWED) before it can pass.
    folders = {p.parent.name for p in (REPO / "shared").glob("*/__init__.py")}
    assert folders == set(SUBPACKAGES), "give the new subpackage a layer in ALLOWED"


def test_the_package_keeps_the_import_rule() -> None:
    modules = collect(REPO)
    assert len(modules) > 60, "the walker found too few modules: is the layout mapped right?"
    assert violations(modules) == []


def test_every_module_is_walked_with_lazy_and_string_imports() -> None:
    """The walker sees what it must: a lazy import inside a function, and the dispatcher's
    string imports of every subcommand module."""
    modules = collect(REPO)
    known = set(modules)
    cli = imports_of("hexfault.cli", *modules["hexfault.cli"], known)
    targets = {t for t, _, _ in cli}
    assert {"hexfault.cli.up", "hexfault.stage1.cli", "hexfault.recorder.cli"} <= targets
    featurizer = imports_of("hexfault.featurizer.main", *modules["hexfault.featurizer.main"],
                            known)
    assert "hexfault.runtime.mavlink" in {t for t, _, _ in featurizer}  # lazy, in a function


def _probe_tree(tmp_path: Path, files: dict[str, str]) -> dict[str, tuple[str, bool]]:
    """The real package plus temporary modules written into a copy-free overlay tree."""
    for rel, text in files.items():
        path = tmp_path / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)
    return {**collect(REPO), **collect(tmp_path)}


@pytest.mark.parametrize(
    ("files", "expected"),
    [
        ({"shared/runtime/_probe.py": "from hexfault.method import dataset\n"},
         "hexfault.runtime._probe:1 imports hexfault.method.dataset: layer runtime may not "
         "import layer method"),
        ({"services/stage1/_probe.py": "def f():\n    import hexfault.featurizer.main\n"},
         "hexfault.stage1._probe:2 imports hexfault.featurizer.main: a service must not "
         "import another service"),
        ({"shared/features/_probe.py":
          "import importlib\nNAME = 'hexfault.cli.up'\nimportlib.import_module(NAME)\n"},
         "hexfault.features._probe:2 imports hexfault.cli.up: only entry points may import "
         "hexfault.cli"),
        ({"shared/features/_probe.py": "from .. import runtime\n"},
         "hexfault.features._probe:1 imports hexfault.runtime: layer features may not import "
         "layer runtime"),
        ({"shared/runtime/_a.py": "from hexfault.runtime import _b\n",
          "shared/runtime/_b.py": "def f():\n    from hexfault.runtime import _a\n"},
         "import cycle: hexfault.runtime._a -> hexfault.runtime._b -> hexfault.runtime._a"),
    ],
)
def test_the_rule_test_fails_on_a_forbidden_import(tmp_path: Path, files: dict[str, str],
                                                   expected: str) -> None:
    """A temporary module with a forbidden import is caught, with a message that names it."""
    assert violations(_probe_tree(tmp_path, files)) == [expected]


def test_entry_points_may_call_the_cli(tmp_path: Path) -> None:
    files = {
        "services/stage2/_probe.py":
            'if __name__ == "__main__":\n    from hexfault.cli import main\n    main([])\n',
        "services/stage2/__main__.py": "from hexfault.cli import main\nmain(['stage2'])\n",
    }
    assert violations(_probe_tree(tmp_path, files)) == []


@pytest.mark.parametrize(
    "package",
    [ROOT_PACKAGE] + [f"hexfault.{p}" for p in (*SUBPACKAGES, *SERVICES) if p != "cli"],
)
def test_every_public_name_of_a_subpackage_resolves(package: str) -> None:
    import importlib

    module = importlib.import_module(package)
    assert module.__all__, package
    for name in module.__all__:
        assert getattr(module, name) is not None, f"{package}.{name}"
    with pytest.raises(AttributeError, match="no attribute 'nope'"):
        module.nope  # noqa: B018


def test_subpackages_import_their_modules_only_when_used() -> None:
    """``from hexfault.runtime import keys`` (what a stage-1 process does) loads neither the
    MCAP reader nor pymavlink; asking for the reader loads it."""
    import subprocess
    import sys

    code = (
        "import sys\n"
        "from hexfault.runtime import keys\n"
        "assert 'mcap' not in sys.modules and 'pymavlink' not in sys.modules, 'eager'\n"
        "import hexfault.runtime as r\n"
        "r.iter_file\n"
        "assert 'mcap' in sys.modules\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=60)
    assert out.returncode == 0, out.stderr
