"""The package's layers, checked from the imports.

``fdi`` (the math) imports nothing of ``fdi.fmi``, ``fdi.studies`` or ``fdi.cli``;
``fdi.fmi`` nothing of ``fdi.studies`` or ``fdi.cli``; nothing but ``fdi.cli``
itself (and ``fdi.__main__``) imports ``fdi.cli``.  An import inside a function
is allowed only for an optional dependency or a measured start-up cost, and says
so in a ``# lazy: <reason>`` comment on its line.
"""

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "fdi"

#: layer -> the layers it may import from
ALLOWED = {"core": {"core"}, "fmi": {"core", "fmi"}, "studies": {"core", "fmi", "studies"},
           "cli": {"core", "fmi", "studies", "cli"}, "main": {"core", "cli"}}


def layer(module):
    parts = module.split(".")
    if parts[0] != "fdi":
        return None
    if len(parts) > 1 and parts[1] in ("fmi", "studies", "cli"):
        return parts[1]
    if module == "fdi.__main__":
        return "main"
    return "core"


def module_name(path, root=PACKAGE):
    rel = path.relative_to(root.parent).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _resolve(module, is_package, node):
    """The absolute names an import node brings in."""
    if isinstance(node, ast.Import):
        return [a.name for a in node.names]
    if node.level == 0:
        return [node.module]
    base = module.split(".")
    if not is_package:
        base = base[:-1]
    base = base[:len(base) - (node.level - 1)]
    target = ".".join(base + ([node.module] if node.module else []))
    if node.module:
        return [target]
    return [f"{target}.{a.name}" for a in node.names]


def violations(sources):
    """Every broken layer rule in ``{module name: (source text, is_package)}``, as one line each."""
    out = []
    for module, (text, is_package) in sorted(sources.items()):
        lines = text.splitlines()
        tree = ast.parse(text)
        mine = layer(module)
        in_function = set()
        for fn in ast.walk(tree):
            if isinstance(fn, (ast.FunctionDef, ast.AsyncFunctionDef)):
                in_function.update(id(n) for n in ast.walk(fn) if isinstance(n, (ast.Import, ast.ImportFrom)))
        for node in ast.walk(tree):
            if not isinstance(node, (ast.Import, ast.ImportFrom)):
                continue
            for target in _resolve(module, is_package, node):
                theirs = layer(target)
                if theirs is not None and theirs not in ALLOWED[mine]:
                    out.append(f"{module}:{node.lineno}: the {mine} layer imports {target} ({theirs} layer)")
            if id(node) in in_function and "# lazy:" not in lines[node.lineno - 1]:
                out.append(f"{module}:{node.lineno}: import inside a function without a '# lazy: <reason>' comment")
    return out


def package_sources(root=PACKAGE):
    return {module_name(p, root): (p.read_text(), p.name == "__init__.py") for p in root.rglob("*.py")}


def test_the_package_keeps_its_layers():
    assert violations(package_sources()) == []


def test_every_layer_is_a_package_of_its_own():
    for sub in ("fmi", "studies", "cli"):
        assert (PACKAGE / sub / "__init__.py").is_file()


@pytest.mark.parametrize("module,text,expected", [
    ("fdi.design", "from .fmi.master import CoSimulation\n", "the core layer imports fdi.fmi.master (fmi layer)"),
    ("fdi.model", "import fdi.studies.report\n", "the core layer imports fdi.studies.report (studies layer)"),
    ("fdi.fmi.ssp", "from ..studies import cosim\n", "the fmi layer imports fdi.studies (studies layer)"),
    ("fdi.fmi.ssp", "from ..cli._options import CLIError\n", "imports fdi.cli._options (cli layer)"),
    ("fdi.studies.demo", "from ..cli import main\n", "the studies layer imports fdi.cli (cli layer)"),
    ("fdi.simulation", "def f():\n    import scipy\n", "import inside a function without"),
])
def test_a_broken_rule_is_reported(module, text, expected):
    sources = package_sources()
    sources[module] = (text, False)
    found = violations(sources)
    assert len(found) == 1 and expected in found[0], found


def test_a_lazy_import_with_its_reason_is_allowed():
    sources = package_sources()
    sources["fdi.simulation"] = ("def f():\n    import scipy  # lazy: measured start-up cost\n", False)
    assert violations(sources) == []
