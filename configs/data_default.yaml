# Default data recipe: the 14 original procedural families × 3 objects, every grasp template (19).
# About an hour on 2 cores: 6,893 validated grasps here (see the README).
name: default
workers: 2
objects:
  # the 14 original families, named: "all" now means 28, and this recipe's dataset is the
  # basis of the project's test rows
  families: bottle,mug,bowl,can,cylinder,box,ball,knife,hammer,spatula,ring,spray_bottle,flashlight,screwdriver
  per_family: 3
  points: 10000
synth:
  types: all
  attempts: 20
  chunks: 3
  # the original engine: the screen and the other faster-synthesis keys change which grasps
  # are kept, so they stay off here (configs/data_large.yaml uses them)
  fast: false
build:
  unseen_objects: 0.15
  unseen_grasp_types: Tripod,Power Disk
  val_fraction: 0.05
  instructions: 2
  num_points: 4096
