"""Build the free-floating right Shadow Hand MJCF from the OpenAI model in gymnasium-robotics.

What changes from the source model, and why:
- forearm and the two wrist joints are dropped; the palm body becomes the hand root, at the
  world origin, with a free joint named ``root`` (the palm frame is the hand frame every grasp
  layout refers to, as in DexGraspNet);
- bodies are renamed ``robot0:ffdistal`` → ``rh_ffdistal``, joints ``robot0:FFJ3`` → ``FFJ3``,
  collision geoms ``robot0:C_ffdistal`` → ``rh_C_ffdistal``;
- the 22 finger joints get position actuators (DexGraspBench's Shadow gains: kp 5, force
  ±3 by default) instead of the 18 native ones, because datasets treat J0 as free;
- the distal coupling of the real hand (J0 follows J1) is optional: ``coupled=True`` adds the
  source model's coupling tendons, which the simulator then enforces; default off so that an
  imported grasp is never rewritten;
- the hand's self-collision pairs are kept.

The generated file is cached under the user cache directory (never inside site-packages).
"""

from __future__ import annotations

import copy
import hashlib
import importlib.util
import os
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

from dexter_lm.hand.names import JOINTS
from dexter_lm.io.atomic import atomic_write_text


@dataclass(frozen=True)
class HandModelOptions:
    """Knobs of the generated MJCF."""

    coupled: bool = False  # add J0-J1 coupling tendons as in the real hand
    kp: float = 5.0
    force_range: float = 3.0
    visual_meshes: bool = True  # keep STL visual geoms (rendering); collision is capsules/boxes


def gymnasium_hand_assets() -> Path:
    """Folder ``envs/assets`` of the installed gymnasium-robotics (not imported: it prints)."""
    spec = importlib.util.find_spec("gymnasium_robotics")
    if spec is None or spec.origin is None:
        raise RuntimeError(
            "gymnasium-robotics is not installed; it provides the Shadow Hand model "
            "(pip install gymnasium-robotics)"
        )
    assets = Path(spec.origin).parent / "envs" / "assets"
    if not (assets / "hand" / "robot.xml").is_file():
        raise RuntimeError(f"no Shadow Hand model at {assets / 'hand' / 'robot.xml'}")
    return assets


def cache_dir() -> Path:
    base = os.environ.get("DEXTER_CACHE") or os.path.join(
        os.environ.get("XDG_CACHE_HOME", os.path.expanduser("~/.cache")), "dexter_lm"
    )
    path = Path(base)
    path.mkdir(parents=True, exist_ok=True)
    return path


def _rename_body(name: str) -> str:
    return "rh_" + name.removeprefix("robot0:")


def _rename_geom(name: str) -> str:
    return "rh_" + name.removeprefix("robot0:")


def _rename_tree(elem: ET.Element, keep_visual: bool) -> None:
    for child in list(elem):
        tag = child.tag
        if tag == "body":
            child.set("name", _rename_body(child.get("name", "")))
            _rename_tree(child, keep_visual)
        elif tag == "joint":
            child.set("name", child.get("name", "").removeprefix("robot0:"))
            child.attrib.pop("user", None)
        elif tag == "geom":
            is_visual = child.get("class") == "robot0:D_Vizual" or child.get("group") == "1"
            if is_visual and not keep_visual:
                elem.remove(child)
                continue
            if "name" in child.attrib:
                child.set("name", _rename_geom(child.get("name")))
        elif tag == "site":
            # touch sites belong to the source model's sensors, which are not kept
            if child.get("class") == "robot0:D_Touch":
                elem.remove(child)
                continue
            child.set("name", "rh_" + child.get("name", "").removeprefix("robot0:"))


def build_hand_xml(options: HandModelOptions = HandModelOptions()) -> str:
    """Return the MJCF text of the free-floating hand (mesh paths absolute)."""
    assets = gymnasium_hand_assets()
    shared = ET.parse(assets / "hand" / "shared.xml").getroot()
    shared_asset = ET.parse(assets / "hand" / "shared_asset.xml").getroot()
    robot = ET.parse(assets / "hand" / "robot.xml").getroot()

    palm = robot.find(".//body[@name='robot0:palm']")
    if palm is None:
        raise RuntimeError("unexpected Shadow Hand model: no robot0:palm body")
    palm = copy.deepcopy(palm)
    for joint in palm.findall("joint"):  # WRJ0 lives on the palm
        palm.remove(joint)
    palm.set("name", "rh_palm")
    palm.set("pos", "0 0 0")
    palm.set("childclass", "robot0:asset_class")
    _rename_tree(palm, options.visual_meshes)
    palm.insert(1, ET.Element("freejoint", name="root"))

    root = ET.Element("mujoco", model="dexter_shadow_hand")
    ET.SubElement(root, "compiler", angle="radian", meshdir=str(assets / "stls" / "hand"))
    ET.SubElement(root, "size", nuser_jnt="0")
    root.append(copy.deepcopy(shared.find("default")))
    asset = ET.SubElement(root, "asset")
    for material in shared_asset.findall("material"):
        if "texture" not in material.attrib:  # textured ones belong to the source's scenes
            asset.append(copy.deepcopy(material))
    if options.visual_meshes:
        for mesh in shared_asset.findall("mesh"):
            if mesh.get("name") not in ("robot0:forearm", "robot0:forearm_cvx", "robot0:wrist"):
                asset.append(copy.deepcopy(mesh))
    world = ET.SubElement(root, "worldbody")
    world.append(palm)

    contact = ET.SubElement(root, "contact")
    for pair in shared.find("contact").findall("pair"):
        contact.append(
            ET.Element(
                "pair",
                geom1=_rename_geom(pair.get("geom1")),
                geom2=_rename_geom(pair.get("geom2")),
                condim=pair.get("condim", "1"),
            )
        )

    if options.coupled:
        tendon = ET.SubElement(root, "tendon")
        for fixed in shared.find("tendon").findall("fixed"):
            if fixed.get("name", "").endswith("J1c"):
                new = ET.SubElement(
                    tendon,
                    "fixed",
                    name="rh_" + fixed.get("name").removeprefix("robot0:"),
                    limited="true",
                    range=fixed.get("range"),
                )
                for j in fixed.findall("joint"):
                    ET.SubElement(
                        new,
                        "joint",
                        joint=j.get("joint").removeprefix("robot0:"),
                        coef=j.get("coef"),
                    )

    actuator = ET.SubElement(root, "actuator")
    for joint_elem in palm.iter("joint"):
        name = joint_elem.get("name")
        ET.SubElement(
            actuator,
            "position",
            name=f"A_{name}",
            joint=name,
            ctrlrange=joint_elem.get("range"),
            kp=f"{options.kp:g}",
            forcerange=f"{-options.force_range:g} {options.force_range:g}",
            ctrllimited="true",
            forcelimited="true",
        )
    order = [a.get("joint") for a in actuator]
    if sorted(order) != sorted(JOINTS):
        raise RuntimeError(f"unexpected joints in the Shadow Hand model: {order}")
    ET.indent(root)
    return ET.tostring(root, encoding="unicode")


def hand_xml_path(options: HandModelOptions = HandModelOptions()) -> Path:
    """Path of the cached MJCF for ``options``, keyed by its content (written atomically)."""
    text = build_hand_xml(options)
    key = hashlib.sha1(text.encode()).hexdigest()[:12]
    path = cache_dir() / "hand" / f"shadow_hand_{key}.xml"
    if not path.is_file():
        atomic_write_text(path, text)
    return path
