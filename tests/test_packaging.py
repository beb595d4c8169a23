"""The wheel: it ships the pretrained policy and the console scripts, and nothing but the package.

The wheel is built with the venv's own setuptools (``--no-build-isolation``, ``--no-index``: no
network) from a copy of the source tree, so that the build leaves no ``build/`` folder in the
checkout and no stale file from an earlier build can reach the wheel.
"""

from __future__ import annotations

import configparser
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

PRETRAINED = ("policy.msgpack", "policy.json", "config.json", "eval.json", "PROVENANCE.md")
SCRIPTS = {"jaxuam-train": "jaxuam.training.cli:main", "jaxuam-sweep": "jaxuam.sweep.cli:main"}

# Local state that a checkout may hold and a fresh clone does not (all in .gitignore).
NOT_SOURCE = shutil.ignore_patterns(
    ".git", ".venv", "venv", "build", "dist", "*.egg-info", "__pycache__", ".pytest_cache",
    ".ruff_cache", ".hypothesis", "runs",
)


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> zipfile.ZipFile:
    tmp = tmp_path_factory.mktemp("wheel")
    src = tmp / "src"
    shutil.copytree(ROOT, src, ignore=NOT_SOURCE)
    # A run folder as training leaves it, in the tree the wheel is built from: it must not ship.
    (src / "runs" / "demo").mkdir(parents=True)
    (src / "runs" / "demo" / "policy.json").write_text("{}\n")
    (src / "runs" / "demo" / "notes.py").write_text("x = 1\n")
    out = tmp / "dist"
    proc = subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "--no-index",
         "-q", "-w", str(out), str(src)],
        capture_output=True, text=True, timeout=300,
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr
    (whl,) = out.glob("jaxuam-*.whl")
    with zipfile.ZipFile(whl) as zf:
        yield zf


def _dist_info(wheel: zipfile.ZipFile) -> str:
    (name,) = {n.split("/")[0] for n in wheel.namelist() if n.split("/")[0].endswith(".dist-info")}
    return name


def test_wheel_ships_the_pretrained_policy(wheel):
    names = set(wheel.namelist())
    for name in PRETRAINED:
        assert f"jaxuam/pretrained/{name}" in names, name
    # Every file of the folder ships (whatever is added later too).
    shipped = {p.name for p in (ROOT / "jaxuam" / "pretrained").iterdir() if p.is_file()}
    assert {f"jaxuam/pretrained/{n}" for n in shipped} <= names
    # Byte for byte: the msgpack is binary.
    source = (ROOT / "jaxuam" / "pretrained" / "policy.msgpack").read_bytes()
    assert wheel.read("jaxuam/pretrained/policy.msgpack") == source


def test_wheel_declares_the_console_scripts(wheel):
    parser = configparser.ConfigParser()
    parser.read_string(wheel.read(f"{_dist_info(wheel)}/entry_points.txt").decode())
    scripts = dict(parser["console_scripts"])
    for name, target in SCRIPTS.items():
        assert scripts.get(name) == target, scripts


def test_wheel_holds_only_the_package(wheel):
    names = wheel.namelist()
    dist_info = _dist_info(wheel)
    assert "jaxuam/__init__.py" in names and "jaxuam/gym_env.py" in names
    assert not [n for n in names if n.startswith(("tests/", "runs/")) or "/tests/" in n
                or "/runs/" in n]
    assert not [n for n in names if "__pycache__" in n or n.endswith(".pyc")]
    assert all(n.startswith(("jaxuam/", f"{dist_info}/")) for n in names), names
