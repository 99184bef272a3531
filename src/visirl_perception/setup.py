"""Package visirl_perception (ament_python): executables are installed to lib/visirl_perception, where `./visirl run` finds them."""
from glob import glob

from setuptools import find_packages, setup

PACKAGE = "visirl_perception"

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
    description='Unsupervised keypoint detector (autoencoder with a keypoint bottleneck), its training, and the keypoint node.',
    license="Apache-2.0",
    extras_require={"test": ["pytest"]},
    entry_points={
        "console_scripts": [
            "keypoint_node = visirl_perception.keypoint_node:main",
            "synthetic_keypoints = visirl_perception.synthetic_keypoints_node:main",
        ],
    },
)
