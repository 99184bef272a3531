"""`./visirl pipeline`: the main job, every stage from demonstrations to the evaluation report (no rclpy
here: the recording stages start their own nodes in a private domain).

Stages (each writes into OUT and records `OUT/stages/<name>.json` with a hash of its config and of its
inputs' hashes; a re-run skips a stage whose hash matches and whose outputs exist, and training stages resume
from their checkpoints when interrupted):

  demos, heldout_demos, explore  ->  keypoints  ->  dynamics  ->  irl_<cost> (x5), fm, bc, replay  ->  eval_<policy>
  ->  report
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import shutil
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path

from visirl_learning.config import LEARNABLE_COSTS


@dataclass(frozen=True)
class PipelineConfig:
    """The main job's settings (defaults sized for <= 45 min on a 2-core CPU)."""

    seed: int = 0
    """Seed of the first demonstration; exploration uses seed + 1000, held-out demos seed + 5000."""
    demos: int = 20
    """Expert demonstrations (the paper's 20)."""
    heldout_demos: int = 20
    """Demonstrations on other seeds: held-out IRL losses, and the calibration of task_frame's cube and target
    locators (task_frame_calibration)."""
    heldout_big_cube_jitter: float = 0.08
    """SimConfig.big_cube_jitter of the held-out demonstrations (m): where they release over a target seen in
    different places calibrates task_frame's target locator (0: every demo's target stands in one place, and the
    policy takes the target to be where the demos' was)."""
    explore_episodes: int = 60
    """Exploration episodes (noisy expert with held joint offsets) for keypoints and dynamics."""
    explore_big_cube_jitter: float = 0.08
    """SimConfig.big_cube_jitter of the exploration episodes (m): a target cube that moves between them gets
    a keypoint of its own (0: it never moves, and the detector leaves it to the background)."""
    image_size: int = 96
    """Camera image size (px): at 96 px one keypoint locates the small cube on the ground to ~1 cm (at 64 px
    ~3 cm, too coarse to grasp it)."""
    camera_views: int = 1
    """Cameras, side by side in one image (SimConfig.camera_views): 2 lets the keypoints fix 3D positions
    (the probe in `bench keypoints`), at twice the render and detector cost."""
    sim: tuple[str, ...] = ()
    """Further SimConfig fields (FIELD=VALUE) of every recording and evaluation, e.g. camera poses
    (camera_eye=[2.445,2.325,2.0] camera_fov_deg=15 ...); the detector keeps the cameras it was trained on."""
    num_keypoints: int = 10
    """K of the detector, over all views (K / camera_views per view)."""
    keypoint_model: tuple[str, ...] = ()
    """Further KeypointConfig fields (FIELD=VALUE) of the detector, e.g. heatmap_stride=2 channels=16 (finer
    heatmaps at fewer channels: src/visirl_bringup/config/pipeline_two_views.yaml); K, image size and views have their own fields."""
    keypoint_iterations: int = 2500
    """Keypoint autoencoder steps."""
    keypoint_batch_size: int = 16
    """Frame pairs per keypoint step (with two views each pair is two square frames: 8 costs what 16 do
    with one)."""
    foreground_weight: float = 0.0
    """Keypoint loss weight of pixels that differ from the median frame (0: plain reconstruction)."""
    device: str = "cpu"
    """cpu, cuda or cuda:N: where the keypoint and dynamics trainings run (nothing needs a GPU)."""
    keypoint_precision: str = "auto"
    """Keypoint training precision: fp32, bf16 (bfloat16 autocast; weights stay float32) or auto (bf16 where the
    CPU has AMX / AVX512-BF16: ~2.5x faster here; `./visirl bench precision`)."""
    dynamics_iterations: int = 3000
    """Dynamics model steps."""
    costs: tuple[str, ...] = ("weighted", "time_dependent", "rbf", "relational", "task_frame", "keypoint_frame")
    """IRL cost parameterisations to learn (each one more IRL stage and evaluation; LEARNABLE_COSTS lists all,
    keypoint_frame_weighted and keypoint_frame_time_dependent are left out of the default to keep the pipeline's
    wall time)."""
    task_frame_calibration: tuple[str, ...] = ("heldout_demos",)
    """Data folders (of this pipeline: heldout_demos, explore) whose grasps and releases calibrate task_frame's
    cube and target locators beside the 20 demos; () for the demos alone. The exploration episodes' grasp and
    release points are several cm off their cubes (the held joint offsets: 6 cm leave-one-out for the cube, 8 cm
    for the target, against 1.2 and 0.5 cm with the held-out demos), so they are not the default."""
    task_frame_mpc: tuple[str, ...] = ("iterations=30", "lr=0.02", "max_finger_step=0.08", "track=true",
                                       "wrist_position=true", "grasp_yaw_weight=0.01")
    """MpcConfig fields (FIELD=VALUE) of the task_frame policy's evaluation: it tracks a grasp-frame path and
    needs a larger planner budget than the other costs' default; a finger step of 0.08 m lets it close in one
    step as the demonstrator did, instead of half-closing the fingers ahead of the grasp. track, wrist_position
    and grasp_yaw_weight: it sees at every decision (docs/methods.md#seeing-at-every-step); on 50 development
    scenes each (seeds 41000-41049) 49 / 50 / 49 of default / moved-target / pushed-cube scenes, against 49 /
    46 / 44 with the goal made from the first image only."""
    keypoint_frame_mpc: tuple[str, ...] = ("iterations=10", "lr=0.02", "max_finger_step=0.08", "horizon=4",
                                           "wrist_yaw=true")
    """MpcConfig fields (FIELD=VALUE) of the keypoint_frame policy's evaluation (visual MPC through the learned
    dynamics): a short horizon keeps the plan where one-step predictions hold (horizon 2 / 3 / 4 / 10 placed 8 /
    8 / 10 / 4 of 24 development scenes, docs/experiments/2026-12-16-keypoint-mpc.md); wrist_yaw: the fingers
    close square to the cube seen in the wrist image (13 against 8 of 30 development scenes); 10 Adam
    iterations: 91 of 100 development scenes as with 30 (90-95) at a third of the plan time, 6 or 8 placed 78
    (docs/experiments/2026-12-17-keypoint-posture.md)."""
    irl_iterations: int = 2000
    """Outer IRL iterations per cost (the paper's 5000 is `train irl`'s default; 2000 fits the time budget)."""
    fm_iterations: int = 20
    """Feature-matching projection iterations."""
    bc_iterations: int = 3000
    """Behaviour-cloning steps."""
    airl_minutes: float = 4.0
    """Wall-clock budget (min) of the AIRL / TD-MPC stage (`train airl --minutes`); 4 keeps the whole pipeline
    within 60 min on a 2-core machine, longer runs learn more (0: no airl stage)."""
    airl: tuple[str, ...] = ()
    """Further AirlConfig fields (FIELD=VALUE) of the airl stage, e.g. eval_episodes=5 seed_steps=500."""
    airl_observation: tuple[str, ...] = ()
    """ObservationConfig fields (FIELD=VALUE) of the airl agent over its defaults (relative features, mirrored
    demos), e.g. `cube=false keypoints=true joints=true mirror=false` (raw features: the cube locator needs at
    least 3 demonstrated scenes)."""
    eval_episodes: int = 30
    """Held-out scenes per policy (the README's table uses 100: `./visirl eval --episodes 100`)."""
    eval_seed: int = 20000
    """First evaluation scene."""
    eval_max_steps: int = 480
    """Episode length of the evaluations (control steps at 30 Hz; the simulator's 480 = 16 s, in which the expert
    places the cube in ~5 s): fewer make a smoke run quicker (`./visirl eval --max-steps`)."""
    eval_scenes: tuple[str, ...] = ("moved_target", "pushed_cube")
    """Further scene families (visirl_sim.config.SCENES) the task_frame policy is also evaluated on, each a row
    of its own (`irl:task_frame@moved_target`); () for the default scenes only."""
    threads: int = 2
    """torch CPU threads of the keypoint and dynamics trainings (the other stages run on one: IRL is as fast
    on one thread as on two, and the evaluations run side by side)."""

    def __post_init__(self) -> None:
        from visirl_sim.config import SCENES

        unknown = sorted(set(self.eval_scenes) - set(SCENES) | ({"default"} & set(self.eval_scenes)))
        if unknown:
            raise ValueError(f"PipelineConfig: eval_scenes: unknown or default {', '.join(unknown)} "
                             f"(one of {', '.join(k for k in SCENES if k != 'default')})")
        if min(self.demos, self.explore_episodes, self.eval_episodes, self.eval_max_steps) < 1 or self.heldout_demos < 0:
            raise ValueError("PipelineConfig: demos, explore_episodes, eval_episodes, eval_max_steps >= 1, "
                             "heldout_demos >= 0")
        unknown = [c for c in self.costs if c not in LEARNABLE_COSTS]
        if unknown:
            raise ValueError(f"PipelineConfig: unknown cost(s) {', '.join(unknown)} (known: {', '.join(LEARNABLE_COSTS)})")
        self.mpc_for("irl:task_frame")  # FIELD=VALUE pairs that MpcConfig accepts
        self.mpc_for("irl:keypoint_frame")
        bad = [f for f in self.task_frame_calibration if f not in ("heldout_demos", "explore")]
        if bad:
            raise ValueError(f"PipelineConfig.task_frame_calibration: unknown folder(s) {', '.join(bad)} "
                             "(heldout_demos, explore)")
        if self.camera_views not in (1, 2) or self.num_keypoints % self.camera_views:
            raise ValueError("PipelineConfig: camera_views must be 1 or 2 and divide num_keypoints")
        self.sim_config()  # FIELD=VALUE pairs that SimConfig accepts
        self.keypoint_config()  # and KeypointConfig
        if not (0 <= self.explore_big_cube_jitter <= 0.1 and 0 <= self.heldout_big_cube_jitter <= 0.1):
            raise ValueError("PipelineConfig: explore_big_cube_jitter and heldout_big_cube_jitter must be in [0, 0.1] m")
        if self.airl_minutes < 0:
            raise ValueError("PipelineConfig.airl_minutes must be >= 0 (0: no airl stage)")
        self.airl_config()  # FIELD=VALUE pairs that AirlConfig accepts
        self.airl_observation_config()
        from visirl_compute.precision import PRECISIONS, is_device_name

        if self.keypoint_precision not in PRECISIONS:
            raise ValueError(f"PipelineConfig: keypoint_precision must be auto, fp32 or bf16, got {self.keypoint_precision!r}")
        if not is_device_name(self.device):
            raise ValueError(f"PipelineConfig: device must be cpu, cuda or cuda:N, got {self.device!r}")
        if min(self.keypoint_iterations, self.keypoint_batch_size, self.dynamics_iterations, self.irl_iterations,
               self.fm_iterations, self.bc_iterations, self.threads) < 1:
            raise ValueError("PipelineConfig: iteration counts and threads must be >= 1")

    def airl_observation_config(self):
        """The agent's ObservationConfig (`airl_observation` over the defaults)."""
        from visirl_learning.agent_env import ObservationConfig
        from visirl_compute.configs import from_mapping

        return from_mapping(ObservationConfig, _assignments(self.airl_observation, "airl_observation", set()))

    def airl_config(self):
        """The AirlConfig of the airl stage: `airl` over the defaults, the budget and seed from this config."""
        from visirl_learning.config import AirlConfig
        from visirl_compute.configs import from_mapping

        extra = _assignments(self.airl, "airl", {"minutes", "seed", "threads"})
        return from_mapping(AirlConfig, {**extra, "minutes": self.airl_minutes or 1.0, "seed": self.seed,
                                         "threads": 1})

    def sim_overrides(self) -> dict:
        """The SimConfig fields this pipeline sets beyond the image size (camera_views, `sim`)."""
        extra = _assignments(self.sim, "sim", {"image_size", "camera_views"})
        return {**extra, **({"camera_views": self.camera_views} if self.camera_views != 1 else {})}

    def sim_config(self):
        """The SimConfig of every recording and evaluation of this pipeline."""
        from visirl_sim.config import SimConfig

        return SimConfig.from_mapping({**self.sim_overrides(), "image_size": self.image_size})

    def keypoint_config(self):
        """The detector's KeypointConfig: K, image size and views from their fields, `keypoint_model` for the rest."""
        from visirl_perception.config import KeypointConfig
        from visirl_compute.configs import from_mapping

        extra = _assignments(self.keypoint_model, "keypoint_model", {"num_keypoints", "image_size", "views"})
        return from_mapping(KeypointConfig, {**extra, "num_keypoints": self.num_keypoints,
                                             "image_size": self.image_size, "views": self.camera_views})

    def mpc_for(self, policy: str):
        """The MpcConfig a policy is evaluated with."""
        from visirl_planner.config import MpcConfig
        from visirl_compute.configs import from_mapping, parse_assignments

        name = policy.partition("@")[0]
        if name.startswith("irl:keypoint_frame"):  # and its weighted / time_dependent parameterisations
            return from_mapping(MpcConfig, parse_assignments(self.keypoint_frame_mpc,
                                                             "PipelineConfig.keypoint_frame_mpc"))
        if name != "irl:task_frame":
            return MpcConfig()
        return from_mapping(MpcConfig, parse_assignments(self.task_frame_mpc, "PipelineConfig.task_frame_mpc"))


def _assignments(items, field: str, own: set[str]) -> dict:
    """A PipelineConfig FIELD=VALUE list as a dict; ValueError for fields that PipelineConfig sets itself."""
    from visirl_compute.configs import parse_assignments

    extra = parse_assignments(items, f"PipelineConfig.{field}")
    bad = sorted(own & set(extra))
    if bad:
        raise ValueError(f"PipelineConfig.{field}: set {', '.join(bad)} by its own field")
    return extra


STAGE_CODE = {
    "record": ("visirl_sim.record", "visirl_sim.sim_node", "visirl_sim.expert_node"),
    "keypoints": ("visirl_perception.train",),
    "dynamics": ("visirl_dynamics.train", "visirl_dynamics.data"),
    "irl": ("visirl_learning.irl", "visirl_dynamics.data"),
    "baselines": ("visirl_learning.baselines", "visirl_dynamics.data"),
    "airl": ("visirl_learning.airl", "visirl_learning.agent_env"),
    "eval": ("visirl_bringup.evaluate", "visirl_bringup.policy_registry"),
    "live": ("visirl_bringup.live_files",),
}
"""The modules each kind of stage runs: their source, and that of every workspace module they import, is part of
the stage's key (visirl_compute.code_version), so a change to the code a stage runs re-runs it."""


def _hash(data) -> str:
    return hashlib.sha1(json.dumps(data, sort_keys=True, default=str).encode()).hexdigest()[:16]


class Runner:
    def __init__(self, out: Path, cfg: PipelineConfig, log=print, dry_run: bool = False):
        self.out, self.cfg, self.log, self.dry_run = out, cfg, log, dry_run
        if not dry_run:
            (out / "stages").mkdir(parents=True, exist_ok=True)
        self.hashes: dict[str, str] = {}
        self.timings: dict[str, float] = {}
        self._code: dict[str, str] = {}
        self.pending: list = []  # stages to run: (name, hash, outputs, run, deps to wait for, cpus, resuming)
        self.order: list[str] = []  # every stage, in the order added
        self.shape: dict[str, dict] = {}  # stage -> deps, cpus, kind, episodes (kept in its record)
        self.wall = 0.0

    @staticmethod
    def code_kind(stage: str) -> str:
        """The STAGE_CODE entry of a stage: its name's prefix, or the kind of a named stage."""
        return {"demos": "record", "heldout_demos": "record", "explore": "record", "fm": "baselines",
                "bc": "baselines", "replay": "baselines"}.get(stage, stage.split("_")[0])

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
        h = _hash({"config": config, "deps": [self.hashes[d] for d in deps], "code": self.code(name)})
        self.hashes[name] = h
        self.order.append(name)
        kind = "eval" if name.startswith("eval_") else "record" if self.code_kind(name) == "record" else "train"
        self.shape[name] = {"deps": list(deps), "cpus": cpus, "kind": kind, "episodes": episodes}
        record = self.out / "stages" / f"{name}.json"
        prev = json.loads(record.read_text()) if record.is_file() else {}
        if prev.get("hash") == h and prev.get("done", True) and all(p.exists() for p in outputs):
            self.log(f"[{name}] cached ({prev.get('seconds', 0):.0f} s when it ran)")
            self.timings[name] = 0.0
            return False
        if self.dry_run:  # nothing is deleted or run
            self.log(f"[{name}] would run" + (" (resuming)" if prev.get("hash") == h and any(
                c.exists() for c in checkpoints) else ""))
            self.pending.append((name, h, outputs, run, [], cpus, False))
            return True
        if prev.get("hash") != h:
            for c in checkpoints:
                c.unlink(missing_ok=True)
        resuming = prev.get("hash") == h and any(c.exists() for c in checkpoints)
        self.pending.append((name, h, outputs, run, [d for d in deps if d in self.pending_names()], cpus,
                             resuming))
        return True

    def pending_names(self) -> set[str]:
        return {p[0] for p in self.pending}

    def execute(self, pool=None) -> None:
        """Run the added stages: in order in this process (pool None or local), or on Ray workers as many
        at once as the cores allow, each as soon as the stages it reads are done (visirl_compute.workers)."""
        from visirl_compute.workers import GraphTask, PoolConfig, run_graph

        pool = pool or PoolConfig(workers=1)
        (self.out / "logs").mkdir(exist_ok=True)
        info = {name: (h, outputs, resuming) for name, h, outputs, _r, _d, _c, resuming in self.pending}

        def start(name: str) -> None:
            h, _outputs, resuming = info[name]
            (self.out / "stages" / f"{name}.json").write_text(json.dumps({"hash": h, "done": False}))
            self.log(f"[{name}] running" + (" (resuming)" if resuming else ""))

        def done(name: str, dt: float) -> None:
            h, outputs, _ = info[name]
            self.timings[name] = dt
            (self.out / "stages" / f"{name}.json").write_text(json.dumps(
                {"hash": h, "done": True, "seconds": dt, "outputs": [str(p) for p in outputs], **self.shape[name]},
                indent=1))
            self.log(f"[{name}] done in {dt:.0f} s")

        log = None if pool.local else (lambda name: str(self.out / "logs" / f"{name}.log"))
        tasks = [GraphTask(name, run, tuple(deps), cpus, log and log(name))
                 for name, _h, _o, run, deps, cpus, _r in self.pending]
        self.pending = []
        t0 = time.monotonic()
        (self.out / "stages" / "order.json").write_text(json.dumps(self.order))
        run_graph(tasks, pool, on_start=start, on_done=done, progress=not pool.local, desc="pipeline")
        self.wall = time.monotonic() - t0


def run_pipeline(out: Path, cfg: PipelineConfig, log=print, pool=None, dry_run: bool = False) -> dict:
    """Every stage; `pool` (visirl_compute.workers.PoolConfig): run independent stages at once on worker
    processes (default: one after the other in this process). The results are the same either way: each stage
    has its own fixed thread budget (IRL and the evaluations 1 thread, the keypoint and dynamics trainings
    PipelineConfig.threads, the recordings 2 cores for their node processes). `dry_run`: run nothing, write
    nothing; the answer is {"would_run": [stages that are not cached, in order], "cached": [the others]}."""
    from visirl_dynamics.config import DynamicsConfig, TrainDynamicsConfig
    from visirl_dynamics.data import load_sequences
    from visirl_dynamics.train import load_dynamics, train_dynamics
    from visirl_perception.config import TrainKeypointsConfig
    from visirl_perception.train import load_frames, train_keypoints
    from visirl_learning.baselines import fit_replay, train_bc, train_fm
    from visirl_learning.config import BcConfig, FmConfig, IrlConfig, ReplayConfig
    from visirl_dynamics.data import make_demo_batch
    from visirl_learning.irl import train_irl
    from visirl_sim.record import COLLECT_EXPERT, record_episodes, recorded_cameras, typed_sim_fields
    from visirl_compute.workers import PoolConfig

    out = Path(out)
    r = Runner(out, cfg, log, dry_run=dry_run)
    data, models, ev = out / "data", out / "models", out / "eval"
    if not dry_run:
        models.mkdir(parents=True, exist_ok=True)
    rec_cpus = 2  # sim_node, expert_node and the recorder keep two cores busy

    # A parallel run records each folder with two workers (the same bags, visirl_sim.record): ~1.1x on 2 cores.
    rec_pool = None if pool is None or pool.local else PoolConfig(workers=2, address=pool.address)

    def record(folder: Path, n: int, seed: int, kind: str, expert: dict | None = None, extra: dict | None = None):
        def run():
            shutil.rmtree(folder, ignore_errors=True)  # a half-recorded folder is redone
            sim = typed_sim_fields({**cfg.sim_overrides(), **(extra or {})}, cfg.image_size)
            record_episodes(folder, n, seed, cfg.image_size, kind, expert_params=expert, sim=sim or None,
                            pool=rec_pool)
        return run

    # Stage keys name the simulator settings only when there are any, so default runs keep their caches.
    sim_key = {"sim": cfg.sim_overrides()} if cfg.sim_overrides() else {}

    r.stage("demos", {"n": cfg.demos, "seed": cfg.seed, "size": cfg.image_size, **sim_key}, [], [data / "demos" / "episodes.yaml"],
            record(data / "demos", cfg.demos, cfg.seed, "demo"), cpus=rec_cpus, episodes=cfg.demos)
    hjitter = {"big_cube_jitter": cfg.heldout_big_cube_jitter} if cfg.heldout_big_cube_jitter else {}
    r.stage("heldout_demos", {"n": cfg.heldout_demos, "seed": cfg.seed + 5000, "size": cfg.image_size, **sim_key,
                              **hjitter}, [], [data / "heldout_demos" / "episodes.yaml"],
            record(data / "heldout_demos", max(cfg.heldout_demos, 1), cfg.seed + 5000, "demo", extra=hjitter),
            cpus=rec_cpus, episodes=max(cfg.heldout_demos, 1))
    expert = dict(COLLECT_EXPERT, seed=cfg.seed + 1000)
    jitter = {"big_cube_jitter": cfg.explore_big_cube_jitter} if cfg.explore_big_cube_jitter else {}
    r.stage("explore", {"n": cfg.explore_episodes, "seed": cfg.seed + 1000, "size": cfg.image_size, "expert": expert,
                        **sim_key, **jitter},
            [], [data / "explore" / "episodes.yaml"],
            record(data / "explore", cfg.explore_episodes, cfg.seed + 1000, "explore", expert, jitter),
            cpus=rec_cpus, episodes=cfg.explore_episodes)
    train_dirs = [data / "explore", data / "demos"]
    kp_path = models / "keypoints.safetensors"
    kcfg = cfg.keypoint_config()
    ktcfg = TrainKeypointsConfig(iterations=cfg.keypoint_iterations, batch_size=cfg.keypoint_batch_size,
                                 foreground_weight=cfg.foreground_weight, threads=cfg.threads, seed=cfg.seed,
                                 precision=cfg.keypoint_precision, device=cfg.device)
    # Fields added after the first runs stay out of the key at their defaults, so those runs keep their caches.
    later = {"views": 1, "heatmap_stride": 4}
    kkey = {k: v for k, v in asdict(kcfg).items() if k not in later or v != later[k]}
    on_cpu = lambda c: {k: v for k, v in asdict(c).items() if k != "device" or v != "cpu"}  # noqa: E731  (old keys)
    r.stage("keypoints", {"model": kkey, "train": on_cpu(ktcfg)}, ["demos", "explore"], [kp_path.with_suffix(".json")],
            lambda: train_keypoints(load_frames(train_dirs, ktcfg.frame_rate_hz), kp_path, kcfg, ktcfg,
                                    cameras=recorded_cameras(train_dirs)),
            checkpoints=(kp_path,), cpus=cfg.threads)
    dyn_path = models / "dynamics.safetensors"
    dcfg = DynamicsConfig(num_keypoints=cfg.num_keypoints, image_size=cfg.image_size)
    dtcfg = TrainDynamicsConfig(iterations=cfg.dynamics_iterations, threads=cfg.threads, seed=cfg.seed,
                                device=cfg.device)
    r.stage("dynamics", {"model": asdict(dcfg), "train": on_cpu(dtcfg)}, ["keypoints"], [dyn_path.with_suffix(".json")],
            lambda: train_dynamics(load_sequences(train_dirs, kp_path, all_phases=True), dyn_path, dcfg, dtcfg),
            checkpoints=(dyn_path,), cpus=cfg.threads)
    quiet = lambda _t: None  # noqa: E731
    demos = lambda: make_demo_batch(load_sequences([data / "demos"], kp_path, progress=False), log=quiet)  # noqa: E731
    held = lambda: (make_demo_batch(load_sequences([data / "heldout_demos"], kp_path, progress=False), log=quiet)  # noqa: E731
                    if cfg.heldout_demos else None)
    calibration = lambda: (make_demo_batch(load_sequences([data / f for f in cfg.task_frame_calibration], kp_path,  # noqa: E731
                                                          progress=False), log=quiet)
                           if cfg.task_frame_calibration else None)
    for cost in cfg.costs:
        icfg = IrlConfig(cost=cost, iterations=cfg.irl_iterations, threads=1, seed=cfg.seed)  # 1 is as fast as 2
        path = models / f"irl_{cost}.safetensors"
        extra = {"calibration": list(cfg.task_frame_calibration)} if cost == "task_frame" else {}
        r.stage(f"irl_{cost}", {**asdict(icfg), **extra}, ["dynamics", "heldout_demos"], [path.with_suffix(".json")],
                lambda icfg=icfg, path=path: train_irl(
                    load_dynamics(dyn_path), demos(), path, icfg, held_out=held(),
                    calibration=calibration() if icfg.cost == "task_frame" else None), checkpoints=(path,))
    fcfg = FmConfig(iterations=cfg.fm_iterations)
    r.stage("fm", asdict(fcfg), ["dynamics"], [models / "fm.safetensors"],
            lambda: train_fm(load_dynamics(dyn_path), demos(), models / "fm.safetensors", fcfg),
            checkpoints=(models / "fm.safetensors",))
    bcfg = BcConfig(iterations=cfg.bc_iterations, seed=cfg.seed)
    r.stage("bc", asdict(bcfg), ["keypoints"], [models / "bc.safetensors"],
            lambda: train_bc(load_sequences([data / "demos"], kp_path, all_phases=True), models / "bc.safetensors",
                             bcfg, cfg.image_size), checkpoints=(models / "bc.safetensors",))
    rcfg = ReplayConfig()
    r.stage("replay", asdict(rcfg), ["keypoints"], [models / "replay.safetensors"],
            lambda: fit_replay(load_sequences([data / "demos"], kp_path), models / "replay.safetensors", rcfg))
    if cfg.airl_minutes > 0:  # after the IRL trainings: added before them it would hold a core while the 2-thread
        acfg = cfg.airl_config()  # dynamics training, which everything else waits for, could not start
        r.stage("airl", {**asdict(acfg), "sim": cfg.sim_overrides(),
                         "observation": asdict(cfg.airl_observation_config())}, ["keypoints", "demos"],
                [models / "airl.json"], lambda: _train_airl(cfg, acfg, data / "demos", kp_path, models),
                checkpoints=(models / "airl.safetensors", models / "airl_buffer.safetensors"))
    policies = ["expert", "bc", "replay", "fm"] + [f"irl:{c}" for c in cfg.costs] + (
        ["airl"] if cfg.airl_minutes > 0 else [])
    if "task_frame" in cfg.costs:
        policies += [f"irl:task_frame@{scenes}" for scenes in cfg.eval_scenes]
    deps = {"expert": [], "bc": ["bc"], "replay": ["replay"], "fm": ["fm"], "airl": ["airl"],
            **{f"irl:{c}": [f"irl_{c}"] for c in cfg.costs}}
    if not dry_run:
        ev.mkdir(exist_ok=True)
    for pol in policies:
        tag = _tag(pol)
        mpc = cfg.mpc_for(pol)
        name, _, scenes = pol.partition("@")
        extra = {"scenes": scenes} if scenes else {}
        if cfg.eval_max_steps != 480:  # in the key only when set, so that default runs keep their caches
            extra["max_steps"] = cfg.eval_max_steps
        r.stage(f"eval_{tag}", {"episodes": cfg.eval_episodes, "seed": cfg.eval_seed, "mpc": asdict(mpc), **extra},
                deps[name] + ["demos"], [ev / f"{tag}.json"],
                lambda pol=pol, tag=tag, mpc=mpc: _evaluate(pol, tag, models, data / "demos", ev, cfg, mpc), episodes=cfg.eval_episodes)
    if "task_frame" in cfg.costs:  # what `./visirl launch` needs beyond the models: the goal, the MPC settings
        from visirl_bringup.live_files import write_live_files

        r.stage("live", {"mpc": asdict(cfg.mpc_for("irl:task_frame"))}, ["irl_task_frame", "demos"],
                [out / "live" / "params.yaml", out / "live" / "goal.npz"],
                lambda: write_live_files(out, "irl:task_frame", cfg.mpc_for("irl:task_frame"), log=log))
    if dry_run:
        would = r.pending_names()
        return {"would_run": [n for n in r.order if n in would], "cached": [n for n in r.order if n not in would]}
    r.execute(pool)
    report = write_report(out, cfg, policies, r.timings, r.wall)
    return report


def _train_airl(cfg: PipelineConfig, acfg, demos: Path, kp_path: Path, models: Path) -> None:
    """The airl stage: `./visirl train airl` with the pipeline's budget, default agent, discriminator, actions."""
    from visirl_learning.actions import ActionConfig
    from visirl_learning.agent_env import panda_setup
    from visirl_learning.airl import train_airl
    from visirl_learning.discriminator import DiscriminatorConfig
    from visirl_learning.tdmpc import TdmpcConfig

    agent_cfg = TdmpcConfig()
    make_env, demo_eps, actions, meta = panda_setup([demos], kp_path, ActionConfig(), acfg.episode_steps,
                                                    cfg.sim_overrides(), progress=False,
                                                    obs_cfg=cfg.airl_observation_config())
    train_airl(make_env, demo_eps, models, acfg, agent_cfg, DiscriminatorConfig(discount=agent_cfg.discount),
               asdict(actions.cfg), meta, resume=True, progress=False)


def _tag(policy: str) -> str:
    """File-name tag of a pipeline policy row: irl:task_frame -> irl_task_frame, irl:task_frame@moved_target ->
    irl_task_frame_moved_target."""
    return policy.replace(":", "_").replace("@", "_")


def _evaluate(policy: str, tag: str, models: Path, demos: Path, ev: Path, cfg: PipelineConfig, mpc) -> None:
    """One evaluation row: `policy` is a policy name, or NAME@SCENES for another scene family."""
    from visirl_bringup.policy_registry import make_policy
    from visirl_bringup.evaluate import frame_strip, run_episodes, summarize, write_gif
    name, _, scenes = policy.partition("@")
    sim = cfg.sim_config().with_scenes(scenes or "default").replace(max_steps=cfg.eval_max_steps)
    if mpc.uses_wrist:
        sim = sim.replace(wrist_camera=True)  # the policy's wrist camera (the cube's yaw, position)
    pol = make_policy(name, models, demos, mpc, sim)
    frames: list = []
    results = run_episodes(pol, range(cfg.eval_seed, cfg.eval_seed + cfg.eval_episodes), sim, frames_of_first=frames)
    summary = summarize(results)
    summary["policy"] = policy
    frame_strip(frames, ev / f"{tag}_frames.png", title=f"{policy}, seed {cfg.eval_seed}")
    write_gif(frames, ev / f"{tag}_rollout.gif")
    (ev / f"{tag}.json").write_text(json.dumps({"summary": summary, "episodes": [r.__dict__ for r in results]},
                                               indent=1))


def write_report(out: Path, cfg: PipelineConfig, policies: list[str], timings: dict, wall: float = 0.0) -> dict:
    from visirl_learning.irl import plot_curves

    rep = out / "report"
    rep.mkdir(exist_ok=True)
    rows = []
    for pol in policies:
        tag = _tag(pol)
        s = json.loads((out / "eval" / f"{tag}.json").read_text())["summary"]
        rows.append((pol, s))
        for suffix in ("_frames.png", "_rollout.gif"):
            if (out / "eval" / f"{tag}{suffix}").exists():
                shutil.copy(out / "eval" / f"{tag}{suffix}", rep / f"{tag}{suffix}")
    curves = [out / "models" / f"irl_{c}.safetensors" for c in cfg.costs] + [out / "models" / "fm.safetensors"]
    plot_curves([c for c in curves if c.exists()], rep / "irl_loss.png")
    for src, name in ((out / "models" / "keypoints_keypoints.png", "keypoints.png"),
                      (out / "models" / "dynamics_loss.png", "dynamics_loss.png"),
                      (out / "models" / "airl_curves.png", "airl_curves.png")):
        if src.exists():
            shutil.copy(src, rep / name)
    table = ["| policy | success | 95 % CI | reached / lifted / over target | gripper to cube, closest (median) "
             "| cube to target (median) | episode steps (mean) |", "|---|---|---|---|---|---|---|"]
    for pol, s in rows:
        st = s.get("stages", {})
        stages = " / ".join(str(st.get(k, "-")) for k in ("reached", "lifted", "over_target"))
        closest = s.get("min_gripper_to_cube_cm_median")
        table.append(f"| {pol} | {s['successes']}/{s['episodes']} ({100 * s['success_rate']:.0f} %) | "
                     f"{100 * s['ci95'][0]:.0f}-{100 * s['ci95'][1]:.0f} % | {stages} | "
                     f"{'-' if closest is None else f'{closest} cm'} | {s['final_distance_cm_median']} cm | "
                     f"{s['episode_steps_mean']} |")
    total = sum(timings.values())
    md = ["# visirl pipeline report", "",
          f"Held-out scenes: seeds {cfg.eval_seed}-{cfg.eval_seed + cfg.eval_episodes - 1}; config: "
          f"`{json.dumps({k: (list(v) if isinstance(v, tuple) else v) for k, v in dataclasses.asdict(cfg).items()})}`",
          "", "Stages: episodes in which the grasp frame came within 3 cm of the small cube (reached), the cube rose "
          "3 cm (lifted), and the cube was above the big cube's footprint, higher than its top (over target).",
          "", *table, "", "![IRL loss](irl_loss.png)", "", "![keypoints](keypoints.png)", "",
          *(["![AIRL / TD-MPC](airl_curves.png)", ""] if (rep / "airl_curves.png").exists() else []),
          *[f"![{p}]({_tag(p)}_frames.png)" for p, _ in rows], "",
          f"Stage times this run (cached stages 0): {json.dumps({k: round(v) for k, v in timings.items()})}, "
          f"total {total:.0f} s of stage time in {wall:.0f} s wall."]
    (rep / "README.md").write_text("\n".join(md) + "\n")
    return {"table": "\n".join(table), "report": str(rep / "README.md"), "seconds": total}


def add_parser(verbs) -> None:
    from visirl_compute.flags import add_config_flags

    p = verbs.add_parser("pipeline", help="the main job: demos -> keypoints -> dynamics -> IRL -> evaluation report",
                         description=__doc__.split("\n\n")[0] + " Re-runs skip finished stages.")
    p.add_argument("--out", type=Path, default=Path("runs/pipeline"), help="output folder (default %(default)s)")
    p.add_argument("--config", type=Path, help="YAML file with PipelineConfig fields (flags override it)")
    p.add_argument("--dry-run", action="store_true",
                   help="list the stages that would run and those that are cached, then stop (nothing is written)")
    from visirl_compute.workers import add_pool_flags

    add_pool_flags(p)
    add_config_flags(p, PipelineConfig)
    p.set_defaults(func=cmd_pipeline)


def cmd_pipeline(args) -> int:
    import yaml

    from visirl_ros.bag import BagError
    from visirl_compute.checkpoint import CheckpointError
    from visirl_compute.flags import config_from_args
    from visirl_compute.configs import from_mapping

    try:
        base = {}
        if args.config:
            base = yaml.safe_load(args.config.read_text()) or {}
        flags = config_from_args(args, PipelineConfig)
        given = {f.name: getattr(flags, f.name) for f in dataclasses.fields(PipelineConfig)
                 if getattr(args, f"PipelineConfig.{f.name}", None) is not None}
        cfg = from_mapping(PipelineConfig, {**base, **given})
        t0 = time.monotonic()
        from visirl_compute.workers import pool_from_args

        from tqdm import tqdm

        if args.dry_run:
            plan = run_pipeline(args.out, cfg, log=lambda _t: None, dry_run=True)
            for name in plan["would_run"]:
                print(f"would run  {name}")
            print(f"pipeline --dry-run: {len(plan['would_run'])} stages would run, {len(plan['cached'])} are cached "
                  f"in {args.out}")
            return 0
        # tqdm.write: the lines go above the stage bar of a parallel run instead of through it
        report = run_pipeline(args.out, cfg, log=lambda t: tqdm.write(t, file=sys.stderr), pool=pool_from_args(args))
    except (ValueError, BagError, CheckpointError, FileExistsError, RuntimeError, OSError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    print(report["table"])
    print(f"pipeline: {time.monotonic() - t0:.0f} s; report {report['report']}")
    return 0
