"""Package visirl_tools (ament_python): executables are installed to lib/visirl_tools, where `./visirl run` finds them."""
from glob import glob

from setuptools import find_packages, setup

PACKAGE = "visirl_tools"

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
    description='Shared helpers and CLI tools of visirl: message/numpy conversion, bag IO, ROS environment, topic and bag commands, test fixtures.',
    license="Apache-2.0",
    extras_require={"test": ["pytest"]},
    entry_points={
        "console_scripts": [
            "synthetic_keypoints = visirl_tools.synthetic_keypoints_node:main",
            "bag_record = visirl_tools.cli.bag:record_main",
            "foxglove_bridge = visirl_tools.foxglove_bridge:main",
        ],
    },
)
