"""The pipeline's stage cache: a stage's key (a hash of its config, of its inputs' keys and of the code it runs),
its record OUT/stages/<name>.json, and the Runner that reuses, resumes or runs each stage."""

from __future__ import annotations

import hashlib
import json
import time
from collections.abc import Callable
from pathlib import Path
from typing import NamedTuple

STAGE_CODE = {
    "record": ("visirl_sim.record", "visirl_sim.sim_node", "visirl_sim.expert_node"),
    "keypoints": ("visirl_perception.train",),
    "dynamics": ("visirl_dynamics.train", "visirl_dynamics.data"),
    "irl": ("visirl_learning.irl", "visirl_dynamics.data"),
    "baselines": ("visirl_learning.baselines", "visirl_dynamics.data"),
    "airl": ("visirl_learning.airl", "visirl_learning.agent_env"),
    "eval": ("visirl_bringup.evaluate", "visirl_bringup.policy_registry"),
    "ablate": ("visirl_bringup.bench_ablate", "visirl_bringup.evaluate", "visirl_bringup.policy_registry"),
    "live": ("visirl_bringup.live_files",),
}
"""The modules each kind of stage runs: their source, and that of every workspace module they import, is part of
the stage's key (visirl_compute.code_version), so a change to the code a stage runs re-runs it."""

NAMED_STAGE_KINDS = {"demos": "record", "heldout_demos": "record", "explore": "record", "fm": "baselines",
                     "bc": "baselines", "replay": "baselines", "points_demos": "record",
                     "points_heldout_demos": "record", "points_explore": "record", "points_keypoints": "keypoints",
                     "points_dynamics": "dynamics"}
"""The STAGE_CODE kind of the stages whose name does not start with it (the others: irl_<cost> is irl, ...)."""

KEY_FIELDS_ADDED_LATER = {
    "keypoint_model": {"views": 1, "heatmap_stride": 4},
    "training": {"device": "cpu"},
    "recording": {"sim": {}},
    "evaluation": {"scenes": "", "max_steps": 480},
}
"""Fields that stage keys gained after the first runs, by the part of a key that holds them, each with the value
every run had before the field existed: the KeypointConfig's views and heatmap stride, a training's device, a
recording's SimConfig fields beyond the image size, an evaluation's scene family and episode length."""


def key_fields(fields: dict, part: str) -> dict:
    """`fields` as a stage key holds them: without the fields KEY_FIELDS_ADDED_LATER[part] names while they hold
    the value they had before they were added, so that the keys of runs made before stay the same (a changed key
    re-runs the stage). A run that sets such a field to another value gets a key of its own."""
    later = KEY_FIELDS_ADDED_LATER[part]
    return {k: v for k, v in fields.items() if k not in later or v != later[k]}


def stage_hash(data) -> str:
    """The key of a stage: 16 hex digits of a hash of `data` (JSON, keys sorted)."""
    return hashlib.sha1(json.dumps(data, sort_keys=True, default=str).encode()).hexdigest()[:16]


class Pending(NamedTuple):
    """A stage that will run: its key, what it writes, what it runs, the stages it waits for, its thread budget,
    and whether it resumes from its checkpoints."""

    name: str
    hash: str
    outputs: list[Path]
    run: Callable[[], None]
    deps: list[str]
    cpus: int
    resuming: bool


class Runner:
    """The stages of one pipeline run in OUT, added one by one (`stage`: cached, or pending with its key), then
    run (`execute`) or, in a dry run, only listed (`plan`)."""

    def __init__(self, out: Path, cfg, log=print, dry_run: bool = False):
        self.out, self.cfg, self.log, self.dry_run = out, cfg, log, dry_run
        if not dry_run:
            (out / "stages").mkdir(parents=True, exist_ok=True)
        self.hashes: dict[str, str] = {}
        self.timings: dict[str, float] = {}
        self._code: dict[str, str] = {}
        self.pending: list[Pending] = []  # the stages to run, in the order added
        self._running: dict[str, Pending] = {}  # what `execute` runs, by name
        self.order: list[str] = []  # every stage, in the order added
        self.shape: dict[str, dict] = {}  # stage -> deps, cpus, kind, episodes (kept in its record)
        self.wall = 0.0

    @staticmethod
    def code_kind(stage: str) -> str:
        """The STAGE_CODE entry of a stage: its name's prefix, or the kind of a named stage."""
        return NAMED_STAGE_KINDS.get(stage, stage.split("_")[0])

    def code(self, stage: str) -> str:
        """The code version of a stage (STAGE_CODE by the stage's kind: its name's prefix)."""
        from visirl_compute.code_version import code_version

        kind = self.code_kind(stage)
        if kind not in STAGE_CODE:
            raise KeyError(f"pipeline: stage {stage!r} has no entry in STAGE_CODE")
        if kind not in self._code:
            self._code[kind] = code_version(*STAGE_CODE[kind])
        return self._code[kind]

    def stage(self, name: str, config: dict, deps: list[str], outputs: list[Path], run,
              checkpoints: tuple[Path, ...] = (), cpus: int = 1, episodes: int = 1) -> bool:
        """Add a stage: `run()` unless a finished record with the same hash exists; returns True when it will
        run. `deps`: the stages whose outputs it reads (their hashes are part of its own, and it starts after
        them). `cpus`: its thread budget (torch threads; the same in serial and parallel runs, so that a
        stage's result does not depend on how the pipeline is run). `checkpoints`: what the stage resumes
        from; kept when the same stage was interrupted (its record says started, same hash), deleted when the
        settings or inputs changed (a new training starts afresh). `episodes`: how many episodes an
        evaluation or recording stage runs (its record keeps it, for `bench scale`'s model of bigger machines).
        The stages run in `execute`."""
        h = self._add(name, config, deps, cpus, episodes)
        prev = self._record(name)
        if prev.get("hash") == h and prev.get("done", True) and all(p.exists() for p in outputs):
            self.log(f"[{name}] cached ({prev.get('seconds', 0):.0f} s when it ran)")
            self.timings[name] = 0.0
            return False
        resuming = prev.get("hash") == h and any(c.exists() for c in checkpoints)
        if self.dry_run:  # nothing is deleted or run
            self.log(f"[{name}] would run" + (" (resuming)" if resuming else ""))
            self.pending.append(Pending(name, h, outputs, run, [], cpus, False))
            return True
        if prev.get("hash") != h:
            for c in checkpoints:
                c.unlink(missing_ok=True)
        waits = [d for d in deps if d in self.pending_names()]
        self.pending.append(Pending(name, h, outputs, run, waits, cpus, resuming))
        return True

    def _add(self, name: str, config: dict, deps: list[str], cpus: int, episodes: int) -> str:
        """The stage's key, noted with its place in the order and its shape."""
        h = stage_hash({"config": config, "deps": [self.hashes[d] for d in deps], "code": self.code(name)})
        self.hashes[name] = h
        self.order.append(name)
        kind = ("eval" if name.startswith(("eval_", "ablate_")) else "record" if self.code_kind(name) == "record"
                else "train")
        self.shape[name] = {"deps": list(deps), "cpus": cpus, "kind": kind, "episodes": episodes}
        return h

    def _record(self, name: str) -> dict:
        """The stage's record from an earlier run ({} for none)."""
        record = self.out / "stages" / f"{name}.json"
        return json.loads(record.read_text()) if record.is_file() else {}

    def pending_names(self) -> set[str]:
        return {p.name for p in self.pending}

    def plan(self) -> dict:
        """A dry run's answer: {"would_run": [stages that are not cached, in order], "cached": [the others]}."""
        would = self.pending_names()
        return {"would_run": [n for n in self.order if n in would], "cached": [n for n in self.order if n not in would]}

    def execute(self, pool=None) -> None:
        """Run the added stages: in order in this process (pool None or local), or on Ray workers as many
        at once as the cores allow, each as soon as the stages it reads are done (visirl_compute.workers)."""
        from visirl_compute.workers import GraphTask, PoolConfig, run_graph

        pool = pool or PoolConfig(workers=1)
        (self.out / "logs").mkdir(exist_ok=True)
        self._running = {p.name: p for p in self.pending}
        tasks = [GraphTask(p.name, p.run, tuple(p.deps), p.cpus, str(self.out / "logs" / f"{p.name}.log"))
                 for p in self.pending]
        self.pending = []
        t0 = time.monotonic()
        (self.out / "stages" / "order.json").write_text(json.dumps(self.order))
        run_graph(tasks, pool, on_start=self._started, on_done=self._finished, progress=not pool.local,
                  desc="pipeline")
        self.wall = time.monotonic() - t0

    def _started(self, name: str) -> None:
        """A stage's record while it runs: its hash, not done (an interrupted run resumes from its checkpoints)."""
        p = self._running[name]
        (self.out / "stages" / f"{name}.json").write_text(json.dumps({"hash": p.hash, "done": False}))
        self.log(f"[{name}] running" + (" (resuming)" if p.resuming else ""))

    def _finished(self, name: str, dt: float) -> None:
        """A finished stage's record: its hash, time, outputs and shape."""
        p = self._running[name]
        self.timings[name] = dt
        (self.out / "stages" / f"{name}.json").write_text(json.dumps(
            {"hash": p.hash, "done": True, "seconds": dt, "outputs": [str(o) for o in p.outputs], **self.shape[name]},
            indent=1))
        self.log(f"[{name}] done in {dt:.0f} s")
