"""Let a pipeline stage resume at its end from the finished checkpoint of an identical training, instead of
training again (docs/experiments/2026-12-24-detector-budget.md).

    python docs/experiments/scripts/seed_stage.py CONFIG OUT STAGE CHECKPOINT TARGET [FIELD=VALUE ...]

CONFIG: the pipeline's --config YAML; FIELD=VALUE: its flags (e.g. keypoint_iterations=1250), typed as in YAML;
OUT: the pipeline's --out folder; STAGE: the stage (keypoints, points_keypoints); CHECKPOINT: a finished training
of the same data, settings, seed and threads (`./visirl train keypoints`, which the stage's checkpoint-config
check refuses otherwise); TARGET: where the stage keeps its checkpoint (OUT/models/keypoints.safetensors,
OUT/points/models/keypoints.safetensors). The stage's record is written as "started, not done" with the key the
pipeline computes for it now, so `./visirl pipeline` resumes it at its last step and writes its outputs.
Run with the environment of `./visirl env`."""

import json
import shutil
import sys
from pathlib import Path

import yaml

from visirl_bringup.pipeline import cache, stages
from visirl_bringup.pipeline.config import load_pipeline_config


def main(argv: list[str]) -> None:
    config, out, stage, ckpt, target, *fields = argv
    out, ckpt, target = Path(out), Path(ckpt), Path(target)
    cfg = load_pipeline_config(config, **{k: yaml.safe_load(v) for k, v in (f.split("=", 1) for f in fields)})
    seen: dict[str, str] = {}
    plan = cache.Runner.plan

    def keep_hashes(self):
        seen.update(self.hashes)
        return plan(self)

    cache.Runner.plan = keep_hashes
    stages.run_pipeline(out, cfg, log=lambda *_: None, dry_run=True)
    target.parent.mkdir(parents=True, exist_ok=True)
    shutil.copy(ckpt, target)
    (out / "stages" / f"{stage}.json").write_text(json.dumps({"hash": seen[stage], "done": False}))
    print(stage, seen[stage])


if __name__ == "__main__":
    main(sys.argv[1:])
