"""Package visirl_planner (ament_python): executables are installed to lib/visirl_planner, where `./visirl run` finds them."""
from setuptools import find_packages, setup

PACKAGE = "visirl_planner"

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
    ],
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="visirl developers",
    maintainer_email="dev@visirl.invalid",
    description='What runs on the robot to choose actions: costs, kinematics, goals, visual MPC, the policy interface, mpc_node.',
    license="Apache-2.0",
    extras_require={"test": ["pytest"]},
    entry_points={
        "console_scripts": [
            "mpc_node = visirl_planner.mpc_node:main",
        ],
    },
)
