"""Synthetic studios shared by the tests and the benchmarks: random rigs, masks and postures."""

from __future__ import annotations

import math

import numpy as np
import torch

from torchcap.bodies.simple.model import SimpleDummy
from torchcap.cameras import DTYPE, Rig, look_at_rotation


def random_rig(gen: torch.Generator, n_cameras: int, distortion: bool = False, inside: bool = False) -> Rig:
    """Cameras around (or, with ``inside``, some within) a 2 m box at the origin, random sizes and intrinsics."""
    names, Ks, Rs, ts, dists, sizes = [], [], [], [], [], []
    for c in range(n_cameras):
        w = int(torch.randint(24, 90, (1,), generator=gen))
        h = int(torch.randint(24, 90, (1,), generator=gen))
        radius = 0.3 if inside and c == 0 else 3.0 + 2.0 * float(torch.rand(1, generator=gen))
        az = 2 * math.pi * float(torch.rand(1, generator=gen))
        el = (float(torch.rand(1, generator=gen)) - 0.3) * 1.2
        centre = torch.tensor([radius * math.cos(az) * math.cos(el), radius * math.sin(az) * math.cos(el),
                               1.0 + radius * math.sin(el)], dtype=DTYPE)
        target = torch.tensor([0.0, 0.0, 1.0], dtype=DTYPE) + 0.3 * torch.randn(3, generator=gen, dtype=DTYPE)
        up = torch.tensor([0.0, 0.0, 1.0], dtype=DTYPE) + 0.2 * torch.randn(3, generator=gen, dtype=DTYPE)
        R = look_at_rotation(centre, target, up)
        f = (0.6 + 0.8 * float(torch.rand(1, generator=gen))) * max(w, h)
        skew = 0.0 if c % 2 else 0.5 * float(torch.randn(1, generator=gen))
        K = torch.tensor([[f, skew, (w - 1) / 2 + float(torch.randn(1, generator=gen))],
                          [0.0, f * (0.9 + 0.2 * float(torch.rand(1, generator=gen))), (h - 1) / 2],
                          [0.0, 0.0, 1.0]], dtype=DTYPE)
        d = torch.zeros(5, dtype=DTYPE)
        if distortion:
            d = torch.tensor([0.1, 0.02, 0.002, 0.002, 0.005], dtype=DTYPE) * torch.randn(5, generator=gen, dtype=DTYPE)
        names.append(f"cam{c}")
        Ks.append(K)
        Rs.append(R)
        ts.append(-(R @ centre))
        dists.append(d)
        sizes.append([w, h])
    return Rig(names, torch.stack(Ks), torch.stack(Rs), torch.stack(ts), torch.stack(dists),
               torch.tensor(sizes, dtype=torch.long))


def random_masks(gen: torch.Generator, rig: Rig, kind: str = "blobs") -> torch.Tensor:
    """``(C, H, W)`` masks padded to the largest camera: random discs and rectangles, or noise."""
    w_max, h_max = int(rig.sizes[:, 0].max()), int(rig.sizes[:, 1].max())
    out = torch.zeros(len(rig), h_max, w_max, dtype=torch.bool)
    for c in range(len(rig)):
        w, h = (int(s) for s in rig.sizes[c])
        v, u = torch.meshgrid(torch.arange(h), torch.arange(w), indexing="ij")
        m = torch.zeros(h, w, dtype=torch.bool)
        if kind == "noise":
            m = torch.rand(h, w, generator=gen) < 0.6
        elif kind == "full":
            m[:] = True
        elif kind == "empty":
            pass
        else:
            for _ in range(int(torch.randint(1, 4, (1,), generator=gen))):
                cu, cv = float(torch.rand(1, generator=gen)) * w, float(torch.rand(1, generator=gen)) * h
                r = (0.1 + 0.35 * float(torch.rand(1, generator=gen))) * min(w, h)
                if float(torch.rand(1, generator=gen)) < 0.5:
                    m |= (u - cu) ** 2 + (v - cv) ** 2 <= r * r
                else:
                    m |= ((u - cu).abs() <= r) & ((v - cv).abs() <= 0.6 * r)
        out[c, :h, :w] = m
    return out


def random_poses(gen: torch.Generator, n: int, body: SimpleDummy | None = None, spread: float = 1.0) -> torch.Tensor:
    """``(n, 32)`` random postures within the joint limits, standing near the origin."""
    body = body or SimpleDummy()
    lo, hi = body.lower_limits.clone(), body.upper_limits.clone()
    lo[3], hi[3] = -math.pi, math.pi
    u = torch.rand(n, 32, generator=gen, dtype=DTYPE)
    mid = 0.5 * (lo + hi)
    poses = mid + spread * (u - 0.5) * (hi - lo)
    poses[:, 0:2] = 0.3 * (torch.rand(n, 2, generator=gen, dtype=DTYPE) - 0.5)
    poses[:, 2] = 1.0
    return body.clamp(poses)


def rendered_walk(frames: int, voxel_sizes: tuple[float, ...]):
    """The simple dummy's first ``frames`` walk frames in P1+top: ``(body, poses, rig, silhouettes, hulls)``, the
    hulls frame-major over ``voxel_sizes`` (metres): (frame 0, size 0), (frame 0, size 1), ..."""
    from torchcap.bodies.simple.motions import motion
    from torchcap.cameras import RigBatch
    from torchcap.cameras.presets import preset
    from torchcap.carving.carve import carve
    from torchcap.carving.grid import VoxelGrid

    body = SimpleDummy()
    poses = motion("walk", body)[:frames]
    rig = preset("P1+top")
    sil = body.render(poses, rig)
    hulls = carve(sil, RigBatch.stack([rig] * frames), [VoxelGrid.from_bounds(voxel_size=s) for s in voxel_sizes])
    return body, poses, rig, sil, hulls


def page_json(html: str) -> dict:
    """The data of a viewer page (:mod:`torchcap.view.page`), its blobs inflated to numpy arrays in
    ``data["arrays"]``: the browser's decoding, done in Python."""
    import base64
    import gzip
    import json
    import re

    text = re.search(r'<script type="application/json" id="torchcap-data">(.*?)</script>', html, re.S)
    assert text is not None, "not a torchcap viewer page"
    data = json.loads(text.group(1))
    types = {"int16": np.int16, "uint16": np.uint16, "int32": np.int32, "float32": np.float32}
    data["arrays"] = [np.frombuffer(gzip.decompress(base64.b64decode(b["data"])), dtype=types[b["dtype"]])
                      for b in data["blobs"]]
    return data


def page_array(data: dict, ref: dict) -> np.ndarray:
    """The array a page's ``{"blob": k, "shape": [...]}`` reference names (:func:`page_json`'s data)."""
    return data["arrays"][ref["blob"]].reshape(ref["shape"])


#: a Mixamo-style skeleton (name, parent, offset in cm, y up, facing +z) for :func:`synthetic_bvh`
_BVH_JOINTS = [("Hips", -1, (0, 0, 0)), ("Spine", 0, (0, 9, 0)), ("Spine1", 1, (0, 22, 0)), ("Neck", 2, (0, 20, 0)),
               ("Head", 3, (0, 10, 0))]
for _side, _x in (("Left", 1), ("Right", -1)):
    _k = len(_BVH_JOINTS)
    _BVH_JOINTS += [(f"{_side}Shoulder", 2, (_x * 4, 17, 0)), (f"{_side}Arm", _k, (_x * 14, 0, 0)),
                    (f"{_side}ForeArm", _k + 1, (_x * 28, 0, 0)), (f"{_side}Hand", _k + 2, (_x * 26, 0, 0))]
for _side, _x in (("Left", 1), ("Right", -1)):
    _k = len(_BVH_JOINTS)
    _BVH_JOINTS += [(f"{_side}UpLeg", 0, (_x * 9, -6, 0)), (f"{_side}Leg", _k, (0, -44, 0)),
                    (f"{_side}Foot", _k + 1, (0, -42, 0)), (f"{_side}ToeBase", _k + 2, (0, -6, 13))]


def synthetic_bvh(frames: int, fps: float = 120.0) -> str:
    """The text of a BVH as motion-capture libraries hold them (Mixamo names, y up, centimetres, channels
    ``Zrotation Xrotation Yrotation``): a walk along +z, a step cycle per second (tests, benchmarks)."""
    children: dict[int, list[int]] = {}
    for k, (_, parent, _) in enumerate(_BVH_JOINTS):
        children.setdefault(parent, []).append(k)
    lines = ["HIERARCHY"]

    def block(k: int, depth: int) -> None:
        name, parent, offset = _BVH_JOINTS[k]
        pad = "  " * depth
        channels = ("6 Xposition Yposition Zposition " if parent < 0 else "3 ") + "Zrotation Xrotation Yrotation"
        lines.extend([f"{pad}{'ROOT' if parent < 0 else 'JOINT'} {name}", f"{pad}{{",
                      f"{pad}  OFFSET {offset[0]} {offset[1]} {offset[2]}", f"{pad}  CHANNELS {channels}"])
        for child in children.get(k, []):
            block(child, depth + 1)
        if k not in children:
            lines.extend([f"{pad}  End Site", f"{pad}  {{", f"{pad}    OFFSET 0 5 0", f"{pad}  }}"])
        lines.append(f"{pad}}}")

    block(0, 0)
    phase = 2 * np.pi * np.arange(frames) / fps
    values = np.zeros((frames, 3 + 3 * len(_BVH_JOINTS)))
    values[:, 1], values[:, 2] = 95 + 2 * np.cos(2 * phase), 120 * np.arange(frames) / fps
    names = [j[0] for j in _BVH_JOINTS]
    for side, sign in (("Left", 1.0), ("Right", -1.0)):
        swing = sign * np.sin(phase)
        columns = {f"{side}UpLeg": (0, -25 * swing, 0), f"{side}Leg": (0, 20 + 20 * np.cos(phase + sign), 0),
                   f"{side}Arm": (-sign * 70, 20 * swing, 0), f"{side}ForeArm": (0, 0, -sign * 30)}
        for joint, (z, x, y) in columns.items():
            c = 3 + 3 * names.index(joint)  # after the root's six
            values[:, c:c + 3] = np.stack([np.broadcast_to(v, (frames,)) for v in (z, x, y)], -1)
    lines += ["MOTION", f"Frames: {frames}", f"Frame Time: {1 / fps:.8f}"]
    lines += [" ".join(f"{v:.5f}" for v in row) for row in values]
    return "\n".join(lines) + "\n"
