"""ament_python package eha_control: DOB-based EHA position control (Kim et al., TCST 2013)."""
from glob import glob

from setuptools import find_packages, setup

package_name = "eha_control"

setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
        ("share/" + package_name + "/config", glob("config/*")),
    ],
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="eha_control developers",
    maintainer_email="eha@example.invalid",
    description="ROS 2 node suite for disturbance-observer-based EHA position tracking.",
    license="Apache-2.0",
    tests_require=["pytest"],
    entry_points={
        "console_scripts": [
            "plant_node = eha_control.nodes.plant_node:main",
            "dob_node = eha_control.nodes.dob_node:main",
            "controller_node = eha_control.nodes.controller_node:main",
            "reference_node = eha_control.nodes.reference_node:main",
            "recorder_node = eha_control.nodes.recorder_node:main",
            "live_node = eha_control.nodes.live_node:main",
            "chain_node = eha_control.nodes.chain_node:main",
            "replay_node = eha_control.nodes.replay_node:main",
            "report = eha_control.tools.report:main",
            "can_bridge_node = eha_control.nodes.can_bridge_node:main",
            "rig_emulator = eha_sim.rig_emulator:main",
        ],
    },
)
