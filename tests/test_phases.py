"""The phase registry: every phase is one module plus one line, and the platform never names one.

Walks ``gcpi.phases.PHASES``: each record's config dataclass, its defaults, the model the platform
builds from it, and its ``run`` signature; then reads the source of ``gcpi/platform/`` (which must
neither import a phase module nor name a phase in code) and of the phases and their tests (which
must import nothing from ``gcpi.platform``).
"""

from __future__ import annotations

import ast
import dataclasses
import inspect
import re
import typing
from pathlib import Path

import pytest

from gcpi.phases import DEFAULT_PHASE, PHASES, Phase
from gcpi.phases.context import RunContext
from gcpi.platform.config.loading import experiment_model, flatten, from_dict

ROOT = Path(__file__).parents[1]
PHASE_MODULES = {name: phase.run.__module__ for name, phase in PHASES.items()}


def test_the_registry_is_one_explicit_dict_with_a_default():
    assert PHASES and DEFAULT_PHASE in PHASES
    assert all(isinstance(phase, Phase) for phase in PHASES.values())
    source = (ROOT / "gcpi/phases/__init__.py").read_text()
    for name, module in PHASE_MODULES.items():
        assert f'"{name}": {module.rsplit(".", 1)[1]}.PHASE' in source  # greppable, not registered by import


@pytest.mark.parametrize("name", list(PHASES))
def test_every_phase_config_is_frozen_sections_with_defaults(name):
    phase = PHASES[name]
    assert dataclasses.is_dataclass(phase.config) and phase.config.__dataclass_params__.frozen
    hints = typing.get_type_hints(phase.config)
    default = phase.config()  # every section has a default, and the defaults pass the phase's own checks
    for field in dataclasses.fields(phase.config):
        section = hints[field.name]
        assert dataclasses.is_dataclass(section) and section.__dataclass_params__.frozen, field.name
        assert isinstance(getattr(default, field.name), section)
        assert field.metadata.get("doc"), f"section {field.name} of {name} has no doc"
        for option in dataclasses.fields(section):
            assert option.metadata.get("doc"), f"{field.name}.{option.name} has no doc"


@pytest.mark.parametrize("name", list(PHASES))
def test_the_platform_model_of_every_phase_mirrors_its_config(name):
    phase = PHASES[name]
    model = experiment_model(name)
    sections = [f.name for f in dataclasses.fields(phase.config)]
    assert list(model.model_fields) == ["name", "phase", "seed", *sections]
    config = model()
    assert config.phase == name and config.phase_config() == phase.config()
    assert from_dict({"phase": name}) == config
    assert {key.split(".")[0] for key in flatten(config)} == {"name", "phase", "seed", *sections}
    for section in sections:
        assert getattr(config, section).to_dataclass() == getattr(phase.config(), section)


@pytest.mark.parametrize("name", list(PHASES))
def test_every_run_takes_its_own_config_and_a_context(name):
    phase = PHASES[name]
    params = list(inspect.signature(phase.run).parameters)
    assert params == ["config", "ctx"]
    hints = typing.get_type_hints(phase.run)
    assert hints["config"] is phase.config and hints["ctx"] is RunContext


@pytest.mark.parametrize("name", list(PHASES))
def test_every_phase_declares_its_table_columns(name):
    phase = PHASES[name]
    assert phase.title and phase.columns and phase.headline
    assert all("*" not in column.metric for column in phase.headline)


# -- boundaries, read from the source ------------------------------------------------------------


def _code_of(path: Path) -> tuple[list[str], list[str], list[str]]:
    """(imported modules, string constants outside docstrings, identifiers) of a Python file."""
    tree = ast.parse(path.read_text(), str(path))
    docstrings = {id(node.body[0].value) for node in ast.walk(tree)
                  if isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef))
                  and node.body and isinstance(node.body[0], ast.Expr)
                  and isinstance(node.body[0].value, ast.Constant)}
    imports, strings, names = [], [], []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            imports += [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module:
            imports += [node.module] + [f"{node.module}.{alias.name}" for alias in node.names]
        elif isinstance(node, ast.Constant) and isinstance(node.value, str) and id(node) not in docstrings:
            strings.append(node.value)
        elif isinstance(node, ast.Name):
            names.append(node.id)
        elif isinstance(node, ast.Attribute):
            names.append(node.attr)
    return imports, strings, names


PLATFORM_FILES = sorted((ROOT / "gcpi/platform").rglob("*.py"))


@pytest.mark.parametrize("path", PLATFORM_FILES, ids=lambda p: p.name)
def test_the_platform_imports_no_phase_module_and_names_no_phase(path):
    imports, strings, names = _code_of(path)
    for module in PHASE_MODULES.values():
        assert module not in imports, f"{path.name} imports the phase module {module}"
    for name in PHASES:
        word = re.compile(rf"(?<![A-Za-z0-9_]){name}(?![A-Za-z0-9_])")  # "goal_distances" is not the phase goal
        assert not [s for s in strings if word.search(s)], f"{path.name} names the phase {name!r} in a string"
        assert name not in names, f"{path.name} names the phase {name!r}"
        assert f"gcpi.phases.{name}" not in imports


def _phase_and_test_files() -> list[Path]:
    phases = sorted((ROOT / "gcpi/phases").glob("*.py"))
    tests = [ROOT / "tests" / f"test_{module.rsplit('.', 1)[1]}.py" for module in PHASE_MODULES.values()]
    return phases + [t for t in tests if t.exists()]


@pytest.mark.parametrize("path", _phase_and_test_files(), ids=lambda p: f"{p.parent.name}/{p.name}")
def test_phases_and_their_tests_import_nothing_from_the_platform(path):
    imports, _, _ = _code_of(path)
    assert not [m for m in imports if m == "gcpi.platform" or m.startswith("gcpi.platform.")], path.name


def test_the_boundary_check_would_catch_a_phase_named_in_the_platform(tmp_path):
    """The checks above are not vacuous: a module naming a phase is caught."""
    name = next(iter(PHASES))
    bad = tmp_path / "bad.py"
    bad.write_text(f'"""A docstring may say {name}."""\nimport {PHASE_MODULES[name]}\nCOLUMN = "{name}/x"\n')
    imports, strings, _ = _code_of(bad)
    assert PHASE_MODULES[name] in imports and f"{name}/x" in strings
    assert not any(name in s and s.startswith("A docstring") for s in strings)
