"""stereovs.tables: every reader accepts what it documents, refuses the rest with
``"<file>: <key>: <reason> (got <value>)"``."""

import math
import re

import numpy as np
import pytest
from hypothesis import given, strategies as st

from stereovs.errors import ConfigError
from stereovs.tables import MAX_DEPTH, REQUIRED, TableReader, parse_toml, read_toml

rd = TableReader("f.toml")


def refused(fn, *args, match, **kw):
    with pytest.raises(ConfigError) as info:
        fn(*args, **kw)
    msg = str(info.value)
    assert msg.startswith("f.toml: "), msg
    assert re.search(match, msg), msg
    return msg


def test_number_types_and_bounds():
    assert rd.number({"x": 3}, "x") == 3.0 and isinstance(rd.number({"x": 3}, "x"), float)
    assert rd.number({}, "x", default=None) is None
    assert rd.number({}, "x", default=7) == 7
    refused(rd.number, {}, "x", match=r"^f.toml: x: is required$")
    msg = refused(rd.number, {"x": True}, "x", match=r"x: must be a number \(got True\)")
    refused(rd.number, {"x": "1"}, "x", match="must be a number")
    refused(rd.number, {"x": math.nan}, "x", match=r"must be a finite number \(got nan\)")
    refused(rd.number, {"x": math.inf}, "x", match="finite")
    refused(rd.number, {"x": 10 ** 400}, "x", match="finite")
    refused(rd.number, {"x": 0.0}, "x", min=0.0, min_open=True, match=r"must be > 0 \(got 0.0\)")
    assert rd.number({"x": 0.0}, "x", min=0.0) == 0.0
    refused(rd.number, {"x": 1e200}, "x", max=1e3, match=r"must be ≤ 1000 \(got 1e\+200\)")
    refused(rd.number, {"x": 1.0}, "x", max=1.0, max_open=True, match="must be < 1")
    assert rd.number({"x": None}, "x", allow_none=True) is None
    refused(rd.number, {"x": None}, "x", match="must be a number")
    assert "x" in msg


def test_integer_types_and_bounds():
    assert rd.integer({"n": 5}, "n") == 5
    assert rd.integer({"n": 1e3}, "n") == 1000 and isinstance(rd.integer({"n": 1e3}, "n"), int)
    refused(rd.integer, {"n": 2.5}, "n", match=r"must be an integer \(got 2.5\)")
    refused(rd.integer, {"n": False}, "n", match=r"must be a number \(an integer\) \(got False\)")
    refused(rd.integer, {"n": "5"}, "n", match=r"must be a number \(an integer\)")
    refused(rd.integer, {"n": 0}, "n", min=0, min_open=True, match=r"must be > 0 \(got 0\)")
    refused(rd.integer, {"n": math.inf}, "n", match="must be an integer")
    refused(rd.integer, {"n": 10 ** 12}, "n", max=10 ** 6, match=r"must be ≤ 1e\+06 \(got 1000000000000\)")
    refused(rd.integer, {"n": 0}, "n", min=1, match=r"must be ≥ 1 \(got 0\)")


def test_boolean_and_strings():
    assert rd.boolean({"b": False}, "b") is False
    assert rd.boolean({}, "b", default=True) is True
    refused(rd.boolean, {"b": 1}, "b", match=r"must be true or false \(got 1\)")
    refused(rd.boolean, {"b": "yes"}, "b", match="true or false")
    assert rd.string({"s": "a"}, "s") == "a"
    refused(rd.string, {"s": 3}, "s", match="must be a string")
    refused(rd.string, {"s": ""}, "s", nonempty=True, match="non-empty")
    refused(rd.string, {"s": "x" * 20}, "s", max_length=10, match="at most 10 characters")
    assert rd.choice({"c": "b"}, "c", choices=("a", "b")) == "b"
    refused(rd.choice, {"c": "z"}, "c", choices=("a", "b"), match=r"must be one of 'a', 'b' \(got 'z'\)")
    refused(rd.choice, {"c": ["a"]}, "c", choices=("a",), match="must be one of")


def test_vector():
    assert rd.vector({"v": [1, 2.5, -3]}, "v", n=3) == (1.0, 2.5, -3.0)
    assert rd.vector({}, "v", default=[0, 0, 0], n=3) == (0.0, 0.0, 0.0)
    refused(rd.vector, {"v": [True, -15, 20]}, "v", n=3, match=r"must be a list of 3 numbers \(got \[True, -15, 20\]\)")
    refused(rd.vector, {"v": [1, 2]}, "v", n=3, match="list of 3 numbers")
    refused(rd.vector, {"v": [[1], 2, 3]}, "v", n=3, match="list of 3 numbers")
    refused(rd.vector, {"v": "abc"}, "v", n=3, match="list of 3 numbers")
    refused(rd.vector, {"v": [1, math.nan, 3]}, "v", n=3, match="all finite")
    refused(rd.vector, {"v": [0, 0, 0]}, "v", n=3, nonzero=True, match="non-zero")
    refused(rd.vector, {"v": [0, 5, 0]}, "v", n=3, max=1.0, match=r"every component must be in \[-inf, 1\]")


def test_array_shapes_and_depth():
    seg = [[[0, 0, 1], [0.1, 0, 1]], [[0, 0, 1], [0, 0.1, 1]]]
    arr = rd.array({"a": seg}, "a", shape=(None, 2, 3))
    assert arr.shape == (2, 2, 3) and arr.dtype == float
    refused(rd.array, {"a": [[[0, 0, 1], [0.1, 0, 1]], [[0, 0, 1]]]}, "a", shape=(None, 2, 3), match="shape")
    refused(rd.array, {"a": []}, "a", shape=(None, 2, 3), match="shape")
    refused(rd.array, {"a": [[[0, 0, True], [0.1, 0, 1]]]}, "a", shape=(None, 2, 3), match="of numbers")
    refused(rd.array, {"a": [[[0, 0, math.inf], [0.1, 0, 1]]]}, "a", shape=(None, 2, 3), match="finite")
    refused(rd.array, {"a": [[[0, 0, 1]] * 2] * 50}, "a", shape=(None, 2, 3), max_size=10, match="at most 10")
    deep = [0.0]
    for _ in range(5000):
        deep = [deep]
    msg = refused(rd.array, {"a": deep}, "a", shape=(None, 2, 3), match="shape")
    assert len(msg) < 300


def test_tables_keys_and_prefix():
    sub = rd.within("robot")
    refused(sub.number, {"x": "a"}, "x", match=r"^f.toml: robot.x: must be a number")
    refused(rd.table, {"noise": 3}, "noise", match=r"noise: must be a table \[noise\] \(got 3\)")
    refused(rd.table, {"noise": {"pixl": 1}}, "noise", allowed={"pixel"}, match=r"noise.pixl: unknown key; allowed in \[noise\]: pixel")
    refused(rd.top, {"lw": 1}, "scenario", {"law"}, match=r"^f.toml: lw: unknown key; allowed: law")
    with pytest.raises(ConfigError, match="must be a TOML table"):
        rd.top([1], "scenario", {"law"})
    assert REQUIRED is not None


def test_toml_files(tmp_path):
    p = tmp_path / "s.toml"
    p.write_bytes(b"law = \"pbvs\"\n")
    assert read_toml(p) == {"law": "pbvs"}
    p.write_bytes("law = \"é\"\n".encode("latin-1"))
    with pytest.raises(ConfigError, match=rf"^{re.escape(str(p))}: not a UTF-8 text file"):
        read_toml(p)
    with pytest.raises(ConfigError, match="is a folder"):
        read_toml(tmp_path)
    with pytest.raises(ConfigError, match="cannot be read"):
        read_toml(tmp_path / "missing.toml")
    with pytest.raises(ConfigError, match=r"^x.toml: not valid TOML"):
        parse_toml("law = ", "x.toml")
    for depth in (MAX_DEPTH + 1, 5000):
        with pytest.raises(ConfigError, match=r"^x.toml: .*nested"):
            parse_toml("x = " + "[" * depth + "]" * depth, "x.toml")
    assert parse_toml("x = " + "[" * MAX_DEPTH + "]" * MAX_DEPTH, "x.toml")["x"]
    with pytest.raises(ConfigError, match=r"^x.toml: not valid TOML: Exceeds the limit"):
        parse_toml("x = 1" + "0" * 5000, "x.toml")


values = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats(allow_nan=True) | st.text(max_size=5),
    lambda kids: st.lists(kids, max_size=4) | st.dictionaries(st.text(max_size=3), kids, max_size=3),
    max_leaves=12,
)


@given(values)
def test_readers_never_crash(val):
    """Whatever the value: the reader's type, or a ConfigError naming the file and the key."""
    table = {"k": val}
    for call, ok in (
        (lambda: rd.number(table, "k", min=-1e6, max=1e6), lambda r: isinstance(r, float) and -1e6 <= r <= 1e6),
        (lambda: rd.integer(table, "k", min=0, max=1000), lambda r: isinstance(r, int) and 0 <= r <= 1000),
        (lambda: rd.boolean(table, "k"), lambda r: isinstance(r, bool)),
        (lambda: rd.vector(table, "k", n=3), lambda r: len(r) == 3 and all(math.isfinite(x) for x in r)),
        (lambda: rd.array(table, "k", shape=(None, 2)), lambda r: r.ndim == 2 and r.shape[1] == 2 and np.isfinite(r).all()),
        (lambda: rd.choice(table, "k", choices=("a",)), lambda r: r == "a"),
    ):
        try:
            result = call()
        except ConfigError as exc:
            assert str(exc).startswith("f.toml: k: ")
        else:
            assert ok(result), result
