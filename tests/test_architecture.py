"""The rooms and their import arrows (docs/architecture.md), as the code has them."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
OURS = {"boardspec", "protocol", "emulator", "design", "bench"}

#: what each package may import of ours
ALLOWED = {
    "boardspec": set(),
    "protocol": {"boardspec"},
    "design": {"boardspec"},
    "emulator": {"boardspec", "protocol"},
    "bench": {"boardspec", "protocol", "design", "emulator"},
}
#: the only bench modules that start or run the emulator
BENCH_EMULATOR = {"bench/connection.py", "bench/commands/emulate.py",
                  "bench/commands/simulate.py"}


def _all_imports(path: Path) -> set[str]:
    """Top-level names of every absolute import in ``path``."""
    tree = ast.parse(path.read_text(encoding="utf-8"), str(path))
    out = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out.update(a.name.split(".")[0] for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            out.add(node.module.split(".")[0])
    return out


def _imports(path: Path) -> set[str]:
    return _all_imports(path) & OURS


@pytest.mark.parametrize("package", sorted(ALLOWED))
def test_each_package_imports_only_what_its_arrows_allow(package):
    wrong = {}
    for path in sorted((ROOT / package).rglob("*.py")):
        rel = path.relative_to(ROOT).as_posix()
        allowed = ALLOWED[package] | {package}
        if package == "bench" and rel not in BENCH_EMULATOR:
            allowed = allowed - {"emulator"}
        bad = _imports(path) - allowed
        if bad:
            wrong[rel] = sorted(bad)
    assert not wrong, f"imports against the arrows: {wrong}"


def test_the_board_format_leaf_needs_only_the_standard_library():
    # the format and the identity: the standard library; the controller's integers: numpy too
    extra = {"__init__.py": set(), "controller.py": {"numpy", "boardspec"}}
    for path in (ROOT / "boardspec").rglob("*.py"):
        for name in _all_imports(path):
            assert (name in sys.stdlib_module_names or name == "__future__"
                    or name in extra.get(path.name, set())), (path, name)



def test_importing_the_fixed_point_model_does_not_load_the_convex_solvers():
    code = ("import sys, design.fixedpoint, design.config\n"
            "assert 'cvxpy' not in sys.modules, 'cvxpy'\n"
            "from design import synthesize, verify, DesignConfig\n"
            "import design.synthesis\n"
            "from design import verify\n"
            "assert callable(verify) and verify.__name__ == 'verify'\n"
            "assert 'cvxpy' in sys.modules\n")
    subprocess.run([sys.executable, "-c", code], check=True, cwd=ROOT)
