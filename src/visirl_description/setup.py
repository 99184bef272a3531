from glob import glob

from setuptools import find_packages, setup

PACKAGE = "visirl_description"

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
    description="The Franka Panda and its cameras as the robot knows itself, without the simulator: joint names, limits, home and rest poses, the kinematic chain from the URDF with forward kinematics, and the cameras' calibration.",
    license="Apache-2.0",
    extras_require={"test": ["pytest"]},
    entry_points={
        "console_scripts": [

        ],
    },
)
