"""Every case of the catalogue (tests/reliability/catalogue.py) by class: bad values, bad files,
bad output folders, bad campaign flags and keys, bad library calls — a clear error (exit 2
naming the file and the key, or a StereovsError), never a traceback, never a silent success;
good input stays accepted with strict JSON outputs."""

from __future__ import annotations

import pytest

from tests.reliability import catalogue as cat

COMMANDS = cat.command_cases()
LIBRARY = cat.library_cases()


def test_the_catalogue_covers_every_class():
    classes = {c.cls.split(":")[0] for c in COMMANDS}
    assert {"values", "files", "file system", "campaign", "good input (accepted, strict JSON)"} <= classes
    assert len(COMMANDS) >= 400 and len(LIBRARY) >= 35


@pytest.mark.parametrize("case", COMMANDS, ids=[f"{i}" for i in range(len(COMMANDS))])
def test_command(case, tmp_path):
    outcome, text = cat.run_command(case, tmp_path)
    assert outcome == cat.expected(case), f"{case.cls}: stereovs {case.label}\n→ {outcome}: {text}"
    if outcome == "clear error":
        lines = [ln for ln in text.splitlines() if ln.strip()]
        assert "error:" in lines[-1] and sum("error:" in ln for ln in lines) == 1, text  # one message (argparse: after its usage)


@pytest.mark.parametrize("case", LIBRARY, ids=[c.label for c in LIBRARY])
def test_library(case):
    outcome, text = cat.run_library(case)
    assert outcome == cat.expected(case), f"{case.label} → {outcome}: {text}"


def test_errors_name_the_value(tmp_path):
    outcome, text = cat.run_command(cat.Case("values", cat._sim("initial.rotation=[true, -15, 20]")), tmp_path)
    assert outcome == "clear error"
    assert text.strip() == ("stereovs: error: <builtin fig3_4_euclidean>: initial.rotation: must be a list of 3 numbers "
                            "(got [True, -15, 20])")
