"""Campaign files: one test per class of mistake (the message names file, key and value), law
selection, per-law cases, fingerprint, built-in campaigns."""

from __future__ import annotations

import json

import pytest

from stereovs.campaign import spec
from stereovs.errors import ConfigError

from .helpers import SMALL, small, toml_text


def _load_text(tmp_path, text, overrides=None):
    p = tmp_path / "camp.toml"
    p.write_text(text, encoding="utf-8")
    return p, (lambda: spec.load(p, overrides))


def _err(tmp_path, data: dict, *expect):
    p, load = _load_text(tmp_path, toml_text(data))
    with pytest.raises(ConfigError) as ei:
        load()
    msg = str(ei.value)
    assert str(p) in msg, msg
    for e in expect:
        assert e in msg, msg
    return msg


def test_valid_file_loads_with_its_values(tmp_path):
    p, load = _load_text(tmp_path, toml_text({**SMALL, "name": "mine"}))
    c = load()
    assert c.name == "mine" and c.runs == 24 and c.seed == 3 and c.chunk_runs == 8
    assert c.laws == ("pbvs-euclidean", "pbvs-two-lines")
    assert c.start.rotation_deg == (0.0, 60.0) and c.start.translation_m == (0.0, 0.2)
    assert c.case("pbvs-two-lines").lines == (0, 1)  # adapted: the law takes at most 2 lines
    assert c.case("pbvs-euclidean").lines == (0, 1, 2)
    sc = c.case("pbvs-euclidean").scenario()
    assert sc.law == "pbvs-euclidean" and sc.iterations == 150 and sc.seed == 3


def test_unknown_top_key(tmp_path):
    _err(tmp_path, {**SMALL, "runz": 5}, "runz", "unknown key")


def test_unknown_start_key(tmp_path):
    _err(tmp_path, {**SMALL, "start": {"rotation": [0, 10]}}, "start.rotation", "unknown key")


def test_wrong_type(tmp_path):
    _err(tmp_path, {**SMALL, "runs": "ten"}, "runs", "'ten'", "integer")


def test_out_of_range_number(tmp_path):
    _err(tmp_path, {**SMALL, "runs": 0}, "runs", "≥ 1", "0")
    _err(tmp_path, {**SMALL, "start": {"min_conditioning": 1.5}}, "start.min_conditioning", "1.5")


def test_bad_ranges(tmp_path):
    _err(tmp_path, {**SMALL, "start": {"rotation_deg": [30, 10]}}, "start.rotation_deg", "[30.0, 10.0]")
    _err(tmp_path, {**SMALL, "start": {"rotation_deg": [0, 180]}}, "start.rotation_deg", "below 180")
    _err(tmp_path, {**SMALL, "start": {"translation_m": [-0.1, 0.2]}}, "start.translation_m", "-0.1")
    _err(tmp_path, {**SMALL, "start": {"translation_m": [0.1]}}, "start.translation_m", "list of 2")


def test_bad_choice(tmp_path):
    _err(tmp_path, {**SMALL, "start": {"angle_distribution": "gauss"}}, "start.angle_distribution", "'gauss'", "'haar'")
    _err(tmp_path, {**SMALL, "start": {"axis": "diagonal"}}, "start.axis", "'diagonal'", "'optical'")


def test_bad_vectors(tmp_path):
    _err(tmp_path, {**SMALL, "start": {"axis": [0, 0, 0]}}, "start.axis", "non-zero")
    _err(tmp_path, {**SMALL, "start": {"translation_weights": [0, 0, 0]}}, "start.translation_weights", "not all zero")


def test_unknown_law_and_empty_pattern(tmp_path):
    _err(tmp_path, {**SMALL, "laws": ["pbvs-nope"]}, "laws", "'pbvs-nope'", "pbvs-euclidean")
    _err(tmp_path, {**SMALL, "laws": ["zz*"]}, "laws", "'zz*'", "matches no registered law")


def test_law_that_cannot_run_here(tmp_path):
    # named explicitly: an error; selected by a pattern: skipped with the reason
    _err(tmp_path, {**SMALL, "laws": ["articulated"]}, "laws", "'articulated'", "articulated object")
    _err(tmp_path, {**SMALL, "laws": ["pbvs-two-lines"], "adapt_lines": False}, "laws", "at most 2 lines")
    c = small(laws=["*"])
    assert "articulated" in dict(c.skipped) and "articulated" not in c.laws
    assert "pbvs-euclidean" in c.laws and "one-line-3r1t" in c.laws
    assert c.case("one-line-3r1t").lines == (0,)


def test_per_law_mistakes(tmp_path):
    _err(tmp_path, {**SMALL, "per_law": {"ibvs-stereo": {"lines": [0]}}}, "per_law.ibvs-stereo", "not selected")
    _err(tmp_path, {**SMALL, "per_law": {"pbvs-euclidean": {"lines": [0, 7]}}}, "per_law.pbvs-euclidean.lines", "[0, 7]")
    _err(tmp_path, {**SMALL, "per_law": {"pbvs-euclidean": {"colour": 1}}}, "per_law.pbvs-euclidean.colour", "unknown key")


def test_per_law_scenario_and_overrides():
    c = small(laws=["pbvs-euclidean", "articulated"], per_law={
        "articulated": {"scenario": "fig3_25_articulated"},
        "pbvs-euclidean": {"overrides": {"gain": 0.3}, "lines": [0, 2]},
    })
    assert c.case("pbvs-euclidean").scenario().gains.rotation == 0.3
    assert c.case("pbvs-euclidean").lines == (0, 2)
    assert c.case("articulated").scenario().object.n_joints >= 1


def test_invalid_scenario_values_are_reported_with_the_campaign(tmp_path):
    msg = _err(tmp_path, {**SMALL, "noise": {"pixel": -1.0}}, "noise.pixel", "-1.0")
    assert "pbvs-euclidean" in msg
    _err(tmp_path, {**SMALL, "calibration_error": {"focal_px": [1.0]}}, "calibration_error.focal_px")
    _err(tmp_path, {**SMALL, "overrides": {"iterations": 0}}, "iterations", "0")


def test_missing_scenario(tmp_path):
    _err(tmp_path, {**SMALL, "scenario": "no_such_scenario"}, "scenario", "'no_such_scenario'", "built-ins")
    _err(tmp_path, {**SMALL, "scenario": "missing.toml"}, "scenario", "missing.toml", "not found")


def test_scenario_path_relative_to_the_campaign_file(tmp_path):
    from stereovs.sim import scenario

    (tmp_path / "mine.toml").write_text((scenario.builtin_dir() / "fig3_4_euclidean.toml").read_text(encoding="utf-8")
                                        .replace("gain = 0.15", "gain = 0.2"), encoding="utf-8")
    c = spec.load(_write(tmp_path / "camp.toml", {**SMALL, "scenario": "mine.toml"}))
    assert c.case("pbvs-euclidean").scenario().gains.translation == 0.2


def _write(path, data):
    path.write_text(toml_text(data), encoding="utf-8")
    return path


def test_invalid_toml_and_missing_file(tmp_path):
    p, load = _load_text(tmp_path, "runs = = 3\n")
    with pytest.raises(ConfigError, match="not valid TOML") as ei:
        load()
    assert str(p) in str(ei.value)
    with pytest.raises(ConfigError, match="not found"):
        spec.load(tmp_path / "nope.toml")
    with pytest.raises(ConfigError, match="neither a file nor a built-in campaign"):
        spec.load("no_such_campaign")


def test_overrides_apply_before_validation(tmp_path):
    p = _write(tmp_path / "camp.toml", SMALL)
    c = spec.load(p, ["runs=5", "start.axis=\"optical\"", "laws=[\"pbvs-euclidean\"]"])
    assert c.runs == 5 and c.start.axis == "optical" and c.laws == ("pbvs-euclidean",)
    with pytest.raises(ConfigError, match="start.axis"):
        spec.load(p, ["start.axis=[1, 2]"])


def test_fingerprint_ignores_how_not_what():
    a = small()
    assert a.fingerprint() == small(runs=100, chunk_runs=3, bins=2).fingerprint()
    assert a.fingerprint() != small(seed=4).fingerprint()
    assert a.fingerprint() != small(start={"rotation_deg": [0.0, 61.0], "translation_m": [0.0, 0.2]}).fingerprint()
    assert a.fingerprint() != small(noise={"pixel": 0.5}).fingerprint()
    json.dumps(a.describe())  # plain JSON


def test_builtin_campaigns_load():
    names = spec.builtin_names()
    assert "pbvs_laws" in names
    for name in names:
        c = spec.load(name)
        assert c.cases and c.runs >= 1
    c = spec.load("pbvs_laws")
    assert c.runs >= 1000 and c.start.rotation_deg == (0.0, 90.0) and c.start.translation_m == (0.0, 0.3)
    from stereovs.control import registry

    pbvs = [n for n in registry.names() if n.startswith("pbvs-")]
    assert set(c.laws) | set(dict(c.skipped)) == set(pbvs)
