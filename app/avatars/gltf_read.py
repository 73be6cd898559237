"""Reading a glTF 2.0 file (.glb, .vrm, or .gltf JSON) into pygltflib's data model and numpy
arrays, refusing a bad file with one line that names it and what is wrong where.

The binary container (glTF 2.0 §4.4) is checked by hand before pygltflib sees it, so a truncated
or foreign file is reported with the byte offset: a 12-byte header (magic ``glTF``, version 2,
total length), then chunks of (uint32 length, uint32 type, data): the JSON chunk (``JSON``) first,
then an optional binary chunk (``BIN\\0``), all little-endian and 4-byte aligned. Accessors are
decoded here (pygltflib leaves them as bytes), bounds-checked against their buffer views.
"""

from __future__ import annotations

import base64
import json
import struct
from dataclasses import dataclass
from pathlib import Path
from urllib.parse import unquote

import numpy as np
import pygltflib as g

from toolpuppet.core.errors import ConfigError
from toolpuppet.core.input_files import read_input_file

MAX_AVATAR_BYTES = 512 * 2**20
"""The largest avatar file read (VRM models with their textures run to ~100 MB)."""

_COMPONENT = {5120: np.int8, 5121: np.uint8, 5122: np.int16, 5123: np.uint16, 5125: np.uint32, 5126: np.float32}
_WIDTH = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT2": 4, "MAT3": 9, "MAT4": 16}
_NORMALIZE = {np.int8: 127.0, np.uint8: 255.0, np.int16: 32767.0, np.uint16: 65535.0}
# Required extensions that change how geometry is stored: without them the arrays would read wrong.
UNREAD_EXTENSIONS = {"KHR_draco_mesh_compression": "Draco-compressed meshes",
                     "EXT_meshopt_compression": "meshopt-compressed buffers"}


@dataclass(frozen=True)
class GltfFile:
    """A parsed file: pygltflib's document, its buffers' bytes and the JSON as plain data."""

    path: Path
    doc: g.GLTF2
    json: dict
    buffers: list[bytes]

    def error(self, key: str | None, reason: str) -> ConfigError:
        return ConfigError(key, reason, file=str(self.path))

    def accessor(self, index: int) -> np.ndarray:
        """Accessor `index` as an array (count, width) (count,) for scalars; normalized integers as floats."""
        accs = self.doc.accessors or []
        key = f"accessors[{index}]"
        if not 0 <= index < len(accs):
            raise self.error(key, f"no such accessor (the file has {len(accs)})")
        a = accs[index]
        if a.sparse is not None:
            raise self.error(key, "sparse accessors are not read")
        if a.componentType not in _COMPONENT or a.type not in _WIDTH:
            raise self.error(key, f"unknown componentType {a.componentType} or type {a.type!r}")
        dtype = np.dtype(_COMPONENT[a.componentType]).newbyteorder("<")
        width, count = _WIDTH[a.type], int(a.count)
        if a.bufferView is None:
            out = np.zeros((count, width), dtype)
        else:
            view = self._view(a.bufferView, key)
            elem = dtype.itemsize * width
            stride = (self.doc.bufferViews[a.bufferView].byteStride or elem)
            start = int(a.byteOffset or 0)
            end = start + stride * (count - 1) + elem if count else start
            if end > len(view):
                raise self.error(key, f"reads bytes {start}..{end} of bufferView {a.bufferView}, which has {len(view)}")
            raw = np.frombuffer(view, np.uint8, count=end - start, offset=start) if count else np.zeros(0, np.uint8)
            if stride == elem:
                out = raw.view(dtype).reshape(count, width)
            else:
                out = np.lib.stride_tricks.as_strided(raw.view(dtype), (count, width), (stride, dtype.itemsize)).copy()
        if a.normalized and dtype.type in _NORMALIZE:
            out = np.maximum(out.astype(np.float64) / _NORMALIZE[dtype.type], -1.0)
        return out[:, 0] if width == 1 else out

    def _view(self, index: int, key: str) -> memoryview:
        views = self.doc.bufferViews or []
        if not 0 <= index < len(views):
            raise self.error(key, f"bufferView {index} does not exist (the file has {len(views)})")
        v = views[index]
        if not 0 <= v.buffer < len(self.buffers):
            raise self.error(f"bufferViews[{index}]", f"buffer {v.buffer} does not exist")
        buf = self.buffers[v.buffer]
        start, length = int(v.byteOffset or 0), int(v.byteLength)
        if start + length > len(buf):
            raise self.error(f"bufferViews[{index}]",
                             f"bytes {start}..{start + length} lie past the end of buffer {v.buffer} ({len(buf)} bytes)")
        return memoryview(buf)[start:start + length]

    def view_bytes(self, index: int, key: str) -> bytes:
        return bytes(self._view(index, key))

    def uri_bytes(self, uri: str, key: str) -> bytes:
        """The bytes of a data: URI or of a file next to this one."""
        if uri.startswith("data:"):
            head, _, data = uri.partition(",")
            try:
                return base64.b64decode(data) if head.endswith(";base64") else unquote(data).encode()
            except ValueError as e:
                raise self.error(key, f"bad data URI ({e})") from None
        path = self.path.parent / unquote(uri)
        try:
            return path.read_bytes()
        except OSError as e:
            raise self.error(key, f"cannot read {path} ({e.strerror})") from None


def read_gltf(path: str | Path) -> GltfFile:
    """Parse `path` (.glb/.vrm binary or .gltf JSON); ConfigError naming the file and byte offset."""
    path = Path(path)
    data = read_input_file(path, limit=MAX_AVATAR_BYTES, what="glTF or VRM avatar")

    def bad(reason: str) -> ConfigError:
        return ConfigError(None, reason, file=str(path))

    bin_chunk = None
    if data[:4] == b"glTF":
        if len(data) < 12:
            raise bad(f"truncated: {len(data)} bytes, shorter than the 12-byte GLB header")
        version, total = struct.unpack_from("<II", data, 4)
        if version != 2:
            raise bad(f"GLB version {version} at byte 4; only glTF 2.0 is read")
        if total > len(data):
            raise bad(f"truncated at byte {len(data)}: the GLB header (byte 8) says {total} bytes")
        chunks, off = [], 12
        while off < total:
            if off + 8 > total:
                raise bad(f"truncated chunk header at byte {off}")
            length, kind = struct.unpack_from("<II", data, off)
            if off + 8 + length > total:
                raise bad(f"truncated at byte {total}: the chunk at byte {off} says {length} bytes")
            chunks.append((kind, off, data[off + 8:off + 8 + length]))
            off += 8 + length
        if not chunks or chunks[0][0] != 0x4E4F534A:            # 'JSON'
            raise bad("the first GLB chunk (byte 12) is not the JSON chunk")
        text, json_at = chunks[0][2], chunks[0][1] + 8
        bin_chunk = next((c[2] for c in chunks[1:] if c[0] == 0x004E4942), None)   # 'BIN\0'
    elif data.lstrip()[:1] == b"{":
        text, json_at = data, 0
    else:
        raise bad(f"not a glTF file: starts with {data[:8]!r}, not the GLB magic 'glTF' or a JSON object")
    try:
        doc_json = json.loads(text.decode("utf-8"))
    except UnicodeDecodeError as e:
        raise bad(f"the JSON is not UTF-8 at byte {json_at + e.start}") from None
    except json.JSONDecodeError as e:
        raise bad(f"the JSON is not valid at byte {json_at + e.pos} ({e.msg})") from None
    except RecursionError:
        raise bad("the JSON nests too deeply") from None
    if not isinstance(doc_json, dict) or not isinstance(doc_json.get("asset"), dict):
        raise bad("not a glTF document: no 'asset' object")
    version = str(doc_json["asset"].get("version", ""))
    if not version.startswith("2."):
        raise bad(f"asset.version is {version!r}; only glTF 2.0 is read")
    required = doc_json.get("extensionsRequired") or []
    unread = [e for e in required if e in UNREAD_EXTENSIONS]
    if unread:
        raise bad(f"extensionsRequired: {unread[0]} ({UNREAD_EXTENSIONS[unread[0]]}) is not read; "
                  "export the model without it")
    try:
        doc = g.GLTF2.from_json(json.dumps(doc_json))
    except Exception as e:                        # pygltflib's schema errors come in many types
        raise bad(f"not a valid glTF document ({type(e).__name__}: {e})") from None
    f = GltfFile(path, doc, doc_json, [])
    for k, b in enumerate(doc.buffers or []):
        if b.uri is None:
            if k != 0 or bin_chunk is None:
                raise bad(f"buffers[{k}]: no uri and no GLB binary chunk")
            raw = bin_chunk
        else:
            raw = f.uri_bytes(b.uri, f"buffers[{k}].uri")
        if len(raw) < b.byteLength:
            raise bad(f"buffers[{k}]: truncated, {len(raw)} bytes of {b.byteLength}")
        f.buffers.append(raw)
    return f
