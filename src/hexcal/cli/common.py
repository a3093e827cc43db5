"""Options and helpers shared by the commands: the option vocabulary (``-o/--out``, ``--force``,
``--quiet``, ``--seed``, ``--json``, units), model loading, output folders.

Start-up is part of the interface: this module and every command module import only click, rich's
console and hexcal's light modules at the top; the numerical stack (numpy, scipy, polars,
matplotlib) loads inside the commands that use it, so that ``hexcal --help`` and ``hexcal CMD
--help`` answer at once.
"""

from __future__ import annotations

import json
import math
import signal
import threading
from contextlib import contextmanager
from pathlib import Path
from typing import TYPE_CHECKING

import click
from rich.console import Console

from ..errors import HexcalError
from ..io.units import ANGLE_UNITS, LENGTH_UNITS

if TYPE_CHECKING:
    from ..io.model_file import ModelFile
    from ..io.units import Units

console = Console(stderr=False, highlight=False)
err_console = Console(stderr=True, highlight=False)

DEFAULT_SIGMA_POSITION = 1e-5  # m: 10 um, laser-tracker class
DEFAULT_SIGMA_ORIENTATION = math.radians(0.01)  # rad: 0.01 deg, 6-DoF probe class


class AliasedOption(click.Option):
    """An option with old spellings that still work but are left out of the help
    (``hidden_aliases``: e.g. ``--output`` for ``-o/--out``)."""

    def __init__(self, *args, hidden_aliases=(), **kwargs):
        super().__init__(*args, **kwargs)
        self.hidden_aliases = tuple(hidden_aliases)

    def get_error_hint(self, ctx):
        return " / ".join(f"'{o}'" for o in self.opts if o not in self.hidden_aliases)

    def get_help_record(self, ctx):
        shown = [o for o in self.opts if o not in self.hidden_aliases]
        opts, self.opts = self.opts, shown
        try:
            return super().get_help_record(ctx)
        finally:
            self.opts = opts


def out_option(help: str, folder: bool = False, required: bool = True, default: Path | None = None):
    """``-o/--out PATH``: where a command writes (a file, or a ``folder``); the older spelling
    ``--output`` still works."""
    kind = click.Path(file_okay=not folder, dir_okay=folder, path_type=Path)
    return click.option("-o", "--out", "--output", "out", cls=AliasedOption, hidden_aliases=("--output",),
                        required=required and default is None, default=default, show_default=default is not None,
                        type=kind, metavar="DIR" if folder else "FILE", help=help)


def result_option(use: str):
    """``--result RESULT.json``: the calibration's result.json, for ``use``; by default the one
    beside the model, when there."""
    return click.option("--result", "result_path", type=click.Path(dir_okay=False, path_type=Path), default=None,
                        metavar="RESULT.json",
                        help=f"The calibration's result.json: {use} [default: the result.json beside MODEL.toml, "
                             "when there].")


def force_option(f):
    """``--force``: allow overwriting existing output files."""
    return click.option("--force", is_flag=True, help="Overwrite existing output files.")(f)


def seed_option(help: str = "Seed of every random draw.", default: int = 0):
    """``--seed N``: the seed of every random draw of the command (same seed, same output)."""
    return click.option("--seed", type=int, default=default, show_default=True, help=help)


_QUIET = "hexcal.quiet"  # key of ctx.meta: -q/--quiet was given


def _set_quiet(ctx, param, value):
    ctx.meta[_QUIET] = bool(value)
    console.quiet = bool(value) or bool(ctx.params.get("as_json"))


def _set_json(ctx, param, value):
    console.quiet = bool(value) or ctx.meta.get(_QUIET, False)
    return value


def quiet_option(f):
    """``-q/--quiet``: no progress, summary or notes (warnings and errors still go to stderr).
    The option acts through the consoles, so the command takes no ``quiet`` argument."""
    return click.option("-q", "--quiet", is_flag=True, callback=_set_quiet, is_eager=True, expose_value=False,
                        help="Print nothing but warnings and errors.")(f)


def note(text: str) -> None:
    """An aside on stderr, neither a result nor a warning (``note: text``): -q/--quiet silences it."""
    ctx = click.get_current_context(silent=True)
    if ctx is None or not ctx.meta.get(_QUIET, False):
        err_console.print(f"note: {text}", markup=False, soft_wrap=True)


def json_option(f):
    """``--json``: the command's results as one JSON document on stdout, instead of the tables."""
    return click.option("--json", "as_json", is_flag=True, callback=_set_json, is_eager=True,
                        help="Print the results as JSON on stdout (for scripts) instead of tables.")(f)


def print_json(document) -> None:
    """Write ``document`` to stdout as JSON (NaN as null), whatever ``--quiet`` says."""
    click.echo(json.dumps(_finite(document), indent=1, allow_nan=False))


def _finite(value):
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: _finite(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_finite(v) for v in value]
    return value


STROKE_BOX = ("the stroke box: each half-range is the shortest reach of a pure motion from home along (about) "
              "+/-x, y, z of {B} before a leg leaves its stroke")


def box_options(default: str = STROKE_BOX, units: str = "model"):
    """``--translation`` / ``--rotation``: the workspace box around home (:class:`hexcal.workspace.Box`),
    ``default`` saying which box is used when they are left out, in ``units`` ("model" or "file")
    length and angle units."""

    def decorate(f):
        f = click.option("--rotation", type=float, default=None,
                         help="Workspace box half-range of the rotation angles about x, y, z of {B} (xyz extrinsic, "
                              f"before the home orientation), {units} angle units [default: {default}].")(f)
        f = click.option("--translation", type=float, default=None,
                         help="Workspace box half-range of the translations along x, y, z of {B} from home, "
                              f"{units} length units [default: {default}].")(f)
        return f

    return decorate


def workspace_box(default, units: Units, translation: float | None, rotation: float | None):
    """The box of ``--translation`` / ``--rotation`` (model units), either one left out taken from
    ``default()`` (a :class:`~hexcal.workspace.Box`, computed only when needed)."""
    from ..workspace import Box
    for name, v in (("--translation", translation), ("--rotation", rotation)):
        if v is not None and not (math.isfinite(v) and v >= 0):
            raise click.BadParameter("must be a non-negative half-range", param_hint=name)
    t = None if translation is None else translation * units.length_scale
    r = None if rotation is None else rotation * units.angle_scale
    if t is not None and r is not None:
        return Box(t, r)
    base = default()
    return Box(base.translation if t is None else t, base.rotation if r is None else r)


_M_ARENA_MAX = -8  # glibc's ``mallopt`` parameter (malloc.h)


def share_heaps() -> None:
    """Let this process's threads allocate from at most two malloc heaps (glibc's ``M_ARENA_MAX``;
    elsewhere nothing changes). By default every thread that allocates gets a heap of its own,
    which keeps the memory its blocks freed: hundreds of MiB on a 10^6-row run of ``compensate``,
    ``ik`` or ``fk``. A setting of the whole process, so the commands make it, not the library;
    called before the first helper thread starts."""
    import ctypes

    try:
        mallopt = getattr(ctypes.CDLL(None), "mallopt", None)  # the C library of the process
    except (OSError, TypeError):  # no C library to open by the process handle (Windows)
        return
    if mallopt is not None:
        mallopt(_M_ARENA_MAX, 2)


@contextmanager
def interrupt_between_chunks():
    """Defer Ctrl-C during chunked work to the next ``checkpoint()`` (yielded), called between chunks.

    A KeyboardInterrupt raised at an arbitrary instruction can land inside a progress bar's lock
    or a thread pool's shutdown and leave the process unable to exit; raised from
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
        from rich.progress import Progress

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
    from ..io.model_file import read_model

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


def check_output_file(path: Path, inputs: list[Path], force: bool) -> None:
    """Refuse to write an output over one of the input files (even with ``force``), or over an
    existing file without ``force``."""
    for p in inputs:
        if p.exists() and path.exists() and path.resolve() == p.resolve():
            raise HexcalError(f"{path}: is also an input file; choose another output name")
    if path.exists() and not force:
        raise HexcalError(f"{path}: already exists; use --force to overwrite, or choose another output name")


def accept_suspect_option(f):
    """``--accept-suspect``: use a calibration whose fit-quality verdict is suspect or failed."""
    return click.option("--accept-suspect", is_flag=True,
                        help="Use a calibration whose fit-quality verdict is suspect or failed (see its "
                             "[calibration.quality] reasons).")(f)


def check_quality(record, model_path, accept: bool) -> None:
    """Refuse a calibration record whose verdict is suspect or failed unless ``accept``; then warn.
    Records written before hexcal kept a verdict, and models without a record, pass."""
    quality = None if record is None else record.quality
    if quality is None or quality.ok:
        return
    reasons = "; ".join(quality.reasons) or "no reason recorded"
    if not accept:
        raise HexcalError(f"{model_path}: the calibration is {quality.status} ({reasons}); refusing to use it: "
                          "recalibrate after fixing the cause, or pass --accept-suspect")
    err_console.print(f"warning: {model_path}: using a {quality.status} calibration ({reasons})",
                      markup=False, soft_wrap=True)

