"""The layering of docs/architecture.md, checked on the source (by AST, every import).

``hqp`` never imports ``coop``. Inside ``coop`` each room imports only from itself and the
rooms below it: the base (``exceptions``, ``_checks``, ``_numerics``) < ``model`` <
``dynamics`` < ``control`` < ``planning`` < ``viz`` < the top (``scenarios`` and the
package's ``__init__``).
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

COOP_LAYERS = {
    "coop.exceptions": 0,
    "coop._checks": 0,
    "coop._numerics": 0,
    "coop.model": 1,
    "coop.dynamics": 2,
    "coop.control": 3,
    "coop.planning": 4,
    "coop.viz": 5,
    "coop.scenarios": 6,
    "coop": 6,
}


def module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def imported_modules(path: Path) -> list[tuple[int, str]]:
    tree = ast.parse(path.read_text(), filename=str(path))
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found += [(node.lineno, alias.name) for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                raise AssertionError(f"{path}:{node.lineno}: relative import; use absolute ones")
            base = node.module or ""
            # `from coop.model import system` imports the module coop.model.system.
            found += [(node.lineno, f"{base}.{alias.name}") for alias in node.names]
            found.append((node.lineno, base))
    return found


def layer_of(module: str) -> int | None:
    """The coop room of ``module`` (the longest prefix in COOP_LAYERS), or None outside coop."""
    parts = module.split(".")
    for end in range(len(parts), 0, -1):
        prefix = ".".join(parts[:end])
        if prefix in COOP_LAYERS:
            return COOP_LAYERS[prefix]
    return None


def sources(package: str) -> list[Path]:
    return sorted((ROOT / package).rglob("*.py"))


def test_hqp_never_imports_coop():
    offences = [
        f"{path.relative_to(ROOT)}:{line} imports {name}"
        for path in sources("hqp")
        for line, name in imported_modules(path)
        if name == "coop" or name.startswith("coop.")
    ]
    assert not offences, "\n".join(offences)


def test_every_coop_module_has_a_room():
    for path in sources("coop"):
        assert layer_of(module_name(path)) is not None, path


def test_no_coop_module_imports_from_a_room_above_it():
    offences = []
    for path in sources("coop"):
        own = layer_of(module_name(path))
        for line, name in imported_modules(path):
            if not (name == "coop" or name.startswith("coop.")):
                continue
            other = layer_of(name)
            if other is not None and other > own:
                offences.append(f"{path.relative_to(ROOT)}:{line} imports {name} from above")
    assert not offences, "\n".join(offences)


@pytest.mark.parametrize(
    ("module", "expected"),
    [("coop.model.system", 1), ("coop.viz", 5), ("coop._checks", 0), ("coop", 6), ("numpy", None)],
)
def test_rooms_are_read_by_prefix(module, expected):
    assert layer_of(module) == expected


def test_the_checker_sees_an_upward_import(tmp_path):
    # The test above must be able to fail: an upward import written to a file is reported.
    fake = tmp_path / "fake.py"
    fake.write_text("from coop.planning.iterative import IterativePlanner\nimport coop.viz\n")
    names = [name for _, name in imported_modules(fake)]
    assert "coop.planning.iterative" in names and "coop.viz" in names
    assert max(layer_of(n) for n in names if n.startswith("coop")) > COOP_LAYERS["coop.model"]


MAX_FILE_LINES = 500
MAX_BODY_LINES = 60  # a function's body, its docstring excluded


def body_lines(function: ast.FunctionDef | ast.AsyncFunctionDef) -> int:
    body = function.body
    if body and isinstance(body[0], ast.Expr) and isinstance(body[0].value, ast.Constant):
        if isinstance(body[0].value.value, str):
            body = body[1:]
    return 0 if not body else function.end_lineno - body[0].lineno + 1


def size_offences(path: Path) -> list[str]:
    text = path.read_text()
    offences = []
    if (lines := len(text.splitlines())) > MAX_FILE_LINES:
        offences.append(f"{path}: {lines} lines > {MAX_FILE_LINES}")
    for node in ast.walk(ast.parse(text, filename=str(path))):
        if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
            if (lines := body_lines(node)) > MAX_BODY_LINES:
                offences.append(f"{path}:{node.lineno} {node.name}: body of {lines} lines")
    return offences


def test_no_file_or_function_body_over_the_size_limits():
    paths = sources("hqp") + sources("coop")
    offences = [offence for path in paths for offence in size_offences(path)]
    assert not offences, "\n".join(offences)


def test_the_size_check_sees_a_long_body(tmp_path):
    fake = tmp_path / "long.py"
    statements = "".join(f"    x{k} = {k}\n" for k in range(MAX_BODY_LINES + 1))
    fake.write_text(f'def f():\n    """Doc."""\n{statements}')
    assert size_offences(fake) == [f"{fake}:1 f: body of {MAX_BODY_LINES + 1} lines"]
    fake.write_text(f'def f():\n    """Doc."""\n{statements[: statements.rindex("    x")]}')
    assert size_offences(fake) == []
