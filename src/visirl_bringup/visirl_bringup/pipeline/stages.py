"""The pipeline's stage graph: each `add_*` function adds a stage, or a kind of stage, to the Runner with its key,
its inputs, its outputs and what it runs; `run_pipeline` chains them and writes the report."""

from __future__ import annotations

import json
import shutil
from dataclasses import asdict, dataclass
from pathlib import Path

from visirl_bringup.chains import PRIOR_ONLY, chain_of, row_parts
from visirl_bringup.pipeline.cache import Runner, key_fields
from visirl_bringup.pipeline.config import PipelineConfig
from visirl_bringup.pipeline.report import policy_tag, write_report

RECORDING_CPUS = 2
"""Cores of a recording stage: sim_node, expert_node and the recorder keep two busy."""


@dataclass(frozen=True)
class Job:
    """One pipeline run: its folder and config (what the stages' closures hold, on worker processes too)."""

    out: Path
    cfg: PipelineConfig

    @property
    def data(self) -> Path:
        return self.out / "data"

    @property
    def models(self) -> Path:
        return self.out / "models"

    @property
    def ev(self) -> Path:
        return self.out / "eval"

    @property
    def keypoints(self) -> Path:
        return self.models / "keypoints.safetensors"

    @property
    def dynamics(self) -> Path:
        return self.models / "dynamics.safetensors"

    @property
    def points(self) -> Path:
        """The points chain's run folder: data/ (its RGB-D recordings) and models/ (detector, dynamics, costs)."""
        return self.out / "points"



def run_pipeline(out: Path, cfg: PipelineConfig, log=print, pool=None, dry_run: bool = False) -> dict:
    """Every stage; `pool` (visirl_compute.workers.PoolConfig): run independent stages at once on worker
    processes (default: one after the other in this process). The results are the same either way: each stage
    has its own fixed thread budget (IRL and the evaluations 1 thread, the keypoint and dynamics trainings
    PipelineConfig.threads, the recordings 2 cores for their node processes). `dry_run`: run nothing, write
    nothing; the answer is {"would_run": [stages that are not cached, in order], "cached": [the others]}."""
    job = Job(Path(out), cfg)
    r = Runner(job.out, cfg, log, dry_run=dry_run)
    if not dry_run:
        job.models.mkdir(parents=True, exist_ok=True)
    add_recordings(r, job, _recording_pool(pool))
    add_keypoints(r, job)
    add_dynamics(r, job)
    add_irl(r, job)
    add_baselines(r, job)
    add_airl(r, job)
    add_points_chain(r, job, _recording_pool(pool))
    policies = eval_policies(cfg)
    add_ablation(r, job)  # listed (so started) before the evaluations: its chain is the run's longest tail
    add_evaluations(r, job, policies)
    add_live_files(r, job, log)
    if dry_run:
        return r.plan()
    r.execute(pool)
    return write_report(job.out, cfg, policies, r.timings, r.wall)


def _recording_pool(pool):
    """The workers of each recording: a parallel run records each folder with two (the same bags,
    visirl_sim.record: ~1.1x on 2 cores), a serial one in this process."""
    from visirl_compute.workers import PoolConfig

    return None if pool is None or pool.local else PoolConfig(workers=2, address=pool.address)


# --- recordings ----------------------------------------------------------------------------------------------


def add_recordings(r: Runner, job: Job, pool) -> None:
    """demos, heldout_demos (seeds + 5000) and explore (the noisy expert, seeds + 1000): bags in DATA/<stage>."""
    from visirl_sim.record import COLLECT_EXPERT

    cfg = job.cfg
    _recording(r, job, pool, "demos", cfg.demos, cfg.seed, "demo")
    _recording(r, job, pool, "heldout_demos", cfg.heldout_demos, cfg.seed + 5000, "demo",
               jitter=cfg.heldout_big_cube_jitter)
    _recording(r, job, pool, "explore", cfg.explore_episodes, cfg.seed + 1000, "explore",
               jitter=cfg.explore_big_cube_jitter, expert=dict(COLLECT_EXPERT, seed=cfg.seed + 1000))


def _recording(r: Runner, job: Job, pool, name: str, n: int, seed: int, kind: str, jitter: float = 0.0,
               expert: dict | None = None, chain: str = "image") -> None:
    """One recording stage: `n` episodes from `seed`, and at least one (with no held-out demos one is recorded
    all the same, and the IRL stages that would read them leave them out). `jitter`: the big cube's
    (SimConfig.big_cube_jitter), a SimConfig field of this recording and of its key where set. `chain`
    "points": the points chain's camera (`points_sim`), into OUT/points/data/<name>, stage points_<name>."""
    cfg = job.cfg
    extra = {"big_cube_jitter": jitter} if jitter else {}
    overrides = cfg.points_sim_overrides() if chain == "points" else cfg.sim_overrides()
    key = {"n": n, "seed": seed, "size": cfg.image_size, **({"expert": expert} if expert else {}),
           **key_fields({"sim": overrides}, "recording"), **extra}
    folder = (job.points if chain == "points" else job.out) / "data" / name
    stage = f"points_{name}" if chain == "points" else name
    r.stage(stage, key, [], [folder / "episodes.yaml"],
            lambda: _record(job, folder, max(n, 1), seed, kind, expert, {**overrides, **extra}, pool),
            cpus=RECORDING_CPUS, episodes=max(n, 1))


def _record(job: Job, folder: Path, n: int, seed: int, kind: str, expert: dict | None, sim_fields: dict,
            pool) -> None:
    from visirl_sim.record import record_episodes, typed_sim_fields

    shutil.rmtree(folder, ignore_errors=True)  # a half-recorded folder is redone
    sim = typed_sim_fields(sim_fields, job.cfg.image_size)
    record_episodes(folder, n, seed, job.cfg.image_size, kind, expert_params=expert, sim=sim or None, pool=pool)


# --- trainings -----------------------------------------------------------------------------------------------


def add_keypoints(r: Runner, job: Job, chain: str = "image") -> None:
    """keypoints: the detector, trained on the exploration episodes and the demos (`chain` "points":
    points_keypoints, on the points chain's recordings, the same detector settings on one camera)."""
    from visirl_perception.config import TrainKeypointsConfig

    cfg = job.cfg
    kcfg = cfg.points_keypoint_config() if chain == "points" else cfg.keypoint_config()
    tcfg = TrainKeypointsConfig(iterations=cfg.keypoint_iterations, batch_size=cfg.keypoint_batch_size,
                                foreground_weight=cfg.foreground_weight, threads=cfg.threads, seed=cfg.seed,
                                precision=cfg.keypoint_precision, device=cfg.device)
    key = {"model": key_fields(asdict(kcfg), "keypoint_model"), "train": key_fields(asdict(tcfg), "training")}
    root, prefix = (job.points, "points_") if chain == "points" else (job.out, "")
    out = root / "models" / "keypoints.safetensors"
    folders = [root / "data" / "explore", root / "data" / "demos"]
    r.stage(f"{prefix}keypoints", key, [f"{prefix}demos", f"{prefix}explore"], [out.with_suffix(".json")],
            lambda: _train_keypoints(folders, out, kcfg, tcfg), checkpoints=(out,), cpus=cfg.threads)


def _train_keypoints(folders: list[Path], out: Path, kcfg, tcfg) -> None:
    from visirl_perception.train import load_frames, train_keypoints
    from visirl_sim.record import recorded_cameras

    train_keypoints(load_frames(folders, tcfg.frame_rate_hz), out, kcfg, tcfg, cameras=recorded_cameras(folders))


def add_dynamics(r: Runner, job: Job, chain: str = "image") -> None:
    """dynamics: the keypoint dynamics model, on the same episodes seen through the detector (`chain` "points":
    points_dynamics, the lifted 3D keypoints under end-effector actions on the points chain's episodes)."""
    from visirl_dynamics.config import DynamicsConfig, TrainDynamicsConfig

    cfg = job.cfg
    points = chain == "points"
    root, prefix = (job.points, "points_") if points else (job.out, "")
    kind = {"state": "points", "actions": "cartesian"} if points else {}
    k = (cfg.points_keypoint_config() if points else cfg.keypoint_config()).num_keypoints
    dcfg = DynamicsConfig(num_keypoints=k, image_size=cfg.image_size, **kind)
    tcfg = TrainDynamicsConfig(iterations=cfg.points_dynamics_iterations if points else cfg.dynamics_iterations,
                               threads=cfg.threads, seed=cfg.seed, device=cfg.device)
    out = root / "models" / "dynamics.safetensors"
    folders = [root / "data" / "explore", root / "data" / "demos"]
    r.stage(f"{prefix}dynamics", {"model": asdict(dcfg), "train": key_fields(asdict(tcfg), "training")},
            [f"{prefix}keypoints"], [out.with_suffix(".json")],
            lambda: _train_dynamics(folders, root / "models" / "keypoints.safetensors", out, dcfg, tcfg),
            checkpoints=(out,), cpus=cfg.threads)


def _train_dynamics(folders: list[Path], keypoints: Path, out: Path, dcfg, tcfg) -> None:
    from visirl_dynamics.data import load_sequences
    from visirl_dynamics.train import train_dynamics

    train_dynamics(load_sequences(folders, keypoints, all_phases=True), out, dcfg, tcfg)


def add_irl(r: Runner, job: Job) -> None:
    """irl_<cost>: one IRL training per cost; task_frame's also reads the calibration folders."""
    from visirl_learning.config import IrlConfig

    cfg = job.cfg
    for cost in cfg.costs:
        icfg = IrlConfig(cost=cost, iterations=cfg.irl_iterations, threads=1, seed=cfg.seed)  # 1 is as fast as 2
        path = job.models / f"irl_{cost}.safetensors"
        extra = {"calibration": list(cfg.task_frame_calibration)} if cost == "task_frame" else {}
        r.stage(f"irl_{cost}", {**asdict(icfg), **extra}, ["dynamics", "heldout_demos"], [path.with_suffix(".json")],
                lambda icfg=icfg, path=path: _train_irl(job, icfg, path), checkpoints=(path,))


def _train_irl(job: Job, icfg, path: Path) -> None:
    from visirl_dynamics.train import load_dynamics
    from visirl_learning.irl import train_irl

    cfg = job.cfg
    train_irl(load_dynamics(job.dynamics), _demo_batch(job, ("demos",)), path, icfg,
              held_out=_demo_batch(job, ("heldout_demos",) if cfg.heldout_demos else ()),
              calibration=_demo_batch(job, cfg.task_frame_calibration) if icfg.cost == "task_frame" else None)


def _demo_batch(job: Job, folders, root: Path | None = None, state: str = "image"):
    """The demonstrations of ROOT/data/<folders> (ROOT: the run folder, or the points chain's) seen through
    ROOT's detector, as one batch of `state` (image keypoints, or the lifted 3D points); None for no folders."""
    from visirl_dynamics.data import load_sequences, make_demo_batch

    if not folders:
        return None
    root = job.out if root is None else root
    seqs = load_sequences([root / "data" / f for f in folders], root / "models" / "keypoints.safetensors",
                          progress=False)
    return make_demo_batch(seqs, log=_quiet, state=state)


def _quiet(_text: str) -> None:
    pass


def add_baselines(r: Runner, job: Job) -> None:
    """fm, bc and replay: the baselines' models."""
    from visirl_learning.config import BcConfig, FmConfig, ReplayConfig

    cfg = job.cfg
    fm, bc, replay = (job.models / f"{name}.safetensors" for name in ("fm", "bc", "replay"))
    fcfg = FmConfig(iterations=cfg.fm_iterations)
    r.stage("fm", asdict(fcfg), ["dynamics"], [fm], lambda: _train_fm(job, fcfg, fm), checkpoints=(fm,))
    bcfg = BcConfig(iterations=cfg.bc_iterations, seed=cfg.seed)
    r.stage("bc", asdict(bcfg), ["keypoints"], [bc], lambda: _train_bc(job, bcfg, bc), checkpoints=(bc,))
    rcfg = ReplayConfig()
    r.stage("replay", asdict(rcfg), ["keypoints"], [replay], lambda: _fit_replay(job, rcfg, replay))


def _train_fm(job: Job, fcfg, path: Path) -> None:
    from visirl_dynamics.train import load_dynamics
    from visirl_learning.baselines import train_fm

    train_fm(load_dynamics(job.dynamics), _demo_batch(job, ("demos",)), path, fcfg)


def _train_bc(job: Job, bcfg, path: Path) -> None:
    from visirl_dynamics.data import load_sequences
    from visirl_learning.baselines import train_bc

    train_bc(load_sequences([job.data / "demos"], job.keypoints, all_phases=True), path, bcfg, job.cfg.image_size)


def _fit_replay(job: Job, rcfg, path: Path) -> None:
    from visirl_dynamics.data import load_sequences
    from visirl_learning.baselines import fit_replay

    fit_replay(load_sequences([job.data / "demos"], job.keypoints), path, rcfg)


def add_airl(r: Runner, job: Job) -> None:
    """airl (where PipelineConfig.airl_minutes > 0), added after the IRL trainings: added before them it would
    hold a core while the 2-thread dynamics training, which everything else waits for, could not start."""
    cfg = job.cfg
    if cfg.airl_minutes <= 0:
        return
    acfg = cfg.airl_config()
    key = {**asdict(acfg), "sim": cfg.sim_overrides(), "observation": asdict(cfg.airl_observation_config())}
    r.stage("airl", key, ["keypoints", "demos"], [job.models / "airl.json"], lambda: _train_airl(job, acfg),
            checkpoints=(job.models / "airl.safetensors", job.models / "airl_buffer.safetensors"))


def _train_airl(job: Job, acfg) -> None:
    """The airl stage: `./visirl train airl` with the pipeline's budget, default agent, discriminator, actions."""
    from visirl_description.actions import ActionConfig
    from visirl_learning.agent_env import panda_setup
    from visirl_learning.airl import train_airl
    from visirl_learning.discriminator import DiscriminatorConfig
    from visirl_learning.tdmpc import TdmpcConfig

    cfg, agent_cfg = job.cfg, TdmpcConfig()
    make_env, demo_eps, actions, meta = panda_setup([job.data / "demos"], job.keypoints, ActionConfig(),
                                                    acfg.episode_steps, cfg.sim_overrides(), progress=False,
                                                    obs_cfg=cfg.airl_observation_config())
    train_airl(make_env, demo_eps, job.models, acfg, agent_cfg, DiscriminatorConfig(discount=agent_cfg.discount),
               asdict(actions.cfg), meta, resume=True, progress=False)


# --- the points chain ----------------------------------------------------------------------------------------


def add_points_chain(r: Runner, job: Job, pool) -> None:
    """The paper's costs on 3D keypoints (PipelineConfig.points_costs; nothing when empty), in OUT/points: the
    demos, held-out demos and exploration recorded with the RGB-D camera of `points_sim` (the exploration by the
    expert acting in the end-effector action space, `points_expert`), the detector trained on them, the dynamics
    of the lifted 3D keypoints under end-effector actions, and one IRL stage per cost on the controller's own
    problem (`points_irl_config`)."""
    from visirl_sim.record import COLLECT_EXPERT

    cfg = job.cfg
    if not cfg.points_costs:
        return
    expert = {**COLLECT_EXPERT, **cfg.points_expert_fields(), "seed": cfg.seed + 1000}
    _recording(r, job, pool, "demos", cfg.demos, cfg.seed, "demo", chain="points")
    _recording(r, job, pool, "heldout_demos", cfg.heldout_demos, cfg.seed + 5000, "demo",
               jitter=cfg.heldout_big_cube_jitter, chain="points")
    _recording(r, job, pool, "explore", cfg.explore_episodes, cfg.seed + 1000, "explore",
               jitter=cfg.explore_big_cube_jitter, expert=expert, chain="points")
    models = job.points / "models"
    if not r.dry_run:
        models.mkdir(parents=True, exist_ok=True)
    add_keypoints(r, job, chain="points")
    add_dynamics(r, job, chain="points")
    for cost in cfg.points_costs:
        icfg = cfg.points_irl_config(cost)
        path = models / f"irl_{cost}.safetensors"
        r.stage(f"irl_{cost}", asdict(icfg), ["points_dynamics", "points_heldout_demos"],
                [path.with_suffix(".json")], lambda icfg=icfg, path=path: _train_points_irl(job, icfg, path),
                checkpoints=(path,))


def _train_points_irl(job: Job, icfg, path: Path) -> None:
    from visirl_dynamics.train import load_dynamics
    from visirl_learning.irl import train_irl

    dynamics = load_dynamics(job.points / "models" / "dynamics.safetensors")
    state = dynamics.cfg.state
    train_irl(dynamics, _demo_batch(job, ("demos",), job.points, state), path, icfg,
              held_out=_demo_batch(job, ("heldout_demos",) if job.cfg.heldout_demos else (), job.points, state))


# --- evaluations and the live files --------------------------------------------------------------------------


def eval_policies(cfg: PipelineConfig) -> list[str]:
    """The report's rows: the expert, the baselines, each learned cost, airl and airl#prior (its prior alone,
    on the same scenes), task_frame on each further scene
    family (irl:task_frame@moved_target), then the points costs (on the default scenes, then on
    `points_eval_scenes`)."""
    policies = ["expert", "bc", "replay", "fm"] + [f"irl:{c}" for c in cfg.costs] + (
        ["airl", "airl" + PRIOR_ONLY] if cfg.airl_minutes > 0 else [])
    if "task_frame" in cfg.costs:
        policies += [f"irl:task_frame@{scenes}" for scenes in cfg.eval_scenes]
    policies += [f"irl:{c}" for c in cfg.points_costs]
    policies += [f"irl:{c}@{scenes}" for scenes in cfg.points_eval_scenes for c in cfg.points_costs]
    return policies


def add_evaluations(r: Runner, job: Job, policies: list[str]) -> None:
    """eval_<tag>: one evaluation per policy row, into OUT/eval; the rows of more scenes listed first (long
    stages started first leave a shorter tail of one busy core)."""
    if not r.dry_run:
        job.ev.mkdir(exist_ok=True)
    for policy in sorted(policies, key=lambda p: -job.cfg.episodes_for(p)):
        _evaluation(r, job, policy)


def _evaluation(r: Runner, job: Job, policy: str) -> None:
    cfg = job.cfg
    tag, mpc = policy_tag(policy), cfg.mpc_for(policy)
    name, scenes, _prior = row_parts(policy)
    trained_by = [] if name == "expert" else [name.replace(":", "_")]  # bc, irl:rbf -> the stages bc, irl_rbf
    points = chain_of(policy) == "points"
    episodes = cfg.episodes_for(policy)
    key = {"episodes": episodes, "seed": cfg.eval_seed, "mpc": asdict(mpc),
           **key_fields({"scenes": scenes, "max_steps": cfg.eval_max_steps}, "evaluation"),
           **({"sim": cfg.points_sim_overrides()} if points else {})}
    r.stage(f"eval_{tag}", key, trained_by + ["points_demos" if points else "demos"], [job.ev / f"{tag}.json"],
            lambda: _evaluate(job, policy, tag, mpc), episodes=episodes)


def _evaluate(job: Job, policy: str, tag: str, mpc) -> None:
    """One evaluation row: `policy` is a policy name, or NAME@SCENES for another scene family; the points costs
    with the points chain's camera, models and demonstrations."""
    from visirl_bringup.evaluate import frame_strip, run_episodes, summarize, write_gif
    from visirl_bringup.policy_registry import make_policy

    cfg = job.cfg
    name, scenes, prior_only = row_parts(policy)
    run, sim = _chain_setup(job, policy, mpc, scenes)
    pol = make_policy(name, run / "models", run / "data" / "demos", mpc, sim, prior_only=prior_only)
    frames: list = []
    results = run_episodes(pol, range(cfg.eval_seed, cfg.eval_seed + cfg.episodes_for(policy)), sim,
                           frames_of_first=frames)
    summary = {**summarize(results), "policy": policy}
    frame_strip(frames, job.ev / f"{tag}_frames.png", title=f"{policy}, seed {cfg.eval_seed}")
    write_gif(frames, job.ev / f"{tag}_rollout.gif")
    (job.ev / f"{tag}.json").write_text(json.dumps({"summary": summary, "episodes": [e.__dict__ for e in results]},
                                                   indent=1))


def _chain_setup(job: Job, policy: str, mpc, scenes: str = "") -> tuple[Path, object]:
    """Where a row's policy finds its models and demos (the run folder, or the points chain's) and the SimConfig
    it is evaluated in: its chain's camera, the scene family, the pipeline's episode length, and the wrist camera
    where the policy reads it (the cube's yaw, position)."""
    cfg = job.cfg
    points = chain_of(policy) == "points"
    run, base = (job.points, cfg.points_sim_config()) if points else (job.out, cfg.sim_config())
    sim = base.with_scenes(scenes or "default").replace(max_steps=cfg.eval_max_steps)
    return run, sim.replace(wrist_camera=True) if mpc.uses_wrist else sim


def add_ablation(r: Runner, job: Job) -> None:
    """ablate_<cost> (PipelineConfig.ablation_cost): the cost's policy with each learned part replaced, on the
    same `ablation_episodes` scenes (visirl_bringup.bench_ablate), into OUT/eval/ablate_<cost>.json."""
    cfg = job.cfg
    if not cfg.ablated_cost():
        return
    policy = f"irl:{cfg.ablation_cost}"
    points = chain_of(policy) == "points"
    key = {"episodes": cfg.ablation_episodes, "seed": cfg.eval_seed, "mpc": asdict(cfg.mpc_for(policy)),
           "max_steps": cfg.eval_max_steps, **({"sim": cfg.points_sim_overrides()} if points else {})}
    out = job.ev / f"ablate_{cfg.ablation_cost}.json"
    r.stage(f"ablate_{cfg.ablation_cost}", key, [f"irl_{cfg.ablation_cost}", "points_demos" if points else "demos"],
            [out], lambda: _ablate(job, policy, out), episodes=5 * cfg.ablation_episodes)


def _ablate(job: Job, policy: str, out: Path) -> None:
    from visirl_bringup.bench_ablate import ablated_policies, run_ablations

    cfg = job.cfg
    mpc = cfg.mpc_for(policy)
    run, sim = _chain_setup(job, policy, mpc)
    policies = ablated_policies(cfg.ablation_cost, run / "models", run / "data" / "demos", mpc, sim)
    seeds = range(cfg.eval_seed, cfg.eval_seed + cfg.ablation_episodes)
    record = run_ablations(policies, seeds, sim, progress=False)
    out.write_text(json.dumps({"cost": cfg.ablation_cost, "seed": cfg.eval_seed, **record}, indent=1))


def add_live_files(r: Runner, job: Job, log) -> None:
    """live (where task_frame is learned): what `./visirl launch` needs beyond the models, the goal and the MPC
    settings."""
    if "task_frame" not in job.cfg.costs:
        return
    from visirl_bringup.live_files import write_live_files

    mpc = job.cfg.mpc_for("irl:task_frame")
    r.stage("live", {"mpc": asdict(mpc)}, ["irl_task_frame", "demos"],
            [job.out / "live" / "params.yaml", job.out / "live" / "goal.npz"],
            lambda: write_live_files(job.out, "irl:task_frame", mpc, log=log))
