"""`pip install .` gives importable twin/controllers that find the MJCF from the wheel."""

from __future__ import annotations

import os
import subprocess
import sys
import venv
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


@pytest.mark.slow
def test_wheel_installs_and_loads_stage_outside_source_tree(tmp_path):
    dist = tmp_path / "dist"
    subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "-w", str(dist), str(ROOT)],
        check=True,
        capture_output=True,
        timeout=600,
    )
    wheels = list(dist.glob("afm_twin-*.whl"))
    assert len(wheels) == 1
    env_dir = tmp_path / "venv"
    venv.EnvBuilder(with_pip=True).create(env_dir)
    py = env_dir / "bin" / "python"
    # reuse the test interpreter's dependencies (mujoco, ...) without re-downloading them: a
    # plain path line in a .pth file adds the folder but does not run its .pth files, so an
    # editable install of afm-twin there stays invisible
    site = subprocess.run(
        [str(py), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
        check=True,
        capture_output=True,
        text=True,
    ).stdout.strip()
    import sysconfig

    Path(site, "_deps_from_test_env.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    subprocess.run(
        [str(py), "-m", "pip", "install", "--no-deps", "--force-reinstall", str(wheels[0])],
        check=True,
        capture_output=True,
        timeout=600,
    )
    code = (
        "import twin, controllers, twin.model.stage, twin.model.paths, pathlib, sys\n"
        "p = twin.model.paths.models_dir()\n"
        f"assert str(p).startswith({str(env_dir)!r}), p\n"
        f"assert twin.__file__.startswith({str(env_dir)!r}), twin.__file__\n"
        "st = twin.model.stage.Stage(scene='lever')\n"
        "print(st.model.ngeom, p)\n"
    )
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH",)}
    r = subprocess.run([str(py), "-c", code], cwd=tmp_path, capture_output=True, text=True, env=env, timeout=300)
    assert r.returncode == 0, r.stderr
    assert "site-packages" in r.stdout
    # the scenario scripts ship as twin.scenarios, and the console script runs them
    code = (
        "import twin.app.scripts as s\n"
        f"assert str(s.scenarios_dir()).startswith({str(env_dir)!r}), s.scenarios_dir()\n"
        "print(' '.join(s.scenario_names()))\n"
    )
    r = subprocess.run([str(py), "-c", code], cwd=tmp_path, capture_output=True, text=True, env=env, timeout=300)
    assert r.returncode == 0 and "imaging" in r.stdout.split(), r.stderr
    out = tmp_path / "cli-run"
    r = subprocess.run(
        [str(env_dir / "bin" / "afm-twin"), "imaging", "--quick", "--no-record", "--no-progress", "--out", str(out)],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        env=env,
        timeout=600,
    )
    assert r.returncode == 0, r.stderr[-2000:]
    assert (out / "summary.json").is_file() and "imaging:" in r.stdout
