"""Plain files between stages: CSV reading with one-line errors, and atomic writes.

Every table or JSON a stage writes goes through a temporary file in the same folder and ``os.replace``,
so a killed process leaves either the old file or the new one, never half of one. (A run's solver inputs —
deck, STL, sphere files — are rendered anew whenever the run is started, so they are written plainly.)
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path

import numpy as np
import pandas as pd

from .errors import CottonCalibError, InputError


def read_csv(path: str | Path, error: type[CottonCalibError] = InputError, **kwargs) -> pd.DataFrame:
    """``pandas.read_csv`` whose failures are one-line ``error``s naming the file."""
    path = Path(path)
    try:
        return pd.read_csv(path, **kwargs)
    except FileNotFoundError:
        raise error(f"{path}: file not found") from None
    except Exception as exc:  # pandas raises many types for malformed CSV
        raise error(f"{path}: not a readable CSV ({exc.__class__.__name__})") from None


def write_text_atomic(path: str | Path, text: str) -> Path:
    """Write ``text`` to ``path`` through a temporary sibling and ``os.replace``."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    with open(tmp, "w") as fh:
        fh.write(text)
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)
    return path


def write_csv_atomic(df: pd.DataFrame, path: str | Path) -> Path:
    """Write a table atomically (no index column)."""
    return write_text_atomic(path, df.to_csv(index=False))


def json_default(o):
    """JSON for numpy scalars/arrays and paths; non-finite floats become null."""
    if isinstance(o, np.integer):
        return int(o)
    if isinstance(o, np.floating):
        return float(o) if math.isfinite(o) else None
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, Path):
        return str(o)
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


def write_json_atomic(obj: dict, path: str | Path) -> Path:
    """Write ``obj`` as indented JSON atomically."""
    return write_text_atomic(path, json.dumps(obj, indent=2, default=json_default))
