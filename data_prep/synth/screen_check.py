"""How many grasps known to hold the screen would have rejected.

    python -m data_prep.synth.screen_check GRASPS.parquet [--n 1000] [--seed 0]

The grasps of a synthesis run all passed the force protocol; the screen (:mod:`.screen`) sees
each one's grasp and squeeze poses as synthesis would have shown them, and every one it
rejects is a false reject. Prints the share per grasp type and over all, as JSON. This is the
screen's false-reject rate on the grasps the original engine keeps; ``dexter prep synth
--audit`` measures it on a run's own candidates.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
from tqdm import tqdm

from data_prep.synth.screen import ScreenRule, candidate_features
from dexter_lm.geometry.convex_obj import load_convex_pieces
from dexter_lm.grasp.table import read_grasp_table
from dexter_lm.hand.contact import HandObjectProximity
from dexter_lm.hand.templates import get_template


def false_rejects(
    path: str | Path, n: int | None = None, seed: int = 0, rule: ScreenRule = ScreenRule()
) -> dict:
    """Per grasp type: grasps checked, rejected, and the rejected share (``all`` over all)."""
    table = read_grasp_table(path)
    if table.grasps.squeeze_qpos is None or table.grasp_type is None:
        raise ValueError(f"{path}: needs squeeze poses and grasp types (a dexter prep synth table)")
    rows = np.arange(len(table))
    if n is not None and n < len(rows):
        rows = np.sort(np.random.default_rng(seed).permutation(len(rows))[:n])
    counts: dict[str, list[int]] = {}
    by_object: dict[str, list[int]] = {}
    for i in rows:
        by_object.setdefault(table.object_path[i], []).append(int(i))
    with tqdm(total=len(rows), desc="screen check", unit="grasp") as bar:
        for obj_path, idx in by_object.items():
            prox = HandObjectProximity(load_convex_pieces(obj_path))
            for i in idx:
                name = str(table.grasp_type[i])
                feats = candidate_features(
                    prox, table.grasps.qpos[i], table.grasps.squeeze_qpos[i], get_template(name)
                )
                c = counts.setdefault(name, [0, 0])
                c[0] += 1
                c[1] += not rule.accepts(feats)
                bar.update()
    out = {
        name: {"grasps": a, "rejected": r, "false_reject_rate": r / a}
        for name, (a, r) in sorted(counts.items(), key=lambda kv: -kv[1][1] / kv[1][0])
    }
    total, rejected = sum(a for a, _ in counts.values()), sum(r for _, r in counts.values())
    out["all"] = {"grasps": total, "rejected": rejected, "false_reject_rate": rejected / total}
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m data_prep.synth.screen_check", description=__doc__.split("\n\n")[0]
    )
    parser.add_argument("grasps", type=Path, help="a grasp table of dexter prep synth")
    parser.add_argument("--n", type=int, default=None, help="a seeded sample of N grasps")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    if not args.grasps.is_file():
        parser.error(f"grasps table not found: {args.grasps}")
    if args.n is not None and args.n < 1:
        parser.error(f"--n: must be >= 1, got {args.n}")
    print(json.dumps(false_rejects(args.grasps, args.n, args.seed), indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
