# Large data recipe: every procedural family (28) × 13 objects, every grasp template (19), with
# faster synthesis (--fast: the screen, the next-best placement, pinch axes near the centre of
# mass, idle fingers tucked, pinches side-on and started clear: every kept grasp still passes
# the force protocol). Sized for under 3 hours on 2 cores; measure a slice first (docs/data.md):
#   dexter prep recipe configs/data_large.yaml --out runs/slice --per-family 1 --chunks 1
name: large
workers: 2
objects:
  families: all
  per_family: 13
  points: 10000
synth:
  types: all
  attempts: 10
  chunks: 2
  fast: true
build:
  # held out by name, not drawn, so a grown dataset keeps its test rows: the default recipe's
  # six drawn held-out objects (its unseen_obj rows stay unseen here), and object 3 of each
  # other training family
  hold_out: >-
    bottle-00001,bowl-00001,box-00000,flashlight-00002,hammer-00002,knife-00000,
    mug-00003,can-00003,cylinder-00003,ball-00003,spatula-00003,ring-00003,
    spray_bottle-00003,screwdriver-00003,
    composite-00003,superquadric-00003,blob-00003,plate-00003,cuboid-00003,mallet-00003,
    brush-00003,spoon-00003,cup-00003,jar-00003,toy_brick-00003
  # whole families the model never sees (the unseen_family split): 25 families train
  unseen_families: wrench,toy_car,dumbbell
  unseen_grasp_types: Tripod,Power Disk
  val_fraction: 0.05
  instructions: 2
  num_points: 4096
