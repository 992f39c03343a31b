"""One exception hierarchy. The CLI prints any ``CottonCalibError`` as one line and exits non-zero."""


class CottonCalibError(Exception):
    """Base class: a problem the user can fix; its message is one line that names file, field and range."""

    exit_code = 2


class CaseError(CottonCalibError):
    """A case file is missing, unreadable, or has a field outside its allowed range."""


class InputError(CottonCalibError):
    """A table or file handed to a stage (design, results, model, dump, photo) is malformed."""


class DesignError(CottonCalibError):
    """A design cannot be built as asked (e.g. axial points outside the physical bounds)."""


class FitError(CottonCalibError):
    """The response surface cannot be fitted (too few runs, singular design, constant response)."""


class OptimizeError(CottonCalibError):
    """A target cannot be reached inside the bounds."""


class SolverError(CottonCalibError):
    """LIGGGHTS is missing, or a run failed in a way that is not recorded as a result."""


class MeasureError(CottonCalibError):
    """No heap could be measured from a dump or a photo."""


def field_error(cls, path, field, value, allowed):
    """Build the standard one-line message: ``file: field = value; allowed: range``."""
    return cls(f"{path}: {field} = {value!r}; allowed: {allowed}")
