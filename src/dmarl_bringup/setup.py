from pathlib import Path

from setuptools import find_packages, setup

package_name = "dmarl_bringup"

setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
        ("share/" + package_name + "/launch", sorted(str(p) for p in Path("launch").glob("*.py"))),
        ("share/" + package_name + "/params", sorted(str(p) for p in Path("params").glob("*.yaml"))),
    ],
    install_requires=["setuptools"],
    zip_safe=False,
    maintainer="D-MARL developers",
    maintainer_email="dev@dmarl.invalid",
    description="Brings a D-MARL team up: launch file, params file, dmarl launch's processes, recording",
    license="Apache-2.0",
    entry_points={"console_scripts": []},
)
