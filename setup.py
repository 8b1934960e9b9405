"""ament_python package of the attitude stack: the cores, the nodes and the tools.

Installs with pip (``pip install -e .``, what ``make setup`` does) or with colcon in a ROS 2
workspace (``colcon build --paths . msg_defs``). The interfaces live in the separate
ament_cmake package ``msg_defs/``.
"""

from __future__ import annotations

from pathlib import Path

from setuptools import find_packages, setup

PACKAGE = "attitude_stack"
HERE = Path(__file__).resolve().parent

SCENARIOS = [str(p.relative_to(HERE))
             for p in sorted((HERE / "launch_scripts" / "scenarios").glob("*.yaml"))]

# Every node and tool: the console name and the function it runs.
CONSOLE_SCRIPTS = [
    "reference_node = attitude_ctrl.reference_node:main",
    "controller_node = attitude_ctrl.controller_node:main",
    "plant_node = sim_plant.plant_node:main",
    "recorder_node = attitude_log.recorder_node:main",
    "attitude-stack = launch_scripts.launcher:main",
    "attitude-view = attitude_view.viewer_node:main",
    "attitude-log = attitude_log.cli:main",
    "hil_bridge = attitude_hil.bridge:main",
    "hw-emulator = attitude_hil.emulator:main",
    "attitude-campaign = attitude_campaign.cli:main",
]

setup(
    name=PACKAGE,
    version="0.1.0",
    description="Velocity-free adaptive attitude tracking stack (ROS 2, Python)",
    packages=find_packages(include=[
        "attitude_common*", "attitude_ctrl*", "sim_plant*", "attitude_hil*", "attitude_log*",
        "launch_scripts*", "attitude_campaign*", "attitude_view*"]),
    package_data={"launch_scripts": ["scenarios/*.yaml", "campaigns/*.yaml",
                                     "fastdds_profiles.xml"]},
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + PACKAGE]),
        ("share/" + PACKAGE, ["package.xml"]),
        ("share/" + PACKAGE + "/scenarios", SCENARIOS),
    ],
    python_requires=">=3.11",
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="Attitude GNC team",
    maintainer_email="gnc-team@example.com",
    license="Apache-2.0",
    entry_points={"console_scripts": CONSOLE_SCRIPTS},
)
