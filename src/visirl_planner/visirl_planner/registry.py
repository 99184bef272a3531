"""The cost registry: every cost by name (the paper's three, relational, task_frame, keypoint_frame and
points_frame with their weighted / time_dependent forms, keypoint_goal), built by
`make_cost` and loaded from a learned checkpoint by `load_cost`. Importing this module registers them all;
the cost classes live in visirl_planner.costs, .task_frame, .keypoint_frame and .points_frame."""

from __future__ import annotations

from pathlib import Path

from visirl_planner import keypoint_frame, points_frame, task_frame  # noqa: F401  (register their costs)
from visirl_planner.costs import COSTS, Cost
from visirl_compute.checkpoint import CheckpointError, load_checkpoint

CHECKPOINT_KIND = "cost"
"""The checkpoint kind of a learned cost (bi-level IRL, feature matching)."""

__all__ = ["COSTS", "CHECKPOINT_KIND", "make_cost", "load_cost"]


def make_cost(name: str, **kwargs) -> Cost:
    if name not in COSTS:
        raise ValueError(f"unknown cost {name!r} (known: {', '.join(sorted(COSTS))})")
    return COSTS[name](**kwargs)


def load_cost(path: str | Path):
    """A learned cost from its checkpoint (constructed from the stored name and arguments, weights loaded)."""
    tensors, meta = load_checkpoint(path, CHECKPOINT_KIND)
    try:
        cfg = meta["config"]
        cost = make_cost(cfg["cost"], num_keypoints=int(cfg["num_keypoints"]), **cfg["cost_kwargs"])
        cost.load_state_dict({k[len("model/"):]: v for k, v in tensors.items() if k.startswith("model/")})
    except (KeyError, TypeError, ValueError, RuntimeError) as exc:
        raise CheckpointError(f"{path}: not a usable cost checkpoint ({str(exc).splitlines()[0][:100]})") from None
    for p in cost.parameters():
        p.requires_grad_(False)
    return cost
