"""Pure numerics of the fine seek controller design (the paper's method).

This package imports nothing else of fineseek's (but the ``boardspec`` leaf, the board's
format) and does no I/O beyond reading its TOML configuration.

The names below are imported on first use (module ``__getattr__``), so that
``import design.fixedpoint`` or ``import design.config`` does not pull in the synthesis and
its convex solvers (cvxpy); ``from design import synthesize`` works as before.
"""

from __future__ import annotations

import importlib
import sys
import types
from typing import Any

_LAZY = {
    "DesignConfig": "design.config",
    "Implementation": "design.config",
    "SynthesisOptions": "design.config",
    "ConfigError": "design.errors",
    "DesignError": "design.errors",
    "InfeasibleError": "design.errors",
    "SynthesisFailure": "design.errors",
    "VerificationError": "design.errors",
    "Actuator": "design.plant",
    "Bounds": "design.plant",
    "NormBounded": "design.plant",
    "Plant": "design.plant",
    "SynthesisResult": "design.synthesis",
    "riccati_cross_check": "design.synthesis",
    "synthesize": "design.synthesis",
    "LoopCheck": "design.verify",
    "load": "design.designfile",
    "Verification": "design.verify",
    "verify": "design.verify",
}

__all__ = sorted(_LAZY)


def __getattr__(name: str) -> Any:
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module 'design' has no attribute {name!r}")
    return getattr(importlib.import_module(module), name)


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_LAZY))


class _Package(types.ModuleType):
    """The import system binds every imported submodule as an attribute of its package; for
    ``verify`` that would hide the function this package exports under its module's name
    (``from design import verify`` after ``design.verify`` was imported). Such a binding is
    not made, so ``design.verify`` stays the function, as it was when this file imported it."""

    def __setattr__(self, name: str, value: Any) -> None:
        if isinstance(value, types.ModuleType) and _LAZY.get(name) == f"{__name__}.{name}":
            return
        super().__setattr__(name, value)


sys.modules[__name__].__class__ = _Package
