"""Every tuning value of refinement, in one frozen dataclass.

The defaults were chosen on the default dataset's ``seen_val`` rows (never on the held-out
splits); docs/refinement.md says what each step does and why.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class RefineConfig:
    # -- cloud fit (cloud_fit.py) -------------------------------------------------------------
    # Adam steps of the fit: fewer leave more of the penetration and contacts to settle;
    # chosen on seen_val with the refined success of one sample per row (docs/refinement.md)
    steps: int = 120
    points_per_link: int = 32  # hand surface samples per link
    lr_translation: float = 2e-3  # m per step (Adam)
    lr_rotation: float = 1e-2  # rad per step
    lr_joints: float = 2e-2  # rad per step
    w_contact: float = 3.0  # a user's (steering) contact
    w_model_contact: float = 0.3  # a contact the model wrote: it fits the object less well
    w_touch: float = 1.0
    w_penetration: float = 3.0
    w_self: float = 10.0
    w_prior: float = 0.05
    self_margin: float = 0.004  # m between points of different fingers
    # m: the fit's self-penetration pairs are searched this much beyond the margin and kept
    # until a point has moved half of it (the same pairs, without a search at every step;
    # 0: search at every step)
    self_skin: float = 0.006
    touch_radius: float = 0.02  # m: w/o contacts, links this close count as contacts
    cloud_points: int = 4096  # subsample of the object cloud used for distances
    # m: the cloud's signed distance is coarse (nearest point and its normal), so this much
    # estimated depth is left alone; the exact geometry is settle's job
    penetration_tolerance: float = 0.001
    # the penetration term ramps in over this fraction of the steps: early on the hand may pass
    # through the object to reach the side its contacts are on
    penetration_ramp: float = 0.6
    # m: a probe farther than this from the cloud counts as outside, whatever the nearest
    # point's normal says (a far point's nearest normal can face any way)
    outside_distance: float = 0.03
    inner_fraction: float = 0.5  # penetration probes this far from each surface sample inwards
    # m: nearest cloud points are looked up per voxel of this side, each voxel's found once
    # (nearest.py; 0: a KD-tree query per probe and step, several times slower)
    nearest_cell: float = 0.0015
    # -- rigid start (rigid_start.py) ---------------------------------------------------------
    # m: a pointed link's centroid is placed this far out along the surface normal (its
    # thickness, clamped): the link's surface, not its middle, should meet the point
    link_thickness_min: float = 0.004
    link_thickness_max: float = 0.012
    # steering with 1–2 points: a steered palm starts flush with the surface there, and two
    # steered links start turned along the line between their points
    align_palm: bool = True
    align_pair: bool = True
    # steering with one finger point: the hand turned about that link so the side of it that
    # faces the grasp's middle faces the surface there
    align_link: bool = True
    # -- settle (settle.py) -------------------------------------------------------------------
    settle_penetration: float = 0.002  # m: deeper than this, settle backs the palm out
    settle_self_penetration: float = 0.002  # m: finger-in-finger depth settle opens fingers for
    back_out_rounds: int = 8
    # without steering: where backing the palm out leaves the hand deeper than this (m; the
    # protocol's pre-check rejects 1 cm) in the object or itself, settle opens the
    # penetrating fingers first (0: never), for up to ``open_rounds`` rounds
    settle_open_depth: float = 0.01
    open_rounds: int = 4
    open_steps: int = 4  # a finger opens in this many equal steps towards its pre-shape
    # steered settle: linearised rigid steps about the steered contacts
    steered_rounds: int = 16
    steered_penetration_weight: float = 3.0  # penetration against a steered link's offset
    steered_damp_translation: float = 1e-3
    steered_damp_rotation: float = 5e-5  # radians weigh as ~5 cm of lever
    steered_max_shift: float = 0.02  # m per step
    steered_max_turn: float = 0.3  # rad per step
    backtracks: int = 4  # step lengths 1, 1/2, 1/4, … tried per linearised step
    # exact-cost evaluations of the compass search around steered links (0: none)
    settle_search_evals: int = 480
    search_shift: float = 0.008  # m: the compass search's first step
    search_turn: float = 0.12  # rad
    search_min_shift: float = 5e-4  # m: it stops when its step shrinks below this
    # -- polish (polish.py) -------------------------------------------------------------------
    # a settled unsteered grasp whose contacts' Q1 is below this gets a local search over its
    # palm pose (0: never)
    polish_below: float = 0.004
    polish_step: float = 0.01  # m along each palm axis
    polish_turn: float = 0.26  # rad (15°) about each palm axis, through the palm face
    polish_rounds: int = 4

    def __post_init__(self) -> None:
        for name in ("steps", "points_per_link", "cloud_points", "open_steps", "backtracks"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"RefineConfig.{name}: must be >= 1, got {getattr(self, name)}")
        for name in ("inner_fraction", "penetration_ramp"):
            if getattr(self, name) > 1:
                got = getattr(self, name)
                raise ValueError(f"RefineConfig.{name}: must be <= 1, got {got}")
        if self.self_skin < 0:
            raise ValueError(f"RefineConfig.self_skin: must be >= 0, got {self.self_skin}")
        if self.link_thickness_min > self.link_thickness_max:
            raise ValueError(
                f"RefineConfig.link_thickness_min: {self.link_thickness_min} exceeds "
                f"link_thickness_max {self.link_thickness_max}"
            )
        for name, value in vars(self).items():
            if not np.isfinite(value) or value < 0:
                raise ValueError(f"RefineConfig.{name}: must be finite and >= 0, got {value}")
