"""Which chain of a pipeline run a policy belongs to, and where that chain keeps its models and demos.

A pipeline run has two chains: the image chain (RUN/data, RUN/models: the default camera, image keypoints,
joint-space dynamics) and the points chain (RUN/points/data, RUN/points/models: the RGB-D camera, 3D keypoints,
a dynamics under end-effector actions) whose policies are the points costs (visirl_learning.config.POINTS_COSTS).
"""

from __future__ import annotations

from pathlib import Path

from visirl_learning.config import POINTS_COSTS

PIPELINE_RUN = Path("runs/pipeline")
"""Where `./visirl pipeline` writes by default (the commands' default run folder)."""


PRIOR_ONLY = "#prior"
"""Suffix of a pipeline report row whose airl agent acts with its cloned prior alone (`eval --prior-only`)."""


def row_parts(policy: str) -> tuple[str, str, bool]:
    """A pipeline report row (NAME, NAME@SCENES or NAME#prior) as (the policy name, its scene family, "" for the
    default scenes, and whether the agent's prior acts alone)."""
    name, _, scenes = policy.partition("@")
    return name.removesuffix(PRIOR_ONLY), scenes, name.endswith(PRIOR_ONLY)


def chain_of(policy: str) -> str:
    """"points" for the points costs (irl:points_frame..., NAME@SCENES too), else "image"."""
    name = policy.partition("@")[0]
    return "points" if name.startswith("irl:") and name[4:] in POINTS_COSTS else "image"


def chain_root(run: Path, policy: str) -> Path:
    """The folder holding a policy's models/ and data/demos in a pipeline run: RUN/points for the points costs,
    RUN for the others."""
    return Path(run) / "points" if chain_of(policy) == "points" else Path(run)
