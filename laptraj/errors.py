"""Exception family of laptraj.

Every error a user can cause is a :class:`LaptrajError`; the command line
turns it into one ``Error: ...`` line and exit status 1.
"""


class LaptrajError(Exception):
    """Base class of every error laptraj raises on purpose."""


class InputError(LaptrajError, ValueError):
    """A trajectory, constraint or configuration that cannot be used."""


class ConstraintError(InputError):
    """Constraints that do not fit the trajectory they are applied to."""


class SolverError(LaptrajError, RuntimeError):
    """A numerical method that could not produce a trustworthy result."""


class LaptrajWarning(UserWarning):
    """Base class of the warnings laptraj issues (the CLI prints these on stderr)."""


class LaptrajRuntimeWarning(LaptrajWarning, RuntimeWarning):
    """A computation that went ahead with a caveat (a measure left out, ...)."""


class ConvergenceWarning(LaptrajRuntimeWarning):
    """An iterative solver stopped at its iteration limit; its best iterate is used."""


class OutputError(LaptrajError, OSError):
    """An output that cannot be written (missing folder, full disk, closed stdout)."""


class MissingDependencyError(LaptrajError, ImportError):
    """An optional package a feature needs is not installed (the message says what to install)."""
