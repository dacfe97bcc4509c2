"""ament_python build of ductopus_ros: executables go to lib/ductopus_ros/ (what `ros2 run` execs)."""
from glob import glob

from setuptools import find_packages, setup

PACKAGE = "ductopus_ros"

# One executable per node; every module in ductopus_ros/nodes/ has a main().
NODES = [
    "mocap_ingest",
    "attitude_controller",
    "actuator_allocator",
    "slot_manager",
    "sim",
    "mavlink_bridge",
    "bag_record",
    "bag_play",
    "teleop",
    "interface_echo",
]
# Command-line tools that are not nodes.
TOOLS = {
    "bag_recover": "ductopus_ros.tools.bag_recover:main",
    "plot_bag": "ductopus_ros.tools.plot_bag:main",
    "identify": "ductopus_ros.tools.identify:main",
    "scenario_runner": "ductopus_ros.tools.scenario_runner:main",
}

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(exclude=["test", "test.*"]),
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
        (f"share/{PACKAGE}/config", glob("config/*.yaml")),
        (f"share/{PACKAGE}/config/scenarios", glob("config/scenarios/*.yaml")),
        (f"share/{PACKAGE}/launch", glob("launch/*.xml") + glob("launch/*.yaml")),
    ],
    install_requires=["setuptools"],
    zip_safe=False,
    maintainer="Ductopus developers",
    maintainer_email="ductopus-dev@ductopus.org",
    description="Control and payload management for the Ductopus ducted-fan UAV",
    license="BSD-3-Clause",
    tests_require=["pytest"],
    entry_points={
        "console_scripts": [f"{n} = {PACKAGE}.nodes.{n}:main" for n in NODES]
        + [f"{k} = {v}" for k, v in TOOLS.items()],
    },
)
