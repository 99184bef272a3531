"""Package visirl_sim (ament_python): executables are installed to lib/visirl_sim, where `./visirl run` finds them."""
from setuptools import find_packages, setup

PACKAGE = "visirl_sim"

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
    description='PyBullet Franka Panda pick-and-place simulator, scripted expert, and their nodes.',
    license="Apache-2.0",
    extras_require={"test": ["pytest"]},
    entry_points={
        "console_scripts": [
            "sim_node = visirl_sim.sim_node:main",
            "expert_node = visirl_sim.expert_node:main",
        ],
    },
)
