"""Exception types shared across mlprl layers."""


class MlprlError(Exception):
    """Base class of mlprl's own errors."""


class SimulationDiverged(MlprlError, FloatingPointError):
    """A simulation produced non-finite or negative densities.

    Attributes:
        step: the solver step at which the divergence was detected.
    """

    def __init__(self, message: str, step: int) -> None:
        super().__init__(message)
        self.step = step


def require(ok: bool, name: str, allowed: str, value: object) -> None:
    """Raise ``ValueError("<name> must be <allowed>, got <value>")`` unless ``ok``: the one
    range check of mlprl's plain (non-pydantic) settings."""
    if not ok:
        raise ValueError(f"{name} must be {allowed}, got {value!r}")
