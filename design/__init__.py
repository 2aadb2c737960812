"""Pure numerics of the fine seek controller design (the paper's method).

This package imports nothing else of fineseek's and does no I/O beyond reading its TOML
configuration.
"""

from design.errors import DesignError

__all__ = ["DesignError"]
