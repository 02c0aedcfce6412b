"""Strict JSON (stereovs.jsonio), the output-folder pre-flight (stereovs.cli.outdir) and the
campaign progress bar."""

from __future__ import annotations

import io
import json
import math

import numpy as np
import pytest

from stereovs import jsonio
from stereovs.campaign.progress import Progress
from stereovs.cli import outdir
from stereovs.errors import ConfigError


def test_strict_json_nulls_or_refuses_non_finite():
    data = {"a": math.nan, "b": [np.inf, -np.inf, np.float32(1.5)], "c": np.arange(3), "d": (np.int64(2), np.bool_(True)),
            "e": {"f": np.str_("x")}}
    text = jsonio.dumps(data)
    assert json.loads(text) == {"a": None, "b": [None, None, 1.5], "c": [0, 1, 2], "d": [2, True], "e": {"f": "x"}}
    assert "NaN" not in text and "Infinity" not in text
    with pytest.raises(ValueError, match=r"\$.b\[0\]: inf is not a JSON number"):
        jsonio.dumps({k: v for k, v in data.items() if k != "a"}, nonfinite="refuse")
    with pytest.raises(ValueError, match="NaN is not valid JSON"):
        jsonio.loads('{"x": NaN}')
    assert jsonio.loads(jsonio.dumps({"x": 1e308})) == {"x": 1e308}
    buf = io.StringIO()
    jsonio.dump([math.inf], buf)
    assert buf.getvalue() == "[null]"


def test_outdir_prepare_and_atomic_write(tmp_path):
    out = outdir.prepare(tmp_path / "a" / "b", "--out", files=("summary.json",))
    assert out.is_dir() and not list(out.iterdir())  # the probe file is gone
    (tmp_path / "file").write_text("x")
    with pytest.raises(ConfigError, match=r"^--out .*file: is a file, not a folder$"):
        outdir.prepare(tmp_path / "file")
    with pytest.raises(ConfigError, match="is below .*file, which is a file"):
        outdir.prepare(tmp_path / "file" / "sub")
    (out / "summary.json").mkdir()
    with pytest.raises(ConfigError, match="summary.json exists and is not a file"):
        outdir.prepare(out, "--out", files=("summary.json",))
    with pytest.raises(ConfigError, match="longer than"):
        outdir.prepare(tmp_path / ("x" * 300))
    p = outdir.write_text(tmp_path / "t.txt", "hello")
    assert p.read_text() == "hello" and [q.name for q in tmp_path.glob(".t.txt*")] == []
    with pytest.raises(ConfigError, match="is a folder"):
        outdir.check_file(out)


def test_progress_bar_counts_runs_and_chunks():
    s = io.StringIO()
    p = Progress(10, 3, "campaign x", stream=s)
    p.update(6)
    p.update(0, failed=True)
    p.update(4, final=True)
    text = s.getvalue()
    assert "campaign x" in text and "10/10" in text and "3/3 chunks, 1 failed" in text
    assert "run/s" in text  # tqdm's rate; the ETA is the "<…" field
    quiet = io.StringIO()
    q = Progress(10, 2, "x", enabled=False, stream=quiet)
    q.update(10, final=True)
    assert quiet.getvalue() == "" and q.runs == 10
