from pathlib import Path

from setuptools import find_packages, setup

package_name = "dmarl_agent"
MODELS = Path("../../models")  # the trained policies, installed as share/dmarl_agent/models/<name>/...


def shipped_models() -> list[tuple[str, list[str]]]:
    """data_files entries for every file of every shipped model (a policy is then named by its model name)."""
    entries = []
    for folder in sorted({p.parent for p in MODELS.rglob("*") if p.is_file() and p.parent != MODELS}):
        target = f"share/{package_name}/models/{folder.relative_to(MODELS).as_posix()}"
        entries.append((target, sorted(str(p) for p in folder.iterdir() if p.is_file())))
    return entries

setup(
    name=package_name,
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
