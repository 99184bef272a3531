"""`./visirl bench paired`: two or more evaluations of the same scenes compared scene by scene.

Reads the JSON files `./visirl eval --json` writes; every file after the first is paired with the first on the
seeds both ran: successes of each, the scenes only one of them placed, and the exact two-sided McNemar p-value
(a binomial test of those discordant scenes). A difference in success rates of a few points on 50-100 scenes is
read against this, not against the two intervals.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path


def paired_rows(evals: dict[str, dict]) -> list[dict]:
    """evals: name -> eval JSON ({'episodes': [{'seed', 'success'}, ...]}); the rows of the comparison with the
    first, on the seeds both ran."""
    from visirl_compute.stats import mcnemar_exact

    by_seed = {name: {int(e["seed"]): bool(e["success"]) for e in ev["episodes"]} for name, ev in evals.items()}
    names = list(by_seed)
    ref = by_seed[names[0]]
    rows = []
    for name in names[1:]:
        seeds = sorted(set(ref) & set(by_seed[name]))
        a, b = [by_seed[name][s] for s in seeds], [ref[s] for s in seeds]
        only_this, only_first, p = mcnemar_exact(a, b)
        rows.append({"eval": name, "against": names[0], "scenes": len(seeds), "successes": sum(a),
                     "first_successes": sum(b), "only_this": only_this, "only_first": only_first, "p": round(p, 3)})
    return rows


def add_parser(bench_verbs) -> None:
    p = bench_verbs.add_parser("paired", help="evaluations of the same scenes compared scene by scene (exact McNemar)",
                               description=__doc__.split("\n\n")[0])
    p.add_argument("evals", nargs="+", type=Path, metavar="EVAL.json",
                   help="eval --json files; the first is the reference the others are paired with")
    p.add_argument("--json", type=Path, help="write the rows to this JSON file")
    p.set_defaults(func=cmd_paired)


def cmd_paired(args) -> int:
    if len(args.evals) < 2:
        print("error: give at least two eval JSON files", file=sys.stderr)
        return 1
    evals = {}
    for path in args.evals:
        try:
            data = json.loads(path.read_text())
            if not all("seed" in e and "success" in e for e in data["episodes"]):
                raise KeyError("seed / success")
        except (OSError, json.JSONDecodeError, KeyError, TypeError) as exc:
            print(f"error: {path}: not an eval --json file ({exc})", file=sys.stderr)
            return 1
        evals[str(path)] = data
    rows = paired_rows(evals)
    for r in rows:
        print(f"{r['eval']}: {r['successes']} against {r['first_successes']} of {r['scenes']} shared scenes "
              f"({r['against']}); only this {r['only_this']}, only the first {r['only_first']}, p = {r['p']:.2f}")
    if args.json:
        args.json.write_text(json.dumps(rows, indent=1))
    return 0
