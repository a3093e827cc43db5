"""The docs cannot drift: every shell block of README.md and docs/*.md runs, in order, on the
files that the document's earlier blocks create, and the output a ``console`` block quotes is
what the command prints.

Every fenced block carries a language: ``sh`` (commands, run), ``console`` (``$ command`` lines
run, the other lines are the expected output, ``...`` skips lines), or one that is not run
(``text`` for synopses, output and diagrams; ``toml``, ``python``, ``csv``). A shell block that
cannot run here is marked by ``<!-- docs-test: skip REASON -->`` on the line before it; a block
marked ``<!-- docs-test: file NAME -->`` (a file format example) is written to NAME for the
blocks after it.

Run time: about 35 s of CPU (80 s wall on a loaded 2-core machine), most of it in two blocks that
are worth their time because their figures are quoted: ``hexcal demo`` in compensation.md (two
calibrations and two reports, about 15 s) and the 4096-machine Monte Carlo of accuracy.md (about
8 s).
"""

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCS = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
SHELL = {"sh", "console"}
FENCE = re.compile(r"(?:<!-- docs-test: (?P<mark>\w+) (?P<reason>[^>]*?)-->\n)?```(?P<lang>[\w-]*)\n(?P<body>.*?)```",
                   re.S)
TIMEOUT = 180  # s per block


def blocks(path: Path):
    """``(line, lang, mark, reason, body)`` of every fenced block of ``path``."""
    text = path.read_text(encoding="utf-8")
    return [(text[:m.start("lang")].count("\n") + 1, m["lang"], m["mark"], (m["reason"] or "").strip(), m["body"])
            for m in FENCE.finditer(text)]


def commands(lang: str, body: str):
    """``[(command, expected output lines or None)]`` of a shell block (continuation lines joined)."""
    if lang == "sh":
        return [(body, None)]
    out, cmd, expected = [], None, []
    for line in body.splitlines():
        if line.startswith("$ "):
            if cmd is not None:
                out.append((cmd, expected))
            cmd, expected = line[2:], []
        elif cmd is not None and cmd.endswith("\\"):
            cmd += "\n" + line
        else:
            expected.append(line)
    if cmd is not None:
        out.append((cmd, expected))
    return out


def check_output(expected: list, actual: str, where: str) -> None:
    """The expected lines appear in ``actual`` in order (trailing spaces ignored; ``...`` skips)."""
    lines = [line.rstrip() for line in actual.splitlines()]
    k = 0
    for want in (w.rstrip() for w in expected):
        if want in ("", "..."):
            continue
        while k < len(lines) and lines[k] != want:
            k += 1
        assert k < len(lines), f"{where}: the docs quote a line that the command does not print:\n{want}\n" \
                               f"--- printed ---\n{actual}"
        k += 1


def test_every_block_says_what_it_is():
    untagged = [f"{p.relative_to(ROOT)}:{line}" for p in DOCS for line, lang, *_ in blocks(p) if not lang]
    assert untagged == []
    marks = [(p.name, line, mark, reason) for p in DOCS for line, _, mark, reason, _ in blocks(p) if mark]
    assert all((mark == "skip" and len(reason) > 10) or (mark == "file" and re.fullmatch(r"[\w.-]+", reason))
               for *_, mark, reason in marks), marks


@pytest.mark.parametrize("doc", [p for p in DOCS if any(b[1] in SHELL for b in blocks(p))],
                         ids=lambda p: p.name)
def test_shell_blocks_run(doc, tmp_path):
    env = dict(os.environ, PATH=f"{Path(sys.executable).parent}{os.pathsep}{os.environ['PATH']}", COLUMNS="100",
               NO_COLOR="1", TERM="dumb")
    ran, skipped = 0, []
    for line, lang, mark, reason, body in blocks(doc):
        if mark == "file":
            (tmp_path / reason).write_text(body, encoding="utf-8")
        if lang not in SHELL:
            continue
        if mark == "skip":
            skipped.append(f"line {line}: {reason}")
            continue
        for cmd, expected in commands(lang, body):
            where = f"{doc.relative_to(ROOT)}:{line}"
            r = subprocess.run(["bash", "-euo", "pipefail", "-c", cmd], cwd=tmp_path, env=env, capture_output=True,
                               text=True, timeout=TIMEOUT)
            assert r.returncode == 0, f"{where}: exit {r.returncode}\n{r.stdout}\n{r.stderr}"
            if expected:
                check_output(expected, r.stdout + r.stderr, where)
            ran += 1
    if not ran:
        pytest.skip("; ".join(skipped))


def test_a_drifted_figure_is_caught():
    check_output(["a 1.0", "...", "c 3.0"], "a 1.0\nb 2.0\nc 3.0   \n", "here")
    with pytest.raises(AssertionError, match="does not print"):
        check_output(["a 1.0", "c 3.1"], "a 1.0\nb 2.0\nc 3.0\n", "here")
    with pytest.raises(AssertionError, match="does not print"):  # in order
        check_output(["c 3.0", "a 1.0"], "a 1.0\nb 2.0\nc 3.0\n", "here")
    assert commands("console", "$ hexcal x \\\n  --y\nout 1\n$ ls\n") == [("hexcal x \\\n  --y", ["out 1"]), ("ls", [])]
