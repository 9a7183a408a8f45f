"""ament_python package setup for uav_tracking (also pip-installable for the CLI)."""
from glob import glob

from setuptools import find_packages, setup

package_name = "uav_tracking"

setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
        ("share/" + package_name + "/config", glob("config/*.yaml")),
        ("share/" + package_name + "/config/faults", glob("config/faults/*.yaml")),
    ],
    install_requires=["setuptools"],
    extras_require={"casadi": ["casadi==3.8.2"]},   # optional (d) row of `uav-tracking bench`
    zip_safe=True,
    maintainer="uav_tracking developers",
    maintainer_email="uav-tracking@example.org",
    description="Observation-driven MPC standoff tracking with multiple UAVs (ROS 2 Jazzy).",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "uav-tracking = uav_tracking.cli:main",
            "uav_node = uav_tracking.ros.uav_node:main",
            "vehicle_sim = uav_tracking.ros.vehicle_sim:main",
            "target_sim = uav_tracking.ros.target_sim:main",
            "radar_node = uav_tracking.ros.radar_node:main",
            "orchestrator = uav_tracking.ros.orchestrator:main",
        ],
    },
)
