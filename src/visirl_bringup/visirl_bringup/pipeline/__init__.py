"""`./visirl pipeline`: the main job, every stage from demonstrations to the evaluation report (no rclpy
here: the recording stages start their own nodes in a private domain).

Stages (each writes into OUT and records `OUT/stages/<name>.json` with a hash of its config and of its
inputs' hashes; a re-run skips a stage whose hash matches and whose outputs exist, and training stages resume
from their checkpoints when interrupted):

  demos, heldout_demos, explore  ->  keypoints  ->  dynamics  ->  irl_<cost> (one per cost), fm, bc, replay, airl
  ->  eval_<policy>, live  ->  report

What is where:

- config: PipelineConfig, the job's settings, and the stage packages' configs made from them;
  load_pipeline_config reads a YAML file of its fields (config/pipeline*.yaml)
- cache: the stage keys (STAGE_CODE: the code each kind of stage runs; key_fields: the fields keys gained later,
  left out at their old values), the stage records and the Runner that reuses, resumes or runs each stage
- stages: the stage graph, one `add_*` function per stage or kind of stage; run_pipeline chains them
- report: OUT/report/README.md, the evaluations' table with the figures (write_report)
- cli: the `pipeline` verb (add_parser, cmd_pipeline)
"""

from visirl_bringup.pipeline.cache import STAGE_CODE, Runner
from visirl_bringup.pipeline.cli import add_parser, cmd_pipeline
from visirl_bringup.pipeline.config import CONFIG_DIR, PipelineConfig, load_pipeline_config
from visirl_bringup.pipeline.report import write_report
from visirl_bringup.pipeline.stages import run_pipeline

__all__ = ["CONFIG_DIR", "STAGE_CODE", "PipelineConfig", "Runner", "add_parser", "cmd_pipeline", "load_pipeline_config",
           "run_pipeline", "write_report"]
