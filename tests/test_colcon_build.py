"""`colcon build` of the workspace gives an install that stands on its own: sourced and started from another folder,
with the tree it was built from gone, the nodes run the installed code and models, the frontier kernels come
compiled with the install, and every node stops on SIGTERM while it starts."""

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from ros_domains import fresh_domain

# a colcon build (and a few short-lived nodes): `pytest -m "not ros"` skips it; scripts/test.sh runs it beside the
# pure cores, since it mostly computes and the launches of the other process mostly wait
pytestmark = [pytest.mark.ros, pytest.mark.colcon]

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("dmarl_core", "dmarl_msgs_py", "dmarl_sim", "dmarl_agent", "dmarl_train", "dmarl_bringup", "dmarl_tools")


@pytest.fixture(scope="module")
def install(tmp_path_factory) -> Path:
    """The workspace built from a copy of src/ and models/, the copy then removed: only install/ holds the code."""
    tmp = tmp_path_factory.mktemp("colcon")
    copy = tmp / "workspace"
    shutil.copytree(ROOT / "src", copy / "src", ignore=shutil.ignore_patterns("__pycache__", "*.egg-info"))
    shutil.copytree(ROOT / "models", copy / "models")
    colcon = shutil.which("colcon") or str(Path(sys.executable).parent / "colcon")
    env = dict(os.environ, PATH=f"{Path(sys.executable).parent}:{os.environ['PATH']}")
    env.pop("PYTHONPATH", None)
    build = subprocess.run(
        [colcon, "--log-base", str(tmp / "log"), "build", "--base-paths", str(copy / "src"),
         "--build-base", str(tmp / "build"), "--install-base", str(tmp / "install")],
        cwd=tmp, env=env, capture_output=True, text=True, timeout=400,
    )
    assert build.returncode == 0, build.stdout + build.stderr
    assert f"{len(PACKAGES)} packages finished" in build.stdout
    shutil.rmtree(copy)  # out of reach: nothing of the tree it was built from is left
    shutil.rmtree(tmp / "build")
    return tmp / "install"


def sourced(install: Path, command: str, cwd: Path, timeout: float = 300, **env) -> subprocess.CompletedProcess:
    environ = dict(os.environ, PATH=f"{Path(sys.executable).parent}:{os.environ['PATH']}",
                   ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST", **env)
    environ.pop("PYTHONPATH", None)
    return subprocess.run(["bash", "-c", f"source {install}/setup.bash && cd {cwd} && {command}"], env=environ,
                          capture_output=True, text=True, timeout=timeout)


def test_every_package_installs_its_files_and_no_training_logs(install):
    for pkg in PACKAGES:
        assert (install / pkg / "share" / "ament_index" / "resource_index" / "packages" / pkg).exists()
        assert (install / pkg / "share" / pkg / "package.xml").exists()
    # the Fast DDS profile every node loads (ros.FASTDDS_PROFILE_FILE) is installed beside the module that names it
    profile = "lib/python3*/site-packages/dmarl_msgs_py/fastdds_profile.xml"
    assert len(list((install / "dmarl_msgs_py").glob(profile))) == 1
    for exe in ("dmarl_tools/lib/dmarl_tools/dmarl", "dmarl_agent/lib/dmarl_agent/dmarl_agent",
                "dmarl_sim/lib/dmarl_sim/dmarl_sim"):
        assert (install / exe).exists(), exe
    share = install / "dmarl_agent" / "share" / "dmarl_agent"
    models = sorted(p.name for p in (ROOT / "models").iterdir() if (p / "config.json").is_file())
    for name in models:
        assert (share / "models" / name / "config.json").is_file(), name
    assert not list((share / "models").glob("*/logs")), "training logs are not deployed"
    bringup = install / "dmarl_bringup" / "share" / "dmarl_bringup"
    assert sorted(p.name for p in (bringup / "launch").iterdir()) == ["team.launch.py"]
    assert sorted(p.name for p in (bringup / "params").iterdir()) == ["team.params.yaml"]
    # the frontier kernels were compiled for the installed copy at build time
    cached = list((install / "dmarl_agent").glob("lib/python3*/site-packages/dmarl_agent/__pycache__/*.nbi"))
    assert len(cached) >= 5, cached


def test_the_installed_nodes_take_ros_arguments_and_name_bad_ones(install, tmp_path):
    params = tmp_path / "p.yaml"
    params.write_text("/dmarl_sim:\n  ros__parameters:\n    test_map: 99\n")
    sim = install / "dmarl_sim" / "lib" / "dmarl_sim" / "dmarl_sim"
    agent = install / "dmarl_agent" / "lib" / "dmarl_agent" / "dmarl_agent"
    for exe, args, expected in (
        (sim, ["--params-file", str(params)], "test_map must be in 0..24, got 99"),
        (sim, ["-p", "action_timeout:=.nan"], "parameter action_timeout must be a finite number, got nan"),
        (agent, ["-p", "agent_id:=zero", "-p", f"policy:={tmp_path / 'nowhere'}"],
         "parameter agent_id must be an integer"),
        (agent, ["-p", "agent_id:=0", "-p", f"policy:={tmp_path / 'nowhere'}"], "no such model folder"),
    ):
        node = sourced(install, f"{exe} --ros-args " + " ".join(args), tmp_path, timeout=120,
                       ROS_DOMAIN_ID=str(fresh_domain()))
        assert node.returncode == 2 and expected in node.stderr, (exe.name, node.stdout, node.stderr)


def test_the_installed_team_runs_from_another_folder_on_installed_code_and_models(install, tmp_path):
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    where = sourced(install, "python -c 'import dmarl_sim, dmarl_agent.model_folder as m; "
                    "print(dmarl_sim.__file__); print(m.resolve_model(\"case5_mates\"))'", elsewhere)
    assert where.returncode == 0, where.stderr
    assert all(line.startswith(str(install)) for line in where.stdout.split()), where.stdout
    dmarl = install / "dmarl_tools" / "lib" / "dmarl_tools" / "dmarl"
    run = sourced(install, f"{dmarl} launch --policy case5_mates --horizon 30 --out run", elsewhere)
    assert run.returncode in (0, 6), run.stdout + run.stderr  # 6: finished, disturbed (a busy machine)
    metrics = json.loads((elsewhere / "run" / "metrics.json").read_text())
    assert metrics["per_map"][0]["n_steps"] <= 30 and metrics["launch"]["agent_exit_codes"] == {
        f"agent_{k}": 0 for k in range(4)}
    logs = {p.name: p.read_text() for p in (elsewhere / "run").glob("*.log")}
    assert len(logs) == 5
    for name, log in logs.items():
        assert str(install) in log, (name, log[:2000])  # the node says which copy runs: the installed one
        assert str(ROOT / "src") not in log and str(ROOT / "models") not in log, name
        assert "compiled the frontier kernels at start-up" not in log, name
    assert f"{install}/dmarl_agent/share/dmarl_agent/models/case5_mates loaded" in logs["agent_0.log"]


@pytest.mark.parametrize("after_s", [0.3, 1.5, 4.0])
def test_an_installed_agent_stops_on_sigterm_at_any_moment_of_its_start(install, tmp_path, after_s):
    """Importing, loading the model and its kernels, waiting for the simulator: SIGTERM ends it within 2 s."""
    agent = install / "dmarl_agent" / "lib" / "dmarl_agent" / "dmarl_agent"
    params = install / "dmarl_bringup" / "share" / "dmarl_bringup" / "params" / "team.params.yaml"
    environ = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST", ROS_DOMAIN_ID=str(fresh_domain()))
    environ.pop("PYTHONPATH", None)
    proc = subprocess.Popen(["bash", "-c", f"source {install}/setup.bash && exec {agent} --ros-args --params-file "
                             f"{params} -r __ns:=/agent_0 -p agent_id:=0 -p policy:=case5_mates"],
                            env=environ, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=tmp_path)
    time.sleep(after_s)
    sent = time.monotonic()
    proc.send_signal(signal.SIGTERM)
    try:
        out, _ = proc.communicate(timeout=10)
    finally:
        proc.kill()
    assert time.monotonic() - sent < 2.0, out
    assert proc.returncode in (-signal.SIGTERM, 130), (proc.returncode, out)
