"""Package visirl_bringup (ament_python): executables are installed to lib/visirl_bringup, where `./visirl run` finds them."""
from glob import glob

from setuptools import find_packages, setup

PACKAGE = "visirl_bringup"

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
        (f"share/{PACKAGE}/config", glob("config/*.yaml")),
        (f"share/{PACKAGE}/launch", glob("launch/*.yaml")),
    ],
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="visirl developers",
    maintainer_email="dev@visirl.invalid",
    description='What starts and chains the others: evaluation, the pipeline, cross-stage benches, configs, the ./visirl verbs.',
    license="Apache-2.0",
    extras_require={"test": ["pytest"]},
)
