"""A small synthetic dataset in the training schema (``training/data.py``), for tests,
benchmarks and smoke runs that must not depend on the data engine.

Objects are spheres, boxes and cylinders of random size; each grasp puts the palm a few cm off
a random surface point, with a random orientation and joint angles, 2–4 contacts on surface
points and a templated instruction. Nothing here is physically valid: it only exercises the
plumbing (and gives a learnable mapping: contacts and palm position follow the object).
"""

from __future__ import annotations

from pathlib import Path

import datasets
import numpy as np
import torch

from dexter_lm.hand.names import CONTACT_LINKS, NUM_JOINTS
from dexter_lm.io.atomic import atomic_write_json
from dexter_lm.training.build import build_model, build_processor
from dexter_lm.training.config import config_from_dict
from dexter_lm.training.data import load_grasps, load_objects

SHAPES = ("sphere", "box", "cylinder")
VERBS = ("grasp", "pick up", "hold", "lift", "take")


def _surface_points(shape: str, size: float, n: int, rng: np.random.Generator) -> np.ndarray:
    if shape == "sphere":
        v = rng.normal(size=(n, 3))
        return size * v / np.linalg.norm(v, axis=1, keepdims=True)
    if shape == "box":
        p = rng.uniform(-size, size, size=(n, 3))
        axis = rng.integers(0, 3, n)
        p[np.arange(n), axis] = np.sign(rng.uniform(-1, 1, n)) * size
        return p
    theta = rng.uniform(0, 2 * np.pi, n)
    z = rng.uniform(-2 * size, 2 * size, n)
    return np.stack([size * np.cos(theta), size * np.sin(theta), z], axis=1)


def make_synthetic_dataset(
    out_dir: str | Path,
    num_objects: int = 4,
    grasps_per_object: int = 8,
    points_per_object: int = 512,
    seed: int = 0,
    val_fraction: float = 0.25,
) -> Path:
    """Write ``out_dir/{grasps,objects,meta/info.json}``; returns ``out_dir``."""
    rng = np.random.default_rng(seed)
    out = Path(out_dir)
    objects = {"object_id": [], "points": []}
    rows = {"object_id": [], "grasp": [], "contacts": [], "instruction": [], "split": []}
    for k in range(num_objects):
        shape = SHAPES[k % len(SHAPES)]
        size = float(rng.uniform(0.02, 0.06))
        offset = rng.uniform(-0.02, 0.02, 3)  # objects are not centred at their origin
        pts = _surface_points(shape, size, points_per_object, rng) + offset
        oid = f"{shape}_{k:03d}"
        objects["object_id"].append(oid)
        objects["points"].append(pts.astype(np.float32).tolist())
        for g in range(grasps_per_object):
            anchor = pts[rng.integers(len(pts))]
            normal = (anchor - offset) / (np.linalg.norm(anchor - offset) + 1e-9)
            palm = anchor + 0.04 * normal
            q = rng.normal(size=4)
            q /= np.linalg.norm(q)
            q *= np.sign(q[0]) if q[0] != 0 else 1.0
            joints = rng.uniform(0.0, 1.2, NUM_JOINTS)
            links = rng.choice(len(CONTACT_LINKS), size=int(rng.integers(2, 5)), replace=False)
            contacts = [
                {"link": CONTACT_LINKS[int(j)], "point": pts[rng.integers(len(pts))].tolist()}
                for j in links
            ]
            verb = VERBS[int(rng.integers(len(VERBS)))]
            n_f = len(contacts)
            rows["object_id"].append(oid)
            rows["grasp"].append([*palm, *q, *joints])
            rows["contacts"].append(contacts)
            rows["instruction"].append(f"{verb} the {shape} with {n_f} contacts")
            rows["split"].append("val" if g < grasps_per_object * val_fraction else "train")
    split = np.asarray(rows.pop("split"))
    table = datasets.Dataset.from_dict(rows)
    dd = datasets.DatasetDict(
        {
            "train": table.select(np.flatnonzero(split == "train")),
            "seen_val": table.select(np.flatnonzero(split == "val")),
        }
    )
    dd.save_to_disk(str(out / "grasps"))
    datasets.Dataset.from_dict(objects).save_to_disk(str(out / "objects"))
    atomic_write_json(out / "meta" / "info.json", {"layout": "dexter29", "synthetic": True})
    return out


def tiny_run_config(**overrides):
    """configs/tiny.yaml's sizes as a RunConfig (without reading the file)."""
    data = {
        "model": {
            "hidden_size": 32, "num_layers": 2, "num_heads": 2, "num_kv_heads": 2,
            "intermediate_size": 64, "max_position_embeddings": 256, "text_vocab_size": 900,
            "num_points": 128, "num_visual_tokens": 8, "group_size": 8,
            "point_dims": [16, 32], "point_hidden": 32,
        },
        "optim": {"lr": 1e-3, "warmup_steps": 2},
        "train": {
            "steps": 6, "batch_size": 4, "mixed_precision": "no",
            "gradient_checkpointing": False, "save_every": 3, "log_every": 1,
        },
    }  # fmt: skip
    for key, value in overrides.items():
        section, name = key.split("__")
        data.setdefault(section, {})[name] = value
    return config_from_dict(data)


def tiny_model_and_processor(data_dir: str | Path, seed: int = 0, **overrides):
    """An untrained tiny model and its processor built from a synthetic dataset folder."""
    cfg = tiny_run_config(**overrides)
    records, objects = load_grasps(data_dir), load_objects(data_dir)
    processor = build_processor(cfg.model, cfg.data, records, objects)
    torch.manual_seed(seed)
    return build_model(cfg.model, processor).eval(), processor
