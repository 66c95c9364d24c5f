"""`colcon build` of the workspace works and the installed console script runs from install/."""

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from ros_domains import fresh_domain

# a colcon build (and a few short-lived nodes): `pytest -m "not ros"` skips it; scripts/test.sh runs it beside the
# pure cores, since it mostly computes and the launches of the other process mostly wait
pytestmark = [pytest.mark.ros, pytest.mark.colcon]

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("dmarl_core", "dmarl_msgs_py", "dmarl_sim", "dmarl_agent", "dmarl_train", "dmarl_bringup", "dmarl_tools")


def test_colcon_build_and_run_installed_script(tmp_path):
    colcon = shutil.which("colcon") or str(Path(sys.executable).parent / "colcon")
    env = dict(os.environ, PATH=f"{Path(sys.executable).parent}:{os.environ['PATH']}")
    env.pop("PYTHONPATH", None)
    build = subprocess.run(
        [colcon, "--log-base", str(tmp_path / "log"), "build", "--base-paths", str(ROOT / "src"),
         "--build-base", str(tmp_path / "build"), "--install-base", str(tmp_path / "install")],
        cwd=tmp_path, env=env, capture_output=True, text=True, timeout=300,
    )
    assert build.returncode == 0, build.stdout + build.stderr
    assert f"{len(PACKAGES)} packages finished" in build.stdout
    install = tmp_path / "install"
    for pkg in PACKAGES:
        assert (install / pkg / "share" / "ament_index" / "resource_index" / "packages" / pkg).exists()
        assert (install / pkg / "share" / pkg / "package.xml").exists()
    # the Fast DDS profile every node loads (ros.FASTDDS_PROFILE_FILE) is installed beside the module that names it
    profile = "lib/python3*/site-packages/dmarl_msgs_py/fastdds_profile.xml"
    assert len(list((install / "dmarl_msgs_py").glob(profile))) == 1
    script = install / "dmarl_tools" / "lib" / "dmarl_tools" / "dmarl"
    assert script.exists()
    assert (install / "dmarl_agent" / "lib" / "dmarl_agent" / "dmarl_agent").exists()  # the agent node
    assert (install / "dmarl_sim" / "lib" / "dmarl_sim" / "dmarl_sim").exists()  # the simulator node
    run = subprocess.run(
        ["bash", "-c", f"source {install}/setup.bash && cd {tmp_path} && {script} eval --policy frontier --maps 2 "
         "&& python -c 'import dmarl_sim; print(dmarl_sim.__file__)'"],
        env=env, capture_output=True, text=True, timeout=300,
    )
    assert run.returncode == 0, run.stdout + run.stderr
    assert "frontier" in run.stdout and str(install) in run.stdout.strip().splitlines()[-1]
    # the installed node executables take ROS arguments as `ros2 run` passes them: -p and a params file
    params = tmp_path / "p.yaml"
    params.write_text("/dmarl_sim:\n  ros__parameters:\n    test_map: 99\n")
    node_env = dict(env, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST", ROS_DOMAIN_ID=str(fresh_domain()))
    for exe, args, expected in (
        (install / "dmarl_sim" / "lib" / "dmarl_sim" / "dmarl_sim", ["--params-file", str(params)],
         "test_map must be in 0..24, got 99"),
        (install / "dmarl_sim" / "lib" / "dmarl_sim" / "dmarl_sim", ["-p", "action_timeout:=-1.0"],
         "parameter action_timeout must be > 0, got -1.0"),
        (install / "dmarl_sim" / "lib" / "dmarl_sim" / "dmarl_sim", ["-p", "action_timeout:=.nan"],
         "parameter action_timeout must be a finite number, got nan"),
        (install / "dmarl_agent" / "lib" / "dmarl_agent" / "dmarl_agent",
         ["-p", "agent_id:=zero", "-p", f"policy:={tmp_path / 'nowhere'}"], "parameter agent_id must be an integer"),
        (install / "dmarl_agent" / "lib" / "dmarl_agent" / "dmarl_agent",
         ["-p", "agent_id:=0", "-p", "sim_timeout:=-5.0", "-p", f"policy:={tmp_path / 'nowhere'}"],
         "parameter sim_timeout must be > 0, got -5.0"),
        (install / "dmarl_agent" / "lib" / "dmarl_agent" / "dmarl_agent",
         ["-p", "agent_id:=0", "-p", f"policy:={tmp_path / 'nowhere'}"], "no such model folder"),
    ):
        node = subprocess.run(["bash", "-c", f"source {install}/setup.bash && {exe} --ros-args " + " ".join(args)],
                              env=node_env, capture_output=True, text=True, timeout=120)
        assert node.returncode == 2 and expected in node.stderr, (exe.name, node.stdout, node.stderr)
    # every shipped model is installed with the agent package, the one launch file and its params file with the
    # bringup; the installed agent, given the installed params file, finds a model by name in its share folder when
    # started from any folder (a primitive model: a frontier one would first compile its kernels for the installed
    # copy, half a minute of this test)
    share = install / "dmarl_agent" / "share" / "dmarl_agent"
    models = sorted(p.name for p in (ROOT / "models").iterdir() if (p / "config.json").is_file())
    for name in models:
        assert (share / "models" / name / "config.json").is_file(), name
    bringup = install / "dmarl_bringup" / "share" / "dmarl_bringup"
    assert sorted(p.name for p in (bringup / "launch").iterdir()) == ["team.launch.py"]
    assert sorted(p.name for p in (bringup / "params").iterdir()) == ["team.params.yaml"]
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    exe = install / "dmarl_agent" / "lib" / "dmarl_agent" / "dmarl_agent"
    node = subprocess.run(["bash", "-c", f"source {install}/setup.bash && cd {elsewhere} && {exe} --ros-args "
                           f"--params-file {bringup / 'params' / 'team.params.yaml'} -r __ns:=/agent_0 "
                           "-p agent_id:=0 -p policy:=case4 -p startup_timeout:=2.0"],
                          env=node_env, capture_output=True, text=True, timeout=120)
    assert node.returncode == 3 and "not matched within 2 s" in node.stderr, node.stdout + node.stderr  # loaded
