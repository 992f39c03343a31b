"""One exception hierarchy. The CLI prints any ``CottonCalibError`` as one line and exits non-zero."""

from __future__ import annotations

import numpy as np


class CottonCalibError(Exception):
    """Base class: a problem the user can fix; its message is one line that names file, field and range."""

    exit_code = 2


class CaseError(CottonCalibError):
    """A case file is missing, unreadable, or has a field outside its allowed range."""


class InputError(CottonCalibError):
    """A table or file handed to a stage (design, results, model, dump, photo) is malformed."""


class OutputError(CottonCalibError):
    """An output file or folder cannot be written (under a regular file, a read-only or missing place, a
    folder where a file should go)."""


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


def plain(value) -> str:
    """A value as a message shows it: numbers plainly (a numpy scalar as the Python number it holds, never
    ``np.float64(…)``), text quoted, lists and tuples element by element.

    >>> plain(np.float64(0.5)), plain("abc"), plain([np.int64(1), 2.0])
    ('0.5', "'abc'", '[1, 2.0]')
    """
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, np.ndarray):
        value = value.tolist()
    if isinstance(value, list):
        return "[" + ", ".join(plain(v) for v in value) + "]"
    if isinstance(value, tuple):
        return "(" + ", ".join(plain(v) for v in value) + ("," if len(value) == 1 else "") + ")"
    return repr(value)


def field_error(cls, path, field, value, allowed):
    """Build the standard one-line message: ``file: field = value; allowed: range``."""
    return cls(f"{path}: {field} = {plain(value)}; allowed: {allowed}")
