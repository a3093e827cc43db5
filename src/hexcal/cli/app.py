"""The ``hexcal`` command group and its error policy.

Exit codes: 0 success; 1 user or input error (one line on stderr, no traceback); 2 usage error
(click); 3 internal error (a bug-report hint on stderr, the traceback in ``hexcal-crash-*.log``);
4 a calibration whose fit-quality verdict is failed (outputs written and marked failed).
Commands live one per module in this package and are registered below.
"""

from __future__ import annotations

import sys
from pathlib import Path

import click

from ..errors import CalibrationFailed, HexcalError

EXIT_USER_ERROR = 1
EXIT_INTERNAL_ERROR = 3
EXIT_CALIBRATION_FAILED = CalibrationFailed.exit_code


@click.group(context_settings={"help_option_names": ["-h", "--help"], "max_content_width": 100})
@click.version_option(package_name="hexcal")
def cli():
    """Kinematic calibration of Gough-Stewart platforms (6-DOF hexapods).

    Start with `hexcal demo`, or `hexcal calibrate MODEL.toml MEASUREMENTS.csv --out DIR`.
    """


def _register():
    from . import accuracy, calibrate, compensate, demo, export, kinematics, plan, report, select, simulate, validate

    for module in (accuracy, calibrate, compensate, demo, export, kinematics, plan, report, select, simulate,
                   validate):
        for command in module.COMMANDS:
            cli.add_command(command)


_register()


def _crash_log(exc: BaseException) -> Path:
    import datetime
    import tempfile
    import traceback

    stamp = datetime.datetime.now().strftime("%Y%m%d-%H%M%S")
    for folder in (Path.cwd(), Path(tempfile.gettempdir())):
        path = folder / f"hexcal-crash-{stamp}.log"
        try:
            path.write_text("".join(traceback.format_exception(exc)), encoding="utf-8")
            return path
        except OSError:
            continue
    return Path("(no log could be written)")


def main(argv=None) -> None:
    """Entry point of the ``hexcal`` console script."""
    try:
        cli.main(args=argv, prog_name="hexcal", standalone_mode=False)
    except click.exceptions.Abort:
        click.echo("hexcal: interrupted; no partial output was written", err=True)
        sys.exit(130)
    except click.ClickException as exc:  # usage errors and bad parameter values
        exc.show()
        sys.exit(exc.exit_code)
    except CalibrationFailed as exc:
        click.echo(f"hexcal: error: {exc}", err=True)
        sys.exit(EXIT_CALIBRATION_FAILED)
    except HexcalError as exc:
        click.echo(f"hexcal: error: {exc}", err=True)
        sys.exit(EXIT_USER_ERROR)
    except KeyboardInterrupt:
        click.echo("hexcal: interrupted; no partial output was written", err=True)
        sys.exit(130)
    except Exception as exc:  # a bug in hexcal
        log = _crash_log(exc)
        click.echo(
            f"hexcal: internal error ({type(exc).__name__}: {exc}). This is a bug in hexcal; please report it "
            f"with the log {log} and the command you ran.",
            err=True,
        )
        sys.exit(EXIT_INTERNAL_ERROR)
    sys.exit(0)
