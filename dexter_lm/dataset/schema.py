"""The dataset's on-disk schema (HF ``datasets``): the one description of it.

The data engine writes it (``data_prep.dataset.build``), the trainer and every driver read it
(:mod:`dexter_lm.dataset.load`). Layout of a dataset folder::

    DIR/
      grasps/            DatasetDict (save_to_disk), splits SPLITS (train, seen_val,
                         unseen_obj, unseen_grasp, unseen_both, unseen_family) — one row per
                         grasp (GRASP_FEATURES); or a single Dataset, read as the split "train"
      objects/           Dataset, one row per object instance (OBJECT_FEATURES), stored once
      tokenizer/         grasp_tokenizer.json fitted on train (dexter_lm.tokenizer), if any
      meta/info.json     schema version, layout (default dexter29), counts, build parameters
      meta/stats.json    normalization statistics of the train split
      preferences/       Dataset of judged answer pairs (PREFERENCE_FEATURES), if any: a
                         model's own answers to one training prompt, one that held and one
                         that did not (``dexter prep self``), in that model's token ids
      README.md          dataset card

Row fields: ``object_id`` names the object *instance* (object × scale, see
:func:`dexter_lm.dataset.objects.instance_id`) whose cloud is in ``objects/``;
``base_object_id`` the source object (held-out objects are chosen by it). ``grasp``,
``pregrasp``, ``squeeze`` are in ``layout`` (object frame); ``contacts`` one point per
contacting link (tokenizer input; may be empty, ``point`` may be null: link only),
``contact_points`` every witness point per link (DextER's Figure 5 format); ``instructions``
all instruction texts with ``instruction_levels`` alongside (0 = from the source dataset,
1 = physical, 2 = functional) and ``instruction`` the first.

What training needs of it (a hand-made dataset may carry only this): grasp rows with
``object_id``, ``grasp`` and ``instruction`` or ``instructions`` (``contacts`` optional), and
object rows with ``object_id`` and ``points``; every other column is optional there.
"""

from __future__ import annotations

from datasets import Features, Sequence, Value

from dexter_lm.dataset.load import SCHEMA_VERSION  # noqa: F401  (the version of this schema)

# the splits a dataset built by the data engine has (data_prep.dataset.splits says which row
# goes where), and those of them held out of training, which `dexter results` judges
SPLITS = ("train", "seen_val", "unseen_obj", "unseen_grasp", "unseen_both", "unseen_family")
HELD_OUT_SPLITS = SPLITS[2:]

_XYZ64 = Sequence(Value("float64"), length=3)
_XYZ32 = Sequence(Value("float32"), length=3)

GRASP_FEATURES = Features(
    {
        "grasp_id": Value("string"),
        "object_id": Value("string"),
        "base_object_id": Value("string"),
        "category": Value("string"),
        "scale": Value("float64"),
        "layout": Value("string"),
        "grasp": Sequence(Value("float64")),
        "pregrasp": Sequence(Value("float64")),
        "squeeze": Sequence(Value("float64")),
        "contacts": [{"link": Value("string"), "point": _XYZ64}],
        "contact_points": [{"link": Value("string"), "points": Sequence(_XYZ64)}],
        "parts_touched": Sequence(Value("string")),
        "grasp_type": Value("string"),
        "instruction": Value("string"),
        "instructions": Sequence(Value("string")),
        "instruction_levels": Sequence(Value("int8")),
        "source": Value("string"),
    }
)

OBJECT_FEATURES = Features(
    {
        "object_id": Value("string"),
        "base_object_id": Value("string"),
        "category": Value("string"),
        "scale": Value("float64"),
        "mesh_path": Value("string"),
        "cloud_source": Value("string"),
        "points": Sequence(_XYZ32),
        "normals": Sequence(_XYZ32),
        "part_ids": Sequence(Value("int16")),
        "part_names": Sequence(Value("string")),
    }
)

# one row per pair of a model's own answers to one prompt (its answer token ids, as sampled):
# ``chosen`` held in simulation, ``rejected`` did not; ``fingerprint`` names the token meanings
# (the sampling model's processor), since ids mean nothing under another model's bins
PREFERENCE_FEATURES = Features(
    {
        "object_id": Value("string"),
        "instruction": Value("string"),
        "chosen": Sequence(Value("int32")),
        "rejected": Sequence(Value("int32")),
        "chosen_id": Value("string"),
        "rejected_id": Value("string"),
        "fingerprint": Value("string"),
    }
)
