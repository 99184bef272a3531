from glob import glob

from setuptools import find_packages, setup

PACKAGE = "visirl_ros2cli"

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
    description='The ros2-like verbs of ./visirl (topic, service, param, bag) with the launch-file parser and runner, and the Foxglove bridge node that lets a user watch the graph.',
    license="Apache-2.0",
    extras_require={"test": ["pytest"]},
    entry_points={
        "console_scripts": [
            "bag_record = visirl_ros2cli.bag:record_main",
            "foxglove_bridge = visirl_ros2cli.foxglove_bridge:main"
        ],
    },
)
