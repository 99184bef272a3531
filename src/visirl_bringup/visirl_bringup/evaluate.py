"""Closed-loop evaluation of policies on held-out scenes, in process (no rclpy): `./visirl eval`.

Policies see what a real robot has (visirl_planner.policy_interface): camera images (through the keypoint detector),
joint states, the step and the command in force; the privileged poses are used only to score, and by the
scripted expert (the demonstrator) through its own interface (`PrivilegedPolicy`). Learned policies act at
5 Hz and stream a 30 Hz ramp to each new command (as the expert's moving target does). The policies are
built by name in visirl_bringup.policy_registry.

  expert        the scripted expert (phase machine over IK; sees the cube poses)
  bc            behaviour cloning: keypoints + joints -> relative command
  replay        conditioned demo replay: demo commands regressed on the start keypoints, open loop
  irl:<cost>    visual MPC under a cost learned by bi-level IRL; the goal is the relative demonstration
  fm            visual MPC under the feature-matching cost     whose start keypoints are nearest to the scene's

Success is the simulator's predicate (visirl_sim.success: the cube resting on the target, released, for 1 s). Beside it each
episode records how far it got through the task's stages, from the privileged poses: `reached` (the grasp frame
came within REACH_M of the small cube), `lifted` (the cube rose LIFT_M off the ground) and `over_target` (the cube
was above the big cube's footprint, higher than its top), so a 0 % success rate still says where policies fail.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from visirl_sim.config import SimConfig

REACH_M = 0.03  # grasp frame to small-cube centre
LIFT_M = 0.03  # small cube's rise above its resting height


@dataclass
class EpisodeResult:
    seed: int
    success: bool
    steps: int  # control steps (30 Hz)
    final_distance: float  # m, small cube centre to the target's top centre (xy + height)
    reason: str
    plan_ms: list[float] = field(default_factory=list)
    min_gripper_to_cube: float = math.nan  # m, closest the grasp frame came to the small cube's centre
    reached: bool = False
    lifted: bool = False
    over_target: bool = False
    longest_placed_steps: int = 0  # longest run of control steps with the cube placed (visirl_sim.success)
    cube_yaw_deg: float | None = None  # the small cube's yaw at the start (deg)
    cube_xy: list[float] = field(default_factory=list)  # m, the small cube's start position (world frame)
    grasp_yaw_offset_deg: float | None = None  # hand yaw - cube yaw (mod 90 deg) as the fingers closed on it
    target_xy: list[float] = field(default_factory=list)  # m, where the target cube stood (moved-target scenes)
    push: list[float] = field(default_factory=list)  # (control step, dx m, dy m) of the push (pushed-cube scenes)
    tracking: dict = field(default_factory=dict)  # what the policy's tracker did (MpcConfig.track), per object


class StageTracker:
    """How far an episode got: closest approach of the gripper, lift, cube carried over the target."""

    def __init__(self, cfg: SimConfig, target_xy=None):
        self.rest_z = cfg.small_cube_size / 2
        self.top_z = cfg.big_cube_size + cfg.small_cube_size / 2
        self.xy = np.asarray(cfg.big_cube_xy if target_xy is None else target_xy, dtype=float)
        self.half = cfg.big_cube_size / 2
        self.min_dist, self.max_rise, self.over = math.inf, 0.0, False
        self.cube_yaw: float | None = None
        self.cube_xy: list[float] = []
        self.grasp_yaw: float | None = None

    def update(self, gripper: np.ndarray, cube: np.ndarray, finger_opening: float | None = None) -> None:
        """One step's grasp-frame and small-cube poses (m, world frame; position (3,) or pose (7,) with a
        quaternion x y z w) and finger opening (m). With poses and the opening it also records the cube's first
        yaw and how square the fingers met it: the hand's yaw minus the cube's (mod 90 deg) at the first step
        the fingers closed below 6 cm within REACH_M of it."""
        gripper, cube = np.asarray(gripper, dtype=float), np.asarray(cube, dtype=float)
        dist = float(np.linalg.norm(gripper[:3] - cube[:3]))
        if len(cube) >= 7 and self.cube_yaw is None:
            self.cube_yaw = _yaw(cube[3:7])
        if not self.cube_xy:
            self.cube_xy = [round(float(cube[0]), 4), round(float(cube[1]), 4)]
        if (len(gripper) >= 7 and len(cube) >= 7 and finger_opening is not None and self.grasp_yaw is None
                and finger_opening < 0.06 and dist <= REACH_M):
            self.grasp_yaw = float((_yaw(gripper[3:7]) - _yaw(cube[3:7]) + math.pi / 4) % (math.pi / 2) - math.pi / 4)
        self.min_dist = min(self.min_dist, dist)
        self.max_rise = max(self.max_rise, float(cube[2] - self.rest_z))
        self.over |= bool(np.all(np.abs(cube[:2] - self.xy) <= self.half) and cube[2] >= self.top_z - 0.005)

    def fields(self) -> dict:
        deg = lambda a: None if a is None else round(math.degrees(a), 2)  # noqa: E731
        return {"min_gripper_to_cube": round(self.min_dist, 4), "reached": self.min_dist <= REACH_M,
                "lifted": self.max_rise >= LIFT_M, "over_target": self.over,
                "cube_yaw_deg": deg(self.cube_yaw), "grasp_yaw_offset_deg": deg(self.grasp_yaw),
                "cube_xy": list(self.cube_xy)}


def _yaw(quat) -> float:
    """rad: heading of a pose's x axis in the ground plane, from its quaternion (x, y, z, w)."""
    x, y, z, w = quat
    return math.atan2(2 * (x * y + w * z), 1 - 2 * (y * y + z * z))


def cube_to_target(cube: np.ndarray, cfg: SimConfig, target_xy=None) -> float:
    """m, from the small cube's centre (world frame) to where it rests when placed on the target (at target_xy,
    default the config's big_cube_xy)."""
    xy = cfg.big_cube_xy if target_xy is None else target_xy
    top = np.array([*xy, cfg.big_cube_size + cfg.small_cube_size / 2])
    return float(np.linalg.norm(np.asarray(cube)[:3] - top))


def sim_for(policy, sim: SimConfig) -> SimConfig:
    """The scenes as `policy` must see them: with the depth image where it decides from 3D keypoints
    (KeypointPolicy.needs_depth)."""
    if getattr(policy, "needs_depth", False) and not sim.render_depth:
        return sim.replace(render_depth=True)
    return sim


def run_episodes(policy, seeds, sim: SimConfig, recorder=None, frames_of_first: list | None = None,
                 progress: bool = True, env=None) -> list[EpisodeResult]:
    """One closed-loop episode per seed; `recorder(env, obs, outcome, command, episode_index)` sees every
    control step (for bags): first the initial observation (command None), then each step's observation with the
    command that produced it (the answer to the step before); `frames_of_first` collects the first episode's
    camera frames (figures, GIF). The policy sees the observations only (visirl_planner.policy_interface); `env`: an
    environment to use instead of a new PandaPickPlaceEnv(sim) (left open)."""
    import contextlib

    from tqdm import tqdm

    from visirl_planner.policy_interface import PrivilegedPolicy
    from visirl_sim.panda_env import Outcome, PandaPickPlaceEnv

    results = []
    sim = sim_for(policy, sim)
    if env is not None and sim.render_depth and not env.config.render_depth:
        raise ValueError(f"{policy.name} decides from 3D keypoints: its environment must render depth")
    with (PandaPickPlaceEnv(sim) if env is None else contextlib.nullcontext(env)) as env:
        for i, seed in enumerate(tqdm(list(seeds), desc=f"eval {policy.name}", unit="ep", disable=not progress)):
            obs = env.reset(int(seed))
            if isinstance(policy, PrivilegedPolicy):
                policy.reset_privileged(obs, env.privileged(), env.seed)
            else:
                policy.reset(obs)
            stages = StageTracker(env.config, env.big_cube_xy)

            def track(p, stages=stages) -> None:
                stages.update(p.gripper_pose, p.small_cube_pose, p.finger_opening)

            track(env.privileged())
            outcome = None
            if recorder is not None:
                recorder(env, obs, Outcome(False, False, ""), None, i)
            while True:
                cmd = policy.act(obs)
                obs, outcome = env.step(cmd, render="lazy")  # rendered when the policy (or a recorder) looks
                track(env.privileged())
                if recorder is not None:
                    recorder(env, obs, outcome, env.last_command, i)
                if frames_of_first is not None and i == 0:
                    frames_of_first.append(obs.rgb.copy())
                if outcome.done:
                    break
            scene = env.privileged()
            results.append(EpisodeResult(int(seed), bool(outcome.success), env.step_count,
                                         cube_to_target(scene.small_cube_pose, sim, env.big_cube_xy),
                                         outcome.reason, list(getattr(policy, "plan_ms", [])),
                                         longest_placed_steps=int(env.longest_placed_steps),
                                         target_xy=[round(float(v), 4) for v in env.big_cube_xy],
                                         push=[round(float(v), 4) for v in scene.push],
                                         tracking=getattr(policy, "episode_stats", dict)(), **stages.fields()))
    return results


class EvalWorker:
    """One worker of an evaluation (visirl_compute.workers.WorkerPool): the policy and the simulator are built
    once, `episode(index, seed)` runs one closed-loop episode (as `run_episodes` does) and returns its result,
    the first episode's frames when asked, and the index entry of its bag with `record`."""

    def __init__(self, policy, models, demos, mpc_cfg, sim: SimConfig, prior_only: bool = False,
                 record=None, first_seed: int = 0, built=None, planner: dict | None = None):
        from visirl_bringup.policy_registry import make_policy
        from visirl_sim.panda_env import PandaPickPlaceEnv

        if built is not None:
            self.policy = built
        elif callable(policy):  # a factory (picklable), for policies that are not in a models folder
            self.policy = policy()
        else:
            self.policy = make_policy(policy, models, demos, mpc_cfg, sim, prior_only=prior_only, planner=planner)
        policy = self.policy.name
        sim = sim_for(self.policy, sim)
        self.sim, self.env = sim, PandaPickPlaceEnv(sim)
        self.bags = None
        if record is not None:
            from visirl_bringup.bags import EpisodeBags

            self.bags = EpisodeBags(record, policy, sim, first_seed)

    def episode(self, index: int, seed: int, frames: bool = False):
        shown: list | None = [] if frames else None
        bags = self.bags
        if bags is not None:  # what a worker that died left of this episode's bag
            import shutil

            shutil.rmtree(bags.out / f"eval_{index:03d}", ignore_errors=True)
        recorder = None if bags is None else (lambda env, obs, out, cmd, _i: bags(env, obs, out, cmd, index))
        [result] = run_episodes(self.policy, [seed], self.sim, recorder=recorder, frames_of_first=shown,
                                progress=False, env=self.env)
        entry = None
        if bags is not None:
            bags.close_episode()
            entry = bags.index["episodes"].pop()
        return result, shown, entry

    def close(self) -> None:
        self.env.close()


def evaluate(policy, models, demos, mpc_cfg, sim: SimConfig, seeds, pool=None, record=None,
             frames: bool = False, prior_only: bool = False, built=None, progress: bool = True,
             on_result=None, planner: dict | None = None):
    """Closed-loop results of `policy` (a name, or a picklable factory of the policy) on `seeds`, in seed
    order, spread over the workers of `pool`
    (visirl_compute.workers.PoolConfig; default one, in this process). Returns (results, the first episode's
    frames or None, bag index entries or None); with `record` the bags and DIR/episodes.yaml are written.
    Every episode is the same whichever worker runs it: the scene comes from its seed alone and the policy is
    reset per episode. `built`: the policy already made (used when the pool runs in this process).
    `on_result(index, result, pool)`: sees each episode as it arrives (with the WorkerPool)."""
    from visirl_compute.workers import PoolConfig, WorkerPool

    pool = pool or PoolConfig(workers=1)
    seeds = [int(s) for s in seeds]
    first = seeds[0] if seeds else 0
    args = (policy, models, demos, mpc_cfg, sim, prior_only, record, first, built if pool.local else None, planner)
    name = getattr(policy, "name", None) or getattr(getattr(policy, "func", None), "__name__", str(policy))
    with WorkerPool(EvalWorker, args, pool, desc=f"eval {name}", progress=progress) as workers:
        seen = None if on_result is None else (lambda i, r: on_result(i, r[0], workers))
        out = workers.map("episode", [(i, s, frames and i == 0) for i, s in enumerate(seeds)], on_result=seen)
    results = [r for r, _f, _e in out]
    shown = out[0][1] if out and frames else None
    entries = [e for _r, _f, e in out] if record is not None else None
    if record is not None:
        from visirl_bringup.bags import eval_index
        from visirl_sim.record import write_episodes_index

        write_episodes_index(record, eval_index(policy if isinstance(policy, str) else name, sim, first, entries))
    return results, shown, entries


def summarize(results: list[EpisodeResult]) -> dict:
    from visirl_compute.stats import wilson_interval

    n, ok = len(results), sum(r.success for r in results)
    lo, hi = wilson_interval(ok, n)
    plan = [t for r in results for t in r.plan_ms]
    reasons: dict[str, int] = {}
    for r in results:
        if not r.success:
            reasons[r.reason] = reasons.get(r.reason, 0) + 1
    from visirl_sim.success import LOOSE_HOLD_STEPS

    loose = sum(r.longest_placed_steps >= LOOSE_HOLD_STEPS for r in results)
    return {"episodes": n, "successes": ok, "success_rate": ok / n if n else math.nan,
            "successes_5_step_predicate": loose,
            "ci95": [round(lo, 3), round(hi, 3)],
            "final_distance_cm_mean": round(100 * float(np.mean([r.final_distance for r in results])), 2),
            "final_distance_cm_median": round(100 * float(np.median([r.final_distance for r in results])), 2),
            "episode_steps_mean": round(float(np.mean([r.steps for r in results])), 1),
            "plan_ms_median": round(float(np.median(plan)), 2) if plan else None,
            "plan_ms_p95": round(float(np.percentile(plan, 95)), 2) if plan else None,
            "stages": {k: sum(bool(getattr(r, k)) for r in results) for k in ("reached", "lifted", "over_target")},
            "min_gripper_to_cube_cm_median": round(100 * float(np.median([r.min_gripper_to_cube for r in results])),
                                                   2),
            "failures": reasons, **_yaw_summary(results), **_base_distance_summary(results), **_tracking_summary(results)}


YAW_BINS_DEG = (0.0, 15.0, 30.0, 45.01)
"""Bins of the cube's initial |yaw| (deg) that success is split by."""


def _yaw_summary(results: list[EpisodeResult]) -> dict:
    """Success split by the cube's initial |yaw|, and how square the fingers met it (median |offset|)."""
    out: dict = {}
    yaws = [r for r in results if r.cube_yaw_deg is not None]
    if yaws:
        split = {}
        for lo, hi in zip(YAW_BINS_DEG[:-1], YAW_BINS_DEG[1:]):
            inside = [r for r in yaws if lo <= abs(r.cube_yaw_deg) < hi]
            split[f"{lo:.0f}-{min(hi, 45):.0f} deg"] = f"{sum(r.success for r in inside)}/{len(inside)}"
        out["success_by_cube_yaw"] = split
    offsets = [abs(r.grasp_yaw_offset_deg) for r in results if r.grasp_yaw_offset_deg is not None]
    if offsets:
        out["grasp_yaw_offset_deg_median"] = round(float(np.median(offsets)), 1)
        out["grasp_yaw_offset_deg_p90"] = round(float(np.percentile(offsets, 90)), 1)
    return out


BASE_BINS_M = (0.0, 0.45, 0.6, math.inf)
"""Bins of the cube's start distance from the robot's base (m, in the ground plane) that success is split by: the
cubes nearest the base (a third of the scenes) are those the learned agents miss most."""


def _base_distance_summary(results: list[EpisodeResult]) -> dict:
    """Success split by the cube's start distance from the robot's base."""
    known = [r for r in results if len(r.cube_xy) == 2]
    if not known:
        return {}
    split = {}
    for lo, hi in zip(BASE_BINS_M[:-1], BASE_BINS_M[1:]):
        inside = [r for r in known if lo <= math.hypot(*r.cube_xy) < hi]
        label = f">= {lo:.2f} m" if math.isinf(hi) else f"{lo:.2f}-{hi:.2f} m"
        split[label] = f"{sum(r.success for r in inside)}/{len(inside)}"
    return {"success_by_cube_distance_from_base": split}


def _tracking_summary(results: list[EpisodeResult]) -> dict:
    """The trackers' counts summed over the episodes (MpcConfig.track), per object."""
    total: dict = {}
    for r in results:
        for obj, counts in (r.tracking or {}).items():
            if not isinstance(counts, dict):  # a plain count (reapproaches)
                total[obj] = total.get(obj, 0) + int(counts)
                continue
            mine = total.setdefault(obj, {})
            for k, v in counts.items():
                mine[k] = mine.get(k, 0) + int(v)
    return {"tracking": total} if total else {}


def frame_strip(frames: list[np.ndarray], path, count: int = 8, title: str = "") -> None:
    """The paper's Fig. 2(a)-(k): frames of one test episode at evenly spaced timesteps."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    idx = np.linspace(0, len(frames) - 1, count).astype(int)
    fig, axes = plt.subplots(1, count, figsize=(1.6 * count, 2.0), dpi=120)
    for ax, i in zip(np.atleast_1d(axes), idx):
        ax.imshow(frames[i])
        ax.set_title(f"t={i / 30:.1f}s", fontsize=7)
        ax.axis("off")
    if title:
        fig.suptitle(title, fontsize=8)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def write_gif(frames: list[np.ndarray], path, every: int = 3, scale: int = 3) -> None:
    from PIL import Image

    imgs = [Image.fromarray(f).resize((f.shape[1] * scale, f.shape[0] * scale), Image.NEAREST)
            for f in frames[::every]]
    imgs[0].save(path, save_all=True, append_images=imgs[1:], duration=int(1000 * every / 30), loop=0)
