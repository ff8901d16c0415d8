"""What the platform records is named in one place, and no module reaches into another's privates (issue 29).

- Every MLflow tag name the platform writes or reads is a constant of ``gcpi/platform/tags.py``: no other
  module of ``gcpi/platform`` spells one out in a string (a tag dict's key, a filter string, a built prefix).
- No module of ``gcpi`` uses another module's ``_private`` name (``ledger._paged(...)``): what another
  module needs is public.
- The platform's modules import one another without a circle, function-level (lazy) imports included: a
  lazy import that only breaks a circle at import time still ties the two modules together.
- No function outside a class sets an object's ``_private`` attribute (``sweep._source = src`` on a frozen,
  validated config): what an object holds privately, only its own class's methods set.

Both read the source with ``ast``, so comments and docstrings (prose about ``gcpi.kind``) do not count.
"""

from __future__ import annotations

import ast
import graphlib
import re
from pathlib import Path

GCPI = Path(__file__).parents[1] / "gcpi"
PLATFORM = GCPI / "platform"
TAGS = PLATFORM / "tags.py"

MODULES = {p.stem for p in GCPI.glob("*.py")} | {p.parent.name for p in GCPI.glob("*/__init__.py")}
"""The top-level modules and packages of gcpi (``platform``, ``phases``, ``_published``, ``ownership``, ...):
``gcpi.<one of them>`` is a module path, not a tag."""
TAG_NAME = re.compile(r"(?<![\w-])gcpi\.(?:([a-z][a-z0-9_]*)|$)")
"""``gcpi.<lowercase word>``, or ``gcpi.`` ending a literal (a tag name built from a prefix, ``f"gcpi.{k}"``)."""

def _relative(path: Path) -> str:
    return path.relative_to(GCPI.parent).as_posix()


def _docstrings(tree: ast.AST) -> set[int]:
    """The ids of the string constants that are a statement of their own: a module's, class' or function's
    docstring, or an attribute's (the string under a constant). Prose, not a string the code uses."""
    return {id(node.value) for node in ast.walk(tree)
            if isinstance(node, ast.Expr) and isinstance(node.value, ast.Constant)
            and isinstance(node.value.value, str)}


def _tag_literals(path: Path) -> list[str]:
    """``file:line: 'literal'`` for each string literal (or literal part of an f-string) of ``path`` that holds
    a tag name."""
    tree = ast.parse(path.read_text(), filename=str(path))
    prose = _docstrings(tree)
    found = []
    for node in ast.walk(tree):
        if not (isinstance(node, ast.Constant) and isinstance(node.value, str)) or id(node) in prose:
            continue
        for line in node.value.splitlines() or [node.value]:
            for match in TAG_NAME.finditer(line):
                if match.group(1) not in MODULES:
                    found.append((node.lineno, f"{_relative(path)}:{node.lineno}: {node.value!r}"))
    return [hit for _, hit in sorted(found)]


def test_tag_names_are_spelled_only_in_the_tags_module():
    sources = sorted(p for p in PLATFORM.rglob("*.py") if p != TAGS)
    assert sources, PLATFORM
    found = [hit for path in sources for hit in _tag_literals(path)]
    assert not found, ("tag names spelled out instead of a constant of gcpi/platform/tags.py "
                       "(`from gcpi.platform import tags as tagname`):\n" + "\n".join(found))


def _imported_names(tree: ast.Module) -> set[str]:
    """The names an import of a gcpi module binds in the module: ``from gcpi.platform import ledger`` binds
    ``ledger``, ``import gcpi.platform.ledger.rows as ledger`` binds ``ledger``, ``import gcpi.x`` binds ``gcpi``."""
    names = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and (node.level > 0 or (node.module or "").split(".")[0] == "gcpi"):
            names |= {alias.asname or alias.name for alias in node.names}  # relative: always inside gcpi
        elif isinstance(node, ast.Import):
            names |= {alias.asname or alias.name.split(".")[0] for alias in node.names
                      if alias.name.split(".")[0] == "gcpi"}
    return names


def _private_uses(path: Path) -> list[tuple[str, str, int]]:
    """``(file, "module._name", line)`` for each attribute ``X._name`` (not a dunder) of a name ``X`` that an
    import of a gcpi module binds in ``path``."""
    tree = ast.parse(path.read_text(), filename=str(path))
    imported = _imported_names(tree)
    return sorted(((_relative(path), f"{node.value.id}.{node.attr}", node.lineno) for node in ast.walk(tree)
                   if isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name)
                   and node.value.id in imported and node.attr.startswith("_")
                   and not (node.attr.startswith("__") and node.attr.endswith("__"))), key=lambda use: use[2])


def test_no_module_uses_another_modules_private_names():
    sources = sorted(GCPI.rglob("*.py"))
    assert TAGS in sources
    found = [use for path in sources for use in _private_uses(path)]
    assert not found, ("another module's private name used (make it public in its module):\n"
                       + "\n".join(f"{file}:{line}: {name}" for file, name, line in found))


def _private_stores(path: Path) -> list[tuple[str, str, int]]:
    """``(file, "X._name", line)`` for each assignment to ``X._name`` (not ``self``, not a dunder) made by a
    function that is not a method of a class, or at module level."""
    tree = ast.parse(path.read_text(), filename=str(path))
    methods = {id(node) for cls in ast.walk(tree) if isinstance(cls, ast.ClassDef)
               for fn in cls.body if isinstance(fn, (ast.FunctionDef, ast.AsyncFunctionDef)) for node in ast.walk(fn)}
    found = []
    for node in ast.walk(tree):
        if id(node) in methods or not isinstance(node, (ast.Assign, ast.AugAssign, ast.AnnAssign)):
            continue
        targets = node.targets if isinstance(node, ast.Assign) else [node.target]
        for target in (t for group in targets for t in (group.elts if isinstance(group, ast.Tuple) else [group])):
            if (isinstance(target, ast.Attribute) and isinstance(target.value, ast.Name)
                    and target.value.id not in ("self", "cls") and target.attr.startswith("_")
                    and not target.attr.startswith("__")):
                found.append((_relative(path), f"{target.value.id}.{target.attr}", node.lineno))
    return found


def test_no_function_sets_another_objects_private_attributes():
    sources = sorted(GCPI.rglob("*.py"))
    found = [store for path in sources for store in _private_stores(path)]
    assert not found, ("a private attribute set from outside its class (give the class a method that returns "
                       "the object built, e.g. SweepConfig.resolved):\n"
                       + "\n".join(f"{file}:{line}: {name} = ..." for file, name, line in found))


def _module_name(path: Path) -> str:
    """``gcpi.platform.ledger.rows`` for ``gcpi/platform/ledger/rows.py`` (a package: its ``__init__``'s name)."""
    parts = path.relative_to(GCPI.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _platform_imports(path: Path, modules: set[str]) -> set[str]:
    """The platform modules ``path`` imports, at any level (``from gcpi.platform.ledger import rows``,
    ``from gcpi.platform.ledger.rows import X``, ``import gcpi.platform.ledger.rows``); a package's own
    ``__init__`` counts for nothing (it is imported on the way to every module in it)."""
    found = set()
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.ImportFrom) and (node.module or "").startswith("gcpi.platform"):
            found |= {f"{node.module}.{alias.name}" for alias in node.names} & modules
            found |= {node.module} & modules
        elif isinstance(node, ast.Import):
            found |= {alias.name for alias in node.names} & modules
    packages = {_module_name(p) for p in PLATFORM.rglob("__init__.py")}
    return found - packages - {_module_name(path)}


def test_the_platforms_modules_import_one_another_without_a_circle():
    sources = [p for p in PLATFORM.rglob("*.py") if p.name != "__init__.py"]
    modules = {_module_name(p) for p in sources}
    graph = {_module_name(p): _platform_imports(p, modules) for p in sources}
    sweep = graph["gcpi.platform.execution.sweep"]
    assert {"gcpi.platform.execution.kinds", "gcpi.platform.ledger.rows"} <= sweep, sweep  # the walk finds imports
    try:
        list(graphlib.TopologicalSorter(graph).static_order())
    except graphlib.CycleError as err:
        raise AssertionError(f"an import circle among gcpi/platform's modules: {' -> '.join(err.args[1])}") from None
