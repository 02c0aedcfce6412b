"""A campaign is complete only when every run is on disk at the end: runs removed while it ran
(another process, a full disk) make it exit 1 with `complete: false` — never "100%" and exit 0."""

from __future__ import annotations

from stereovs import jsonio
from stereovs.campaign import runner
from stereovs.cli.main import main

from tests.campaign.helpers import SMALL, toml_text


def test_runs_missing_at_the_end_exit_1(tmp_path, monkeypatch, capsys):
    f = tmp_path / "camp.toml"
    f.write_text(toml_text({**SMALL, "runs": 8, "chunk_runs": 4, "laws": ["pbvs-euclidean"]}), encoding="utf-8")
    real = runner.write_chunk
    written = []

    def write_then_lose(out, chunk, cols, fp):
        path = real(out, chunk, cols, fp)
        written.append(path)
        if len(written) == 1:
            path.unlink()  # as a second campaign with --overwrite did before the folder lock
        return path

    monkeypatch.setattr(runner, "write_chunk", write_then_lose)
    out = tmp_path / "out"
    rc = main(["campaign", str(f), "--out", str(out), "--workers", "1", "--quiet", "--no-plots"])
    err = capsys.readouterr().err
    assert rc == 1, err
    assert "campaign incomplete (4 run(s) missing" in err
    summary = jsonio.loads((out / "summary.json").read_text(encoding="utf-8"))
    assert summary["complete"] is False and summary["laws"]["pbvs-euclidean"]["runs_missing"] == 4
    monkeypatch.setattr(runner, "write_chunk", real)
    assert main(["campaign", str(f), "--out", str(out), "--workers", "1", "--quiet", "--no-plots"]) == 0
    assert jsonio.loads((out / "summary.json").read_text(encoding="utf-8"))["complete"] is True
