"""`fineseek --help` must not pay for the numerics: the heavy packages are imported by the
commands that use them, never by building the parser."""

import subprocess
import sys

HEAVY = ("numpy", "scipy", "cvxpy", "clarabel", "numba", "control", "matplotlib", "can",
         "serial", "mcap", "dask", "distributed", "pyarrow", "pandas")


def test_building_the_cli_imports_no_heavy_package():
    code = ("import sys; from bench.cli import build_parser; build_parser(); "
            f"print(sorted(m for m in {HEAVY!r} if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True).stdout.strip()
    assert out == "[]"
