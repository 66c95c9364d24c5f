import os
import subprocess
import sys
from pathlib import Path

from setuptools import find_packages, setup
from setuptools.command.install import install

package_name = "dmarl_agent"
MODELS = Path("../../models")  # the trained policies, installed as share/dmarl_agent/models/<name>/...


def shipped_models() -> list[tuple[str, list[str]]]:
    """data_files entries for what a robot deploys of every shipped model: config.json, eval.json and the weights
    (a policy is then named by its model name); no training logs or training states."""
    entries = []
    for model in sorted(p.parent for p in MODELS.glob("*/config.json")):
        folders = {p.parent for p in model.rglob("*") if p.is_file()
                   and not {"logs", "checkpoints"} & set(p.relative_to(model).parts)}
        for folder in sorted(folders):
            target = f"share/{package_name}/models/{folder.relative_to(MODELS).as_posix()}"
            entries.append((target, sorted(str(p) for p in folder.iterdir() if p.is_file())))
    return entries


class InstallAndCompile(install):
    """After the files are installed, compile the frontier kernels for the installed copy (numba caches the machine
    code beside the installed module), so that no node compiles them while it starts."""

    def run(self) -> None:
        super().run()
        env = {**os.environ, "PYTHONPATH": os.pathsep.join(filter(None, [self.install_lib,
                                                                          os.environ.get("PYTHONPATH")]))}
        code = ("import os, sys, dmarl_agent.frontier_scan as f; f.compile_kernels(); "
                "sys.exit(0 if os.path.realpath(f.__file__).startswith(sys.argv[1]) else 'not the installed copy')")
        subprocess.run([sys.executable, "-c", code, os.path.realpath(self.install_lib)], env=env, check=True,
                       cwd=self.install_lib)  # not the source folder, whose package `-c` would find first


setup(
    name=package_name,
    cmdclass={"install": InstallAndCompile},
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
        *shipped_models(),
    ],
    install_requires=["setuptools"],
    zip_safe=False,
    maintainer="D-MARL developers",
    maintainer_email="dev@dmarl.invalid",
    description="What a D-MARL robot runs: the agent node, policy inference, candidates, checkpoint loading, models",
    license="Apache-2.0",
    entry_points={"console_scripts": ["dmarl_agent = dmarl_agent.agent_node:main"]},
)
