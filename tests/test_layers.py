"""The layout is the architecture: imports run one way, down the layers of DESIGN.md 8."""

import ast
from pathlib import Path

import pytest

import kelvinnet

ROOT = Path(kelvinnet.__file__).parent

#: lower number = lower layer; a module may import only its own layer or lower ones.
RANK = {"solution": 0, "errors": 0, "export": 0, "cache": 0, "native": 0, "model": 1, "symbolic": 2,
        "assembly": 3, "solvers": 4,
        "solve": 5, "analysis": 6, "app": 7}


def _layer(parts: tuple[str, ...]) -> str | None:
    """The layer of the module ``kelvinnet.<parts>`` (``None`` for the package root)."""
    return parts[0] if parts else None


def _imports(mod: tuple[str, ...], text: str):
    """Absolute ``kelvinnet`` module paths that the module ``kelvinnet.<mod>`` with source
    ``text`` imports (at any depth, so function-level imports count too)."""
    package = mod[:-1]
    tree = ast.parse(text)
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom):
            if node.level:
                base = package[: len(package) - node.level + 1]
                target = base + tuple(node.module.split(".")) if node.module else base
                names = [target + (a.name,) for a in node.names] if not node.module else [target]
            elif node.module and node.module.split(".")[0] == "kelvinnet":
                names = [tuple(node.module.split(".")[1:])]
            else:
                continue
            for n in names:
                yield node.lineno, n
        elif isinstance(node, ast.Import):
            for a in node.names:
                if a.name.split(".")[0] == "kelvinnet":
                    yield node.lineno, tuple(a.name.split(".")[1:])


MODULES = sorted(p for p in ROOT.rglob("*.py"))


def test_every_layer_folder_says_what_it_owns():
    for layer in ("model", "symbolic", "assembly", "solvers", "solvers/sundials", "analysis", "app"):
        doc = ast.get_docstring(ast.parse((ROOT / layer / "__init__.py").read_text()))
        assert doc and len(doc) > 40, f"kelvinnet/{layer}/__init__.py needs a docstring"


@pytest.mark.parametrize("path", MODULES, ids=lambda p: str(p.relative_to(ROOT)))
def test_no_module_imports_a_layer_above_its_own(path):
    mod = path.relative_to(ROOT).with_suffix("").parts
    if mod == ("__init__",):
        return  # the public face re-exports every layer
    own = RANK[_layer(mod)]
    for line, target in _imports(mod, path.read_text()):
        layer = _layer(target)
        if layer is None or layer == "__init__":
            raise AssertionError(f"{path.name}:{line} imports the package root")
        assert RANK[layer] <= own, (f"kelvinnet/{'/'.join(mod)}.py:{line} imports "
                                    f"kelvinnet.{'.'.join(target)} from a higher layer")


def test_the_walker_sees_an_upward_import():
    """The check itself can fail: a model module importing the solvers is resolved."""
    found = [t for _, t in _imports(("model", "probe"), "from ..solvers import ida\n"
                                    "def f():\n    from kelvinnet.app import cli\n")]
    assert found == [("solvers",), ("app",)]
    assert RANK["solvers"] > RANK["model"] and RANK["app"] > RANK["model"]
