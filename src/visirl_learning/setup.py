"""Package visirl_learning (ament_python): executables are installed to lib/visirl_learning, where `./visirl run` finds them."""
from setuptools import find_packages, setup

PACKAGE = "visirl_learning"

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
    description='What learns a cost or a policy from demonstrations: bi-level IRL, feature matching, BC, replay, trainer_node.',
    license="Apache-2.0",
    extras_require={"test": ["pytest"]},
    entry_points={
        "console_scripts": [
            "trainer_node = visirl_learning.trainer_node:main",
            "agent_node = visirl_learning.agent_node:main",
        ],
    },
)
