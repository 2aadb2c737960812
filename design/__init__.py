"""Pure numerics of the fine seek controller design (the paper's method).

This package imports nothing else of fineseek's and does no I/O beyond reading its TOML
configuration.
"""

from design.config import DesignConfig, Implementation, SynthesisOptions
from design.errors import (
    ConfigError,
    DesignError,
    InfeasibleError,
    SynthesisFailure,
    VerificationError,
)
from design.plant import Actuator, Bounds, NormBounded, Plant
from design.synthesis import SynthesisResult, riccati_cross_check, synthesize
from design.verify import LoopCheck, Verification, verify

__all__ = [
    "Actuator",
    "Bounds",
    "ConfigError",
    "DesignConfig",
    "DesignError",
    "Implementation",
    "InfeasibleError",
    "LoopCheck",
    "NormBounded",
    "Plant",
    "SynthesisOptions",
    "SynthesisFailure",
    "SynthesisResult",
    "Verification",
    "VerificationError",
    "riccati_cross_check",
    "synthesize",
    "verify",
]
