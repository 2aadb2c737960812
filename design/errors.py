"""Exception hierarchy of the design package."""


class DesignError(Exception):
    """Base class of every error raised by the design package (bad configuration,
    infeasible synthesis, a controller that fails verification)."""


class ConfigError(DesignError):
    """A design configuration file is missing a key, has an unknown key or a wrong type."""


class InfeasibleError(DesignError):
    """The synthesis found no controller meeting the specification."""


class VerificationError(DesignError):
    """A controller failed an independent check (poles, H-infinity norm, fixed point)."""


class SynthesisFailure(DesignError):
    """The synthesis LMI was solved but no controller could be recovered and certified from it
    (a numerical failure, not an infeasible requirement)."""
