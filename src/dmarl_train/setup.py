from pathlib import Path

from setuptools import find_packages, setup

package_name = "dmarl_train"

setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
        ("share/" + package_name + "/recipes", sorted(str(p) for p in Path("../../recipes").glob("*.toml"))),
    ],
    install_requires=["setuptools"],
    zip_safe=False,
    maintainer="D-MARL developers",
    maintainer_email="dev@dmarl.invalid",
    description="The D-MARL trainers, their run plumbing and rollout workers",
    license="Apache-2.0",
    entry_points={"console_scripts": []},
)
