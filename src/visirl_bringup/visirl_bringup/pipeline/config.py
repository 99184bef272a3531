"""The main job's settings: PipelineConfig, and the configs of the stage packages it makes (SimConfig,
KeypointConfig, AirlConfig, ObservationConfig, MpcConfig) from its fields."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from visirl_learning.config import IMAGE_COSTS, POINTS_COSTS


@dataclass(frozen=True)
class PipelineConfig:
    """The main job's settings."""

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
    costs: tuple[str, ...] = ("task_frame", "keypoint_frame")
    """IRL cost parameterisations on the image keypoints to learn (each one more IRL stage and evaluation;
    IMAGE_COSTS lists all). The paper's weighted, time_dependent and rbf on image keypoints place no scene (0/100,
    docs/benchmarks.md#heldout-success): the default learns them on 3D keypoints instead (`points_costs`)."""
    points_costs: tuple[str, ...] = POINTS_COSTS
    """The paper's three parameterisations on 3D keypoints (points_frame = rbf, points_frame_weighted,
    points_frame_time_dependent; docs/methods.md#points-frame-the-papers-costs-on-3d-keypoints), each one IRL stage
    and evaluation of the points chain: its own recordings with the RGB-D camera of `points_sim` (OUT/points/data),
    its own detector and a dynamics of the 3D keypoints under end-effector actions (OUT/points/models). ()
    for no points chain."""
    points_sim: tuple[str, ...] = ("render_depth=true", "camera_eye=[1.0,0.0,0.95]", "camera_target=[0.48,0.0,0.1]",
                                   "camera_fov_deg=46.0")
    """SimConfig fields (FIELD=VALUE) of the points chain's recordings and evaluations: the depth image, and a
    camera near enough that a keypoint's depth locates the cube to ~0.5 cm (docs/benchmarks.md#dynamics-3d)."""
    points_expert: tuple[str, ...] = ("action_space=cartesian", "joint_offset_std=0", "joint_noise_std=0",
                                      "action_noise_std=0.3")
    """ExpertConfig fields (FIELD=VALUE) of the points chain's exploration over the collect defaults: the expert
    acts in the end-effector action space the dynamics learns, with correlated action noise (joint-space
    exploration does not cover it)."""
    points_dynamics_iterations: int = 4000
    """Steps of the points chain's dynamics model."""
    points_irl_iterations: int = 1000
    """Outer IRL iterations per points cost (each plans the controller's 8-step windows: ~0.35 s per iteration)."""
    points_irl: tuple[str, ...] = ("outer_lr=0.01",)
    """Further IrlConfig fields (FIELD=VALUE) of the points costs' IRL; its inner problem is the run-time MPC's
    (`points_frame_mpc`: horizon, Adam iterations, step size and its decay)."""
    points_eval_scenes: tuple[str, ...] = ("moved_target",)
    """Further scene families each points cost is also evaluated on (rows of their own)."""
    task_frame_calibration: tuple[str, ...] = ("heldout_demos",)
    """Data folders (of this pipeline: heldout_demos, explore) whose grasps and releases calibrate task_frame's
    cube and target locators beside the 20 demos; () for the demos alone. The exploration episodes' grasp and
    release points lie several cm off their cubes, so they are not the default (docs/methods.md)."""
    task_frame_mpc: tuple[str, ...] = ("iterations=30", "lr=0.02", "max_finger_step=0.08", "track=true",
                                       "wrist_position=true", "grasp_yaw_weight=0.01")
    """MpcConfig fields (FIELD=VALUE) of the task_frame policy's evaluation: it tracks a grasp-frame path and
    needs a larger planner budget than the other costs' default; a finger step of 0.08 m lets it close in one
    step as the demonstrator did, instead of half-closing the fingers ahead of the grasp. track, wrist_position
    and grasp_yaw_weight: it sees at every decision (docs/methods.md#seeing-at-every-step; the measurements:
    docs/experiments/2026-12-16-seeing.md)."""
    keypoint_frame_mpc: tuple[str, ...] = ("iterations=10", "lr=0.02", "max_finger_step=0.08", "horizon=4",
                                           "wrist_yaw=true")
    """MpcConfig fields (FIELD=VALUE) of the keypoint_frame policy's evaluation (visual MPC through the learned
    dynamics): a short horizon keeps the plan where one-step predictions hold; wrist_yaw: the fingers close
    square to the cube seen in the wrist image; 10 Adam iterations place as many as 30 at a third of the plan
    time (the measurements: docs/experiments/2026-12-16-keypoint-mpc.md, 2026-12-17-keypoint-posture.md)."""
    points_frame_mpc: tuple[str, ...] = ("horizon=8", "iterations=8", "lr=0.1")
    """MpcConfig fields (FIELD=VALUE) of the points_frame policies (end-effector actions in [-1, 1], so a larger
    step than the joint-space default; progress instead of gates and holds). The same horizon, iterations and lr
    are what their IRL plans with (inner_horizon, inner_steps, inner_lr)."""
    irl_iterations: int = 2000
    """Outer IRL iterations per cost (the paper's 5000 is `train irl`'s default; 2000 fits the time budget)."""
    fm_iterations: int = 20
    """Feature-matching projection iterations."""
    bc_iterations: int = 3000
    """Behaviour-cloning steps."""
    airl_minutes: float = 4.0
    """Wall-clock budget (min) of the AIRL / TD-MPC stage (`train airl --minutes`): 4 is a short run inside the
    Q warm-up, whose planner the gate leaves to its prior; longer runs learn more (0: no airl stage)."""
    airl: tuple[str, ...] = ()
    """Further AirlConfig fields (FIELD=VALUE) of the airl stage, e.g. eval_episodes=5 seed_steps=500."""
    airl_observation: tuple[str, ...] = ()
    """ObservationConfig fields (FIELD=VALUE) of the airl agent over its defaults (relative features, mirrored
    demos), e.g. `cube=false keypoints=true joints=true mirror=false` (raw features: the cube locator needs at
    least 3 demonstrated scenes)."""
    eval_episodes: int = 30
    """Scenes per row of the report's baselines and other policies (the headline rows: `headline_episodes`)."""
    eval_seed: int = 70000
    """First scene of the report's evaluations: 70000.. are the report's scenes, kept out of development (tune on
    20000.. with `./visirl eval`; docs/benchmarks.md#seeds). Every row meets the same scenes."""
    headline_policies: tuple[str, ...] = ("irl:task_frame", "irl:points_frame_weighted", "airl")
    """The report's headline rows: these policies, their further scene families and airl's prior, are evaluated
    on `headline_episodes` scenes each."""
    headline_episodes: int = 100
    """Scenes per headline row."""
    ablation_cost: str = "points_frame_weighted"
    """The learned cost whose parts the report's ablation table replaces one at a time, on the same scenes
    (`./visirl bench ablate`: psi untrained, no-change dynamics, shuffled actions, keypoint terms off); "" for
    none. No table either where costs and points_costs do not learn it."""
    ablation_episodes: int = 30
    """Scenes per ablation row (from eval_seed, the headline row's first scenes)."""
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
        if min(self.demos, self.explore_episodes, self.eval_episodes, self.eval_max_steps, self.headline_episodes,
               self.ablation_episodes) < 1 or self.heldout_demos < 0:
            raise ValueError("PipelineConfig: demos, explore_episodes, eval_episodes, eval_max_steps, "
                             "headline_episodes, ablation_episodes >= 1, heldout_demos >= 0")
        if self.ablation_cost and self.ablation_cost not in (*IMAGE_COSTS, *POINTS_COSTS):
            raise ValueError(f"PipelineConfig.ablation_cost: unknown cost {self.ablation_cost!r}; \"\" for no "
                             "ablation table")
        unknown = [c for c in self.costs if c not in IMAGE_COSTS]
        if unknown:
            hint = " (costs on 3D keypoints go in points_costs)" if set(unknown) <= set(POINTS_COSTS) else ""
            raise ValueError(f"PipelineConfig.costs: unknown cost(s) {', '.join(unknown)} "
                             f"(known: {', '.join(IMAGE_COSTS)}){hint}")
        unknown = [c for c in self.points_costs if c not in POINTS_COSTS]
        if unknown:
            raise ValueError(f"PipelineConfig.points_costs: unknown cost(s) {', '.join(unknown)} "
                             f"(known: {', '.join(POINTS_COSTS)})")
        bad = sorted(set(self.points_eval_scenes) - set(SCENES) | ({"default"} & set(self.points_eval_scenes)))
        if bad:
            raise ValueError(f"PipelineConfig: points_eval_scenes: unknown or default {', '.join(bad)}")
        if min(self.points_dynamics_iterations, self.points_irl_iterations) < 1:
            raise ValueError("PipelineConfig: points_dynamics_iterations and points_irl_iterations must be >= 1")
        self.points_sim_config()  # FIELD=VALUE pairs that SimConfig accepts, with a depth image
        self.points_expert_fields()
        self.points_irl_config("points_frame")
        self.mpc_for("irl:task_frame")  # FIELD=VALUE pairs that MpcConfig accepts
        self.mpc_for("irl:keypoint_frame")
        self.mpc_for("irl:points_frame")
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
        from visirl_compute.configs import from_mapping
        from visirl_learning.agent_env import ObservationConfig

        return from_mapping(ObservationConfig, _assignments(self.airl_observation, "airl_observation", set()))

    def airl_config(self):
        """The AirlConfig of the airl stage: `airl` over the defaults, the budget and seed from this config."""
        from visirl_compute.configs import from_mapping
        from visirl_learning.config import AirlConfig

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

    def points_sim_overrides(self) -> dict:
        """The SimConfig fields of the points chain beyond the image size (`points_sim`)."""
        return _assignments(self.points_sim, "points_sim", {"image_size", "camera_views"})

    def points_sim_config(self):
        """The SimConfig of the points chain's recordings and evaluations (ValueError without a depth image)."""
        from visirl_sim.config import SimConfig

        sim = SimConfig.from_mapping({**self.points_sim_overrides(), "image_size": self.image_size})
        if self.points_costs and not sim.render_depth:
            raise ValueError("PipelineConfig.points_sim: the points chain needs render_depth=true (3D keypoints)")
        return sim

    def points_expert_fields(self) -> dict:
        """The points chain exploration's ExpertConfig fields (over COLLECT_EXPERT), typed."""
        from visirl_sim.record import typed_expert_fields

        return typed_expert_fields(_assignments(self.points_expert, "points_expert", {"seed"}))

    def points_irl_config(self, cost: str):
        """The IrlConfig of a points cost: the run-time MPC's horizon, iterations and lr as the inner problem,
        `points_irl` for the rest."""
        from visirl_compute.configs import from_mapping
        from visirl_learning.config import IrlConfig

        mpc = self.mpc_for(f"irl:{cost}")
        inner = {"inner_horizon": mpc.horizon, "inner_steps": mpc.iterations, "inner_lr": mpc.lr,
                 "inner_optimizer": "adam", "inner_lr_decay": mpc.lr_decay}
        extra = _assignments(self.points_irl, "points_irl", {"cost", "iterations", "threads", "seed", *inner})
        return from_mapping(IrlConfig, {**extra, **inner, "cost": cost, "iterations": self.points_irl_iterations,
                                        "threads": 1, "seed": self.seed})

    def keypoint_config(self):
        """The detector's KeypointConfig: K, image size and views from their fields, `keypoint_model` for the rest."""
        from visirl_compute.configs import from_mapping
        from visirl_perception.config import KeypointConfig

        extra = _assignments(self.keypoint_model, "keypoint_model", {"num_keypoints", "image_size", "views"})
        return from_mapping(KeypointConfig, {**extra, "num_keypoints": self.num_keypoints,
                                             "image_size": self.image_size, "views": self.camera_views})

    def points_keypoint_config(self):
        """The points chain's KeypointConfig: the detector's settings on its one RGB-D camera (K per view)."""
        from dataclasses import replace

        return replace(self.keypoint_config(), views=1, num_keypoints=self.num_keypoints // self.camera_views)

    def ablated_cost(self) -> str:
        """The ablation table's cost: ablation_cost where this pipeline learns it, else "" (no table)."""
        return self.ablation_cost if self.ablation_cost in (*self.costs, *self.points_costs) else ""

    def episodes_for(self, policy: str) -> int:
        """Scenes of a report row: headline_episodes for the headline policies (NAME@SCENES and NAME#prior
        too), eval_episodes for the others."""
        from visirl_bringup.chains import row_parts

        name = row_parts(policy)[0]
        return self.headline_episodes if name in self.headline_policies else self.eval_episodes

    def mpc_for(self, policy: str):
        """The MpcConfig a policy is evaluated with."""
        from visirl_compute.configs import from_mapping, parse_assignments
        from visirl_planner.config import MpcConfig

        name = policy.partition("@")[0]
        if name.startswith("irl:keypoint_frame"):  # and its weighted / time_dependent parameterisations
            return from_mapping(MpcConfig, parse_assignments(self.keypoint_frame_mpc,
                                                             "PipelineConfig.keypoint_frame_mpc"))
        if name.startswith("irl:points_frame"):
            return from_mapping(MpcConfig, parse_assignments(self.points_frame_mpc, "PipelineConfig.points_frame_mpc"))
        if name != "irl:task_frame":
            return MpcConfig()
        return from_mapping(MpcConfig, parse_assignments(self.task_frame_mpc, "PipelineConfig.task_frame_mpc"))


CONFIG_DIR = Path(__file__).resolve().parents[2] / "config"
"""The package's parameter files (pipeline.yaml, pipeline_two_views.yaml, pipeline_smoke.yaml, ...)."""


def load_pipeline_config(path: str | Path, **override) -> PipelineConfig:
    """A PipelineConfig from a YAML file of its fields (the others keep their defaults), `override` on top."""
    import yaml

    from visirl_compute.configs import from_mapping

    return from_mapping(PipelineConfig, {**(yaml.safe_load(Path(path).read_text()) or {}), **override})


def _assignments(items, field: str, own: set[str]) -> dict:
    """A PipelineConfig FIELD=VALUE list as a dict; ValueError for fields that PipelineConfig sets itself."""
    from visirl_compute.configs import parse_assignments

    extra = parse_assignments(items, f"PipelineConfig.{field}")
    bad = sorted(own & set(extra))
    if bad:
        raise ValueError(f"PipelineConfig.{field}: set {', '.join(bad)} by its own field")
    return extra
