"""Property-based tests of the file readers: valid files round-trip exactly; corrupted files give a
clear one-line error (exit 1) and write nothing, never a crash."""

import math
import uuid

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from hexcal.cli import main
from hexcal.errors import InputFileError
from hexcal.frames import transform_from_vector
from hexcal.io.measurement_file import read_measurements, write_measurements
from hexcal.io.model_file import read_model, write_model
from hexcal.io.units import Units
from hexcal.measurements import PoseMeasurements
from hexcal.model import Hexapod

SETTINGS = settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
EULER = ["xyz", "zyx", "xzy", "yxz", "XYZ", "ZYX", "YZX", "zxy"]  # Tait-Bryan: no gimbal lock at identity
finite = st.floats(min_value=-10.0, max_value=10.0, allow_nan=False, allow_infinity=False)
units_st = st.builds(Units, st.sampled_from(["m", "mm", "um"]), st.sampled_from(["rad", "deg"]), st.sampled_from(EULER))


@st.composite
def models(draw):
    arr = lambda shape: np.array(draw(st.lists(finite, min_size=int(np.prod(shape)), max_size=int(np.prod(shape))))).reshape(shape)  # noqa: E731
    pose = lambda: transform_from_vector(np.concatenate([arr((3,)), np.clip(arr((3,)), -1.4, 1.4)]))  # noqa: E731
    limits = draw(st.booleans())
    return Hexapod(arr((6, 3)), arr((6, 3)), leg_offsets=arr((6,)) * 1e-3, world_base=pose(), platform_tool=pose(),
                   home=pose(), leg_min=np.full(6, -20.0) if limits else None, leg_max=np.full(6, 20.0) if limits else None,
                   name=draw(st.text(alphabet="abcdefgh-_ ", min_size=1, max_size=12)))


@SETTINGS
@given(model=models(), units=units_st)
def test_model_file_round_trip_is_exact_to_rounding(model, units, tmp_path):
    path = tmp_path / "m.toml"
    write_model(path, model, units)
    back = read_model(path)
    assert back.units == units and back.model.name == model.name
    for name in ("base_joints", "platform_joints", "leg_offsets"):
        assert np.allclose(getattr(back.model, name), getattr(model, name), rtol=1e-14, atol=1e-14)
    for name in ("world_base", "platform_tool", "home"):
        assert np.allclose(getattr(back.model, name), getattr(model, name), atol=1e-12)
    # lengths pass through the file exactly; angles to rounding of the Euler conversion
    write_model(path, back.model, units)
    again = read_model(path).model
    assert np.array_equal(again.base_joints, back.model.base_joints) or units.length != "m"
    assert np.allclose(again.home, back.model.home, rtol=0, atol=1e-14)


@SETTINGS
@given(n=st.integers(1, 20), units=units_st, seed=st.integers(0, 2**32 - 1))
def test_measurement_file_round_trip(n, units, seed, tmp_path):
    rng = np.random.default_rng(seed)
    v = np.column_stack([rng.normal(size=(n, 3)), rng.uniform(-1.2, 1.2, (n, 3))])
    data = PoseMeasurements(rng.uniform(1, 5, (n, 6)), transform_from_vector(v, units.euler), [f"p{i}" for i in range(n)])
    path = tmp_path / "m.csv"
    write_measurements(path, data, units)
    back = read_measurements(path, units)
    assert back.ids == data.ids
    assert np.allclose(back.readings, data.readings, rtol=1e-15)
    assert np.allclose(back.poses, data.poses, atol=1e-12)
    write_measurements(path, back, units)
    again = read_measurements(path, units)
    assert np.array_equal(again.readings, back.readings) or units.length != "m"
    assert np.allclose(again.poses, back.poses, rtol=0, atol=1e-14)


GOOD = "id,l1,l2,l3,l4,l5,l6,x,y,z,rx,ry,rz\na,4,4,4,4,4,4,0,0,4,0,0,0\nb,4.1,4,4,4,4,4,0,0,4,0,0,0\n"


def corruptions():
    """Text transformations of a valid file that must be rejected (or, for BOM/CRLF, accepted)."""
    cell = st.sampled_from(["nan", "inf", "-inf", "1e400", "4mm", "four", "", "0x1p3", "1,5", "true", '"4"x'])
    return st.one_of(
        st.tuples(st.just("truncate"), st.integers(5, len(GOOD) - 2)),
        st.tuples(st.just("cell"), st.integers(1, 2), st.integers(1, 12), cell),
        st.tuples(st.just("trailing comma"), st.integers(0, 2)),
        st.tuples(st.just("drop column"), st.integers(1, 12)),
        st.tuples(st.just("empty"), st.just(0)),
    )


def apply(c):
    lines = GOOD.splitlines()
    kind = c[0]
    if kind == "truncate":
        return GOOD[: c[1]]
    if kind == "cell":
        row = lines[c[1]].split(",")
        row[c[2]] = c[3]
        lines[c[1]] = ",".join(row)
    elif kind == "trailing comma":
        lines[c[1]] += ","
    elif kind == "drop column":
        lines = [",".join(v for k, v in enumerate(r.split(",")) if k != c[1]) for r in lines]
    elif kind == "empty":
        return ""
    return "\n".join(lines) + "\n"


@SETTINGS
@given(c=corruptions())
def test_corrupted_measurement_files_give_one_line_errors(c, tmp_path, capsys):
    text = apply(c)
    model = tmp_path / "model.toml"
    if not model.exists():
        from hexcal.model import docking_simulator

        write_model(model, docking_simulator(), Units("m", "rad", "xyz"))
    bad = tmp_path / "bad.csv"
    bad.write_text(text)
    out = tmp_path / f"out-{uuid.uuid4().hex}"  # examples share tmp_path
    with pytest.raises(SystemExit) as info:
        main(["calibrate", str(model), str(bad), "--out", str(out)])
    err = capsys.readouterr().err
    if info.value.code == 0:  # a corruption that leaves a valid file (e.g. a cut after a full row)
        return
    assert info.value.code == 1, err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err and "internal error" not in err
    assert not out.exists()


@pytest.mark.parametrize("seq", ["xyx", "ZYZ"])
def test_proper_euler_sequences_round_trip_to_their_gimbal_lock_threshold(seq, tmp_path):
    """Proper Euler sequences are degenerate at a zero middle angle; scipy then fixes the third angle
    to zero, which costs up to its 1e-7 rad detection threshold (documented in conventions.md)."""
    from hexcal.model import docking_simulator

    m = docking_simulator().replace(world_base=transform_from_vector([0, 0, 0, 0, 0, 1e-9]),
                                    platform_tool=transform_from_vector([0, 0, 0, 0.3, 0.2, 0.1]))
    write_model(tmp_path / "m.toml", m, Units("m", "rad", seq))
    back = read_model(tmp_path / "m.toml").model
    assert np.allclose(back.world_base, m.world_base, atol=1e-7)
    assert np.allclose(back.platform_tool, m.platform_tool, atol=1e-12)


@pytest.mark.parametrize("transform", ["bom", "crlf", "bom+crlf"])
def test_bom_and_crlf_are_read_like_plain_files(transform, tmp_path):
    text = GOOD
    if "crlf" in transform:
        text = text.replace("\n", "\r\n")
    raw = text.encode()
    if "bom" in transform:
        raw = b"\xef\xbb\xbf" + raw
    (tmp_path / "a.csv").write_text(GOOD)
    (tmp_path / "b.csv").write_bytes(raw)
    u = Units()
    a, b = read_measurements(tmp_path / "a.csv", u), read_measurements(tmp_path / "b.csv", u)
    assert a.ids == b.ids and np.array_equal(a.readings, b.readings) and np.array_equal(a.poses, b.poses)


@SETTINGS
@given(value=st.one_of(st.text(max_size=5), st.booleans(), st.lists(finite, max_size=4),
                       st.sampled_from([math.nan, math.inf, 1e400]), st.dictionaries(st.text(max_size=3), finite, max_size=2)),
       key=st.sampled_from(["base", "platform"]))
def test_wrong_types_in_model_files_are_errors(value, key, tmp_path):
    import tomli_w

    from hexcal.model import docking_simulator

    m = docking_simulator()
    doc = {"units": {"length": "m", "angle": "rad", "euler": "xyz"},
           "joints": {"base": m.base_joints.tolist(), "platform": m.platform_joints.tolist()},
           "home": {"pose": [0, 0, 4.0, 0, 0, 0]}}
    doc["joints"][key] = value
    path = tmp_path / "m.toml"
    path.write_text(tomli_w.dumps(doc))
    with pytest.raises(InputFileError, match=rf"m.toml: \[joints\]\.{key}: "):
        read_model(path)
