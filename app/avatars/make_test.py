"""Test avatars made by the project (no third-party model): skinned, textured humanoids written
with pygltflib, one per file format the loader reads.

* `vrm1` — VRM 1.0 (`VRMC_vrm` humanoid), short legs (0.8×) and long arms (1.15×), T-pose,
  facing +Z, VRoid-style node names (the humanoid map is the extension, not the names);
* `vrm0` — VRM 0.x (the `VRM` extension), a 1.3 m child in an A-pose (arms 40° down), facing −Z
  with the model's left on −X, as UniVRM writes them;
* `mixamo` — a plain glTF (.glb) with Mixamo bone names (`mixamorig:Hips` …) under an `Armature`
  node scaled 0.01 (bones in centimetres, as Mixamo FBX conversions are), each bone's local +Y
  along the bone (non-identity bind rotations, Blender's convention), a 1.85 m adult, T-pose.

Each has a textured skinned mesh (tapered cylinders per bone, a 64×64 base-colour PNG atlas,
vertices near a joint blended with the parent bone), three fingers of three phalanges per hand and
unmapped bones (two hair bones, front and back skirt bones, and for Mixamo the `HeadTop_End`
leaf). `triangles=` sets the tessellation (about 2,400 by default; ~30,000 for the viewer
benchmark). The same arguments give the same bytes.

    toolpuppet avatar make-test DIR [--triangles 30000]
"""

from __future__ import annotations

import io
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pygltflib as g

from toolpuppet.core.rotations import matrix_to_quat

from ..export_gltf import ARRAY_BUFFER, ELEMENT_ARRAY_BUFFER, FLOAT, UINT, USHORT, Packer

KINDS = ("vrm1", "vrm0", "mixamo")
FILE_NAMES = {"vrm1": "test_vrm1.vrm", "vrm0": "test_vrm0.vrm", "mixamo": "test_mixamo.glb"}
FINGERS = ("Thumb", "Index", "Middle")


@dataclass(frozen=True)
class Spec:
    """What one test avatar looks like: nominal height (m), leg and arm scale, arm angle below
    horizontal (deg), facing (+1: +Z, −1: −Z), naming and file."""

    kind: str
    height: float
    legs: float
    arms: float
    arm_drop_deg: float
    facing: int


SPECS = {"vrm1": Spec("vrm1", 1.70, 0.80, 1.15, 0.0, +1),
         "vrm0": Spec("vrm0", 1.30, 1.00, 1.00, 40.0, -1),
         "mixamo": Spec("mixamo", 1.85, 1.00, 1.00, 0.0, +1)}


def humanoid_bones(spec: Spec) -> list[tuple[str, str | None, np.ndarray]]:
    """(VRM 1.0 humanoid name, parent, bind world position) facing +Z, the model's left on +X, Y up."""
    h, out = spec.height, []

    def add(name, parent, pos):
        out.append((name, parent, np.asarray(pos, dtype=float)))
        return out[-1][2]

    ankle_y = 0.039 * h
    hip_y = ankle_y + spec.legs * 0.491 * h
    hips = add("hips", None, [0, hip_y + 0.02 * h, 0])
    spine = add("spine", "hips", hips + [0, 0.03 * h, 0])
    chest = add("chest", "spine", spine + [0, 0.08 * h, 0])
    upper = add("upperChest", "chest", chest + [0, 0.08 * h, 0])
    neck = add("neck", "upperChest", upper + [0, 0.09 * h, 0])
    add("head", "neck", neck + [0, 0.05 * h, 0])
    a = np.radians(spec.arm_drop_deg)
    for side, sx in (("left", 1.0), ("right", -1.0)):
        sh = add(side + "Shoulder", "upperChest", upper + [sx * 0.02 * h, 0.07 * h, 0])
        ua = add(side + "UpperArm", side + "Shoulder", sh + [sx * 0.11 * h, 0.008 * h, 0])
        d = np.array([sx * np.cos(a), -np.sin(a), 0.0])           # along the arm
        la = add(side + "LowerArm", side + "UpperArm", ua + d * spec.arms * 0.186 * h)
        hand = add(side + "Hand", side + "LowerArm", la + d * spec.arms * 0.146 * h)
        for finger, fwd, base in (("Thumb", 0.022, 0.012), ("Index", 0.010, 0.045), ("Middle", -0.004, 0.047)):
            names = (("Metacarpal", "Proximal", "Distal") if finger == "Thumb" else ("Proximal", "Intermediate", "Distal"))
            p, parent = hand + d * base * h + [0, 0, fwd * h], side + "Hand"
            for k, part in enumerate(names):
                name = f"{side}{finger}{part}"
                p = add(name, parent, p if k == 0 else p + d * (0.025 - 0.004 * k) * h)
                parent = name
        hip = add(side + "UpperLeg", "hips", hips + [sx * 0.05 * h, -0.02 * h, 0])
        knee = add(side + "LowerLeg", side + "UpperLeg", hip - [0, spec.legs * 0.245 * h, 0])
        foot = add(side + "Foot", side + "LowerLeg", knee - [0, knee[1] - ankle_y, 0])
        add(side + "Toes", side + "Foot", foot + [0, -0.027 * h, 0.085 * h])
    return out


def extra_bones(spec: Spec, bones) -> list[tuple[str, str, np.ndarray]]:
    """Unmapped bones: hair down the back of the head, skirt panels front and back of the hips."""
    h = spec.height
    pos = {n: p for n, _, p in bones}
    head, hips = pos["head"], pos["hips"]
    out = [("hair1", "head", head + [0, 0.09 * h, -0.06 * h]), ("hair2", "hair1", head + [0, 0.0, -0.07 * h])]
    for tag, z in (("front", 0.075), ("back", -0.075)):
        out.append((f"skirt_{tag}1", "hips", hips + [0, -0.03 * h, z * h]))
        out.append((f"skirt_{tag}2", f"skirt_{tag}1", hips + [0, -0.15 * h, 1.25 * z * h]))
    if spec.kind == "mixamo":
        out.append(("headTop", "head", head + [0, 0.12 * h, 0]))
    return out


_MIXAMO_SIDE = {"Shoulder": "Shoulder", "UpperArm": "Arm", "LowerArm": "ForeArm", "Hand": "Hand",
                "UpperLeg": "UpLeg", "LowerLeg": "Leg", "Foot": "Foot", "Toes": "ToeBase"}
_MIXAMO_CENTRE = {"hips": "Hips", "spine": "Spine", "chest": "Spine1", "upperChest": "Spine2", "neck": "Neck",
                  "head": "Head", "headTop": "HeadTop_End"}


def node_name(kind: str, bone: str) -> str:
    """The bone's node name in the file: VRoid-style for the VRMs, Mixamo's for the glTF."""
    side = "L" if bone.startswith("left") else ("R" if bone.startswith("right") else "C")
    rest = bone[4:] if side == "L" else (bone[5:] if side == "R" else bone)
    if kind == "mixamo":
        if bone in _MIXAMO_CENTRE:
            return "mixamorig:" + _MIXAMO_CENTRE[bone]
        if side == "C":
            return "mixamorig:" + bone
        finger = next((f for f in FINGERS if rest.startswith(f)), None)
        if finger:
            parts = ("Metacarpal", "Proximal", "Distal") if finger == "Thumb" else ("Proximal", "Intermediate", "Distal")
            k = parts.index(rest[len(finger):]) + 1
            return f"mixamorig:{'Left' if side == 'L' else 'Right'}Hand{finger}{k}"
        return f"mixamorig:{'Left' if side == 'L' else 'Right'}{_MIXAMO_SIDE[rest]}"
    if side == "C" and bone[0].islower() and bone not in ("hips", "spine", "chest", "upperChest", "neck", "head"):
        return "J_Sec_" + bone[0].upper() + bone[1:]
    return f"J_Bip_{side}_{rest[0].upper() + rest[1:]}"


# Base-colour atlas: 4×4 tiles of 16 px; a part's UVs span its tile.
_TILES = {"skin": (0, (236, 196, 166)), "shirt": (1, (70, 110, 180)), "trousers": (2, (60, 60, 72)),
          "shoes": (3, (120, 70, 40)), "hair": (4, (90, 50, 30)), "skirt": (5, (170, 60, 90)),
          "face": (6, (240, 205, 175))}


def texture_png() -> bytes:
    """64×64 RGBA atlas: one tile per material region, a lighter checker inside each (visibly textured)."""
    from PIL import Image

    img = np.full((64, 64, 4), 255, np.uint8)
    for tile, rgb in _TILES.values():
        r, c = divmod(tile, 4)
        block = np.empty((16, 16, 3))
        block[:] = rgb
        yy, xx = np.mgrid[0:16, 0:16]
        block[((yy // 4 + xx // 4) % 2) == 1] *= 0.85
        img[r * 16:(r + 1) * 16, c * 16:(c + 1) * 16, :3] = block.astype(np.uint8)
    buf = io.BytesIO()
    Image.fromarray(img, "RGBA").save(buf, format="PNG", optimize=False)
    return buf.getvalue()


def _region(bone: str) -> str:
    if bone.startswith("hair"):
        return "hair"
    if bone.startswith("skirt"):
        return "skirt"
    if bone == "head":
        return "face"
    if any(k in bone for k in ("Hand", "Thumb", "Index", "Middle", "neck", "LowerArm")):
        return "skin"
    if "Leg" in bone or bone == "hips":
        return "trousers"
    if "Foot" in bone or "Toes" in bone:
        return "shoes"
    return "shirt"


def _cylinder(a, b, r0, r1, around, along, tile):
    """A capped, tapered cylinder a→b: positions, normals, UVs in the atlas tile, t along (0..1), indices."""
    d = b - a
    ax = d / np.linalg.norm(d)
    ref = np.array([0.0, 0.0, 1.0]) if abs(ax[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    u = np.cross(ax, ref)
    u /= np.linalg.norm(u)
    v = np.cross(ax, u)
    th = np.linspace(0.0, 2 * np.pi, around + 1)
    t = np.linspace(0.0, 1.0, along + 1)
    radial = np.cos(th)[None, :, None] * u + np.sin(th)[None, :, None] * v          # (1, A+1, 3)
    r = (r0 + (r1 - r0) * t)[:, None, None]
    pos = (a + t[:, None, None] * d) + r * radial
    nrm = np.broadcast_to(radial, pos.shape)
    row, col = divmod(tile, 4)
    uv = np.stack(np.broadcast_arrays((col + 0.05 + 0.9 * th[None, :] / (2 * np.pi)) / 4,
                                      (row + 0.05 + 0.9 * t[:, None]) / 4), axis=-1)
    tt = np.broadcast_to(t[:, None], (along + 1, around + 1))
    pos, nrm, uv, tt = pos.reshape(-1, 3), nrm.reshape(-1, 3), uv.reshape(-1, 2), tt.reshape(-1)
    w = around + 1
    i, j = np.meshgrid(np.arange(along), np.arange(around), indexing="ij")
    p00, p01, p10, p11 = i * w + j, i * w + j + 1, (i + 1) * w + j, (i + 1) * w + j + 1
    # counter-clockwise seen from outside: (p00, p01, p11) and (p00, p11, p10) turn by u → v, outward
    tris = np.stack([np.stack([p00, p01, p11], -1), np.stack([p00, p11, p10], -1)], axis=2).reshape(-1, 3)
    if np.dot(np.cross(pos[1] - pos[0], pos[w] - pos[0]), radial[0, 0]) < 0:
        tris = tris[:, ::-1]
    # caps: a centre vertex each end, fanned to the end ring
    caps_p, caps_n, caps_uv, caps_t, caps_i = [], [], [], [], []
    base = len(pos)
    for k, (centre, normal, ring0) in enumerate(((a, -ax, 0), (b, ax, along * w))):
        c = base + k
        caps_p.append(centre)
        caps_n.append(normal)
        caps_uv.append(((col + 0.5) / 4, (row + 0.5) / 4))
        caps_t.append(float(k))
        ring = ring0 + np.arange(around)
        fan = np.stack([np.full(around, c), ring + 1, ring], -1)
        if np.dot(np.cross(pos[fan[0, 1]] - centre, pos[fan[0, 2]] - centre), normal) < 0:
            fan = fan[:, ::-1]
        caps_i.append(fan)
    pos = np.concatenate([pos, caps_p])
    nrm = np.concatenate([nrm, caps_n])
    uv = np.concatenate([uv, caps_uv])
    tt = np.concatenate([tt, caps_t])
    return pos, nrm, uv, tt, np.concatenate([tris] + caps_i)


def _parts(spec: Spec, bones) -> list[tuple[str, np.ndarray, np.ndarray, float, float]]:
    """(bone, start, end, radius at start, at end) for every bone's piece of mesh."""
    h = spec.height
    pos = {n: p for n, _, p in bones}
    kids: dict[str, list[str]] = {}
    for n, p, _ in bones:
        if p:
            kids.setdefault(p, []).append(n)
    radius = {"hips": 0.085, "spine": 0.08, "chest": 0.085, "upperChest": 0.09, "neck": 0.03, "head": 0.06,
              "Shoulder": 0.03, "UpperArm": 0.032, "LowerArm": 0.026, "Hand": 0.02, "UpperLeg": 0.055,
              "LowerLeg": 0.04, "Foot": 0.03, "Toes": 0.012, "hair1": 0.03, "hair2": 0.025, "skirt": 0.03}
    out = []
    for n, _, p in bones:
        key = n if n in radius else next((k for k in radius if k in n), None)
        r = radius.get(key, 0.008 if any(f in n for f in FINGERS) else 0.02) * h
        if n == "hips":
            out.append((n, p - [0, 0.06 * h, 0], pos["spine"], r, r))
        elif n == "head":
            out.append((n, p, p + [0, 0.12 * h, 0], r, 0.8 * r))
        elif n == "headTop":
            continue
        elif n.endswith("Hand"):
            out.append((n, p, pos[n.replace("Hand", "MiddleProximal")], r, 0.9 * r))
        elif n.endswith("Foot"):
            out.append((n, p, pos[n.replace("Foot", "Toes")], r, 0.012 * h))
        elif n.endswith("Toes"):
            out.append((n, p, p + [0, 0, 0.04 * h], r, r))
        elif n in kids and len(kids[n]) == 1:
            out.append((n, p, pos[kids[n][0]], r, r))
        elif n == "upperChest":
            out.append((n, p, pos["neck"], r, 0.8 * r))
        elif n not in kids:                                  # a leaf: continue its parent's direction
            par = next(pp for nn, pp, _ in bones if nn == n)
            d = p - pos[par]
            out.append((n, p, p + d / np.linalg.norm(d) * (0.02 if any(f in n for f in FINGERS) else 0.08) * h, r, 0.7 * r))
    return out


def _mixamo_local_frames(bones) -> dict[str, np.ndarray]:
    """Blender's bone convention: each bone's world rotation turns +Y onto the direction to its
    first child (or its parent's direction at a leaf), +Z kept near the world's +Z/+Y."""
    pos = {n: p for n, _, p in bones}
    parent = {n: p for n, p, _ in bones}
    first_child: dict[str, str] = {}
    for n, p, _ in bones:
        if p and p not in first_child:
            first_child[p] = n
    out = {}
    for n, _, p in bones:
        if n in first_child:
            y = pos[first_child[n]] - p
        elif parent[n]:
            y = p - pos[parent[n]]
        else:
            y = np.array([0.0, 1.0, 0.0])
        y = y / np.linalg.norm(y)
        ref = np.array([0.0, 0.0, 1.0]) if abs(y[2]) < 0.9 else np.array([0.0, 1.0, 0.0])
        x = np.cross(y, ref)
        x /= np.linalg.norm(x)
        out[n] = np.stack([x, y, np.cross(x, y)], axis=-1)
    return out


def avatar_document(kind: str, triangles: int = 2400) -> g.GLTF2:
    """The pygltflib document of test avatar `kind` (see the module docstring)."""
    if kind not in SPECS:
        raise ValueError(f"unknown test avatar {kind!r}; kinds are {', '.join(KINDS)}")
    spec = SPECS[kind]
    bones = humanoid_bones(spec)
    bones += extra_bones(spec, bones)
    flip = np.diag([float(spec.facing), 1.0, float(spec.facing)])     # facing −Z: a half turn about Y
    parts = [(n, flip @ a, flip @ b, r0, r1) for n, a, b, r0, r1 in _parts(spec, bones)]
    bones = [(n, p, flip @ x) for n, p, x in bones]
    names = [n for n, _, _ in bones]
    index = {n: i for i, n in enumerate(names)}
    world = {n: p for n, _, p in bones}
    parent = {n: p for n, p, _ in bones}

    gltf = g.GLTF2(asset=g.Asset(version="2.0", generator="toolpuppet make_test_avatars"))
    pk = Packer(gltf)

    # Bind world rotations: identity (VRM), or Blender's bone frames (Mixamo), under an Armature
    # node scaled 0.01 (Mixamo), so the bones' local translations are in centimetres.
    rot = _mixamo_local_frames(bones) if kind == "mixamo" else {n: np.eye(3) for n in names}
    unit = 0.01 if kind == "mixamo" else 1.0
    offset = 1 if kind == "mixamo" else 0                                 # node 0: the Armature
    if kind == "mixamo":
        gltf.nodes.append(g.Node(name="Armature", scale=[unit] * 3, children=[offset + index["hips"]]))
    for n in names:
        p = parent[n]
        if p is None:
            t, r = world[n] / unit, rot[n]
        else:
            t = rot[p].T @ (world[n] - world[p]) / unit
            r = rot[p].T @ rot[n]
        kids = [offset + index[c] for c in names if parent[c] == n]
        node = g.Node(name=node_name(kind, n), translation=[float(x) for x in t], children=kids)
        if kind == "mixamo":
            node.rotation = [float(x) for x in matrix_to_quat(r)]
        gltf.nodes.append(node)

    # Mesh: pieces per bone; a piece has 2·around·along + 2·around ≈ around² triangles.
    around = max(6, int(np.sqrt(triangles / len(parts))))
    along = max(1, around // 2)
    vp, vn, vuv, vj, vw, vi = [], [], [], [], [], []
    count = 0
    for bone, a, b, r0, r1 in parts:
        p, nrm, uv, tt, tri = _cylinder(a, b, r0, r1, around, along, _TILES[_region(bone)][0])
        j = np.zeros((len(p), 4), np.uint16)
        w = np.zeros((len(p), 4), np.float32)
        j[:, 0] = index[bone]
        par = parent[bone]
        wp = np.where(par is not None, 0.5 * np.clip(1.0 - tt / 0.3, 0.0, 1.0), 0.0)
        j[:, 1] = index[par] if par is not None else 0
        w[:, 0], w[:, 1] = 1.0 - wp, wp
        vp.append(p), vn.append(nrm), vuv.append(uv), vj.append(j), vw.append(w), vi.append(tri + count)
        count += len(p)
    idx = np.concatenate(vi).reshape(-1)
    itype = USHORT if count < 65536 else UINT
    attrs = g.Attributes(POSITION=pk.add(np.concatenate(vp), FLOAT, "VEC3", target=ARRAY_BUFFER, minmax=True),
                         NORMAL=pk.add(np.concatenate(vn), FLOAT, "VEC3", target=ARRAY_BUFFER),
                         TEXCOORD_0=pk.add(np.concatenate(vuv), FLOAT, "VEC2", target=ARRAY_BUFFER),
                         JOINTS_0=pk.add(np.concatenate(vj), USHORT, "VEC4", target=ARRAY_BUFFER),
                         WEIGHTS_0=pk.add(np.concatenate(vw), FLOAT, "VEC4", target=ARRAY_BUFFER))
    indices = pk.add(idx, itype, "SCALAR", target=ELEMENT_ARRAY_BUFFER, minmax=True)

    png = texture_png()
    while len(pk.blob) % 4:
        pk.blob.append(0)
    gltf.bufferViews.append(g.BufferView(buffer=0, byteOffset=len(pk.blob), byteLength=len(png)))
    pk.blob += png
    gltf.images = [g.Image(name="atlas", bufferView=len(gltf.bufferViews) - 1, mimeType="image/png")]
    gltf.samplers = [g.Sampler(magFilter=9728, minFilter=9728, wrapS=33071, wrapT=33071)]   # NEAREST, CLAMP
    gltf.textures = [g.Texture(sampler=0, source=0)]
    gltf.materials = [g.Material(name="body", pbrMetallicRoughness=g.PbrMetallicRoughness(
        baseColorTexture=g.TextureInfo(index=0), baseColorFactor=[1.0, 1.0, 1.0, 1.0],
        metallicFactor=0.0, roughnessFactor=0.9))]
    gltf.meshes = [g.Mesh(name="body", primitives=[g.Primitive(attributes=attrs, indices=indices, material=0)])]

    # Skin over every bone; inverse bind matrices = the bones' inverse bind world transforms.
    joints = [offset + index[n] for n in names]
    ibm = np.zeros((len(names), 4, 4))
    for k, n in enumerate(names):
        m = np.eye(4)
        m[:3, :3] = rot[n] * unit
        m[:3, 3] = world[n]
        ibm[k] = np.linalg.inv(m)
    ibm_acc = pk.add(np.swapaxes(ibm, -1, -2).reshape(-1, 16), FLOAT, "MAT4")       # column-major
    gltf.skins = [g.Skin(name="body", joints=joints, skeleton=offset + index["hips"], inverseBindMatrices=ibm_acc)]
    mesh_node = len(gltf.nodes)
    gltf.nodes.append(g.Node(name="body", mesh=0, skin=0))
    gltf.scenes = [g.Scene(name="avatar", nodes=[0, mesh_node])]
    gltf.scene = 0

    humanoid = [n for n, _, _ in humanoid_bones(spec)]
    meta_name = f"toolpuppet test avatar {kind}"
    if kind == "vrm1":
        gltf.extensionsUsed = ["VRMC_vrm"]
        gltf.extensions = {"VRMC_vrm": {
            "specVersion": "1.0",
            "meta": {"name": meta_name, "version": "1", "authors": ["toolpuppet"],
                     "licenseUrl": "https://vrm.dev/licenses/1.0/", "avatarPermission": "everyone",
                     "commercialUsage": "corporation", "allowRedistribution": True, "modification": "allowModification"},
            "humanoid": {"humanBones": {b: {"node": offset + index[b]} for b in humanoid}}}}
    elif kind == "vrm0":
        vrm0_name = {f"{s}Thumb{a}": f"{s}Thumb{b}" for s in ("left", "right")
                     for a, b in (("Metacarpal", "Proximal"), ("Proximal", "Intermediate"), ("Distal", "Distal"))}
        gltf.extensionsUsed = ["VRM"]
        gltf.extensions = {"VRM": {
            "exporterVersion": "toolpuppet", "specVersion": "0.0",
            "meta": {"title": meta_name, "version": "1", "author": "toolpuppet", "allowedUserName": "Everyone",
                     "violentUssageName": "Disallow", "sexualUssageName": "Disallow", "commercialUssageName": "Allow",
                     "licenseName": "CC0"},
            "humanoid": {"humanBones": [{"bone": vrm0_name.get(b, b), "node": offset + index[b], "useDefaultValues": True}
                                        for b in humanoid]},
            "firstPerson": {"firstPersonBone": offset + index["head"], "meshAnnotations": []},
            "blendShapeMaster": {"blendShapeGroups": []},
            "secondaryAnimation": {"boneGroups": [], "colliderGroups": []},
            "materialProperties": [{"name": "body", "shader": "VRM_USE_GLTFSHADER"}]}}
    gltf.buffers = [g.Buffer(byteLength=len(pk.blob))]
    gltf.set_binary_blob(bytes(pk.blob))
    return gltf


def avatar_bytes(kind: str, triangles: int = 2400) -> bytes:
    """The .vrm/.glb file of test avatar `kind`."""
    return b"".join(avatar_document(kind, triangles).save_to_bytes())


def write_test_avatars(directory: str | os.PathLike, triangles: int = 2400,
                       kinds: tuple[str, ...] = KINDS) -> dict[str, Path]:
    """Write the test avatars into `directory`; returns kind → path."""
    out = Path(directory)
    out.mkdir(parents=True, exist_ok=True)
    paths = {}
    for kind in kinds:
        path = out / FILE_NAMES[kind]
        tmp = path.with_suffix(path.suffix + ".tmp")
        tmp.write_bytes(avatar_bytes(kind, triangles))
        os.replace(tmp, path)
        paths[kind] = path
    return paths
