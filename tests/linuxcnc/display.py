#!/usr/bin/python3
"""Headless LinuxCNC display for hexcal's tests (run by LinuxCNC as [DISPLAY]DISPLAY, with Debian's
python3 and its `linuxcnc` module): machine on, home all joints, then one MDI G0 per pose, each
after its HAL pin values, if any, are set by `halcmd setp`; records joint and Cartesian positions after
homing and after each move, and every error message.

The job file named by $HEXCAL_LINUXCNC_JOB holds {"poses": [[x, y, z, a, b, c], ...], "out": path} and
optionally "pins": [[[pin, value], ...], ...], one list per pose.
"""
import json
import os
import subprocess
import sys
import time

import linuxcnc

job = json.load(open(os.environ["HEXCAL_LINUXCNC_JOB"]))
stat, command, errors = linuxcnc.stat(), linuxcnc.command(), linuxcnc.error_channel()
result = {"errors": [], "homed": False, "home": None, "moves": []}


def poll_errors():
    while True:
        e = errors.poll()
        if not e:
            return
        result["errors"].append(e[1])


def wait(condition, timeout, what):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        stat.poll()
        poll_errors()
        if condition():
            return True
        time.sleep(0.005)
    result["errors"].append(f"timeout: {what}")
    return False


def positions():
    stat.poll()
    return {"joints": list(stat.joint_actual_position[:6]), "pose": list(stat.actual_position[:6])}


def snapshot(timeout=10.0, settle=0.05, still=1e-12):
    """Joint and Cartesian positions once they have stopped moving (by less than ``still``, machine
    units, between two polls): ``inpos`` can be true while a loaded machine's servo thread still
    finishes the move's last cycles, and forward kinematics may move the last bits every cycle."""
    end = time.monotonic() + timeout
    last = positions()
    while time.monotonic() < end:
        time.sleep(settle)
        now = positions()
        if max(abs(a - b) for k in now for a, b in zip(now[k], last[k])) <= still:
            return now
        last = now
    result["errors"].append("timeout: positions still moving")
    return last


def run():
    command.state(linuxcnc.STATE_ESTOP_RESET)
    command.state(linuxcnc.STATE_ON)
    if not wait(lambda: stat.task_state == linuxcnc.STATE_ON, 10, "machine on"):
        return
    command.mode(linuxcnc.MODE_MANUAL)
    command.wait_complete()
    command.home(-1)
    if not wait(lambda: all(stat.homed[:6]) and stat.inpos, 30, "homing"):
        return
    result["homed"] = True
    wait(lambda: stat.inpos, 5, "in position after homing")
    result["home"] = snapshot()
    command.mode(linuxcnc.MODE_MDI)
    command.wait_complete()
    for k, p in enumerate(job["poses"]):
        if job.get("pins"):
            setp = "".join(f"setp {pin} {value}\n" for pin, value in job["pins"][k])
            res = subprocess.run(["halcmd", "-f"], input=setp, capture_output=True, text=True)
            if res.returncode != 0:
                result["errors"].append(f"halcmd: {res.stdout}{res.stderr}")
                return
        command.mdi("G90 G21 G0 " + " ".join(f"{k}{v!r}" for k, v in zip("XYZABC", p)))
        command.wait_complete(30)
        if not wait(lambda: stat.interp_state == linuxcnc.INTERP_IDLE and stat.inpos and stat.queue == 0, 30, "move"):
            return
        result["moves"].append(snapshot())


try:
    run()
finally:
    poll_errors()
    with open(job["out"], "w") as f:
        json.dump(result, f)
    sys.exit(0)
