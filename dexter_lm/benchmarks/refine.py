"""Refinement throughput: the shipped model's grasps of a cylinder, fitted, settled, polished."""

from __future__ import annotations

import time

import numpy as np
import torch
import trimesh

from dexter_lm.generation.loading import load_model
from dexter_lm.generation.predict import predict_grasps
from dexter_lm.grasp.quality import Q1_THREADS, q1_threads
from dexter_lm.hand.contact import HandObjectProximity
from dexter_lm.refinement import GraspRefiner, RefineConfig, polish_prediction, refine_prediction


def bench_refinement(threads: int = 1, samples: int = 16, workers: int = 2) -> dict:
    """Grasps/s of sampling and of refining the same grasps (fit on the cloud, settle on the
    mesh, then polish the ones with little force closure), and refinement's cost relative to
    sampling, measured in the same run; polish is timed on its own too. The baseline (same run,
    same grasps) refines them with exact nearest-point queries and serial Q1 scores; they are
    also refined over ``workers`` forked processes."""
    torch.set_num_threads(threads)
    model, processor, _ = load_model(None)
    mesh = trimesh.creation.cylinder(radius=0.03, height=0.14, sections=32)
    points = np.asarray(trimesh.sample.sample_surface(mesh, 4096, seed=0)[0], np.float64)
    pieces = [(np.asarray(mesh.vertices), np.asarray(mesh.faces))]
    refiner = GraspRefiner()
    t0 = time.perf_counter()
    pred = predict_grasps(model, processor, points, "Grasp the cylinder.", num_samples=samples)
    gen_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    settled = refine_prediction(pred, points, pieces=pieces, refiner=refiner, polish=False)
    settle_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    polished = polish_prediction(settled, HandObjectProximity(pieces), refiner)
    polish_s = time.perf_counter() - t0
    refine_s = settle_s + polish_s
    # the same grasps shared out over forked workers (the same answers; only the time changes)
    t0 = time.perf_counter()
    refine_prediction(pred, points, pieces=pieces, refiner=GraspRefiner(workers=workers))
    workers_s = time.perf_counter() - t0
    # the same-run baseline: a KD-tree query per probe and step, Q1 hulls one after another
    # (the refinement before its nearest-point cache and threaded scores)
    with q1_threads(1):
        t0 = time.perf_counter()
        base = GraspRefiner(RefineConfig(nearest_cell=0.0))
        base_pred = refine_prediction(pred, points, pieces=pieces, refiner=base, polish=False)
        polish_prediction(base_pred, HandObjectProximity(pieces), base)
        base_s = time.perf_counter() - t0
    return {
        "grasps": samples,
        "threads": threads,
        "steps": refiner.config.steps,
        "generation_grasps_per_s": samples / gen_s,
        "refine_grasps_per_s": samples / refine_s,
        "refine_s_per_grasp": refine_s / samples,
        "refine_cost_vs_generation": refine_s / gen_s,
        "polish_s_per_grasp": polish_s / samples,
        "polished": polished.stats["refine"]["polished"],
        "q1_threads": Q1_THREADS,
        "workers": workers,
        "refine_grasps_per_s_workers": samples / workers_s,
        "baseline_refine_grasps_per_s": samples / base_s,
        "speedup_vs_baseline": base_s / refine_s,
    }
