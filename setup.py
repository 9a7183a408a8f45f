"""ament_python package setup for uav_tracking (also pip-installable for the CLI).

The planner's compiled kernel, uav_tracking/core/_kernel.pyx, is a Cython extension built here
(needs Cython and a C compiler): in place by the editable install of `make venv`, into the install
space by `colcon build`. Its numbers must stay the same to the bit: no fast-math, no FMA contraction.
"""
from glob import glob

from setuptools import Extension, find_packages, setup

try:
    from Cython.Build import cythonize
except ImportError:
    raise SystemExit("uav_tracking: building the planner kernel (uav_tracking/core/_kernel.pyx) needs Cython: "
                     "pip install -r requirements.txt -c constraints.txt (or apt install cython3)") from None

package_name = "uav_tracking"

KERNEL_FLAGS = ["-O2", "-fno-fast-math", "-ffp-contract=off"]

kernel = Extension("uav_tracking.core._kernel", ["uav_tracking/core/_kernel.pyx"],
                   extra_compile_args=KERNEL_FLAGS, libraries=["m"])
# The estimator's arithmetic: numpy's own BLAS and LAPACK functions, bound at import (compiled.py).
estimation = Extension("uav_tracking.core._estimation", ["uav_tracking/core/_estimation.pyx"],
                       extra_compile_args=KERNEL_FLAGS, libraries=["m"])

setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    ext_modules=cythonize([kernel, estimation], compiler_directives={"language_level": "3"}, quiet=True),
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
        ("share/" + package_name + "/config", glob("config/*.yaml")),
        ("share/" + package_name + "/config/faults", glob("config/faults/*.yaml")),
    ],
    install_requires=["setuptools"],
    extras_require={"casadi": ["casadi==3.8.2"]},   # optional (d) row of `uav-tracking bench`
    zip_safe=False,                                  # an extension module cannot load from a zip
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
