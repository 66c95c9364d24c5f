from setuptools import find_packages, setup

package_name = "dmarl_sim"

setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    package_data={package_name: ["testmaps/*/*"]},
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
    ],
    install_requires=["setuptools"],
    zip_safe=False,
    maintainer="D-MARL developers",
    maintainer_email="dev@dmarl.invalid",
    description="D-MARL exploration world and simulator node",
    license="Apache-2.0",
    entry_points={"console_scripts": ["dmarl_sim = dmarl_sim.sim_node:main",
                                      "dmarl_realtime = dmarl_sim.realtime_node:main"]},
)
