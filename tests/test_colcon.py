"""The same layout builds with colcon: executables where ``ros2 run flexmech_ros <exe>`` looks."""

import os
import shutil
import subprocess
import sys

import pytest

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
COLCON = os.path.join(os.path.dirname(sys.executable), "colcon")


@pytest.mark.skipif(not os.path.exists(COLCON), reason="colcon not installed (pip install .[test])")
def test_colcon_build_installs_executables(tmp_path):
    src = tmp_path / "src" / "flexmech_ros"
    files = subprocess.run(["git", "ls-files"], cwd=REPO, capture_output=True, text=True, check=True).stdout.split()
    for f in files:
        if f.startswith(("package.xml", "setup.py", "setup.cfg", "flexmech_ros/", "config/", "resource/", "README")):
            (src / f).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy(os.path.join(REPO, f), src / f)
    r = subprocess.run([COLCON, "build", "--base-paths", "src"], cwd=tmp_path, capture_output=True, text=True,
                       timeout=300)
    assert r.returncode == 0, r.stdout + r.stderr
    lib = tmp_path / "install" / "flexmech_ros" / "lib" / "flexmech_ros"
    for exe in ("plant_node", "pid_controller_node", "lqg_controller_node", "recorder_node", "flexmech"):
        assert (lib / exe).exists(), f"{exe} not in {lib}"
    share = tmp_path / "install" / "flexmech_ros" / "share"
    assert (share / "flexmech_ros" / "config" / "fourbar.yaml").exists()
    assert (share / "ament_index" / "resource_index" / "packages" / "flexmech_ros").exists()
    # The installed command runs from the install space (its own config, found through AMENT_PREFIX_PATH).
    r = subprocess.run(["bash", "-c", f". install/setup.sh && {lib / 'flexmech'} modes --json --count 6"],
                       cwd=tmp_path, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0 and '"frequencies_hz"' in r.stdout, r.stderr
