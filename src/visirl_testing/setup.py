from glob import glob

from setuptools import find_packages, setup

PACKAGE = "visirl_testing"

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
        (f"share/{PACKAGE}/config", glob("config/*.yaml")),
    ],
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="visirl developers",
    maintainer_email="dev@visirl.invalid",
    description="Test support for every package's tests: the pytest plugin (own rclpy.Context per test, executors, spin_until), a Foxglove WebSocket client, and process helpers (SIGKILL during a run, waits).",
    license="Apache-2.0",
    extras_require={"test": ["pytest"]},
    entry_points={
        "console_scripts": [

        ],
    },
)
