"""Property-based tests of the point-target reader (leg file + point file) and of the tolerance file
reader: random valid files round-trip exactly; random corruptions give an InputFileError naming the
file (and on the command line one error line, exit 1, nothing written), never another exception.
Model and pose-file readers are covered in test_properties.py."""

import fnmatch
import math
import uuid

import numpy as np
import pytest
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

from hexcal.cli import main
from hexcal.errors import InputFileError
from hexcal.io.measurement_file import read_points
from hexcal.io.model_file import write_model
from hexcal.io.tables import LEG_COLUMNS, write_table
from hexcal.io.tolerance_file import read_tolerances
from hexcal.io.units import Units
from hexcal.model import docking_simulator
from hexcal.parameters import ParameterSpec

SETTINGS = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
SCALE = {"m": 1.0, "mm": 1e-3, "um": 1e-6, "rad": 1.0, "deg": math.pi / 180}
name_st = st.text(alphabet="abcdefghxyzABC0123456789-_.", min_size=1, max_size=6)
value_st = st.floats(min_value=-1e6, max_value=1e6, allow_nan=False, allow_infinity=False)


@pytest.fixture(scope="module")
def model_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("model") / "model.toml"
    write_model(path, docking_simulator(), Units("m", "rad", "xyz"))
    return path


def run_cli(args, capsys):
    with pytest.raises(SystemExit) as info:
        main([str(a) for a in args])
    return info.value.code, capsys.readouterr().err


def assert_clean_cli_error(args, out, capsys):
    code, err = run_cli(args, capsys)
    assert code == 1, err
    assert len(err.strip().splitlines()) == 1 and err.startswith("hexcal: error: "), err
    assert "Traceback" not in err and "internal error" not in err
    assert not out.exists()


# -- point targets -----------------------------------------------------------------------------

@st.composite
def point_campaigns(draw):
    """Leg readings, target sightings and points of a random campaign, in the file's units."""
    n = draw(st.integers(1, 6))
    ids = draw(st.lists(name_st, min_size=n, max_size=n, unique=True))
    targets = draw(st.lists(name_st, min_size=1, max_size=4, unique=True))
    seen = draw(st.lists(st.lists(st.booleans(), min_size=len(targets), max_size=len(targets)), min_size=n, max_size=n))
    for row in seen:  # every pose sees a target
        row[draw(st.integers(0, len(targets) - 1))] = True
    obs = [(ids[i], t) for i in range(n) for k, t in enumerate(targets) if seen[i][k]]
    obs = draw(st.permutations(obs))
    readings = np.array(draw(st.lists(value_st, min_size=6 * n, max_size=6 * n))).reshape(n, 6)
    points = np.array(draw(st.lists(value_st, min_size=3 * len(obs), max_size=3 * len(obs)))).reshape(-1, 3)
    sessions = draw(st.one_of(st.none(), st.lists(st.sampled_from(["day1", "day2"]), min_size=n, max_size=n)))
    return dict(ids=ids, obs=obs, readings=readings, points=points, sessions=sessions,
                length=draw(st.sampled_from(["m", "mm", "um"])), annotate=draw(st.booleans()))


def write_campaign(folder, c):
    """legs.csv and points.csv with hexcal's CSV writer; ``annotate``: the point file's unit goes in
    its header (``x [mm]``) instead of the Units passed to the reader."""
    legs, pts = folder / "legs.csv", folder / "points.csv"
    header = ("id",) + (("session",) if c["sessions"] else ()) + LEG_COLUMNS
    cols = [c["ids"]] + ([c["sessions"]] if c["sessions"] else []) + [c["readings"][:, k] for k in range(6)]
    write_table(legs, header, cols, comments=["legs"])
    xyz = [f"{a} [{c['length']}]" for a in "xyz"] if c["annotate"] else list("xyz")
    write_table(pts, ["pose_id", "target"] + xyz, [[o[0] for o in c["obs"]], [o[1] for o in c["obs"]]]
                + [c["points"][:, k] for k in range(3)])
    return legs, pts


def reader_units(c):
    """Units handed to the reader: the leg file is in c['length']; an annotated point header wins."""
    return Units(c["length"], "rad", "xyz")


@SETTINGS
@given(c=point_campaigns())
def test_point_files_round_trip(c, tmp_path):
    legs, pts = write_campaign(tmp_path, c)
    data = read_points(pts, legs, reader_units(c))
    s = SCALE[c["length"]]
    assert data.ids == tuple(c["ids"])
    assert np.array_equal(data.readings, c["readings"] * s)
    assert data.sessions == (tuple(c["sessions"]) if c["sessions"] else ("1",) * len(c["ids"]))
    assert sorted(data.targets) == sorted({t for _, t in c["obs"]})
    got = {(data.ids[p], data.targets[t]): tuple(x) for p, t, x in zip(data.pose_index, data.target_index, data.points)}
    want = {o: tuple(x * s) for o, x in zip(c["obs"], c["points"])}
    assert got == want


@st.composite
def point_corruptions(draw):
    cell = st.sampled_from(["nan", "inf", "-inf", "1e400", "4mm", "four", "", "true", "0x1p3", "1,5", '"1"x'])
    return draw(st.one_of(
        st.tuples(st.just("cell"), st.integers(0, 10_000), st.integers(2, 4), cell),
        st.tuples(st.just("target cell"), st.integers(0, 10_000), st.sampled_from(["", "  "])),
        st.tuples(st.just("swap columns"), st.integers(0, 4), st.integers(0, 4)),
        st.tuples(st.just("drop column"), st.integers(0, 4)),
        st.tuples(st.just("trailing comma"), st.integers(0, 10_000)),
        st.tuples(st.just("duplicate row"), st.integers(0, 10_000)),
        st.tuples(st.just("unknown pose"), st.integers(0, 10_000)),
        st.tuples(st.just("header unit"), st.sampled_from(["ft", "deg", "MM", ""])),
        st.tuples(st.just("empty"),),
        st.tuples(st.just("leg cell"), st.integers(0, 10_000), st.integers(1, 6), cell),
        st.tuples(st.just("truncate"), st.integers(0, 10_000)),
    ))


def corrupt(legs_text, pts_text, c):
    """Apply corruption ``c`` to the point file (or the leg file); returns both texts."""
    kind = c[0]
    lines = pts_text.splitlines()
    rows = lambda: range(1, len(lines))  # noqa: E731  data lines of the point file (line 0: header)
    pick = lambda r: rows()[r % len(rows())]  # noqa: E731
    if kind == "truncate":
        return legs_text, pts_text[: c[1] % (len(pts_text) + 1)]
    if kind == "empty":
        return legs_text, ""
    if kind == "leg cell":
        ll = legs_text.splitlines()
        data = [k for k, line in enumerate(ll) if not line.startswith("#")][1:]
        k = data[c[1] % len(data)]
        cells = ll[k].split(",")
        cells[len(cells) - 7 + c[2]] = c[3]
        ll[k] = ",".join(cells)
        return "\n".join(ll) + "\n", pts_text
    split = [line.split(",") for line in lines]
    if kind in ("cell", "target cell"):
        r = pick(c[1])
        split[r][c[2] if kind == "cell" else 1] = c[3] if kind == "cell" else c[2]
    elif kind == "swap columns":
        for row in split[1:]:
            row[c[1]], row[c[2]] = row[c[2]], row[c[1]]
    elif kind == "drop column":
        split = [[v for k, v in enumerate(row) if k != c[1]] for row in split]
    elif kind == "trailing comma":
        split[pick(c[1])].append("")
    elif kind == "duplicate row":
        split.append(list(split[pick(c[1])]))
    elif kind == "unknown pose":
        split[pick(c[1])][0] = "no-such-pose"
    elif kind == "header unit":
        split[0][2] = f"x [{c[1]}]"
    return legs_text, "\n".join(",".join(row) for row in split) + "\n"


@SETTINGS
@given(c=point_campaigns(), k=point_corruptions())
def test_corrupted_point_files_give_input_file_errors(c, k, model_file, tmp_path, capsys):
    folder = tmp_path / uuid.uuid4().hex  # examples share tmp_path
    folder.mkdir()
    c = dict(c, annotate=False)  # the unit corruptions edit a plain header
    legs, pts = write_campaign(folder, c)
    legs_text, pts_text = corrupt(legs.read_text(), pts.read_text(), k)
    legs.write_text(legs_text)
    pts.write_text(pts_text)
    try:
        data = read_points(pts, legs, reader_units(c))
    except InputFileError as exc:
        event(f"rejected: {k[0]}")
        msg = str(exc)
        assert "\n" not in msg and (msg.startswith(str(pts)) or msg.startswith(str(legs))), msg
        out = folder / "out"
        assert_clean_cli_error(["calibrate", model_file, legs, "--points", pts, "--out", out,
                                "--length-unit", c["length"]], out, capsys)
        return
    event(f"accepted: {k[0]}")
    # accepted (e.g. a cut after a whole row, or two coordinate columns swapped): every number is
    # one of the file's, finite, and every observation has its pose and target
    assert np.all(np.isfinite(data.points)) and np.all(np.isfinite(data.readings))
    assert len(data.points) == len([line for line in pts_text.splitlines()[1:] if line.strip()])
    assert set(data.ids) == set(c["ids"])


@pytest.mark.parametrize("transform", ["bom", "crlf", "bom+crlf"])
def test_bom_and_crlf_point_files_read_like_plain_ones(transform, tmp_path):
    c = dict(ids=["a", "b"], obs=[("a", "T1"), ("b", "T1"), ("b", "T2")], readings=np.arange(12.0).reshape(2, 6) + 4,
             points=np.arange(9.0).reshape(3, 3), sessions=None, length="mm", annotate=True)
    legs, pts = write_campaign(tmp_path, c)
    plain = read_points(pts, legs, reader_units(c))
    for path in (legs, pts):
        text = path.read_text()
        raw = (text.replace("\n", "\r\n") if "crlf" in transform else text).encode()
        path.write_bytes((b"\xef\xbb\xbf" if "bom" in transform else b"") + raw)
    again = read_points(pts, legs, reader_units(c))
    assert again.ids == plain.ids and np.array_equal(again.readings, plain.readings)
    assert np.array_equal(again.points, plain.points) and again.targets == plain.targets


# -- tolerance files ---------------------------------------------------------------------------

SPEC = ParameterSpec.for_model(docking_simulator(), gains=True)
GROUPS = ("joints", "offsets", "frame_position", "frame_angle", "gains")
PATTERNS = list(SPEC.names[:12]) + ["leg*.offset", "base?.z", "platform*.x", "world_base.*", "platform_tool.r*",
                                    "leg[12].gain", "*.y", "base[1-3].*"]


def group_of(name: str) -> str:
    """The [defaults] group of a parameter name, written out independently of the reader."""
    head, tail = name.split(".")
    if head in ("world_base", "platform_tool"):
        return "frame_angle" if tail in ("rx", "ry", "rz") else "frame_position"
    if tail == "offset":
        return "offsets"
    if tail == "gain":
        return "gains"
    return "joints"


sigma_st = st.one_of(st.floats(0, 100, allow_nan=False), st.integers(0, 100))
entry_st = st.one_of(sigma_st, st.builds(lambda v: {"sigma": v}, sigma_st), st.builds(lambda v: {"bounds": v}, sigma_st))


@st.composite
def tolerance_docs(draw):
    doc = {}
    units = draw(st.one_of(st.none(), st.fixed_dictionaries({}, optional={"length": st.sampled_from(["m", "mm", "um"]),
                                                                          "angle": st.sampled_from(["rad", "deg"])})))
    if units is not None:
        doc["units"] = units
    doc["defaults"] = draw(st.dictionaries(st.sampled_from(GROUPS), entry_st, max_size=5))
    params = draw(st.lists(st.tuples(st.sampled_from(PATTERNS), entry_st), max_size=6, unique_by=lambda p: p[0]))
    if params or draw(st.booleans()):
        doc["parameters"] = dict(params)
    return doc


def expected_sigma(doc, model_units: Units):
    """SI standard deviations and uniform flags the document describes: defaults by group, then
    overrides in file order; bounds b are uniform with sigma b/sqrt(3)."""
    u = doc.get("units", {})
    length, angle = SCALE[u.get("length", model_units.length)], SCALE[u.get("angle", model_units.angle)]
    sigma, uniform = np.zeros(SPEC.size), np.zeros(SPEC.size, dtype=bool)

    def value(v):
        if isinstance(v, dict):
            (kind, s), = v.items()
            return (s / math.sqrt(3.0), True) if kind == "bounds" else (float(s), False)
        return float(v), False

    for g, v in doc.get("defaults", {}).items():
        for k, n in enumerate(SPEC.names):
            if group_of(n) == g:
                sigma[k], uniform[k] = value(v)
    for pattern, v in doc.get("parameters", {}).items():
        for k, n in enumerate(SPEC.names):
            if fnmatch.fnmatchcase(n, pattern):
                sigma[k], uniform[k] = value(v)
    scale = np.array([angle if group_of(n) == "frame_angle" else length for n in SPEC.names])
    return sigma * scale, uniform


def toml_text(doc) -> str:
    """The document as TOML with inline tables, so that entries stay in the document's order."""
    def value(v):
        if isinstance(v, dict):
            return "{ " + ", ".join(f"{k} = {value(x)}" for k, x in v.items()) + " }"
        return f'"{v}"' if isinstance(v, str) else repr(v)
    return "".join(f"[{table}]\n" + "".join(f'"{k}" = {value(v)}\n' for k, v in entries.items()) + "\n"
                   for table, entries in doc.items())


@SETTINGS
@given(doc=tolerance_docs(), model_units=st.builds(Units, st.sampled_from(["m", "mm"]), st.sampled_from(["rad", "deg"])))
def test_tolerance_files_round_trip(doc, model_units, tmp_path):
    path = tmp_path / "tol.toml"
    path.write_text(toml_text(doc))
    sigma, uniform = expected_sigma(doc, model_units)
    if not np.any(sigma > 0):
        with pytest.raises(InputFileError, match="every tolerance is zero"):
            read_tolerances(path, SPEC, model_units)
        return
    tol = read_tolerances(path, SPEC, model_units)
    assert np.allclose(tol.sigma, sigma, rtol=1e-15, atol=0)
    assert np.array_equal(tol.uniform, uniform)


GOOD_TOL = '[units]\nlength = "mm"\nangle = "deg"\n\n[defaults]\njoints = 0.05\noffsets = { bounds = 0.02 }\n\n' \
           '[parameters]\n"base3.z" = 0.01\n"platform_tool.*" = { sigma = 0.5 }\n'
BAD_VALUES = ["nan", "inf", "-inf", "1e400", "-0.01", '"0.05 mm"', "true", "[0.01, 0.02]", "{ sigma = -1 }",
              "{ mean = 1 }", "{ bounds = [1, 2] }", "1979-05-27", "{ sigma = 1, bounds = 2 }", "{}", '"nan"',
              "0.05,", "0.05 mm", "", "{ bounds = nan }"]


@st.composite
def tolerance_corruptions(draw):
    value_lines = [k for k, line in enumerate(GOOD_TOL.splitlines()) if " = " in line]
    return draw(st.one_of(
        st.tuples(st.just("value"), st.sampled_from(value_lines), st.sampled_from(BAD_VALUES)),
        st.tuples(st.just("key"), st.sampled_from(value_lines), st.sampled_from(["joint", "leg9.offset", "units",
                                                                                  "\"base*.w\"", "lenght"])),
        st.tuples(st.just("table"), st.sampled_from(["[default]", "[parameter]", "[units.extra]", "[[defaults]]",
                                                     "[limits]"])),
        st.tuples(st.just("bytes"), st.sampled_from([b"\xff\xfe", b"\x00", b"\xef\xbb\xbf\xef\xbb\xbf"])),
        st.tuples(st.just("truncate"), st.integers(0, len(GOOD_TOL))),
    ))


@SETTINGS
@given(k=tolerance_corruptions())
def test_corrupted_tolerance_files_give_input_file_errors(k, model_file, tmp_path, capsys):
    lines = GOOD_TOL.splitlines()
    text = GOOD_TOL
    if k[0] == "value":
        key = lines[k[1]].split(" = ")[0]
        lines[k[1]] = f"{key} = {k[2]}"
        text = "\n".join(lines) + "\n"
    elif k[0] == "key":
        lines[k[1]] = f"{k[2]} = {lines[k[1]].split(' = ', 1)[1]}"
        text = "\n".join(lines) + "\n"
    elif k[0] == "table":
        text = GOOD_TOL.replace("[defaults]", k[1]) if "default" in k[1] or "[[" in k[1] else GOOD_TOL + f"\n{k[1]}\nx = 1\n"
    elif k[0] == "truncate":
        text = GOOD_TOL[: k[1]]
    path = tmp_path / f"tol-{uuid.uuid4().hex}.toml"
    raw = text.encode() if k[0] != "bytes" else k[1] + GOOD_TOL.encode()
    path.write_bytes(raw)
    try:
        read_tolerances(path, SPEC, Units("m", "rad", "xyz"))
    except InputFileError as exc:
        event(f"rejected: {k[0]}")
        assert "\n" not in str(exc) and str(exc).startswith(str(path)), str(exc)
        out = tmp_path / f"acc-{uuid.uuid4().hex}"
        assert_clean_cli_error(["accuracy", model_file, "--tolerances", path, "--poses", "10", "--out", out], out, capsys)
        return
    # accepted: only a cut that leaves a valid, shorter file (e.g. before the [parameters] lines)
    assert k[0] == "truncate", k


@pytest.mark.parametrize("transform", ["bom", "crlf", "bom+crlf"])
def test_bom_and_crlf_tolerance_files_read_like_plain_ones(transform, tmp_path):
    text = GOOD_TOL.replace("\n", "\r\n") if "crlf" in transform else GOOD_TOL
    (tmp_path / "a.toml").write_text(GOOD_TOL)
    (tmp_path / "b.toml").write_bytes((b"\xef\xbb\xbf" if "bom" in transform else b"") + text.encode())
    u = Units("m", "rad", "xyz")
    a, b = read_tolerances(tmp_path / "a.toml", SPEC, u), read_tolerances(tmp_path / "b.toml", SPEC, u)
    assert np.array_equal(a.sigma, b.sigma) and np.array_equal(a.uniform, b.uniform)
    assert a.sigma[SPEC.names.index("base3.z")] == pytest.approx(1e-5, rel=1e-15)
    assert a.sigma[SPEC.names.index("leg2.offset")] == pytest.approx(2e-5 / math.sqrt(3), rel=1e-15)
