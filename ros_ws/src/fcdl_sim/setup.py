"""ament_python package fcdl_sim."""

from glob import glob

from setuptools import find_packages, setup

package_name = "fcdl_sim"

setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
        ("share/" + package_name + "/config", glob("config/*.yaml")),
        ("share/" + package_name + "/launch", glob("launch/*.launch.py")),
    ],
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="FCDL ROS maintainers",
    maintainer_email="fcdl-maintainers@example.com",
    description="Factored-state simulators, sim node, MCAP recorder and ROS tools.",
    license="Apache-2.0",
    extras_require={"test": ["pytest"]},
    entry_points={
        "console_scripts": [
            "sim_node = fcdl_sim.sim_node:main",
            "recorder = fcdl_sim.recorder_node:main",
            "echo = fcdl_sim.tools.echo:main",
            "play = fcdl_sim.tools.play:main",
            "reindex = fcdl_sim.tools.reindex:main",
            "describe_env = fcdl_sim.tools.describe_env:main",
        ],
    },
)
