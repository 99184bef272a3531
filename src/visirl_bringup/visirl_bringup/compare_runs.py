"""Compare two pipeline runs (e.g. serial and parallel): checkpoints (tensors, and metadata without its
wall-clock fields), the evaluations episode by episode (plan times aside), the report's table.

  python -m visirl_bringup.compare_runs RUN_A RUN_B     (in `./visirl env`; RUN = the pipeline's --out)
"""
import argparse
import json
from pathlib import Path

import numpy as np
from safetensors import safe_open
from safetensors.numpy import load_file

_p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
_p.add_argument("a", type=Path)
_p.add_argument("b", type=Path)
_args = _p.parse_args()
a, b = _args.a, _args.b
def meta(p):
    m = json.loads(safe_open(str(p), "np").metadata()["visirl"])
    m.get("extra", {}).get("record", {}).pop("seconds", None)
    return m
same, diff = [], []
for f in sorted((a / "models").glob("*.safetensors")):
    g = b / "models" / f.name
    ta, tb = load_file(str(f)), load_file(str(g))
    ok = set(ta) == set(tb) and all(np.array_equal(ta[k], tb[k]) for k in ta) and meta(f) == meta(g)
    (same if ok else diff).append(f.name)
print("checkpoints identical:", len(same), same)
print("checkpoints differing:", diff)
ev_same, ev_diff = [], []
for f in sorted((a / "eval").glob("*.json")):
    ea = [{k: v for k, v in e.items() if k != "plan_ms"} for e in json.loads(f.read_text())["episodes"]]
    eb = [{k: v for k, v in e.items() if k != "plan_ms"} for e in json.loads((b / "eval" / f.name).read_text())["episodes"]]
    (ev_same if ea == eb else ev_diff).append(f.stem)
print("evaluations identical episode by episode:", len(ev_same), ev_same)
print("evaluations differing:", ev_diff)
ta = (a / "report" / "README.md").read_text().split("\n"); tb = (b / "report" / "README.md").read_text().split("\n")
rows_a = [l for l in ta if l.startswith("| ") and "policy" not in l]; rows_b = [l for l in tb if l.startswith("| ") and "policy" not in l]
print("table rows identical:", sum(x == y for x, y in zip(rows_a, rows_b)), "of", len(rows_a))
for x, y in zip(rows_a, rows_b):
    if x != y: print("  A:", x, "\n  B:", y)
