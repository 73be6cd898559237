"""Which node is which humanoid bone: VRM 1.0's and VRM 0.x's humanoid extensions, node names
(Mixamo, Unity humanoid, ours) for a plain glTF, or an explicit map from a TOML file.

Bones are named by VRM 1.0's humanoid names (`hips`, `leftUpperArm`, `leftThumbMetacarpal` …,
Unity's HumanBodyBones with a lower-case first letter); VRM 0.x's thumb names (`leftThumbProximal`,
`…Intermediate`, `…Distal` for 1.0's `…Metacarpal`, `…Proximal`, `…Distal`) are renamed on reading.
`JOINT_BONES` says which of our joints each bone drives.
"""

from __future__ import annotations

import re

from toolpuppet.core.errors import ConfigError

# Our joint → VRM humanoid bone (core/skeleton.py; l_hand/r_hand, the grip point, has no bone).
JOINT_BONES: dict[str, str] = {
    "pelvis": "hips", "spine1": "spine", "spine2": "chest", "spine3": "upperChest", "neck": "neck", "head": "head",
    "l_clavicle": "leftShoulder", "l_shoulder": "leftUpperArm", "l_elbow": "leftLowerArm", "l_wrist": "leftHand",
    "r_clavicle": "rightShoulder", "r_shoulder": "rightUpperArm", "r_elbow": "rightLowerArm", "r_wrist": "rightHand",
    "l_hip": "leftUpperLeg", "l_knee": "leftLowerLeg", "l_ankle": "leftFoot", "l_toe": "leftToes",
    "r_hip": "rightUpperLeg", "r_knee": "rightLowerLeg", "r_ankle": "rightFoot", "r_toe": "rightToes",
}
REQUIRED_BONES = ("hips", "spine", "head", "leftUpperArm", "leftLowerArm", "leftHand", "rightUpperArm",
                  "rightLowerArm", "rightHand", "leftUpperLeg", "leftLowerLeg", "leftFoot", "rightUpperLeg",
                  "rightLowerLeg", "rightFoot")
_FINGER_PARTS = {"Thumb": ("Metacarpal", "Proximal", "Distal")}
FINGER_BONES = tuple(f"{s}{f}{p}" for s in ("left", "right") for f in ("Thumb", "Index", "Middle", "Ring", "Little")
                     for p in _FINGER_PARTS.get(f, ("Proximal", "Intermediate", "Distal")))
HUMAN_BONES = tuple(JOINT_BONES.values()) + ("leftEye", "rightEye", "jaw") + FINGER_BONES
_VRM0_THUMB = {"Proximal": "Metacarpal", "Intermediate": "Proximal", "Distal": "Distal"}

# Mixamo's names (after the `mixamorig:` prefix) → humanoid bone.
_MIXAMO = {"Hips": "hips", "Spine": "spine", "Spine1": "chest", "Spine2": "upperChest", "Neck": "neck", "Head": "head"}
for _s, _side in (("Left", "left"), ("Right", "right")):
    _MIXAMO.update({f"{_s}Shoulder": f"{_side}Shoulder", f"{_s}Arm": f"{_side}UpperArm",
                    f"{_s}ForeArm": f"{_side}LowerArm", f"{_s}Hand": f"{_side}Hand", f"{_s}UpLeg": f"{_side}UpperLeg",
                    f"{_s}Leg": f"{_side}LowerLeg", f"{_s}Foot": f"{_side}Foot", f"{_s}ToeBase": f"{_side}Toes"})
    for _f in ("Thumb", "Index", "Middle", "Ring", "Pinky"):
        _parts = _FINGER_PARTS.get(_f, ("Proximal", "Intermediate", "Distal"))
        for _k, _p in enumerate(_parts, start=1):
            _MIXAMO[f"{_s}Hand{_f}{_k}"] = f"{_side}{'Little' if _f == 'Pinky' else _f}{_p}"
# Unity's HumanBodyBones: VRM 1.0's names capitalised, but the thumbs named as VRM 0.x's.
_UNITY = {b.lower(): b for b in HUMAN_BONES if "Thumb" not in b}
_UNITY.update({f"{s}thumb{u.lower()}": f"{s}Thumb{v}" for s in ("left", "right") for u, v in _VRM0_THUMB.items()})
_TABLES = {
    "mixamo": {k.lower(): v for k, v in _MIXAMO.items()},
    "unity": _UNITY,
    "toolpuppet": dict(JOINT_BONES),
}


def _plain(name: str) -> str:
    """A node name without its rig prefix (`mixamorig:`, `mixamorig1:`, `Armature|`), lower case."""
    return re.sub(r"^.*[:|]", "", name).strip().lower()


def bones_by_name(node_names: list[str]) -> tuple[str, dict[str, int]]:
    """The naming convention matching most nodes, and bone → node under it (first node wins)."""
    best = ("", {})
    for conv, table in _TABLES.items():
        found: dict[str, int] = {}
        for i, n in enumerate(node_names):
            bone = table.get(_plain(n))
            if bone and bone not in found:
                found[bone] = i
        if len(found) > len(best[1]):
            best = (conv, found)
    return best


def vrm1_bones(ext: dict, n_nodes: int, file) -> dict[str, int]:
    """VRMC_vrm.humanoid.humanBones: {bone: {"node": i}}."""
    key = "extensions.VRMC_vrm.humanoid.humanBones"
    bones = ext.get("humanoid", {}).get("humanBones") if isinstance(ext.get("humanoid"), dict) else None
    if not isinstance(bones, dict):
        raise file.error(key, "missing (a VRM 1.0 file maps its humanoid bones there)")
    out = {}
    for bone, v in bones.items():
        node = v.get("node") if isinstance(v, dict) else None
        out[bone] = _node(node, n_nodes, file, f"{key}.{bone}.node")
    return out


def vrm0_bones(ext: dict, n_nodes: int, file) -> dict[str, int]:
    """VRM.humanoid.humanBones: [{"bone": name, "node": i}], thumbs renamed to VRM 1.0's."""
    key = "extensions.VRM.humanoid.humanBones"
    bones = ext.get("humanoid", {}).get("humanBones") if isinstance(ext.get("humanoid"), dict) else None
    if not isinstance(bones, list):
        raise file.error(key, "missing (a VRM 0.x file maps its humanoid bones there)")
    out = {}
    for k, v in enumerate(bones):
        if not isinstance(v, dict) or not isinstance(v.get("bone"), str):
            raise file.error(f"{key}[{k}]", "must be {bone = name, node = index}")
        bone, node = v["bone"], v.get("node")
        if node == -1:                     # UniVRM writes -1 for a bone the model does not have
            continue
        m = re.fullmatch(r"(left|right)Thumb(Proximal|Intermediate|Distal)", bone)
        if m:
            bone = f"{m[1]}Thumb{_VRM0_THUMB[m[2]]}"
        out[bone] = _node(node, n_nodes, file, f"{key}[{k}] ({v['bone']})")
    return out


def toml_bones(table: dict, node_names: list[str], file: str, model: str) -> dict[str, int]:
    """An explicit map `[bones]` of map file `file`: humanoid bone or our joint name = node name of `model`."""
    index = {n: i for i, n in enumerate(node_names)}
    out = {}
    for bone, node in table.items():
        key = f"bones.{bone}"
        name = JOINT_BONES.get(bone, bone)
        if name not in HUMAN_BONES:
            raise ConfigError(key, f"{bone!r} is neither a humanoid bone (hips, leftUpperArm, …) nor one of our joints",
                              file=file)
        if not isinstance(node, str):
            raise ConfigError(key, "must be the node's name (a string)", file=file)
        if node not in index:
            close = [n for n in node_names if _plain(n) == _plain(node)]
            hint = f"; did you mean {close[0]!r}?" if close else ""
            raise ConfigError(key, f"bone {node!r} is not a node of {model}{hint}", file=file)
        out[name] = index[node]
    return out


def _node(node, n_nodes: int, file, key: str) -> int:
    if not isinstance(node, int) or isinstance(node, bool) or not 0 <= node < n_nodes:
        raise file.error(key, f"node {node!r} is not a node of the file (0..{n_nodes - 1})")
    return node


def check_required(bones: dict[str, int], file: str, key: str) -> None:
    """Every required humanoid bone is mapped, else an error naming `file` (where the map is) and
    the first missing bone."""
    for b in REQUIRED_BONES:
        if b not in bones:
            raise ConfigError(key, f"required humanoid bone {b!r} is missing ({len(bones)} bones are mapped; "
                                   f"required: {', '.join(REQUIRED_BONES)})", file=file)
