"""``.ci/system-deps``, the one place that installs the Debian packages (called by ``make test``,
``make demo`` and so ``.ci/run``), run against stand-in ``dpkg-query``/``apt-get``/``id``/``sudo``
commands on ``PATH``: which packages it finds missing, what it installs, and what it tells a user
who is neither root nor a sudoer. Also the GL-library check that names a missing Mesa package
before MuJoCo is imported."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from stereovs.errors import ConfigError
from stereovs.robot import gl_libraries

ROOT = Path(__file__).resolve().parents[2]
SCRIPT = ROOT / ".ci" / "system-deps"
TEST_SET = ["libegl1", "libegl-mesa0", "libgl1-mesa-dri", "libosmesa6", "chromium"]


def _fake_bin(tmp_path: Path, installed: set[str], uid: int, sudo: bool) -> Path:
    """Stand-ins that log their calls to ``calls.log``: dpkg-query answers from ``installed``."""
    b = tmp_path / "bin"
    b.mkdir()
    log = tmp_path / "calls.log"
    scripts = {
        "dpkg": "exit 0",
        "dpkg-query": ('pkg="${@: -1}"\ncase " ' + " ".join(sorted(installed)) + ' " in *" $pkg "*) '
                       'printf "install ok installed";; *) exit 1;; esac'),
        "apt-get": f'echo "apt-get $*" >> {log}',
        "id": f'[ "$1" = "-u" ] && echo {uid} || /usr/bin/id "$@"',
    }
    if sudo:
        scripts["sudo"] = f'[ "$1" = "-n" ] && [ "$2" = "true" ] && exit 0; echo "sudo $*" >> {log}; "$@"'
    for name, body in scripts.items():
        p = b / name
        p.write_text("#!/usr/bin/env bash\n" + body + "\n")
        p.chmod(0o755)
    return b


def _run(tmp_path, installed, *, uid=0, sudo=False, which="test"):
    b = _fake_bin(tmp_path, set(installed), uid, sudo)
    env = {**os.environ, "PATH": f"{b}:/usr/bin:/bin"}
    out = subprocess.run(["bash", str(SCRIPT), which], capture_output=True, text=True, env=env, timeout=60,
                         check=False)
    log = tmp_path / "calls.log"
    return out, (log.read_text().splitlines() if log.exists() else [])


def test_nothing_missing_installs_nothing(tmp_path):
    out, calls = _run(tmp_path, TEST_SET, uid=1000)
    assert out.returncode == 0 and calls == [] and out.stderr == ""


def test_as_root_it_installs_exactly_the_missing_packages(tmp_path):
    out, calls = _run(tmp_path, ["libegl1", "libgl1-mesa-dri", "chromium"])
    assert out.returncode == 0, out.stderr
    assert calls[0] == "apt-get update -qq"
    assert calls[1] == "apt-get install -y -qq --no-install-recommends libegl-mesa0 libosmesa6"


def test_the_demo_set_does_not_ask_for_chromium(tmp_path):
    out, calls = _run(tmp_path, ["libegl1", "libegl-mesa0", "libgl1-mesa-dri", "libosmesa6"], which="demo")
    assert out.returncode == 0 and calls == []


def test_a_sudoer_installs_through_sudo(tmp_path):
    out, calls = _run(tmp_path, TEST_SET[:-1], uid=1000, sudo=True)
    assert out.returncode == 0, out.stderr
    assert "sudo apt-get install -y -qq --no-install-recommends chromium" in calls


def test_without_root_or_sudo_make_test_stops_with_the_one_command(tmp_path):
    out, calls = _run(tmp_path, ["libegl1"], uid=1000)
    assert out.returncode == 1 and calls == []
    assert ("sudo apt-get install -y --no-install-recommends libegl-mesa0 libgl1-mesa-dri libosmesa6 chromium"
            in out.stderr), out.stderr


def test_without_root_or_sudo_the_demo_says_what_to_run_and_goes_on(tmp_path):
    out, calls = _run(tmp_path, [], uid=1000, which="demo")
    assert out.returncode == 0 and calls == []
    assert "sudo apt-get install -y --no-install-recommends libegl1 libegl-mesa0 libgl1-mesa-dri libosmesa6" in out.stderr


def test_an_unknown_set_is_refused(tmp_path):
    out, _ = _run(tmp_path, TEST_SET, which="everything")
    assert out.returncode == 2 and "unknown set 'everything'" in out.stderr


def test_this_machine_has_what_the_test_suite_needs():
    """The suite's own requirement, checked explicitly: every GL back-end's libraries are here
    (``make test`` installed them) — otherwise this fails naming the packages."""
    for gl in gl_libraries.LIBRARIES:
        assert gl_libraries.missing_packages(gl) == [], f"run: make system-deps (missing for {gl})"


# --- the GL-library check -----------------------------------------------------------------
def test_missing_libraries_are_named_with_their_package(tmp_path):
    none = lambda name: None  # noqa: E731
    assert gl_libraries.missing_packages("osmesa", find_library=none) == ["libosmesa6"]
    assert gl_libraries.missing_packages("egl", find_library=none) == ["libegl1"]
    vendor = tmp_path / "egl_vendor.d"
    vendor.mkdir()
    found = lambda name: f"lib{name}.so.1"  # noqa: E731
    assert gl_libraries.missing_packages("egl", find_library=found, vendor_dirs=(str(vendor),)) == ["libegl-mesa0"]
    (vendor / "50_mesa.json").write_text("{}")
    assert gl_libraries.missing_packages("egl", find_library=found, vendor_dirs=(str(vendor),)) == []
    with pytest.raises(ConfigError, match=r"'osmesa' back-end needs the system package\(s\) libosmesa6.*"
                                          r"sudo apt-get install -y libosmesa6"):
        gl_libraries.require("osmesa", find_library=none)
    with pytest.raises(ConfigError, match=r"measurement\.gl: must be one of 'egl', 'osmesa' \(got 'glx'\)"):
        gl_libraries.missing_packages("glx")


def test_import_mujoco_names_a_missing_library_before_importing_mujoco():
    """In a fresh process where no OSMesa library can be found: a ConfigError naming libosmesa6,
    and MuJoCo (PyOpenGL) never imported — not a NullFunctionError from inside PyOpenGL."""
    code = (
        "import ctypes.util, sys\n"
        "real = ctypes.util.find_library\n"
        "ctypes.util.find_library = lambda n: None if n == 'OSMesa' else real(n)\n"
        "from stereovs.robot import mujoco_scene as ms\n"
        "from stereovs.errors import ConfigError\n"
        "try:\n"
        "    ms.import_mujoco('osmesa')\n"
        "except ConfigError as exc:\n"
        "    print('ERR', exc)\n"
        "print('MODULES', 'mujoco' in sys.modules, 'OpenGL' in sys.modules)\n"
    )
    env = {k: v for k, v in os.environ.items() if k not in ("MUJOCO_GL", "PYOPENGL_PLATFORM")}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=120,
                         check=False)
    assert out.returncode == 0, out.stderr[-2000:]
    assert "ERR measurement.gl: MuJoCo's 'osmesa' back-end needs the system package(s) libosmesa6" in out.stdout
    assert "MODULES False False" in out.stdout
