"""The pipeline's report, OUT/report/README.md: the evaluations' table, their frame strips, the trainings' curves."""

from __future__ import annotations

import dataclasses
import json
import shutil
from pathlib import Path

from visirl_bringup.pipeline.config import PipelineConfig

TABLE_HEAD = [("| policy | success | 95 % CI | reached / lifted / over target | gripper to cube, closest (median) "
               "| cube to target (median) | episode steps (mean) |"), "|---|---|---|---|---|---|---|"]

STAGES_TEXT = ("Stages: episodes in which the grasp frame came within 3 cm of the small cube (reached), the cube rose "
               "3 cm (lifted), and the cube was above the big cube's footprint, higher than its top (over target).")


def policy_tag(policy: str) -> str:
    """File-name tag of a pipeline policy row: irl:task_frame -> irl_task_frame, irl:task_frame@moved_target ->
    irl_task_frame_moved_target, airl#prior -> airl_prior."""
    return policy.replace(":", "_").replace("@", "_").replace("#", "_")


def acted_note(summary: dict) -> str:
    """Which acted in an airl evaluation (TdmpcConfig.plan_gate), from its summary: "plan 12 % of 430
    decisions" ("" for policies without the count)."""
    acted = summary.get("tracking", {}).get("acted")
    if not isinstance(acted, dict) or not sum(acted.values()):
        return ""
    n = sum(acted.values())
    return f"plan {100 * acted.get('plan', 0) / n:.0f} % of {n} decisions"


def write_report(out: Path, cfg: PipelineConfig, policies: list[str], timings: dict, wall: float = 0.0) -> dict:
    """The report of the evaluations of `policies` in OUT/eval; `timings`: each stage's seconds this run (cached
    ones 0), `wall` the run's wall time. Returns {"table": the markdown table, "report": its path, "seconds": the
    stage time}."""
    rep = out / "report"
    rep.mkdir(exist_ok=True)
    rows = [(pol, _row(out, rep, pol)) for pol in policies]
    _copy_curves(out, rep, cfg)
    table = TABLE_HEAD + [_table_line(pol, s) for pol, s in rows]
    ablation = ablation_table(out, cfg)
    (rep / "README.md").write_text("\n".join(_markdown(cfg, rows, table + ablation, rep, timings, wall)) + "\n")
    return {"table": "\n".join(table + ablation), "report": str(rep / "README.md"),
            "seconds": sum(timings.values())}


def ablation_table(out: Path, cfg: PipelineConfig) -> list[str]:
    """The ablation rows of PipelineConfig.ablation_cost (OUT/eval/ablate_<cost>.json), paired with the trained
    cost on the same scenes: success, 95 % interval, the scenes only each placed, exact McNemar p ([] without)."""
    path = out / "eval" / f"ablate_{cfg.ablation_cost}.json"
    if not cfg.ablated_cost() or not path.is_file():
        return []
    data = json.loads(path.read_text())
    first = data["rows"][0]
    lines = ["", f"Ablations of irl:{cfg.ablation_cost}, each learned part replaced, on the same "
                 f"{first['episodes']} scenes (seeds {data['seed']}-{data['seed'] + first['episodes'] - 1}; "
                 "`./visirl bench ablate`):", "",
             "| row | success | 95 % CI | placed by this row only / by trained only | McNemar p |",
             "|---|---|---|---|---|"]
    for row in data["rows"]:
        pair = f"{row['only_this']} / {row['only_trained']}" if "p" in row else "-"
        p = f"{row['p']:.3g}" if "p" in row else "-"
        lines.append(f"| {row['row']} | {row['successes']}/{row['episodes']} | {100 * row['ci95'][0]:.0f}-"
                     f"{100 * row['ci95'][1]:.0f} % | {pair} | {p} |")
    return lines


def _row(out: Path, rep: Path, policy: str) -> dict:
    """One evaluation's summary; its frame strip and rollout GIF are copied into the report."""
    tag = policy_tag(policy)
    summary = json.loads((out / "eval" / f"{tag}.json").read_text())["summary"]
    for suffix in ("_frames.png", "_rollout.gif"):
        if (out / "eval" / f"{tag}{suffix}").exists():
            shutil.copy(out / "eval" / f"{tag}{suffix}", rep / f"{tag}{suffix}")
    return summary


def _copy_curves(out: Path, rep: Path, cfg: PipelineConfig) -> None:
    """The IRL losses in one plot; the keypoints, dynamics and AIRL figures where their stages made them."""
    from visirl_learning.irl import plot_curves

    points = out / "points" / "models"  # the points chain's (PipelineConfig.points_costs)
    curves = ([out / "models" / f"irl_{c}.safetensors" for c in cfg.costs] + [out / "models" / "fm.safetensors"]
              + [points / f"irl_{c}.safetensors" for c in cfg.points_costs])
    plot_curves([c for c in curves if c.exists()], rep / "irl_loss.png")
    for src, name in ((out / "models" / "keypoints_keypoints.png", "keypoints.png"),
                      (out / "models" / "dynamics_loss.png", "dynamics_loss.png"),
                      (points / "keypoints_keypoints.png", "points_keypoints.png"),
                      (points / "dynamics_loss.png", "points_dynamics_loss.png"),
                      (out / "models" / "airl_curves.png", "airl_curves.png")):
        if src.exists():
            shutil.copy(src, rep / name)


def _table_line(policy: str, s: dict) -> str:
    """A policy's row of the table, from its evaluation summary."""
    st = s.get("stages", {})
    stages = " / ".join(str(st.get(k, "-")) for k in ("reached", "lifted", "over_target"))
    closest = s.get("min_gripper_to_cube_cm_median")
    from visirl_bringup.chains import PRIOR_ONLY, row_parts

    note = acted_note(s)
    label = (policy.replace(PRIOR_ONLY, "") + " (its prior alone)" if row_parts(policy)[2]
             else policy + (f" ({note})" if note else ""))
    return (f"| {label} | {s['successes']}/{s['episodes']} ({100 * s['success_rate']:.0f} %) | "
            f"{100 * s['ci95'][0]:.0f}-{100 * s['ci95'][1]:.0f} % | {stages} | "
            f"{'-' if closest is None else f'{closest} cm'} | {s['final_distance_cm_median']} cm | "
            f"{s['episode_steps_mean']} |")


def _markdown(cfg: PipelineConfig, rows: list, table: list[str], rep: Path, timings: dict, wall: float) -> list[str]:
    """The report's lines: the scenes and config, the table, the figures, the stage times."""
    config = {k: (list(v) if isinstance(v, tuple) else v) for k, v in dataclasses.asdict(cfg).items()}
    airl = ["![AIRL / TD-MPC](airl_curves.png)", ""] if (rep / "airl_curves.png").exists() else []
    scenes = (f"Scenes: seeds from {cfg.eval_seed} (the report's range, kept out of development), "
              f"{cfg.headline_episodes} per headline row ({', '.join(cfg.headline_policies)} and their variants), "
              f"{cfg.eval_episodes} per other row; every row meets the same scenes. Config: `{json.dumps(config)}`")
    from visirl_compute.machine import machine_summary

    times = (f"Stage times this run (cached stages 0): {json.dumps({k: round(v) for k, v in timings.items()})}, "
             f"total {sum(timings.values()):.0f} s of stage time in {wall:.0f} s wall. Machine: {machine_summary()}.")
    return ["# visirl pipeline report", "", scenes, "", STAGES_TEXT,
            "", *table, "", "![IRL loss](irl_loss.png)", "", "![keypoints](keypoints.png)", "",
            *(["![keypoints of the points chain](points_keypoints.png)", ""]
              if (rep / "points_keypoints.png").exists() else []),
            *airl, *[f"![{p}]({policy_tag(p)}_frames.png)" for p, _ in rows], "", times]
