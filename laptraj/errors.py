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


def excerpt(value: object, limit: int = 60) -> str:
    """A short ``repr`` of a user's value for an error message.

    Long strings, lists and mappings are cut (``...``), so a huge or deeply
    repeated value never makes a huge message; numpy scalars show as numbers.
    """
    import reprlib

    if hasattr(value, "item") and type(value).__module__ == "numpy":
        value = value.item()  # type: ignore[attr-defined]
    short = reprlib.Repr()
    short.maxstring = short.maxother = limit
    short.maxlist = short.maxtuple = short.maxset = 8
    short.maxdict = 4
    short.maxlevel = 3
    text = short.repr(value)
    return text if len(text) <= limit + 20 else text[:limit] + "..."
