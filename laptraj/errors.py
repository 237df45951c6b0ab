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

    Long strings, lists and mappings are cut (``...``) without building their
    whole repr, so a huge or deeply repeated value never makes a huge message;
    numpy scalars show as numbers.
    """
    return _Excerpt(limit).repr(value)


class _Excerpt:
    """``reprlib.Repr`` that also cuts dict and list subclasses (YAML's located values)."""

    def __init__(self, limit: int) -> None:
        import reprlib

        class Short(reprlib.Repr):
            def repr1(self, x: object, level: int) -> str:
                if hasattr(x, "item") and type(x).__module__ == "numpy":
                    x = x.item()  # type: ignore[attr-defined]
                for kind, method in ((dict, self.repr_dict), (list, self.repr_list),
                                     (tuple, self.repr_tuple), (str, self.repr_str)):
                    if isinstance(x, kind) and type(x) is not kind:
                        return method(x, level)  # type: ignore[arg-type]
                return super().repr1(x, level)

        self.short = Short()
        self.short.maxstring = self.short.maxother = limit
        self.short.maxlist = self.short.maxtuple = self.short.maxset = 8
        self.short.maxdict = 4
        self.short.maxlevel = 3
        self.limit = limit

    def repr(self, value: object) -> str:
        text = self.short.repr(value)
        return text if len(text) <= self.limit + 20 else text[:self.limit] + "..."
