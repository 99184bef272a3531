"""`./visirl bench sim`: simulator speed, expert success, demo recording rate, and panda-gym beside it.

All figures are measured in this one run on this machine (medians of repeats where it says so).
"""

from __future__ import annotations

import json
import statistics
import sys
import tempfile
import time
from pathlib import Path


def _median_rate(fn, count: int, repeats: int = 3) -> float:
    """Median over `repeats` of count / seconds for fn(count)."""
    rates = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn(count)
        rates.append(count / (time.perf_counter() - t0))
    return statistics.median(rates)


def run_expert_episode(env, expert, seed: int, render: bool) -> tuple[bool, int]:
    """One in-process episode of the expert; (success, control steps)."""
    obs = env.reset(seed)
    pv = env.privileged()
    expert.reset(obs.joint_position, pv.small_cube_pose, pv.big_cube_pose, seed)
    while True:
        obs, outcome = env.step(expert.act(obs.joint_position), render=render)
        if outcome.done or expert.done:
            return bool(outcome.success or (expert.done and env.is_success())), env.step_count


def bench_ours(image_size: int, seeds: int, episodes: int) -> dict:
    from visirl_sim.config import SimConfig
    from visirl_sim.expert import ScriptedExpert
    from visirl_sim.panda_env import PandaPickPlaceEnv
    from visirl_compute.memory import current_rss_mb
    from visirl_compute.stats import wilson_interval

    out: dict = {}
    cfg = SimConfig(image_size=image_size)
    env = PandaPickPlaceEnv(cfg)
    env.reset(0)
    out["rss_scene_mb"] = round(current_rss_mb(), 1)
    out["physics_steps_per_s"] = round(_median_rate(lambda n: [env.client.stepSimulation() for _ in range(n)], 3000))
    frames = {}
    for size in sorted({64, 96, 128, image_size}):
        e = PandaPickPlaceEnv(cfg.replace(image_size=size))
        e.reset(0)
        frames[size] = round(_median_rate(lambda n: [e.render() for _ in range(n)], 100))
        e.close()
    out["render_frames_per_s"] = frames
    expert = ScriptedExpert(cfg)
    # Episode with the camera rendered at every 30 Hz control step (expert IK included).
    steps, t0 = 0, time.perf_counter()
    for seed in range(episodes):
        steps += run_expert_episode(env, expert, 10_000 + seed, render=True)[1]
    wall = time.perf_counter() - t0
    out["episode_real_time_factor"] = round(steps / cfg.control_hz / wall, 1)
    out["episode_steps_per_s"] = round(steps / wall)
    out["episode_seconds"] = round(wall / episodes, 3)
    # The simulator alone: the same kind of episode replayed from recorded commands (no IK in the loop).
    commands = []
    obs = env.reset(10_000)
    pv = env.privileged()
    expert.reset(obs.joint_position, pv.small_cube_pose, pv.big_cube_pose, 10_000)
    while not expert.done:
        commands.append(expert.act(obs.joint_position))
        obs, _ = env.step(commands[-1], render=False)
    t0 = time.perf_counter()
    for _ in range(3):
        env.reset(10_000)
        for cmd in commands:
            env.step(cmd, render=True)
    wall = time.perf_counter() - t0
    out["sim_only_real_time_factor"] = round(3 * len(commands) / cfg.control_hz / wall, 1)
    # Expert success over many random scenes (no rendering: it does not change the physics).
    ok = 0
    t0 = time.perf_counter()
    for seed in range(seeds):
        ok += run_expert_episode(env, expert, 20_000 + seed, render=False)[0]
    lo, hi = wilson_interval(ok, seeds)
    out["expert_success"] = {"successes": ok, "episodes": seeds, "rate": ok / seeds, "ci95": [round(lo, 3), round(hi, 3)],
                             "seconds": round(time.perf_counter() - t0, 1)}
    out["rss_running_mb"] = round(current_rss_mb(), 1)
    env.close()
    return out


def bench_recording(image_size: int, demos: int) -> dict:
    from visirl_sim.record import record_episodes

    with tempfile.TemporaryDirectory(prefix="visirl-bench-") as tmp:
        t0 = time.perf_counter()
        records = record_episodes(Path(tmp) / "demos", demos, 30_000, image_size, "demo", progress=False)
        wall = time.perf_counter() - t0
        size = sum(f.stat().st_size for f in (Path(tmp) / "demos").rglob("*") if f.is_file())
    steps = sum(r.steps for r in records)
    return {"demos": demos, "seconds": round(wall, 1), "demos_per_minute": round(60 * demos / wall, 1),
            "graph_real_time_factor": round(steps / 30 / wall, 1), "mib_per_demo": round(size / demos / 2**20, 2)}


def bench_panda_gym(image_size: int, episodes: int) -> dict:
    """panda-gym's PandaPickAndPlace-v3 (25 Hz control), random actions, an rgb frame every control step."""
    import gymnasium as gym
    import panda_gym  # noqa: F401  (registers the environments)

    from visirl_sim._quiet import quiet_c_output
    from visirl_compute.memory import current_rss_mb

    with quiet_c_output():
        env = gym.make("PandaPickAndPlace-v3", render_mode="rgb_array", render_width=image_size,
                       render_height=image_size)
        env.reset(seed=0)
    sim = env.unwrapped.sim
    out = {"version": panda_gym.__version__, "control_hz": round(1 / sim.dt, 1)}
    out["physics_steps_per_s"] = round(_median_rate(lambda n: [sim.physics_client.stepSimulation() for _ in range(n)],
                                                     3000))
    out["render_frames_per_s"] = {image_size: round(_median_rate(lambda n: [env.render() for _ in range(n)], 30))}
    steps, t0 = 0, time.perf_counter()
    for ep in range(episodes):
        env.reset(seed=ep)
        done = False
        while not done:
            _obs, _r, term, trunc, _ = env.step(env.action_space.sample())
            env.render()
            steps += 1
            done = term or trunc
    wall = time.perf_counter() - t0
    out["episode_real_time_factor"] = round(steps * sim.dt / wall, 2)
    out["episode_steps_per_s"] = round(steps / wall)
    out["rss_running_mb"] = round(current_rss_mb(), 1)
    env.close()
    return out


def add_bench_parser(bench_verbs) -> None:
    p = bench_verbs.add_parser("sim", help="simulator speed, expert success, recording rate, panda-gym reference",
                               description="Measure physics steps/s, rendered frames/s, the real-time factor of an "
                                           "episode with the camera at 30 Hz, the expert's success rate on many "
                                           "random scenes, demonstrations recorded per minute through the ROS graph, "
                                           "RSS; and the same episode figures for panda-gym's PandaPickAndPlace-v3.")
    p.add_argument("--image-size", type=int, default=64, help="camera size in px (default %(default)s)")
    p.add_argument("--seeds", type=int, default=100, help="random scenes for the expert success rate")
    p.add_argument("--episodes", type=int, default=10, help="episodes for the real-time factor")
    p.add_argument("--demos", type=int, default=5, help="demonstrations recorded through the graph")
    p.add_argument("--no-panda-gym", action="store_true", help="skip the panda-gym reference")
    p.add_argument("--json", type=Path, help="also write the figures to this JSON file")
    p.set_defaults(func=cmd_bench_sim)


def cmd_bench_sim(args) -> int:
    import platform

    t0 = time.perf_counter()
    result = {"machine": f"{platform.machine()}, {__import__('os').cpu_count()} cores, {platform.python_version()}",
              "image_size": args.image_size}
    print(f"bench sim on {result['machine']} (camera {args.image_size}x{args.image_size})", file=sys.stderr)
    result["visirl"] = bench_ours(args.image_size, args.seeds, args.episodes)
    result["recording"] = bench_recording(args.image_size, args.demos)
    if not args.no_panda_gym:
        result["panda_gym"] = bench_panda_gym(args.image_size, 3)
    result["seconds"] = round(time.perf_counter() - t0, 1)
    print(format_report(result))
    if args.json:
        args.json.write_text(json.dumps(result, indent=2))
    return 0


def format_report(r: dict) -> str:
    v, rec, pg = r["visirl"], r["recording"], r.get("panda_gym")
    es = v["expert_success"]
    size = r["image_size"]
    rows = [
        ("physics steps/s (240 Hz)", f"{v['physics_steps_per_s']:,}", f"{pg['physics_steps_per_s']:,} (500 Hz)" if pg else "-"),
        *[(f"rendered frames/s at {s}px", f"{fps}", f"{pg['render_frames_per_s'][size]}" if pg and s == size else "")
          for s, fps in v["render_frames_per_s"].items()],
        ("episode steps/s, camera every step", f"{v['episode_steps_per_s']}", f"{pg['episode_steps_per_s']}" if pg else "-"),
        ("episode real-time factor, camera every step", f"{v['episode_real_time_factor']} (30 Hz)",
         f"{pg['episode_real_time_factor']} ({pg['control_hz']:g} Hz)" if pg else "-"),
        ("  the same, simulator alone (commands replayed)", f"{v['sim_only_real_time_factor']}", ""),
        ("RSS while running (MiB)", f"{v['rss_running_mb']}", f"{pg['rss_running_mb']}" if pg else "-"),
    ]
    w = max(len(a) for a, _, _ in rows)
    lines = [f"{'':{w}}  {'visirl':>18}  {'panda-gym':>18}"]
    lines += [f"{a:{w}}  {b:>18}  {c:>18}" for a, b, c in rows]
    if pg:
        lines.append(f"real-time factor ratio visirl / panda-gym: "
                     f"{v['episode_real_time_factor'] / max(pg['episode_real_time_factor'], 1e-9):.1f}x")
    lines.append(f"expert success: {es['successes']}/{es['episodes']} = {100 * es['rate']:.1f}% "
                 f"(95% CI {100 * es['ci95'][0]:.1f}-{100 * es['ci95'][1]:.1f}%)")
    lines.append(f"demonstrations through the ROS graph (sim + expert nodes, recorded): {rec['demos_per_minute']}/min "
                 f"({rec['demos']} in {rec['seconds']} s, graph real-time factor {rec['graph_real_time_factor']}, "
                 f"{rec['mib_per_demo']} MiB per demo)")
    lines.append(f"(bench took {r['seconds']} s)")
    return "\n".join(lines)
