"""Fuzz (hypothesis) over scenario files and `--set` values: whatever the input, `stereovs
simulate` exits 0 with strict-JSON outputs and a known status, or 2 with one message naming
the file — never a traceback, never another exit code."""

from __future__ import annotations

import contextlib
import io
import string

from hypothesis import HealthCheck, given, settings, strategies as st

from stereovs import jsonio
from stereovs.cli.main import main
from stereovs.sim import scenario
from stereovs.sim.engine import OUTCOMES

from tests.reliability.catalogue import SCALAR_KEYS, VECTOR_KEYS

GOOD = (scenario.builtin_dir() / "fig3_4_euclidean.toml").read_text(encoding="utf-8")
KEYS = SCALAR_KEYS + tuple(VECTOR_KEYS) + ("law", "oriented_lines", "desired_features", "object.lines",
                                          "calibration_error.principal_point_px", "law_options.refine", "noise", "stop")
atoms = st.one_of(
    st.booleans().map(lambda b: "true" if b else "false"),
    st.integers(-10 ** 12, 10 ** 12).map(str),
    st.floats(allow_nan=True, allow_infinity=True).map(lambda f: {"nan": "nan", "inf": "inf", "-inf": "-inf"}.get(repr(f), repr(f))),
    st.text(string.ascii_letters + " ", max_size=6).map(lambda s: f'"{s}"'),
    st.sampled_from(["[]", "{}", "[[[]]]", "{a = 1}", "nan", "1e300", "-0.0", "[" * 40 + "]" * 40]),
)
values = st.recursive(atoms, lambda kids: st.lists(kids, max_size=4).map(lambda xs: "[" + ", ".join(xs) + "]"), max_leaves=8)


def run(argv, tmp) -> tuple[int, str]:
    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        try:
            rc = main(argv)
        except SystemExit as exc:
            rc = exc.code
    return rc, err.getvalue()


def check(rc, err, out, source):
    assert rc in (0, 2), (rc, err)
    if rc == 2:
        assert err.startswith("stereovs: error: ") and source in err and "Traceback" not in err, err
        assert len(err.strip().splitlines()) == 1, err
    else:
        summary = jsonio.loads((out / "summary.json").read_text(encoding="utf-8"))  # strict JSON
        assert summary["status"] in OUTCOMES + ("visibility_infeasible",)


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(sets=st.lists(st.tuples(st.sampled_from(KEYS), values), min_size=1, max_size=3))
def test_set_values(sets, tmp_path_factory):
    out = tmp_path_factory.mktemp("fuzz")
    argv = ["simulate", "fig3_4_euclidean", "--no-figures", "--out", str(out), "--set", "iterations=3"]
    for key, val in sets:
        argv += ["--set", f"{key}={val}"]
    rc, err = run(argv, out)
    check(rc, err, out, "<builtin fig3_4_euclidean>")


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(pos=st.integers(0, len(GOOD)), cut=st.integers(0, 40), junk=st.binary(max_size=12))
def test_scenario_files(pos, cut, junk, tmp_path_factory):
    """A built-in scenario with bytes cut out and arbitrary bytes put in."""
    d = tmp_path_factory.mktemp("fuzzfile")
    data = GOOD.encode() + b"\niterations = 3\n"
    data = data[:pos] + junk + data[pos + cut:]
    f = d / "s.toml"
    f.write_bytes(data)
    rc, err = run(["simulate", str(f), "--no-figures", "--out", str(d / "out")], d)
    check(rc, err, d / "out", str(f))
