"""Numbers that several layers must agree on, defined once.

The data engine annotates contacts, the evaluator counts them and judges penetration, and
refinement and ranking score grasps: each reads these values from here, so that a grasp counted
as touching, or rejected as too deep, means the same thing everywhere.
"""

from __future__ import annotations

from dexter_lm.hand.names import NUM_JOINTS

# palm position (3) + palm quaternion wxyz (4) + the 22 joints: a dexter29 pose, which is also
# MuJoCo's qpos of the generated hand
POSE_DIM = 7 + NUM_JOINTS

# m: a hand link this close to the object (signed distance between its collision geoms and the
# object's convex pieces) is in contact. DexGraspNet-style checks count contacts within 5 mm,
# and a grasp's links rest a millimetre or two off the surface after closing.
CONTACT_THRESHOLD = 0.005

# m: contacts this close count for the force-closure score Q1 (one contact per link), as in
# DexGYS's Q1 script; wider than CONTACT_THRESHOLD because a squeezed grasp's links settle into
# contact under load even when they rest a few millimetres off.
Q1_CONTACT_DISTANCE = 0.01

# the simulator's sliding friction, which the Q1 friction cones use
FRICTION = 0.6

# m: a hand deeper than this in the object, or in itself, fails the evaluation protocol before
# simulating (DexGraspBench / Dexonomy); ranking puts such grasps last for the same reason
PENETRATION_CAP = 0.01

# m: a steered link whose collision surface ends this close to its requested point counts as
# placed (the steering figures "within 1 cm")
STEER_WITHIN = 0.01

# the default sampling temperature of a grasp's numeric tokens (the action bins, the contact
# positions and patches); None: chosen by whether the answer is refined. A refined answer samples
# them at the temperature of every other token: refinement starts from the sample, and from the
# most likely bins it holds no more grasps on seen_val rows (docs/model.md, Generation). An
# answer that is not refined is the grasp itself, and from the most likely bins
# (RAW_NUMERIC_TEMPERATURE, 0: greedy) it holds far more often
NUMERIC_TEMPERATURE: float | None = None
RAW_NUMERIC_TEMPERATURE = 0.0
# the default temperature of the link tokens (which links touch, how many; every token without
# a temperature of its own), for an answer that is not refined (RAW_LINK_TEMPERATURE) and one
# that is (LINK_TEMPERATURE). A contact set drawn nearer the most likely one holds more often on
# held-out objects, raw and refined alike (the probe's link-temperature rows, docs/model.md);
# above 0, so that the samples of one prompt, and a ranking's candidates, still differ. Two
# names, since the two were measured apart and may part again
RAW_LINK_TEMPERATURE = 0.5
LINK_TEMPERATURE = 0.5
