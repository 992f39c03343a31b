"""Click layer: each command parses options, makes one library call and writes its file. Nothing else.

Any ``CottonCalibError`` is printed as one line (``error: …``) with a non-zero exit code, no traceback.
"""

from __future__ import annotations

import functools
import sys
from pathlib import Path

import click

from . import __version__
from .errors import CottonCalibError


def friendly(fn):
    """Turn library errors into one-line messages and exit codes."""

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        try:
            return fn(*args, **kwargs)
        except CottonCalibError as exc:
            click.echo(f"error: {exc}", err=True)
            sys.exit(exc.exit_code)
        except KeyboardInterrupt:
            click.echo("interrupted: completed runs are kept; re-run the same command to resume", err=True)
            sys.exit(130)

    return wrapper


@click.group(context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="cotton-calib")
def main():
    """Calibrate DEM contact parameters of chopped cotton stems against angle-of-repose tests (LIGGGHTS)."""


def case_option(**kw):
    return click.option("--case", "case_path", type=click.Path(path_type=Path), required=True,
                        help="case folder or case.toml", **kw)


# ==== statistics: design / fit / optimize (issue: foundation and statistics) ====

# ==== simulation: run (issue: simulation) ====

# ==== measurement: measure / measure-photo (issue: measurement) ====

# ==== chain: calibrate / report (issue: calibrate) ====

# ==== diagnosis: diagnose / synth (issue: diagnose) ====


if __name__ == "__main__":  # pragma: no cover
    main()
