"""The real LinuxCNC 2.9 (Debian's linuxcnc-uspace and linuxcnc-uspace-dev) for the tests.

* :class:`KinsHarness`: ``linuxcnc/kins_harness.c`` loads a kinematics module (genhexkins.so or a
  component built by halcompile) with stub HAL/RTAPI functions and runs its inverse and forward
  kinematics on many poses in one process.
* :func:`run_stack`: the whole LinuxCNC, headless: ``linuxcnc CONFIG.ini`` with ``linuxcnc/display.py``
  as its display (machine on, home, one MDI move per pose). As root, rtapi_app runs as uid 65534
  with its FIFO in a folder of that user (``RTAPI_UID``, ``RTAPI_FIFO_PATH``). Runs are serialised
  with a lock file: LinuxCNC allows one instance per machine.
"""

from __future__ import annotations

import fcntl
import json
import os
import shutil
import signal
import subprocess
import tempfile
import time
from pathlib import Path

from hexcal.io.controllers import LINUXCNC_SAMPLE_DIR, merge_ini

HERE = Path(__file__).parent / "linuxcnc"
MODULES = Path("/usr/lib/linuxcnc/modules")
SAMPLE = Path(LINUXCNC_SAMPLE_DIR)
DEBIAN_PYTHON = "/usr/bin/python3"
NOBODY = 65534
LINUXCNC_LOCK = Path("/tmp/linuxcnc.lock")


def missing() -> str | None:
    """Why the real LinuxCNC cannot run here (None when it can)."""
    needs = {
        f"{MODULES}/genhexkins.so (Debian package linuxcnc-uspace)": (MODULES / "genhexkins.so").exists(),
        "the linuxcnc command (linuxcnc-uspace)": shutil.which("linuxcnc") is not None,
        "halcompile (linuxcnc-uspace-dev)": shutil.which("halcompile") is not None,
        "a C compiler (cc or gcc)": shutil.which("cc") is not None or shutil.which("gcc") is not None,
        f"the sample configuration {SAMPLE}": (SAMPLE / "hexapod.ini").exists(),
    }
    absent = [what for what, ok in needs.items() if not ok]
    if not absent:
        probe = subprocess.run([DEBIAN_PYTHON, "-c", "import linuxcnc"], capture_output=True)
        if probe.returncode != 0:
            absent.append(f"the linuxcnc Python module for {DEBIAN_PYTHON}")
    return f"real LinuxCNC tier skipped, missing: {'; '.join(absent)} (.ci/run installs them)" if absent else None


def cannot_install() -> str | None:
    """Why a component cannot be installed for the full stack (rtapi_app loads modules only from
    /usr/lib/linuxcnc/modules)."""
    return None if os.access(MODULES, os.W_OK) else f"real LinuxCNC component test skipped: {MODULES} is not writable"


class KinsHarness:
    """The kinematics-only harness, compiled once into ``folder``."""

    def __init__(self, folder: Path):
        self.exe = folder / "kins_harness"
        cc = shutil.which("cc") or shutil.which("gcc")
        subprocess.run(
            [cc, "-std=gnu99", "-O2", "-Wall", "-Werror", "-rdynamic", "-o", str(self.exe), str(HERE / "kins_harness.c"), "-ldl"],
            check=True,
            capture_output=True,
            text=True,
        )

    def run(self, module: Path, commands: list[str]) -> list[str]:
        """Output lines of the ``commands`` (see kins_harness.c) run on ``module``."""
        res = subprocess.run(
            [str(self.exe), str(module)], input="\n".join(commands) + "\n", capture_output=True, text=True, timeout=60
        )
        if res.returncode != 0:
            raise RuntimeError(f"kins_harness failed ({res.returncode}): {res.stderr[-2000:]}")
        return res.stdout.splitlines()


def setp_lines(hal_text: str) -> list[str]:
    """The ``setp`` lines of a HAL file."""
    return [line.strip() for line in hal_text.splitlines() if line.strip().startswith("setp ")]


def copy_sample(folder: Path) -> Path:
    """A writable copy of the stock hexapod sample configuration."""
    shutil.copytree(SAMPLE, folder)
    for p in folder.rglob("*"):
        p.chmod(p.stat().st_mode | 0o200)
    return folder


# Replaced for running without a screen: the display, the sample's screen-bound parts (pyvcp panel,
# hexagui, their post-GUI HAL file) and the tool-change dialog; moves made fast.
HEADLESS_DROP = ("PYVCP", "POSTGUI_HALFILE", "HALCMD=loadusr-Whexagui")
FAST = 1e4  # mm/s and deg/s, and 10x that per second for accelerations


def make_headless(ini: Path) -> None:
    """Edit a configuration's INI for running with :file:`linuxcnc/display.py` as its display: only
    the screen-bound entries and the speeds change (the kinematics and HAL files stay as written)."""
    lines = []
    for line in ini.read_text().splitlines():
        s = line.replace(" ", "")
        if any(s.startswith(d) for d in HEADLESS_DROP):
            continue
        if s == "HALFILE=LIB:basic_sim.tcl":
            line = "HALFILE = LIB:basic_sim.tcl -no_use_hal_manualtoolchange"
        lines.append(line)
    fast = [
        "[DISPLAY]",
        f"DISPLAY = {HERE / 'display.py'}",
        "[TRAJ]",
        f"DEFAULT_LINEAR_VELOCITY = {FAST}",
        f"MAX_LINEAR_VELOCITY = {FAST}",
        f"DEFAULT_LINEAR_ACCELERATION = {10 * FAST}",
        f"MAX_LINEAR_ACCELERATION = {10 * FAST}",
        f"DEFAULT_ANGULAR_VELOCITY = {FAST}",
        f"MAX_ANGULAR_VELOCITY = {FAST}",
    ]
    for n in range(6):
        fast += [f"[JOINT_{n}]", f"MAX_VELOCITY = {FAST}", f"MAX_ACCELERATION = {10 * FAST}"]
    for axis in "XYZABC":
        fast += [f"[AXIS_{axis}]", f"MAX_VELOCITY = {FAST}", f"MAX_ACCELERATION = {10 * FAST}"]
    ini.write_text(merge_ini("\n".join(lines) + "\n", "\n".join(fast) + "\n"))


def _rtapi_app_running() -> bool:
    for comm in Path("/proc").glob("[0-9]*/comm"):
        try:
            if comm.read_text().strip() == "rtapi_app":
                return True
        except OSError:  # the process ended meanwhile
            continue
    return False


def _wait_for_other_linuxcnc(timeout: float = 60.0) -> None:
    """Wait while another LinuxCNC runs on this machine: without a screen, the linuxcnc script shuts
    down the instance that holds /tmp/linuxcnc.lock. A lock left by a LinuxCNC that is no longer
    running (no rtapi_app process) is left for the script to clean up."""
    end = time.monotonic() + timeout
    while LINUXCNC_LOCK.exists():
        if not _rtapi_app_running():
            return
        if time.monotonic() > end:
            raise RuntimeError(f"another LinuxCNC is running ({LINUXCNC_LOCK} held for {timeout:.0f} s)")
        time.sleep(0.5)


def _run_linuxcnc(ini: Path, env: dict, timeout: float) -> subprocess.CompletedProcess:
    """Run the ``linuxcnc`` script in its own process group; on a timeout the whole group
    (linuxcncsvr, milltask, rtapi_app, ...) is ended, so that no LinuxCNC is left holding the lock."""
    proc = subprocess.Popen(["linuxcnc", str(ini)], cwd=ini.parent, env=env, stdin=subprocess.DEVNULL,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        out, err = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        for sig in (signal.SIGTERM, signal.SIGKILL):
            try:
                os.killpg(proc.pid, sig)
            except ProcessLookupError:
                break
            try:
                proc.communicate(timeout=10)
                break
            except subprocess.TimeoutExpired:
                continue
        raise RuntimeError(f"LinuxCNC did not finish within {timeout:.0f} s (its processes were ended)") from None
    return subprocess.CompletedProcess(proc.args, proc.returncode, out, err)


def run_stack(ini: Path, poses, timeout: float = 120.0, pins=None) -> dict:
    """Run LinuxCNC on ``ini`` with the headless display moving to ``poses`` ((N, 6): x y z in mm,
    a b c in degrees), each after ``halcmd setp`` of its ``pins`` (per pose a list of ``(pin, value
    text)``) when given. Returns the display's record (errors, homed, home, moves) and the log."""
    work = Path(tempfile.mkdtemp(prefix="hexcal-linuxcnc-"))
    try:
        job = work / "job.json"
        out = work / "result.json"
        job.write_text(json.dumps({"poses": [[float(v) for v in p] for p in poses], "out": str(out),
                                   "pins": None if pins is None else [[list(p) for p in pose] for pose in pins]}))
        env = dict(os.environ, HEXCAL_LINUXCNC_JOB=str(job))
        if os.geteuid() == 0:  # rtapi_app refuses root: run it as nobody, FIFO in nobody's folder
            fifo = work / "fifo"
            fifo.mkdir()
            os.chown(fifo, NOBODY, -1)
            work.chmod(0o755)
            env.update(RTAPI_UID=str(NOBODY), RTAPI_FIFO_PATH=str(fifo / "rtapi_fifo"))
        env.pop("DISPLAY", None)  # no X: the linuxcnc script asks no questions on a screen
        with open(Path(tempfile.gettempdir()) / "hexcal-linuxcnc-tests.lock", "w") as lock:
            fcntl.flock(lock, fcntl.LOCK_EX)
            _wait_for_other_linuxcnc()
            res = _run_linuxcnc(ini, env, timeout)
        log = res.stdout[-4000:] + res.stderr[-4000:]
        for name in ("linuxcnc_print.txt", "linuxcnc_debug.txt"):  # written on errors
            p = Path.home() / name
            if res.returncode != 0 and p.exists():
                log += f"\n--- {p}:\n" + p.read_text(errors="replace")[-4000:]
        if not out.exists():
            raise RuntimeError(f"LinuxCNC did not run the display (exit {res.returncode}):\n{log}")
        record = json.loads(out.read_text())
        record["log"] = log
        return record
    finally:
        shutil.rmtree(work, ignore_errors=True)
