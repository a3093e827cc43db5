"""The LinuxCNC configuration written from a template (no LinuxCNC needed): the INI entries and HAL
files that cannot work with the exported kinematics are dropped, rewritten or copied fixed, each
change commented, the template left as it was. The stock hexapod sample (Debian's linuxcnc-uspace,
GPL-2, read where it is installed) is the main case; small templates written here cover the rest."""

import shutil
from pathlib import Path

import pytest
from clirun import run

from hexcal.io.controllers import LINUXCNC_SAMPLE_DIR, linuxcnc_hal
from hexcal.io.linuxcnc_config import configure_from_template, hal_set_pins, template_hal_files
from hexcal.io.model_file import write_model
from hexcal.io.units import Units
from hexcal.model import docking_simulator

SAMPLE = Path(LINUXCNC_SAMPLE_DIR)
needs_sample = pytest.mark.skipif(
    not (SAMPLE / "hexapod.ini").is_file(),
    reason=f"the LinuxCNC hexapod sample {SAMPLE} is absent (Debian package linuxcnc-uspace; .ci/run installs it)",
)
SETTINGS = "# written by hexcal\n[KINS]\nKINEMATICS = {kins}\nJOINTS = 6\n"
HAL_PINS = hal_set_pins(linuxcnc_hal(docking_simulator()))


def commands(text):
    """The uncommented, non-empty lines of a text, spaces normalised."""
    return [" ".join(line.split()) for line in text.splitlines() if line.strip() and not line.lstrip().startswith("#")]


def sample_config(kinematics, hal_output=None):
    template = (SAMPLE / "hexapod.ini").read_text()
    files = {n: (str(SAMPLE / n), (SAMPLE / n).read_text()) for n in template_hal_files(template)}
    return template, configure_from_template(template, SETTINGS.format(kins=kinematics), kinematics, files, hal_output,
                                             "calibrated.", HAL_PINS if hal_output else frozenset())


@needs_sample
def test_sample_for_the_component():
    template, config = sample_config("hexcalkins")
    assert template_hal_files(template) == ["kinematics.hal", "hexapod_postgui.hal"]
    got = commands(config.ini)
    assert "KINEMATICS = hexcalkins" in got and "KINEMATICS = genhexkins" not in got
    hal = [c for c in got if c.startswith(("HALFILE", "HALCMD", "POSTGUI"))]
    assert hal == ["HALFILE = LIB:basic_sim.tcl", "HALCMD = loadusr -W hexagui",
                   "POSTGUI_HALFILE = calibrated.hexapod_postgui.hal"]
    notes = [line for line in config.ini.splitlines() if line.startswith("# hexcal:")]
    assert len(notes) == 3
    assert "dropped 'HALFILE = kinematics.hal'" in notes[0] and "compiles the model in" in notes[0]
    assert "dropped 'HALCMD = net :kinstype-select" in notes[1] and "not a switchable kinematics" in notes[1]
    assert "'POSTGUI_HALFILE = hexapod_postgui.hal'" in notes[2]
    # every other entry of the template is kept, in its order
    changed = ("HALFILE = kinematics.hal", "HALCMD = net :kinstype-select", "POSTGUI_HALFILE", "KINEMATICS")
    kept = [c for c in commands(template) if not c.startswith(changed)]
    assert [c for c in got if c in kept] == kept
    assert list(config.hal_copies) == ["calibrated.hexapod_postgui.hal"]
    copy = config.hal_copies["calibrated.hexapod_postgui.hal"]
    original = commands((SAMPLE / "hexapod_postgui.hal").read_text())
    fixed = commands(copy)
    assert len(original) == 22 and len(fixed) == 19  # the three kinstype.is-N nets dropped
    assert fixed == [c.replace("genhexkins.", "hexcalkins.") for c in original if "kinstype." not in c]
    assert sum("genhexkins." in c for c in original) == 3 and not any("genhexkins." in c for c in fixed)
    assert copy.count("# hexcal: dropped,") == 3 and copy.count("# hexcal: renamed,") == 3


@needs_sample
def test_sample_for_genhexkins():
    template, config = sample_config("genhexkins", "calibrated.hal")
    got = commands(config.ini)
    hal = [c for c in got if c.startswith(("HALFILE", "HALCMD", "POSTGUI"))]
    assert hal == ["HALFILE = LIB:basic_sim.tcl", "HALFILE = calibrated.hal", "HALCMD = loadusr -W hexagui",
                   "HALCMD = net :kinstype-select <= motion.analog-out-03 => motion.switchkins-type",
                   "POSTGUI_HALFILE = hexapod_postgui.hal"]
    notes = [line for line in config.ini.splitlines() if line.startswith("# hexcal:")]
    assert notes == ["# hexcal: 'HALFILE = kinematics.hal' is genhexkins' geometry: "
                     "replaced by hexcal's calibrated.hal"]
    assert config.hal_copies == {}
    # hexcal's HAL file written over the template's kinematics.hal: the entry stays, unchanged
    _, config = sample_config("genhexkins", "kinematics.hal")
    assert "HALFILE = kinematics.hal" in commands(config.ini) and "# hexcal:" not in config.ini


def configure(tmp_path, template, files, kinematics="genhexkins"):
    hal_files = {}
    for name, text in files.items():
        (tmp_path / name).write_text(text)
        hal_files[name] = (str(tmp_path / name), text)
    return configure_from_template(template, SETTINGS.format(kins=kinematics), kinematics, hal_files,
                                   "calibrated.hal" if kinematics == "genhexkins" else None, "calibrated.",
                                   HAL_PINS if kinematics == "genhexkins" else frozenset())


def test_genhexkins_mixed_file_is_copied_without_the_geometry_lines(tmp_path):
    """A HAL file that nets the tool offset besides other work: the copy drops the tool-offset net
    (it would move the calibrated tool frame) and keeps the rest; with no geometry file in the
    template, hexcal's HAL file is added after the last HALFILE."""
    template = "[HAL]\nHALFILE = LIB:basic_sim.tcl\nHALFILE = machine.hal\nHALCMD = setp genhexkins.base.0.x 1\n"
    machine = ("loadrt and2\n# tool\nnet tool-offset genhexkins.tool-offset motion.tooloffset.z\n"
               "addf and2.0 servo-thread\n")
    config = configure(tmp_path, template, {"machine.hal": machine})
    assert commands(config.ini) == ["[HAL]", "HALFILE = LIB:basic_sim.tcl", "HALFILE = calibrated.machine.hal",
                                    "HALFILE = calibrated.hal", "[KINS]", "KINEMATICS = genhexkins", "JOINTS = 6"]
    assert ("dropped 'HALCMD = setp genhexkins.base.0.x 1': hexcal's calibrated.hal sets genhexkins.base.0.x"
            in config.ini)
    copy = config.hal_copies["calibrated.machine.hal"]
    assert commands(copy) == ["loadrt and2", "addf and2.0 servo-thread"]
    assert "# hexcal: dropped, hexcal's calibrated.hal sets genhexkins.tool-offset" in copy
    # a file that works as written is left alone; a file with no genhexkins line neither
    assert configure(tmp_path, "[HAL]\nHALFILE = ok.hal\n", {"ok.hal": "loadrt and2\n"}).hal_copies == {}


@pytest.mark.parametrize("name, text, line, what", [
    ("kins.tcl", "# geometry\nsetp genhexkins.base.0.x 1\n", 2, "a Tcl HAL file"),
    ("post.hal", "net a <= x \\\n  => genhexkins.base.0.y\n", 2, "a continued HAL line"),
    ("post2.hal", "net a <= genhexkins.platform.1.z \\\n  => x\n", 1, "a continued HAL line"),
])
def test_changes_that_cannot_be_made_cleanly(tmp_path, name, text, line, what):
    with pytest.raises(ValueError) as err:
        configure(tmp_path, f"[HAL]\nHALFILE = {name}\n", {name: text}, "hexcalkins")
    message = str(err.value)
    assert message.startswith(f"{tmp_path / name}:{line}: genhexkins.") and what in message and "\n" not in message


def test_component_renames_status_pins_in_halcmd(tmp_path):
    config = configure(tmp_path, "[HAL]\nHALCMD = net f <= genhexkins.fwd-kins-fail => x.in\nHALCMD = loadrt and2\n",
                       {}, "mykins")
    assert commands(config.ini)[1:3] == ["HALCMD = net f <= mykins.fwd-kins-fail => x.in", "HALCMD = loadrt and2"]
    assert "# hexcal: rewrote 'HALCMD = net f <= genhexkins.fwd-kins-fail => x.in'" in config.ini


@pytest.fixture
def model_file(tmp_path):
    path = tmp_path / "model.toml"
    write_model(path, docking_simulator(), Units("mm", "deg", "xyz"))
    return path


@needs_sample
def test_cli_writes_the_sample_configuration(model_file, tmp_path, capsys):
    """The template and its files are only read; the copy is an output like the others (refused when
    it exists, without --force); the INI must sit beside the template."""
    cfg = tmp_path / "cfg"
    shutil.copytree(SAMPLE, cfg)
    before = {p.name: p.read_bytes() for p in cfg.iterdir() if p.is_file()}
    args = ["export", str(model_file), "--format", "linuxcnc-kins", "-o", str(tmp_path / "hexcalkins.comp"),
            "--ini", str(cfg / "calibrated.ini"), "--ini-template", str(cfg / "hexapod.ini")]
    code, out, err = run(args, capsys)
    assert code == 0, err
    assert f"{cfg / 'calibrated.hexapod_postgui.hal'} and {cfg / 'calibrated.ini'}" in out
    assert {p.name: p.read_bytes() for p in cfg.iterdir() if p.is_file() and p.name in before} == before
    (cfg / "calibrated.ini").unlink()
    (tmp_path / "hexcalkins.comp").unlink()
    code, _, err = run(args, capsys)
    assert code == 1 and "calibrated.hexapod_postgui.hal: already exists; use --force" in err
    assert not (cfg / "calibrated.ini").exists()
    code, _, err = run(args + ["--force"], capsys)
    assert code == 0, err
    code, _, err = run(args[:7] + [str(tmp_path / "elsewhere.ini")] + args[8:] + ["--force"], capsys)
    assert code == 2 and "is not in the folder of" in err and not (tmp_path / "elsewhere.ini").exists()


def test_cli_error_names_the_hal_file_and_line(model_file, tmp_path, capsys):
    (tmp_path / "hexapod.ini").write_text("[HAL]\nHALFILE = kins.tcl\n")
    (tmp_path / "kins.tcl").write_text("# x\n\nsetp genhexkins.base.0.x 1\n")
    code, _, err = run(["export", str(model_file), "--format", "linuxcnc-kins", "-o", str(tmp_path / "k.comp"),
                        "--ini", str(tmp_path / "c.ini"), "--ini-template", str(tmp_path / "hexapod.ini")], capsys)
    errors = [line for line in err.splitlines() if line.startswith("hexcal: error:")]
    assert code == 1 and len(errors) == 1 and err.strip().endswith(errors[0])
    assert f"{tmp_path / 'kins.tcl'}:3: genhexkins.base.0.x is a genhexkins pin" in err
    assert not (tmp_path / "k.comp").exists() and not (tmp_path / "c.ini").exists()
