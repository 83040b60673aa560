"""The card's top-level package names are generic: ROS 2 installs a `launch` package of its own and puts it
first on PYTHONPATH. `swarm` and its child processes must still use this project's packages."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from tests.procs import ROOT


def _foreign_launch(tmp: Path) -> dict[str, str]:
    pkg = tmp / "launch"
    pkg.mkdir()
    (pkg / "__init__.py").write_text('raise ImportError("this is the other launch package")\n')
    (tmp / "agents").mkdir()
    (tmp / "agents" / "__init__.py").write_text('raise ImportError("this is another agents package")\n')
    env = dict(os.environ)
    env["PYTHONPATH"] = str(tmp)  # ahead of site-packages, as ROS 2's setup.bash does
    return env


def test_swarm_command_uses_its_own_launch_package(tmp_path: Path) -> None:
    env = _foreign_launch(tmp_path)
    exe = Path(sys.executable).with_name("swarm")
    assert exe.exists(), "the console script is installed beside the interpreter"
    cmd = [str(exe)]
    out = tmp_path / "out"
    res = subprocess.run([*cmd, "sim", "paper", "--duration", "1", "--quiet", "--out", str(out)],
                         capture_output=True, text=True, env=env, cwd=tmp_path, timeout=120)
    assert res.returncode == 0, res.stderr
    assert (out / "trajectory.csv").exists()
    res = subprocess.run([*cmd, "launch", "--help"], capture_output=True, text=True, env=env, cwd=tmp_path, timeout=60)
    assert res.returncode == 0 and "--clock" in res.stdout, res.stderr


def test_children_get_this_project_first_on_their_path(tmp_path: Path) -> None:
    env = _foreign_launch(tmp_path)
    code = ("import os, sys; from swarm.cli import prefer_own_shells; prefer_own_shells();"
            "from launch.processes import child_env; import launch, agents;"
            "print(child_env()['PYTHONPATH'].split(os.pathsep)[0]); print(launch.__file__)")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, cwd=tmp_path,
                         timeout=60)
    assert res.returncode == 0, res.stderr
    first, launch_file = res.stdout.split()
    assert Path(first) == ROOT
    assert Path(launch_file).is_relative_to(ROOT)


def test_ci_has_what_the_tests_that_skip_elsewhere_need() -> None:
    """tests/test_jit.py skips without numba (SWARM_JIT=0 turns it off too); in CI it must run."""
    from swarm import jit

    if not os.environ.get("CI"):
        pytest.skip("checks CI's installation (the CI variable is not set)")
    assert jit.enabled(), "CI is set but numba is not installed (or SWARM_JIT=0): the compiled kernels go untested"
