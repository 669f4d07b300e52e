# dexter-lm tokenizer spec: the single source of truth for every special token, the bin counts
# and the action layouts. Read by dexter_lm.tokenizer.spec.load_spec(); see README.md here.
# Changing any token, count, order or layout is a new `version` (checkpoints record it).
# `reads`: older versions whose checkpoints this spec still reads (version 2 only added the
# anchored29 and solved29 layouts, version 3 only the contact patch tokens, which come after
# every older token, so older checkpoints load unchanged).
version: 3
reads: [1, 2]

# ChatML (Qwen2.5 style). <|endoftext|> pads and ends a sequence, as in Qwen2.5's base tokenizer.
chat:
  im_start: "<|im_start|>"
  im_end: "<|im_end|>"
  endoftext: "<|endoftext|>"
  pad_token: "<|endoftext|>"
  eos_token: "<|endoftext|>"

# The point cloud's place in the prompt; the processor expands the one <|vision_pad|> into as many
# placeholders as the point encoder gives visual tokens.
vision:
  start: "<|vision_start|>"
  pad: "<|vision_pad|>"
  end: "<|vision_end|>"

# The assistant's answer:
#   <|contact_start|> (<rh_link> [<pos_bin_x> <pos_bin_y> <pos_bin_z> [<patch_k>]])* <|contact_end|>
# (<patch_k>: only in a model with contact patches, see `patches` below)
#   <|action_start|> <action_bin_k> x D <|action_end|>
grasp:
  contact_start: "<|contact_start|>"
  contact_end: "<|contact_end|>"
  action_start: "<|action_start|>"
  action_end: "<|action_end|>"

# One token per hand link, written "<" + link + ">": "<rh_palm>", ... Same names and order as
# dexter_lm.hand.names.LINKS (a test keeps them in agreement).
links:
  - rh_palm
  - rh_ffknuckle
  - rh_ffproximal
  - rh_ffmiddle
  - rh_ffdistal
  - rh_mfknuckle
  - rh_mfproximal
  - rh_mfmiddle
  - rh_mfdistal
  - rh_rfknuckle
  - rh_rfproximal
  - rh_rfmiddle
  - rh_rfdistal
  - rh_lfmetacarpal
  - rh_lfknuckle
  - rh_lfproximal
  - rh_lfmiddle
  - rh_lfdistal
  - rh_thbase
  - rh_thproximal
  - rh_thhub
  - rh_thmiddle
  - rh_thdistal

# Bin tokens are "<" + prefix + "_" + i + ">" for i in 0 .. count-1.
bins:
  position:
    prefix: pos_bin
    count: 256
    # contact xyz in the object frame: dataset min/max per axis, split into `count` uniform bins
    normalization: min_max
  action:
    prefix: action_bin
    count: 256
    # 1st-99th percentile per dimension -> [-1, 1] (clipped), split into `count` uniform bins
    normalization: quantile_q01_q99

# Contact patches: where on its link a contact sits, as one of `count` patches of the link's
# surface (k-means over the link's collision surface, in the link's frame; the centres travel
# with the model). A model with patches writes "<patch_k>" after each contact's position; the
# solved layout then fits the palm pose point to point (the patch centres onto the contact
# points) instead of sliding the points over the links' surfaces. Written "<" + prefix + "_" +
# k + ">"; a model uses the first K of them (K <= count, its grasp tokenizer's
# `contact_patches`).
patches:
  prefix: patch
  count: 32

# Action vectors the grasp tokenizer can carry, one <action_bin_k> per field, in this order.
layouts:
  dexter29:
    description: >-
      dexter-lm's own grasp pose: palm (rh_palm) position in the object frame (m), palm
      orientation as a unit quaternion scalar-first, 22 joints in dexter_lm.hand.names.JOINTS
      order (DexGraspNet numbering, J0 distal; rad).
    fields: [tx, ty, tz, qw, qx, qy, qz,
             FFJ3, FFJ2, FFJ1, FFJ0, MFJ3, MFJ2, MFJ1, MFJ0, RFJ3, RFJ2, RFJ1, RFJ0,
             LFJ4, LFJ3, LFJ2, LFJ1, LFJ0, THJ4, THJ3, THJ2, THJ1, THJ0]
  anchored29:
    description: >-
      The anchored encoding of a dexter29 grasp, in answer order: palm orientation (unit
      quaternion, scalar first), the 22 joints, then the palm position as a residual in the
      palm frame (m) from the position that puts the contacts written before it on their
      links' surfaces (dexter_lm.hand.anchor). Decoding solves that position from the decoded
      contacts, rotation and joints by forward kinematics, and adds the residual; it reads
      nothing of the object.
    decodes_to: dexter29
    fields: [qw, qx, qy, qz,
             FFJ3, FFJ2, FFJ1, FFJ0, MFJ3, MFJ2, MFJ1, MFJ0, RFJ3, RFJ2, RFJ1, RFJ0,
             LFJ4, LFJ3, LFJ2, LFJ1, LFJ0, THJ4, THJ3, THJ2, THJ1, THJ0, rx, ry, rz]
  solved29:
    description: >-
      The solved encoding of a dexter29 grasp, in answer order: the 22 joints, then a
      correction of the palm orientation (unit quaternion, scalar first) to the rotation that
      lets the hand with those joints touch the contacts written before it with the links
      named (dexter_lm.hand.anchor, rigid ICP of the links' surfaces onto the points), then the
      palm position as a residual in the palm frame (m) as in anchored29. Decoding solves the
      rotation, then the position, from the decoded contacts and joints by forward
      kinematics; it reads nothing of the object.
    decodes_to: dexter29
    fields: [FFJ3, FFJ2, FFJ1, FFJ0, MFJ3, MFJ2, MFJ1, MFJ0, RFJ3, RFJ2, RFJ1, RFJ0,
             LFJ4, LFJ3, LFJ2, LFJ1, LFJ0, THJ4, THJ3, THJ2, THJ1, THJ0, cw, cx, cy, cz,
             rx, ry, rz]
  dexgys28:
    description: >-
      DexGYS: translation (m), axis-angle rotation (rad), 22 joints in the OpenAI model's
      robot0: order.
    fields: [tx, ty, tz, rx, ry, rz,
             "robot0:FFJ3", "robot0:FFJ2", "robot0:FFJ1", "robot0:FFJ0",
             "robot0:MFJ3", "robot0:MFJ2", "robot0:MFJ1", "robot0:MFJ0",
             "robot0:RFJ3", "robot0:RFJ2", "robot0:RFJ1", "robot0:RFJ0",
             "robot0:LFJ4", "robot0:LFJ3", "robot0:LFJ2", "robot0:LFJ1", "robot0:LFJ0",
             "robot0:THJ4", "robot0:THJ3", "robot0:THJ2", "robot0:THJ1", "robot0:THJ0"]
  dexonomy29:
    description: >-
      Dexonomy / DexGraspBench: root position (m), quaternion scalar-first, 22 joints in MuJoCo
      Menagerie numbering (one higher than DexGraspNet's).
    fields: [tx, ty, tz, qw, qx, qy, qz,
             rh_FFJ4, rh_FFJ3, rh_FFJ2, rh_FFJ1, rh_MFJ4, rh_MFJ3, rh_MFJ2, rh_MFJ1,
             rh_RFJ4, rh_RFJ3, rh_RFJ2, rh_RFJ1, rh_LFJ5, rh_LFJ4, rh_LFJ3, rh_LFJ2, rh_LFJ1,
             rh_THJ5, rh_THJ4, rh_THJ3, rh_THJ2, rh_THJ1]

# Prompt text (DextER supplement, Table 7). The user turn is
#   <|vision_start|><|vision_pad|><|vision_end|> + user_template.format(instruction=...)
prompt:
  system: "You are a helpful assistant."
  user_template: "Think about which hand joints will touch the object and where, then plan the grasp. Query: {instruction}"
