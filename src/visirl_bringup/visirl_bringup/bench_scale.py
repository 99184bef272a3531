"""`./visirl bench scale` and `./visirl bench threads`: how the work spreads over cores, and what a thread
policy does when jobs share a machine.

scale: episodes per second of `eval` and `collect` against the number of workers (1, 2, ... up to the cores),
the serial fraction f of each (Amdahl: speedup(N) = 1 / (f + (1 - f) / N), fitted to the measured speedups),
and from them and a finished pipeline's stage records the time of the pipeline and of a 1,000-scene
evaluation on bigger machines (a model, printed as one).

threads: a keypoint-training step and an IRL-sized step, alone and two copies side by side: with 2 threads
each (libgomp's default spin wait, or other GOMP_SPINCOUNT values with --spin), with the thread policy (2
wanted, shared through visirl_compute.threads' ledger), and with 1 thread each: the slowdown of each job when
another runs beside it.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def add_parsers(bench_verbs) -> None:
    p = bench_verbs.add_parser("scale", help="episodes per second of eval and collect against workers; "
                                             "extrapolated pipeline and 1,000-scene times",
                               description=__doc__.split("\n\n")[1].replace("\n", " "))
    p.add_argument("--models", type=Path, default=Path("runs/pipeline/models"), help="models (default %(default)s)")
    p.add_argument("--demos", type=Path, default=Path("runs/pipeline/data/demos"),
                   help="demonstrations of the MPC policies' goals (default %(default)s)")
    p.add_argument("--run", type=Path, default=Path("runs/pipeline"),
                   help="a finished pipeline run whose stage records the extrapolation uses (default %(default)s)")
    p.add_argument("--policy", default="irl:task_frame", help="policy evaluated (default %(default)s)")
    p.add_argument("--episodes", type=int, default=40, help="scenes per eval measurement (default %(default)s)")
    p.add_argument("--collect-episodes", type=int, default=12,
                   help="exploration episodes per collect measurement (default %(default)s; 0: skip collect)")
    p.add_argument("--workers", type=int, nargs="+",
                   help="worker counts to measure (default 1, 2, 4, ... up to the cores, and the cores)")
    p.add_argument("--seed", type=int, default=24000, help="first scene seed (default %(default)s)")
    p.add_argument("--cores", type=int, nargs="+", default=[16, 64],
                   help="machine sizes to extrapolate to (default %(default)s)")
    p.add_argument("--json", type=Path, help="also write the figures to this JSON file")
    p.set_defaults(func=cmd_bench_scale)
    p = bench_verbs.add_parser("threads", help="slowdown of a job beside another, with and without the thread policy",
                               description=__doc__.split("\n\n")[2].replace("\n", " "))
    p.add_argument("--iterations", type=int, default=15, help="timed steps per measurement (default %(default)s)")
    p.add_argument("--spin", nargs="*", default=[],
                   help="GOMP_SPINCOUNT values to try beside libgomp's default (default %(default)s)")
    p.add_argument("--json", type=Path, help="also write the figures to this JSON file")
    p.set_defaults(func=cmd_bench_threads)


# --- scale ------------------------------------------------------------------------------------------------


def amdahl_fraction(speedups: dict[int, float]) -> float:
    """Serial fraction f in [0, 1] that fits speedup(N) = 1 / (f + (1 - f) / N) best (least squares on 1 / S)."""
    pts = [(n, s) for n, s in speedups.items() if n > 1 and s > 0]
    if not pts:
        return math.nan
    # 1/S = f (1 - 1/N) + 1/N: linear in f.
    num = sum((1 / s - 1 / n) * (1 - 1 / n) for n, s in pts)
    den = sum((1 - 1 / n) ** 2 for n, _ in pts)
    return min(1.0, max(0.0, num / den))


def amdahl_time(serial_seconds: float, f: float, cores: int) -> float:
    return serial_seconds * (f + (1 - f) / cores)


def schedule(stages: dict[str, dict], cores: int, fractions: dict[str, float]) -> float:
    """Wall time of the stage graph on `cores` (greedy list scheduling in record order): a stage waits for
    its deps and its own thread budget; evaluation and recording stages (kind in `fractions`) also take the
    free cores, up to one per episode, and shorten by Amdahl with their kind's serial fraction."""
    done: dict[str, float] = {}
    running: list[tuple[float, str, int]] = []
    waiting, now, free = list(stages), 0.0, cores
    while waiting or running:
        started = True
        while started:
            started = False
            for name in list(waiting):
                s = stages[name]
                if not all(d in done for d in s["deps"]) or free < min(s["cpus"], cores):
                    continue
                kind = s.get("kind")
                take = min(s["cpus"], cores)
                seconds = s["seconds"]
                if kind in fractions:
                    take = max(take, min(free, s.get("episodes", 1)))
                    seconds = amdahl_time(seconds, fractions[kind], take / max(1, s["cpus"]))
                free -= take
                running.append((now + seconds, name, take))
                waiting.remove(name)
                started = True
        if not running:
            raise ValueError(f"stages wait on missing deps: {waiting}")
        running.sort()
        end, name, take = running.pop(0)
        now, free = end, free + take
        done[name] = end
    return now


def pipeline_stages(run: Path) -> dict[str, dict]:
    """The stage records of a finished pipeline run (seconds, deps, cpus, kind, episodes)."""
    out = {}
    for f in sorted((run / "stages").glob("*.json")):
        rec = json.loads(f.read_text())
        if not isinstance(rec, dict) or not rec.get("done") or "deps" not in rec:
            continue
        out[f.stem] = rec
    order = json.loads((run / "stages" / "order.json").read_text()) if (run / "stages" / "order.json").exists() else []
    return {k: out[k] for k in order if k in out} or out


def _measure_eval(args, workers: int) -> dict:
    from visirl_bringup.evaluate import evaluate
    from visirl_bringup.pipeline import PipelineConfig
    from visirl_perception.train import load_detector, sim_config_for
    from visirl_compute.workers import PoolConfig

    detector = load_detector(args.models / "keypoints.safetensors")
    mpc = PipelineConfig().mpc_for(args.policy)
    sim = sim_config_for(detector)
    if mpc.uses_wrist:
        sim = sim.replace(wrist_camera=True)
    t0 = time.monotonic()
    results, _f, _e = evaluate(args.policy, args.models, args.demos, mpc, sim,
                               range(args.seed, args.seed + args.episodes), PoolConfig(workers=workers),
                               progress=False)
    dt = time.monotonic() - t0
    return {"seconds": round(dt, 2), "episodes_per_second": round(len(results) / dt, 4),
            "successes": sum(r.success for r in results), "outcomes": [(r.seed, r.success, r.steps) for r in results]}


def _measure_collect(args, workers: int) -> dict:
    from visirl_sim.record import COLLECT_EXPERT, record_episodes
    from visirl_compute.workers import PoolConfig

    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.monotonic()
        recs = record_episodes(Path(tmp) / "c", args.collect_episodes, 1000, 96, "explore",
                               expert_params=dict(COLLECT_EXPERT, seed=1000), progress=False,
                               sim={"big_cube_jitter": 0.08}, pool=PoolConfig(workers=workers))
        dt = time.monotonic() - t0
    return {"seconds": round(dt, 2), "episodes_per_second": round(len(recs) / dt, 4),
            "steps": sum(r.steps for r in recs)}


def cmd_bench_scale(args) -> int:
    from visirl_ros.bag import BagError
    from visirl_compute.checkpoint import CheckpointError
    from visirl_compute.workers import machine_cores

    cores = machine_cores()
    counts = args.workers or sorted({1, cores, *[2 ** k for k in range(1, 8) if 2 ** k < cores]})
    if min(counts) < 1 or args.episodes < 1 or args.collect_episodes < 0:
        print("error: --workers, --episodes must be >= 1, --collect-episodes >= 0", file=sys.stderr)
        return 1
    print(f"bench scale on {cores} cores ({os.uname().machine}); eval {args.policy} on {args.episodes} scenes "
          f"from seed {args.seed}; collect {args.collect_episodes} episodes", flush=True)
    rows: dict = {"eval": {}, "collect": {}}
    try:
        for n in counts:
            rows["eval"][n] = _measure_eval(args, n)
            print(f"  eval    workers {n:>3d}: {rows['eval'][n]['episodes_per_second']:.3f} episodes/s "
                  f"({rows['eval'][n]['seconds']} s)", flush=True)
        for n in counts if args.collect_episodes else []:
            rows["collect"][n] = _measure_collect(args, n)
            print(f"  collect workers {n:>3d}: {rows['collect'][n]['episodes_per_second']:.3f} episodes/s "
                  f"({rows['collect'][n]['seconds']} s)", flush=True)
    except (ValueError, RuntimeError, BagError, CheckpointError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    same = len({json.dumps(r["outcomes"]) for r in rows["eval"].values()}) == 1
    report: dict = {"cores": cores, "policy": args.policy, "episodes": args.episodes, "seed": args.seed,
                    "eval": rows["eval"], "collect": rows["collect"], "eval_outcomes_identical": same}
    fractions = {}
    for kind in ("eval", "collect"):
        r = rows[kind]
        if 1 not in r:
            continue
        base = r[1]["episodes_per_second"]
        speed = {n: v["episodes_per_second"] / base for n, v in r.items()}
        report[f"{kind}_speedup"] = {n: round(s, 3) for n, s in speed.items()}
        f = amdahl_fraction(speed)
        if not math.isnan(f):
            fractions[kind] = f
            report[f"{kind}_serial_fraction"] = round(f, 4)
    print(f"  every worker count gave the same episodes: {same}")
    for kind, f in fractions.items():
        print(f"  {kind}: speedup " + ", ".join(f"{n}: {s:.2f}x" for n, s in report[f"{kind}_speedup"].items())
              + f"; serial fraction {f:.3f}")
    if "eval" in fractions:
        per = 1 / rows["eval"][1]["episodes_per_second"]
        report["eval_1000_seconds"] = {c: round(amdahl_time(1000 * per, fractions["eval"], c)) for c in args.cores}
        print("  1,000-scene eval, extrapolated: " + ", ".join(
            f"{c} cores {report['eval_1000_seconds'][c] / 60:.1f} min" for c in args.cores)
            + f" (1 core: {1000 * per / 60:.0f} min)")
    stages = pipeline_stages(args.run) if (args.run / "stages").is_dir() else {}
    if stages:
        kinds = {"eval": fractions.get("eval", 0.0), "record": fractions.get("collect", 0.0)}
        report["pipeline_seconds"] = {c: round(schedule(stages, c, kinds)) for c in [cores, *args.cores]}
        print(f"  pipeline ({args.run}, {len(stages)} stages), modelled from its stage times: " + ", ".join(
            f"{c} cores {s / 60:.1f} min" for c, s in report["pipeline_seconds"].items())
            + " (the keypoint training alone: "
            + f"{stages.get('keypoints', {}).get('seconds', 0) / 60:.1f} min, one process)")
    else:
        print(f"  no finished pipeline run in {args.run} with stage records: no pipeline extrapolation")
    if args.json:
        args.json.write_text(json.dumps(report, indent=1))
    return 0


# --- threads ----------------------------------------------------------------------------------------------

_PROBE = r"""
import sys, time, numpy as np, torch
kind, threads, iters, ledger = sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), sys.argv[4] == "ledger"
torch.set_num_threads(threads)
budget = None
if ledger:  # the thread policy: its share of the cores, re-read every 2 s
    from visirl_compute.threads import ThreadBudget
    budget = ThreadBudget(threads)
    budget.refresh(force=True)
torch.manual_seed(0)
if kind == "keypoints":
    from visirl_perception.config import KeypointConfig
    from visirl_perception.keypoint_net import Transporter, images_to_tensor
    m = Transporter(KeypointConfig(num_keypoints=10, image_size=96))
    x = images_to_tensor(np.random.default_rng(0).integers(0, 255, (16, 96, 96, 3), dtype=np.uint8))
    opt = torch.optim.Adam(m.parameters(), 1e-3)
    def step():
        loss, _ = m.loss(x, x); opt.zero_grad(); loss.backward(); opt.step()
else:  # an IRL-sized step: small MLP rollouts and their gradients
    net = torch.nn.Sequential(torch.nn.Linear(64, 256), torch.nn.SiLU(), torch.nn.Linear(256, 256), torch.nn.SiLU(),
                              torch.nn.Linear(256, 48))
    u = torch.zeros(20, 64, requires_grad=True)
    def step():
        for _ in range(40):
            y = u
            for _ in range(10):
                y = torch.cat([net(y), y[:, 48:]], 1)
            y.square().mean().backward()
for _ in range(3):
    step()
time.sleep(2.5)  # both copies are up and have read the ledger
if budget:
    budget.refresh()
t = time.perf_counter()
for _ in range(iters):
    if budget:
        budget.refresh()
    step()
print((time.perf_counter() - t) / iters)
"""


def _probe(kind: str, threads: int, iters: int, spin: str | None, pair: bool) -> list[float]:
    """Seconds per step of one copy, or of each of two side by side. spin: a GOMP_SPINCOUNT, None for
    libgomp's default, "ledger" for the thread policy (default spin, threads shared through the ledger)."""
    env = dict(os.environ)
    env.pop("GOMP_SPINCOUNT", None)
    env.pop("OMP_WAIT_POLICY", None)
    if spin not in (None, "ledger"):
        env["GOMP_SPINCOUNT"] = spin
    if spin == "ledger":
        env["VISIRL_THREAD_LEDGER"] = tempfile.mkdtemp(prefix="visirl-bench-ledger-")
    cmd = [sys.executable, "-c", _PROBE, kind, str(threads), str(iters), "ledger" if spin == "ledger" else "-"]
    procs = [subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, text=True) for _ in range(2 if pair else 1)]
    out = [p.communicate()[0] for p in procs]
    if any(p.returncode for p in procs):
        raise RuntimeError(f"thread probe {kind} failed")
    return [float(o.strip().splitlines()[-1]) for o in out]


def cmd_bench_threads(args) -> int:
    from visirl_compute.workers import machine_cores

    cores = machine_cores()
    print(f"bench threads on {cores} cores: seconds per step alone and with a second copy beside it "
          f"({args.iterations} steps each)", flush=True)
    rows = []
    cases = [(kind, threads, spin) for kind in ("keypoints", "irl") for threads in (2, 1)
             for spin in ((None, "ledger", *args.spin) if threads > 1 else (None,))]
    for kind, threads, spin in cases:
        label = {None: "libgomp default spin", "ledger": "thread policy (ledger)"}.get(spin, f"GOMP_SPINCOUNT={spin}")
        alone = _probe(kind, threads, args.iterations, spin, pair=False)[0]
        pair = _probe(kind, threads, args.iterations, spin, pair=True)
        slow = max(pair) / alone
        rows.append({"job": kind, "threads": threads, "spin": spin or "default", "label": label,
                     "alone_s": round(alone, 4), "side_by_side_s": [round(v, 4) for v in pair],
                     "slowdown": round(slow, 2)})
        print(f"  {kind:9s} {threads} thread(s), {label:24s}: alone {alone:.3f} s, side by side "
              f"{max(pair):.3f} s -> {slow:.1f}x slower", flush=True)
    if args.json:
        args.json.write_text(json.dumps({"cores": cores, "rows": rows}, indent=1))
    return 0
