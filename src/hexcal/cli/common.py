"""Options and helpers shared by the commands: unit overrides, model loading, output folders."""

from __future__ import annotations

import signal
import threading
from contextlib import contextmanager
from pathlib import Path

import click
import numpy as np
from rich.console import Console
from rich.progress import Progress

from ..errors import HexcalError
from ..io.model_file import ModelFile, read_model
from ..io.units import ANGLE_UNITS, LENGTH_UNITS, Units

console = Console(stderr=False, highlight=False)
err_console = Console(stderr=True, highlight=False)

DEFAULT_SIGMA_POSITION = 1e-5  # m: 10 um, laser-tracker class
DEFAULT_SIGMA_ORIENTATION = np.radians(0.01)  # rad: 0.01 deg, 6-DoF probe class


@contextmanager
def interrupt_between_chunks():
    """Defer Ctrl-C during chunked work to the next ``checkpoint()`` (yielded), called between chunks.

    A KeyboardInterrupt raised at an arbitrary instruction can land inside a progress bar's lock
    or a compiled kernel's dispatcher and leave the process unable to exit; raised from
    ``checkpoint()`` it always unwinds cleanly (and the atomic writers leave nothing behind). A
    Ctrl-C after the last checkpoint is raised when the block ends; a second Ctrl-C stops at once.
    Nothing changes outside the main thread (signals cannot be caught there) or when SIGINT is
    not Python's default handler (for example ignored, as under ``nohup``).
    """
    pending = []

    def checkpoint():
        if pending:
            raise KeyboardInterrupt

    def handler(signum, frame):
        checkpoint()  # the second Ctrl-C
        pending.append(signum)

    main = threading.current_thread() is threading.main_thread()
    if not (main and signal.getsignal(signal.SIGINT) is signal.default_int_handler):
        yield checkpoint
        return
    signal.signal(signal.SIGINT, handler)
    try:
        yield checkpoint
    finally:
        signal.signal(signal.SIGINT, signal.default_int_handler)
    checkpoint()


class FileProgress:
    """Progress through an input file read a chunk at a time.

    Pass the instance as the reader's ``progress(bytes_read, file_size)`` callback, read the first
    chunk, then run the loop inside :meth:`bar`.
    """

    MIN_ROWS = 20_000  # show a bar from this many rows on (estimated from the first chunk)

    def __init__(self):
        self.done, self.size = 0, 1

    def __call__(self, done: int, size: int) -> None:
        self.done, self.size = done, size

    @contextmanager
    def bar(self, description: str, first_rows: int):
        """A transient bar on stderr (for files of ``MIN_ROWS`` rows or more, estimated from the
        ``first_rows`` of the first chunk), with Ctrl-C deferred to the chunk ends
        (:func:`interrupt_between_chunks`). Yields ``step()``, to call after each chunk."""
        estimated_rows = first_rows * self.size / max(self.done, 1)
        with (
            interrupt_between_chunks() as checkpoint,
            Progress(console=err_console, transient=True, disable=estimated_rows < self.MIN_ROWS) as progress,
        ):
            task = progress.add_task(description, total=self.size)

            def step():
                checkpoint()
                progress.update(task, completed=self.done)

            yield step


def unit_options(f):
    """``--length-unit`` and ``--angle-unit``: the data file's units when they differ from the model's."""
    f = click.option(
        "--angle-unit", type=click.Choice(sorted(ANGLE_UNITS)), default=None,
        help="Angle unit of the data file (default: the model file's).",
    )(f)
    f = click.option(
        "--length-unit", type=click.Choice(sorted(LENGTH_UNITS)), default=None,
        help="Length unit of the data file (default: the model file's).",
    )(f)
    return f


def model_argument(f):
    return click.argument("model_path", metavar="MODEL.toml", type=click.Path(dir_okay=False, path_type=Path))(f)


def load_model(path: Path) -> ModelFile:
    return read_model(path)


def data_units(mf: ModelFile, length_unit, angle_unit) -> Units:
    return mf.units.with_overrides(length_unit, angle_unit)


def prepare_output_dir(out: Path, names: list[str], force: bool) -> Path:
    """Check that ``out`` can take the outputs ``names``: refuse to overwrite any of them without
    ``force``. Nothing is created here: the atomic writers create the folder with the first file,
    so a run that fails before writing leaves no trace."""
    if out.exists() and not out.is_dir():
        raise HexcalError(f"{out}: exists and is not a folder")
    clash = [n for n in names if (out / n).exists()]
    if clash and not force:
        raise HexcalError(f"{out}: already holds {', '.join(clash)}; use --force to overwrite, or choose another --out")
    return out


def force_option(f):
    """``--force``: allow overwriting existing output files."""
    return click.option("--force", is_flag=True, help="Overwrite existing output files.")(f)


def check_output_file(path: Path, inputs: list[Path], force: bool) -> None:
    """Refuse to write an output over one of the input files (even with ``force``), or over an
    existing file without ``force``."""
    for p in inputs:
        if p.exists() and path.exists() and path.resolve() == p.resolve():
            raise HexcalError(f"{path}: is also an input file; choose another output name")
    if path.exists() and not force:
        raise HexcalError(f"{path}: already exists; use --force to overwrite, or choose another output name")


def fmt_length(value_si: float, units: Units) -> str:
    return f"{value_si / units.length_scale:.6g} {units.length}"


def fmt_angle(value_si: float, units: Units) -> str:
    return f"{value_si / units.angle_scale:.6g} {units.angle}"
