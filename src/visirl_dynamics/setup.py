"""Package visirl_dynamics (ament_python): executables are installed to lib/visirl_dynamics, where `./visirl run` finds them."""
from glob import glob

from setuptools import find_packages, setup

PACKAGE = "visirl_dynamics"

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
    description='Learned dynamics in keypoint space: f(z_t, q_t, q_t-1, u_t) -> (z_t+1, q_t+1).',
    license="Apache-2.0",
    extras_require={"test": ["pytest"]},
    entry_points={
        "console_scripts": [],
    },
)
