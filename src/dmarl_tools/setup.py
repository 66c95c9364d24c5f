from setuptools import find_packages, setup

package_name = "dmarl_tools"

setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
    ],
    install_requires=["setuptools"],
    zip_safe=False,
    maintainer="D-MARL developers",
    maintainer_email="dev@dmarl.invalid",
    description="D-MARL workstation tools: the dmarl command line, results, reliability study, benchmarks",
    license="Apache-2.0",
    entry_points={"console_scripts": ["dmarl = dmarl_tools.cli:main"]},
)
