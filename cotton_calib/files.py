"""Plain files between stages: CSV reading with one-line errors, output checks, and atomic writes.

Every table or JSON a stage writes goes through a temporary file in the same folder and ``os.replace``,
so a killed process leaves either the old file or the new one, never half of one; a write that fails
removes its temporary file and is one ``OutputError`` naming the file. (A run's solver inputs — deck, STL,
sphere files — are rendered anew whenever the run is started, so they are written plainly.)

Outputs are checked before the work that makes them (:func:`check_output_file`, :func:`check_output_dir`):
the place must be, or be creatable in, a folder this process can write, and a file's path must not be a
folder. The checks create nothing. :func:`removed_on_error` takes back what a failed command wrote.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import shutil
import tempfile
from pathlib import Path
from typing import Iterator

import numpy as np
import pandas as pd

from .errors import CottonCalibError, InputError, OutputError


def read_csv(path: str | Path, error: type[CottonCalibError] = InputError, allow_empty: bool = False,
             **kwargs) -> pd.DataFrame:
    """``pandas.read_csv`` whose failures are one-line ``error``s naming the file.

    A table with a header and no rows is refused too ("nothing to do" must not look like success) unless
    ``allow_empty``."""
    path = Path(path)
    if path.is_dir():
        raise error(f"{path}: is a folder; allowed: a CSV file")
    try:
        df = pd.read_csv(path, **kwargs)
    except FileNotFoundError:
        raise error(f"{path}: file not found") from None
    except pd.errors.EmptyDataError:
        if allow_empty:
            return pd.DataFrame()
        raise error(f"{path}: empty file; allowed: a CSV with a header and at least one row") from None
    except Exception as exc:  # pandas raises many types for malformed CSV
        raise error(f"{path}: not a readable CSV ({exc.__class__.__name__})") from None
    if df.empty and not allow_empty:
        raise error(f"{path}: no rows (a header only); allowed: at least one row")
    return df


# ------------------------------------------------------------------------------------------------- outputs
def _first_existing(path: Path) -> Path:
    """``path`` or its nearest ancestor that exists (a dangling symlink counts as existing)."""
    p = path
    while not os.path.lexists(p) and p.parent != p:
        p = p.parent
    return p


def _writable_folder(folder: Path, target: Path) -> None:
    """Refuse ``target`` unless ``folder`` is, or can be created as, a folder this process can write in."""
    base = _first_existing(folder)
    if not base.is_dir():
        raise OutputError(f"{target}: {base} is a file, not a folder; allowed: a path inside folders")
    try:
        fd, probe = tempfile.mkstemp(prefix=".cotton-calib-probe-", dir=base)
        os.close(fd)
        os.unlink(probe)
    except OSError as exc:
        raise OutputError(f"{target}: cannot write in {base} ({exc.strerror or exc.__class__.__name__}); "
                          f"allowed: a folder you can write") from None


def check_output_file(path: str | Path) -> Path:
    """Check, before any work, that the file ``path`` can be written (creates nothing); returns it.

    ``OutputError`` if ``path`` is a folder, lies under a regular file, or its folder cannot be written."""
    path = Path(path)
    if path.is_dir():
        raise OutputError(f"{path}: is a folder; allowed: a file path")
    if path.exists() and not os.access(path, os.W_OK):
        raise OutputError(f"{path}: file is not writable; allowed: a file you can write")
    _writable_folder(path.parent, path)
    return path


def check_output_dir(path: str | Path) -> Path:
    """Check, before any work, that the folder ``path`` can be written or created (creates nothing)."""
    path = Path(path)
    if os.path.lexists(path) and not path.is_dir():
        raise OutputError(f"{path}: is a file; allowed: a folder (or a path where one can be created)")
    _writable_folder(path, path)
    return path


def ensure_dir(path: str | Path) -> Path:
    """``mkdir -p path`` whose failure is one ``OutputError`` naming the folder."""
    path = Path(path)
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        base = _first_existing(path)
        why = f"{base} is a file, not a folder" if not base.is_dir() else (exc.strerror or exc.__class__.__name__)
        raise OutputError(f"{path}: cannot create the folder ({why})") from None
    return path


@contextlib.contextmanager
def removed_on_error(*paths: str | Path | None, keep_files: bool = False) -> Iterator[None]:
    """Take back what a block wrote to ``paths`` (files or folders) if it raises: files and folders that did
    not exist before it (with the folders made on the way to them), and the new entries of folders that did.
    Files that existed before are left as they are (atomic writes never leave half of one).

    ``keep_files``: take back only folders that hold no file (for a campaign, whose finished simulations are
    kept for the resume: a failure before the first one leaves no empty folder)."""
    before = []
    for p in paths:
        if p is None:
            continue
        p = Path(p)
        top = p
        while not os.path.lexists(top.parent) and top.parent != top:
            top = top.parent  # the highest folder on the way to p that does not exist yet
        existed = os.path.lexists(p)
        entries = set(p.iterdir()) if existed and p.is_dir() else None
        before.append((p, top, existed, entries))
    try:
        yield
    except BaseException:
        for p, top, existed, entries in before:
            with contextlib.suppress(OSError):
                new = [top] if not existed else sorted(set(p.iterdir()) - entries) if entries is not None else []
                for e in new:
                    if not keep_files or (e.is_dir() and not any(f.is_file() for f in e.rglob("*"))):
                        _remove(e)
        raise


def _remove(p: Path) -> None:
    if p.is_dir() and not p.is_symlink():
        shutil.rmtree(p)
    elif os.path.lexists(p):
        p.unlink()


def write_text_atomic(path: str | Path, text: str) -> Path:
    """Write ``text`` to ``path`` through a temporary sibling and ``os.replace`` (folders made as needed).

    A failure removes the temporary file and is one ``OutputError`` naming ``path``."""
    path = Path(path)
    ensure_dir(path.parent)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        with open(tmp, "w") as fh:
            fh.write(text)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except OSError as exc:
        with contextlib.suppress(OSError):
            tmp.unlink()
        why = "it is a folder" if path.is_dir() else (exc.strerror or exc.__class__.__name__)
        raise OutputError(f"{path}: cannot write ({why})") from None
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
