"""Reading exported glTF back with numpy: accessors and the node animation's world transforms."""

import json
import os
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from toolpuppet.core.rotations import quat_to_matrix

NP_OF = {5126: np.float32, 5123: np.uint16, 5125: np.uint32, 5121: np.uint8}
ROOT = Path(__file__).resolve().parents[1]
WIDTH = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT4": 16}


def read(doc, i):
    acc = doc.accessors[i]
    bv = doc.bufferViews[acc.bufferView]
    blob = doc.binary_blob()
    a = np.frombuffer(blob, NP_OF[acc.componentType], acc.count * WIDTH[acc.type], bv.byteOffset + (acc.byteOffset or 0))
    return a.reshape(acc.count, WIDTH[acc.type]) if WIDTH[acc.type] > 1 else a


def gltf_world(doc, n_keys):
    """World 4x4 of every node at every key, from the node rest TRS and the animation channels
    (rotation and translation channels; scale stays the node's)."""
    n = len(doc.nodes)
    trans = np.array([nd.translation or [0, 0, 0] for nd in doc.nodes], float)[None].repeat(n_keys, 0)
    rot = np.array([nd.rotation or [0, 0, 0, 1] for nd in doc.nodes], float)[None].repeat(n_keys, 0)
    (anim,) = doc.animations
    for c in anim.channels:
        vals = read(doc, anim.samplers[c.sampler].output).astype(float)
        (trans if c.target.path == "translation" else rot)[:, c.target.node] = vals
    local = np.zeros((n_keys, n, 4, 4))
    scale = np.array([nd.scale or [1, 1, 1] for nd in doc.nodes], float)
    local[..., :3, :3] = quat_to_matrix(rot / np.linalg.norm(rot, axis=-1, keepdims=True)) * scale[:, None, :]
    local[..., :3, 3] = trans
    local[..., 3, 3] = 1
    parent = {c: i for i, nd in enumerate(doc.nodes) for c in (nd.children or [])}
    world = np.zeros_like(local)
    done = set()

    def visit(i):
        if i in done:
            return
        if i in parent:
            visit(parent[i])
            world[:, i] = world[:, parent[i]] @ local[:, i]
        else:
            world[:, i] = local[:, i]
        done.add(i)

    for i in range(n):
        visit(i)
    return world


def validate(path, tmp_path) -> None:
    """The Khronos glTF validator (npm gltf-validator) reports no error and no warning on `path`;
    skipped where it is not installed."""
    node = shutil.which("node")
    found = [d for d in filter(None, [os.environ.get("TOOLPUPPET_GLTF_VALIDATOR"), str(ROOT / ".venv" / "node")])
             if node and (Path(d) / "node_modules" / "gltf-validator").is_dir()]
    if not found:
        pytest.skip("the Khronos glTF validator is not installed (make test installs it with npm into .venv/node)")
    script = tmp_path / "validate.cjs"
    script.write_text("const v = require('gltf-validator'); const fs = require('fs');\n"
                      "v.validateBytes(new Uint8Array(fs.readFileSync(process.argv[2])), {maxIssues: 200})"
                      ".then(r => console.log(JSON.stringify(r.issues)));\n")
    env = dict(os.environ, NODE_PATH=str(Path(found[0]) / "node_modules"))
    r = subprocess.run([node, str(script), str(path)], capture_output=True, text=True, env=env, timeout=60)
    assert r.returncode == 0, r.stderr
    issues = json.loads(r.stdout)
    assert issues["numErrors"] == 0, issues["messages"]
    assert issues["numWarnings"] == 0, issues["messages"]
