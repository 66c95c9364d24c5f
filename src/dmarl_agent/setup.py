from pathlib import Path

from setuptools import find_packages, setup

package_name = "dmarl_agent"

setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
        ("share/" + package_name + "/launch", sorted(str(p) for p in Path("launch").glob("*"))),
    ],
    install_requires=["setuptools"],
    zip_safe=False,
    maintainer="D-MARL developers",
    maintainer_email="dev@dmarl.invalid",
    description="D-MARL policies, HAPPO trainer, checkpoints, the agent node and the launcher",
    license="Apache-2.0",
    entry_points={"console_scripts": ["dmarl_agent = dmarl_agent.agent_node:main"]},
)
