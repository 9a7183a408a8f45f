"""package.xml (format 3) declares, by its rosdep key, every module the package and its tests import.

Every import of uav_tracking/**/*.py (and of the message packages the topic table names, which
``topics.message_class`` imports by name) must be an ``exec_depend`` (or ``depend``); every import
of test/*.py must be declared too (``test_depend`` is enough). The standard library
(``sys.stdlib_module_names``) and the package's own modules are left out. A module missing from
:data:`ROSDEP_KEYS` fails as well: a new import needs its key here and in package.xml.
"""
from __future__ import annotations

import ast
import sys

from catkin_pkg.package import parse_package
import pytest

from uav_tracking.ros import topics

from conftest import ROOT

# top-level module -> rosdep key (rosdistro's rosdep/python.yaml and the ROS packages' own names;
# "pip convention": no rosdistro key yet, named python3-<name>-pip as rosdistro names pip keys).
ROSDEP_KEYS = {
    "rclpy": "rclpy",
    "rcl_interfaces": "rcl_interfaces",
    "ament_index_python": "ament_index_python",
    "builtin_interfaces": "builtin_interfaces",
    "rosgraph_msgs": "rosgraph_msgs",
    "std_msgs": "std_msgs",
    "geometry_msgs": "geometry_msgs",
    "nav_msgs": "nav_msgs",
    "sensor_msgs": "sensor_msgs",
    "trajectory_msgs": "trajectory_msgs",
    "visualization_msgs": "visualization_msgs",
    "diagnostic_msgs": "diagnostic_msgs",
    "numpy": "python3-numpy",
    "scipy": "python3-scipy",
    "yaml": "python3-yaml",
    "matplotlib": "python3-matplotlib",
    "tqdm": "python3-tqdm",
    "rosbags": "python3-rosbags-pip",
    "mcap": "python3-mcap-pip",                 # pip convention
    "zstandard": "python3-zstandard-pip",       # pip convention
    "distributed": "python3-distributed-pip",   # pip convention
    "pytest": "python3-pytest",
    "hypothesis": "python3-hypothesis",
    "catkin_pkg": "python3-catkin-pkg",
}
# setup.py's build-time imports -> rosdep key (setuptools comes with ament_python's build type).
BUILD_KEYS = {
    "Cython": "cython3",                        # cythonizes uav_tracking/core/_kernel.pyx
}
# Imported only where its absence is handled (setup.py's extras_require): not a package.xml dependency.
OPTIONAL = {"casadi"}


def imported_modules(files) -> dict:
    """{top-level module: [file:line, ...]} of the absolute imports in ``files``."""
    found: dict[str, list[str]] = {}
    for file in files:
        tree = ast.parse(file.read_text(encoding="utf-8"), filename=str(file))
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                names = [alias.name for alias in node.names]
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                names = [node.module]
            else:
                continue
            for name in names:
                where = file.relative_to(ROOT) if file.is_relative_to(ROOT) else file
                found.setdefault(name.split(".")[0], []).append(f"{where}:{node.lineno}")
    return found


def third_party(found: dict, own: set) -> dict:
    return {m: where for m, where in found.items() if m not in sys.stdlib_module_names and m not in own}


def package_imports() -> dict:
    found = imported_modules(sorted((ROOT / "uav_tracking").rglob("*.py")))
    for kind in [*topics.UAV_TOPICS.values(), *topics.GLOBAL_TOPICS.values()]:
        found.setdefault(kind.split("/")[0], []).append(f"uav_tracking/ros/topics.py ({kind})")
    return third_party(found, {"uav_tracking"})


def test_imports() -> dict:
    files = sorted((ROOT / "test").glob("*.py"))
    return third_party(imported_modules(files), {"uav_tracking", *(f.stem for f in files)})


test_imports.__test__ = False                  # a helper, not a test


@pytest.fixture(scope="module")
def package():
    package = parse_package(str(ROOT / "package.xml"))
    package.validate()                         # catkin_pkg's own checks of a package.xml
    return package


def test_package_xml_is_format_3_and_names_each_key_once(package):
    assert package.package_format == 3
    names = [d.name for group in (package.build_depends, package.exec_depends, package.test_depends,
                                  package.buildtool_depends) for d in group]
    run_and_test = [d.name for d in package.exec_depends] + [d.name for d in package.test_depends]
    assert len(run_and_test) == len(set(run_and_test)), sorted(n for n in run_and_test if run_and_test.count(n) > 1)
    assert names


def test_every_module_the_package_imports_is_an_exec_depend(package):
    declared = {d.name for d in package.exec_depends}
    found = package_imports()
    assert {"rclpy", "rosbags", "numpy", "diagnostic_msgs", "builtin_interfaces"} <= set(found)   # the scan works
    unknown = {m: where[0] for m, where in found.items() if m not in ROSDEP_KEYS and m not in OPTIONAL}
    assert not unknown, f"imports without a rosdep key in ROSDEP_KEYS: {unknown}"
    missing = {m: (ROSDEP_KEYS[m], where[0]) for m, where in found.items()
               if m in ROSDEP_KEYS and ROSDEP_KEYS[m] not in declared}
    assert not missing, f"imported by the package but not an exec_depend of package.xml: {missing}"


def test_every_module_the_tests_import_is_declared(package):
    declared = {d.name for d in package.exec_depends} | {d.name for d in package.test_depends}
    found = test_imports()
    assert {"pytest", "hypothesis"} <= set(found)
    unknown = {m: where[0] for m, where in found.items() if m not in ROSDEP_KEYS}
    assert not unknown, f"test imports without a rosdep key in ROSDEP_KEYS: {unknown}"
    missing = {m: (ROSDEP_KEYS[m], where[0]) for m, where in found.items() if ROSDEP_KEYS[m] not in declared}
    assert not missing, f"imported by the tests but not declared in package.xml: {missing}"


def test_every_module_setup_py_imports_is_a_build_depend(package):
    """setup.py builds the planner kernel (a Cython extension): Cython and the Python headers."""
    declared = {d.name for d in package.build_depends}
    found = third_party(imported_modules([ROOT / "setup.py"]), {"uav_tracking", "setuptools"})
    assert "Cython" in found
    missing = {m: (BUILD_KEYS.get(m), where[0]) for m, where in found.items() if BUILD_KEYS.get(m) not in declared}
    assert not missing, f"imported by setup.py but not a build_depend of package.xml: {missing}"
    assert "python3-dev" in declared


def test_optional_modules_are_setup_extras():
    tree = ast.parse((ROOT / "setup.py").read_text())
    extras = [node.value for node in ast.walk(tree)
              if isinstance(node, ast.keyword) and node.arg == "extras_require"]
    assert extras, "setup.py has no extras_require"
    text = ast.unparse(extras[0])
    for module in OPTIONAL:
        assert module in text, module


def test_the_scan_catches_an_undeclared_import(tmp_path):
    """A new third-party import is found (and has no key yet), a standard-library one is not."""
    file = tmp_path / "probe.py"
    file.write_text("import shapely.geometry\nfrom pyproj import Transformer\nimport json\n"
                    "from . import sibling\nfrom uav_tracking.core import agent\n")
    found = third_party(imported_modules([file]), {"uav_tracking"})
    assert set(found) == {"shapely", "pyproj"}
    assert found["pyproj"] == [f"{file}:2"]
    assert "shapely" not in ROSDEP_KEYS and "pyproj" not in ROSDEP_KEYS
