from glob import glob

from setuptools import find_packages, setup

PACKAGE = "visirl_ros"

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
    description='The ROS core of visirl: the network rule, message types and conversions, rosbag2 IO, node main() and QoS helpers, config dataclasses as parameters, exact-time sync, starting nodes as processes and their --ros-args.',
    license="Apache-2.0",
    extras_require={"test": ["pytest"]},
    entry_points={
        "console_scripts": [

        ],
    },
)
