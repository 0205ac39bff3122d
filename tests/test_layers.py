"""The package layers, enforced from the import graph (docs/architecture.md).

Every ``import`` in ``src/handtool`` counts, at module level and inside
functions alike. A module may import from its own package, from a lower
layer, or from a package of its own layer that does not import it back; it
may not import from a higher layer, nor another package's private module
(``handtool.pkg._mod``) or private name: what packages share is public, or
lives in a private module of the base layer (``handtool._name``).
"""

from __future__ import annotations

import ast
import textwrap
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[1] / "src"

#: The layers, lowest first. "" is the ``handtool`` package itself; every
#: top-level private module (``handtool._name``) belongs to the base layer.
LAYERS: tuple[frozenset[str], ...] = (
    frozenset({"", "exceptions", "timeseries", "dataset", "rotations"}),
    frozenset({"hand", "devices", "metrics"}),
    frozenset({"calibration", "preprocessing", "estimators", "datasets"}),
    frozenset({"recording", "alignment", "streaming", "teleop", "model_selection"}),
    frozenset({"report"}),
    frozenset({"cli"}),
)

# Known violations, each to be removed by open work (none now); delete an entry when its
# import is gone (an entry that no longer matches anything is reported by
# test_allowed_violations_are_still_needed as a skip, never a failure).
ALLOWED: frozenset[tuple[str, str]] = frozenset()


@dataclass(frozen=True)
class Import:
    """One import statement: who imports what, and where."""

    module: str  # importing module, e.g. "handtool.alignment._dataset"
    target: str  # imported module, e.g. "handtool.dataset"
    name: str | None  # the name taken from it (``from target import name``)
    line: int
    in_function: bool


def _module_name(path: Path, root: Path) -> tuple[str, str]:
    """(module, package it resolves relative imports against)."""
    parts = list(path.relative_to(root).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
        return ".".join(parts), ".".join(parts)
    return ".".join(parts), ".".join(parts[:-1])


def imports(root: Path, top: str = "handtool") -> Iterator[Import]:
    """Every import of ``top`` in the tree under ``root``, resolved to absolute names."""
    for path in sorted((root / top).rglob("*.py")):
        module, package = _module_name(path, root)
        tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
        functions = [
            n
            for n in ast.walk(tree)
            if isinstance(n, ast.FunctionDef | ast.AsyncFunctionDef | ast.Lambda)
        ]
        inside = {id(n) for f in functions for n in ast.walk(f) if n is not f}
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom):
                if node.level:
                    base = package.split(".")
                    base = base[: len(base) - (node.level - 1)]
                    target = ".".join(base + ([node.module] if node.module else []))
                else:
                    target = node.module or ""
                if target.split(".")[0] != top:
                    continue
                for alias in node.names:
                    yield Import(
                        module, target, alias.name, node.lineno, id(node) in inside
                    )
            elif isinstance(node, ast.Import):
                for alias in node.names:
                    if alias.name.split(".")[0] == top:
                        yield Import(
                            module, alias.name, None, node.lineno, id(node) in inside
                        )


def package_of(module: str) -> str:
    """The top-level package of a module; "" for ``handtool`` and its base modules."""
    parts = module.split(".")
    if len(parts) == 1 or parts[1].startswith("_"):
        return ""
    return parts[1]


def layer_of(package: str) -> int:
    for k, members in enumerate(LAYERS):
        if package in members:
            return k
    raise KeyError(package)


def _private(module: str) -> bool:
    return any(part.startswith("_") for part in module.split(".")[2:])


def violations(root: Path, top: str = "handtool") -> list[str]:
    """Backward imports, another package's private imports, unplaced packages."""
    found = []
    edges: dict[str, set[str]] = {}
    for imp in imports(root, top):
        # ``from handtool.pkg import mod`` imports handtool.pkg.mod when mod is one.
        target = imp.target
        if (imp.name and (root / Path(*target.split("."), imp.name)).exists()) or (
            imp.name and (root / Path(*target.split("."), f"{imp.name}.py")).exists()
        ):
            target = f"{target}.{imp.name}"
        src, dst = package_of(imp.module), package_of(target)
        where = (
            f"{imp.module}:{imp.line}{' (in a function)' if imp.in_function else ''}"
        )
        if src == dst or (imp.module == top and imp.in_function):
            # The package root is the facade: ``handtool.save_model`` imports
            # its owner on first use (a module ``__getattr__``), so that
            # ``import handtool`` (which every import runs) stays light.
            continue
        try:
            lo, hi = layer_of(src), layer_of(dst)
        except KeyError as err:
            found.append(f"{where}: package {err.args[0]!r} is in no layer")
            continue
        edges.setdefault(src, set()).add(dst)
        if (imp.module, target) in ALLOWED or any(
            (imp.module, a) in ALLOWED for a in _parents(target)
        ):
            continue
        if hi > lo:
            found.append(
                f"{where} imports {target} (layer {hi}) from layer {lo}: a backward import"
            )
        if _private(target) and package_of(target) != "":
            found.append(f"{where} imports {target}, another package's private module")
        elif imp.name and imp.name.startswith("_") and package_of(target) != "":
            found.append(
                f"{where} imports {imp.name} from {target}, another package's private name"
            )
    # Packages of one layer may use each other, but never in a circle.
    same = {
        a: {b for b in targets if layer_of(b) == layer_of(a)}
        for a, targets in edges.items()
    }
    for a, targets in same.items():
        for b in targets:
            if a in _reachable(same, b):
                found.append(f"packages {a!r} and {b!r} of one layer import each other")
    return sorted(set(found))


def _parents(module: str) -> list[str]:
    parts = module.split(".")
    return [".".join(parts[:k]) for k in range(2, len(parts) + 1)]


def _reachable(edges: dict[str, set[str]], start: str) -> set[str]:
    seen, todo = set(), [start]
    while todo:
        for nxt in edges.get(todo.pop(), ()):
            if nxt not in seen:
                seen.add(nxt)
                todo.append(nxt)
    return seen


def test_every_import_respects_the_layers():
    assert violations(SRC) == []


def test_every_package_has_a_layer():
    packages = {
        p.name if p.is_dir() else p.stem
        for p in (SRC / "handtool").iterdir()
        if (p.is_dir() and (p / "__init__.py").exists())
        or (p.suffix == ".py" and not p.stem.startswith("_"))
    }
    placed = set().union(*LAYERS)
    assert packages - placed == set()
    assert placed - packages - {""} == set()


def test_allowed_violations_are_still_needed():
    # The allow-list only shrinks: an entry whose import is gone is reported
    # (as a skip, so that whoever removes the import is not failed by it).
    used = {
        (imp.module, target)
        for imp in imports(SRC)
        for target in _parents(imp.target)
        + ([f"{imp.target}.{imp.name}"] if imp.name else [])
    }
    stale = sorted(ALLOWED - used)
    if stale:
        pytest.skip(f"remove from ALLOWED in tests/test_layers.py: {stale!r}")


def _tree(tmp_path: Path, files: dict[str, str]) -> Path:
    for name, text in files.items():
        path = tmp_path / name
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(textwrap.dedent(text), encoding="utf-8")
    return tmp_path


def _fake_handtool(tmp_path: Path, **extra: str) -> Path:
    files = {
        "handtool/__init__.py": "",
        "handtool/dataset.py": "X = 1\n",
        "handtool/hand/__init__.py": "from ._model import HandModel\n",
        "handtool/hand/_model.py": "from ..dataset import X\nHandModel = X\n",
        "handtool/cli/__init__.py": "from ..hand import HandModel\n",
    }
    files.update(extra)
    return _tree(tmp_path, files)


def test_a_clean_tree_passes(tmp_path):
    assert violations(_fake_handtool(tmp_path)) == []


@pytest.mark.parametrize(
    "source",
    [
        "from ..cli import main\n",
        "import handtool.cli\n",
        "def f():\n    from handtool.cli import main\n    return main\n",
        "class A:\n    def m(self):\n        from .. import cli\n        return cli\n",
    ],
    ids=["relative", "absolute", "in-function", "in-method"],
)
def test_a_backward_import_fails(tmp_path, source):
    root = _fake_handtool(tmp_path, **{"handtool/hand/_late.py": source})
    found = violations(root)
    assert len(found) == 1 and "backward import" in found[0], found
    assert found[0].startswith("handtool.hand._late:")


def test_another_packages_private_module_fails(tmp_path):
    root = _fake_handtool(
        tmp_path, **{"handtool/cli/_run.py": "from ..hand._model import HandModel\n"}
    )
    assert any("private module" in v for v in violations(root))


def test_a_circle_within_a_layer_fails(tmp_path):
    root = _fake_handtool(
        tmp_path,
        **{
            "handtool/devices/__init__.py": "from ..metrics import M\nD = 1\n",
            "handtool/metrics.py": "def f():\n    from .devices import D\n    return D\nM = 1\n",
        },
    )
    assert any("import each other" in v for v in violations(root))


def test_the_package_root_may_import_lazily_but_not_eagerly(tmp_path):
    lazy = "def __getattr__(name):\n    from . import cli\n    return cli\n"
    assert violations(_fake_handtool(tmp_path, **{"handtool/__init__.py": lazy})) == []
    root = _fake_handtool(tmp_path, **{"handtool/__init__.py": "from . import cli\n"})
    assert any("backward import" in v for v in violations(root))


def test_a_package_without_a_layer_fails(tmp_path):
    root = _fake_handtool(
        tmp_path,
        **{
            "handtool/plugins/__init__.py": "from ..hand import HandModel\n",
        },
    )
    assert any("'plugins' is in no layer" in v for v in violations(root))
