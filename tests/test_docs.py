"""The documents are true by construction: every ```python block of README.md, CONTRIBUTING.md
and docs/**/*.md runs as is, and every ```toml block parses (a scenario block also loads).

A python block runs alone in a fresh interpreter (no state shared with other blocks), in an
empty temporary folder, with a timeout; it passes when the interpreter exits 0. A toml block
that has a top-level ``law`` is a scenario and goes through :func:`stereovs.sim.scenario.from_dict`
(every check a scenario file gets).
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

from stereovs.sim import scenario

ROOT = Path(__file__).resolve().parents[1]
DOCS = [ROOT / "README.md", ROOT / "CONTRIBUTING.md", *sorted((ROOT / "docs").rglob("*.md"))]
FENCE = re.compile(r"^```([A-Za-z0-9_+-]*)[^\n]*\n(.*?)^```[ \t]*$", re.S | re.M)
TIMEOUT_S = 240


def blocks(lang: str):
    """``(id, code)`` of every fenced block in language ``lang`` (id = ``path:line``)."""
    out = []
    for path in DOCS:
        if not path.is_file():
            continue
        text = path.read_text(encoding="utf-8")
        for m in FENCE.finditer(text):
            if m.group(1).lower() == lang:
                line = text.count("\n", 0, m.start()) + 1
                out.append(pytest.param(m.group(2), id=f"{path.relative_to(ROOT)}:{line}"))
    return out


def test_the_fence_reader_finds_the_blocks():
    """The reader sees the README's library example and the simulator's scenario file (so that
    an empty parametrisation cannot pass for a green one)."""
    ids = {p.id for p in blocks("python")} | {p.id for p in blocks("toml")}
    assert any(i.startswith("README.md:") for i in ids)
    assert any(i.startswith("docs/simulator.md:") for i in ids)
    sample = "text\n```python\nprint(1)\n```\n```toml\na = 1\n```\n"
    assert [(m.group(1), m.group(2)) for m in FENCE.finditer(sample)] == [("python", "print(1)\n"), ("toml", "a = 1\n")]


@pytest.mark.parametrize("code", blocks("python"))
def test_python_block_runs(code, tmp_path):
    env = dict(os.environ, MPLBACKEND="Agg", PYTHONPATH=str(ROOT / "src"))
    (tmp_path / "snippet.py").write_text(code, encoding="utf-8")
    try:
        res = subprocess.run([sys.executable, "snippet.py"], cwd=tmp_path, env=env, capture_output=True, text=True,
                             timeout=TIMEOUT_S)
    except subprocess.TimeoutExpired:  # subprocess.run kills the child before raising
        pytest.fail(f"the block did not finish within {TIMEOUT_S} s")
    assert res.returncode == 0, f"exit {res.returncode}\n--- stdout\n{res.stdout[-3000:]}\n--- stderr\n{res.stderr[-3000:]}"


@pytest.mark.parametrize("code", blocks("toml"))
def test_toml_block_parses(code):
    data = tomllib.loads(code)
    assert isinstance(data, dict) and data
    if "law" in data:  # a scenario: every check of a scenario file
        sc = scenario.from_dict(data, source="<doc block>")
        assert sc.law == data["law"]


IMAGE_ROW = re.compile(r"^\| `(images_\w+)` .*\| ([0-9.]+)° \| ([0-9.]+) mm \|$", re.M)


def _digits(x: float, like: str) -> str:
    """``x`` printed with as many significant digits as the document's ``like``."""
    sig = len(like.replace(".", "").lstrip("0"))
    return f"{float(f'{x:.{sig}g}'):.{max(len(like.split('.')[1]) if '.' in like else 0, 0)}f}"


def test_the_image_mode_figures_of_docs_vision_are_measured():
    """The final errors quoted for the built-in image scenarios are what a run gives now."""
    from stereovs.sim import engine

    rows = IMAGE_ROW.findall((ROOT / "docs" / "vision.md").read_text(encoding="utf-8"))
    assert {r[0] for r in rows} == {"images_euclidean", "images_plucker"}, rows
    for name, rot, tr in rows:
        res = engine.simulate(scenario.load(name), record=False)
        assert res.status[0] == "converged" and res.reached_goal[0], name
        got = (_digits(res.final_rotation_error_deg[0], rot), _digits(res.final_translation_error_m[0] * 1e3, tr))
        assert got == (rot, tr), (name, got)


README_ROW = re.compile(r"^\| [^|]*\(Fig\. ([0-9.]+)\) \| [^|]* \| ([^|]*) \|$", re.M)
FIGURE_CELL = re.compile(r"([0-9.]+)°(?:,| /) ([0-9.]+) (mm|cm|m)\b")
TO_M = {"mm": 1e-3, "cm": 1e-2, "m": 1.0}


def _decimals(text: str) -> int:
    return len(text.split(".")[1]) if "." in text else 0


def test_the_readme_results_table_is_what_the_scenarios_give():
    """Each row of the README's "thesis experiments" table against a fresh run of the built-in
    scenario of that thesis figure, to the printed digit (``stereovs reproduce`` runs the same)."""
    from stereovs.sim import engine

    rows = README_ROW.findall((ROOT / "README.md").read_text(encoding="utf-8"))
    assert len(rows) >= 6, rows
    by_figure = {}
    for name in scenario.builtin_names():
        by_figure.setdefault(scenario.load(name).meta.get("figure"), []).append(name)
    for fig, cell in rows:
        m = FIGURE_CELL.search(cell)
        assert m and len(by_figure.get(fig, [])) == 1, (fig, cell, by_figure.get(fig))
        rot, tr, unit = m.groups()
        res = engine.simulate(scenario.load(by_figure[fig][0]), record=False)
        got_rot = f"{res.final_rotation_error_deg[0]:.{_decimals(rot)}f}"
        got_tr = f"{res.final_translation_error_m[0] / TO_M[unit]:.{_decimals(tr)}f}"
        assert (got_rot, got_tr) == (rot, tr), (fig, cell)
        assert (res.status[0] == "local_minimum") == ("local" in cell), (fig, res.status[0], cell)
