"""A LinuxCNC configuration written from the user's template (a stock or own ``hexapod.ini``).

:func:`configure_from_template` merges hexcal's INI settings into the template (:func:`merge_ini`)
and then makes the template's HAL entries fit the exported kinematics, so that the written INI runs
as written:

* ``--format linuxcnc`` (genhexkins): hexcal's HAL file sets the genhexkins geometry. A template HAL
  line that sets the same pins (the sample's ``kinematics.hal``, and its ``tool-offset`` net, which
  would move the calibrated tool frame) cannot stay. A HAL file made only of such lines is the
  template's geometry file: its ``HALFILE`` entry names hexcal's HAL file instead.
* ``--format linuxcnc-kins`` (component ``NAME``): genhexkins' read-only status pins
  (``fwd-kins-fail``, ``last-iterations``, ``max-iterations``) are renamed ``NAME.*``; every other
  genhexkins pin, and the pins of switchable kinematics (``motion.switchkins-type``,
  ``kinstype.is-N``), do not exist, so lines naming them are dropped. A HAL file left with no
  command is genhexkins' geometry file, and its entry is dropped.

Each dropped or rewritten INI entry gets a ``# hexcal:`` comment line saying what and why. A HAL file
(beside the template) that needs changes is not edited: a fixed copy, ``INI-STEM.NAME.hal``, is
written beside the INI with each changed line marked, and the INI names the copy. A change hexcal
cannot make cleanly (a continued HAL line, a Tcl HAL file) is a ``ValueError`` naming the file and
line. The template and its files are only read.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

from .controllers import merge_ini

__all__ = ["ConfigFiles", "configure_from_template", "hal_set_pins", "template_hal_files"]

#: genhexkins' output pins that the calibrated-kinematics component has under the same names.
GENHEXKINS_STATUS_PINS = ("fwd-kins-fail", "last-iterations", "max-iterations")
_HAL_KEYS = ("HALFILE", "POSTGUI_HALFILE", "HALCMD")
_PIN = re.compile(r"(?<![\w.-])(genhexkins\.[\w.-]+|kinstype\.is-\d+|motion\.switchkins-type)(?![\w.-])")
_ENTRY = re.compile(r"^\s*([A-Z_]+)\s*=\s*(.*?)\s*$")
_SECTION = re.compile(r"^\s*\[([^\]]+)\]\s*$")


@dataclass(frozen=True)
class ConfigFiles:
    """The written configuration: the INI text and the fixed HAL copies (``{file name: text}``, to
    be written beside the INI)."""

    ini: str
    hal_copies: dict[str, str]


def _hal_entries(template: str):
    """``(line index, key, value)`` of the [HAL] section's HALFILE, POSTGUI_HALFILE and HALCMD lines."""
    section = None
    for k, line in enumerate(template.splitlines()):
        if m := _SECTION.match(line):
            section = m.group(1)
        elif section == "HAL" and (m := _ENTRY.match(line)) and m.group(1) in _HAL_KEYS:
            yield k, m.group(1), m.group(2)


def template_hal_files(template: str) -> list[str]:
    """The HAL file names that the template's [HAL] section names as written (``LIB:`` files, found
    in LinuxCNC's library, left out): the ones to look for beside the template."""
    names = []
    for _, key, value in _hal_entries(template):
        name = value.split()[0] if value.split() else ""
        if key != "HALCMD" and name and not name.startswith("LIB:") and name not in names:
            names.append(name)
    return names


def hal_set_pins(hal_text: str) -> frozenset[str]:
    """The pins that a HAL file's ``setp`` lines set."""
    words = (line.split() for line in hal_text.splitlines())
    return frozenset(w[1] for w in words if len(w) > 1 and w[0] == "setp")


def _fix_command(command: str, kinematics: str, hal_pins: frozenset[str], hal_name: str) -> tuple[str | None, str]:
    """A HAL command for ``kinematics``: ``(command, "")`` when it works as written, else
    ``(renamed command or None when dropped, why)``."""
    pins = _PIN.findall(command.split("#", 1)[0])
    if kinematics == "genhexkins":
        clash = [p for p in pins if p in hal_pins]
        if clash:
            return None, f"hexcal's {hal_name} sets {clash[0]} (the calibrated geometry)"
        return command, ""
    missing = [p for p in pins if p.removeprefix("genhexkins.") not in GENHEXKINS_STATUS_PINS]
    if missing:
        p = missing[0]
        why = (f"{kinematics} is not a switchable kinematics (no {p})" if not p.startswith("genhexkins.")
               else f"{p} is a genhexkins pin; {kinematics} compiles the model in and has no such pin")
        return None, why
    if not pins:
        return command, ""
    renamed = _PIN.sub(lambda m: kinematics + m.group(1)[len("genhexkins"):], command)
    return renamed, f"genhexkins' status pins are {kinematics}'s"


def _fix_hal_file(path: str, text: str, kinematics: str, hal_pins, hal_name) -> tuple[str | None, bool]:
    """A HAL file for ``kinematics``: ``(None, False)`` when it works as written, else (the fixed copy,
    whether every command in it was dropped). ``ValueError`` ``path:line: ...`` for a change that
    cannot be made cleanly."""
    out = [f"# hexcal: a copy of {path} for the kinematics {kinematics}; hexcal's changes are marked '# hexcal:'."]
    changed, kept, continued = False, 0, False
    for n, line in enumerate(text.splitlines(), start=1):
        body = line.split("#", 1)[0].strip()
        fixed, why = (line, "") if not body else _fix_command(line, kinematics, hal_pins, hal_name)
        if why and (continued or body.endswith("\\") or path.endswith(".tcl")):
            raise ValueError(
                f"{path}:{n}: {why}: hexcal does not rewrite "
                + ("a Tcl HAL file" if path.endswith(".tcl") else "a continued HAL line")
                + ": edit it by hand"
            )
        continued = body.endswith("\\")
        if why:
            changed = True
            out.append(f"# hexcal: {'dropped' if fixed is None else 'renamed'}, {why}: {line.strip()}")
        if fixed is not None:
            out.append(fixed)
            kept += bool(body)
    return ("\n".join(out) + "\n", kept == 0) if changed else (None, False)


def configure_from_template(
    template: str,
    settings: str,
    kinematics: str,
    hal_files: dict[str, tuple[str, str]],
    hal_output: str | None,
    copy_prefix: str,
    hal_pins: frozenset[str] = frozenset(),
) -> ConfigFiles:
    """The INI of ``template`` with ``settings`` merged in and its HAL entries fitted to ``kinematics``
    (``"genhexkins"`` or the component's name), and the fixed copies of its HAL files.

    ``hal_files``: ``{name as the INI writes it: (path for messages, text)}`` of the template's HAL
    files that exist (:func:`template_hal_files`); ``hal_output``: hexcal's genhexkins HAL file as
    the written INI names it, and ``hal_pins`` the pins it sets (genhexkins only); a fixed copy of
    ``NAME`` is called ``copy_prefix + NAME``.
    """
    merged = merge_ini(template, settings)
    lines = merged.splitlines()
    copies: dict[str, str] = {}
    replace: dict[int, list[str]] = {}
    output_named = False
    for k, key, value in _hal_entries(merged):
        entry = f"{key} = {value}"
        if key == "HALCMD":
            fixed, why = _fix_command(value, kinematics, hal_pins, hal_output or "")
            if why:
                replace[k] = [f"# hexcal: {'dropped' if fixed is None else 'rewrote'} '{entry}': {why}"]
                replace[k] += [] if fixed is None else [f"HALCMD = {fixed}"]
            continue
        name, _, rest = value.partition(" ")
        if name == hal_output:
            output_named = True
        if name not in hal_files or name == hal_output:
            continue
        path, text = hal_files[name]
        copy, geometry_only = _fix_hal_file(path, text, kinematics, hal_pins, hal_output or "")
        if copy is None:
            continue
        if geometry_only and kinematics == "genhexkins" and key == "HALFILE" and not output_named:
            replace[k] = [f"# hexcal: '{entry}' is genhexkins' geometry: replaced by hexcal's {hal_output}",
                          f"{key} = {' '.join([hal_output, rest]).strip()}"]
            output_named = True
        elif geometry_only:
            what = (f"genhexkins' geometry, which hexcal's {hal_output} sets" if kinematics == "genhexkins"
                    else f"genhexkins' geometry and pins: the component {kinematics} compiles the model in")
            replace[k] = [f"# hexcal: dropped '{entry}': it holds only {what}"]
        else:
            new = copy_prefix + name.rsplit("/", 1)[-1]
            copies[new] = copy
            replace[k] = [f"# hexcal: '{entry}' names pins that {kinematics} lacks or renames: {new} is a copy "
                          "with the changes marked",
                          f"{key} = {' '.join([new, rest]).strip()}"]
    out = [row for k, line in enumerate(lines) for row in replace.get(k, [line])]
    if kinematics == "genhexkins" and hal_output and not output_named:
        out = _add_halfile(out, hal_output)
    return ConfigFiles("\n".join(out) + "\n", copies)


def _add_halfile(lines: list[str], hal_output: str) -> list[str]:
    """``lines`` with ``HALFILE = hal_output`` after the [HAL] section's last HALFILE (LinuxCNC runs
    them in order, after the kinematics module is loaded), or a new [HAL] section."""
    section, last = None, None
    for k, line in enumerate(lines):
        if m := _SECTION.match(line):
            section = m.group(1)
        elif section == "HAL" and (m := _ENTRY.match(line)) and m.group(1) == "HALFILE":
            last = k
    new = ["# hexcal: the genhexkins geometry", f"HALFILE = {hal_output}"]
    if last is None:
        return lines + ["", "[HAL]", *new]
    return lines[: last + 1] + new + lines[last + 1:]
