"""A z-buffer: which triangle each pixel sees first.

Triangles are given by their corners' pixel coordinates and depths; a pixel centre ``(i, j)`` is covered by a
triangle when it lies inside its projection (edges included), and sees the covering triangle whose depth there
(interpolated linearly in the image, which is exact for depth's reciprocal and close for small triangles) is
least. Used for shading only: which pixels are foreground comes from the bodies' exact silhouettes.
"""

from __future__ import annotations

import torch

#: pixel tests per chunk (bounds the memory of one pass)
CHUNK = 2_000_000


def _cross(ax, ay, bx, by):
    return ax * by - ay * bx


def barycentric(corners: torch.Tensor, points: torch.Tensor) -> torch.Tensor:
    """Barycentric coordinates ``(Q, 3)`` of ``points`` ``(Q, 2)`` in triangles ``corners`` ``(Q, 3, 2)``
    (NaN-free: a degenerate triangle gives coordinates outside ``[0, 1]``)."""
    a, b, c = corners.unbind(1)
    area = _cross(b[:, 0] - a[:, 0], b[:, 1] - a[:, 1], c[:, 0] - a[:, 0], c[:, 1] - a[:, 1])
    safe = torch.where(area.abs() > 1e-12, area, torch.full_like(area, float("inf")))
    wa = _cross(b[:, 0] - points[:, 0], b[:, 1] - points[:, 1], c[:, 0] - points[:, 0], c[:, 1] - points[:, 1])
    wb = _cross(c[:, 0] - points[:, 0], c[:, 1] - points[:, 1], a[:, 0] - points[:, 0], a[:, 1] - points[:, 1])
    w = torch.stack([wa, wb, area - wa - wb], -1) / safe[:, None]
    return torch.where((area.abs() > 1e-12)[:, None], w, torch.full_like(w, -1.0))


def visible_faces(uv: torch.Tensor, depth: torch.Tensor, faces: torch.Tensor, height: int, width: int
                  ) -> torch.Tensor:
    """``(H, W)`` long: the index of the nearest triangle covering each pixel centre, -1 where none does.

    Args:
        uv: ``(V, 2)`` vertex pixel coordinates; depth: ``(V,)`` their depths (triangles with a corner at depth
            <= 0 are skipped); faces: ``(F, 3)`` vertex indices.
    """
    tri = uv[faces]  # (F, 3, 2)
    z = depth[faces]  # (F, 3)
    u0 = tri[..., 0].amin(-1).ceil().clamp(0, width - 1).long()
    u1 = tri[..., 0].amax(-1).floor().clamp(-1, width - 1).long()
    v0 = tri[..., 1].amin(-1).ceil().clamp(0, height - 1).long()
    v1 = tri[..., 1].amax(-1).floor().clamp(-1, height - 1).long()
    keep = (z > 0).all(-1) & (u1 >= u0) & (v1 >= v0)
    face = keep.nonzero()[:, 0]
    cols = (u1 - u0 + 1)[face]
    count = cols * (v1 - v0 + 1)[face]
    hits: list[tuple[torch.Tensor, torch.Tensor, torch.Tensor]] = []  # (pixel, depth, face) of covered centres
    ends = count.cumsum(0)
    start = 0
    while start < len(face):
        base = int(ends[start - 1]) if start else 0
        stop = max(start + 1, int(torch.searchsorted(ends, base + CHUNK, right=True)))
        n = count[start:stop]
        owner = torch.repeat_interleave(torch.arange(start, stop), n)
        k = torch.arange(len(owner)) - torch.repeat_interleave(ends[start:stop] - n - base, n)
        f = face[owner]
        i = u0[f] + k % cols[owner]
        j = v0[f] + k // cols[owner]
        w = barycentric(tri[f], torch.stack([i, j], -1).to(uv.dtype))
        inside = (w >= -1e-9).all(-1)
        hits.append(((j * width + i)[inside], (w * z[f]).sum(-1)[inside], f[inside]))
        start = stop
    winner = torch.full((height * width,), -1, dtype=torch.long)
    if hits:
        pix, d, f = (torch.cat(x) for x in zip(*hits))
        best = torch.full((height * width,), float("inf"), dtype=uv.dtype).scatter_reduce_(0, pix, d, "amin")
        at_best = d <= best[pix]  # of the triangles at a pixel's least depth the highest index wins: deterministic
        winner.scatter_reduce_(0, pix[at_best], f[at_best], "amax")
    return winner.reshape(height, width)


def visible_faces_reference(uv: torch.Tensor, depth: torch.Tensor, faces: torch.Tensor, height: int, width: int
                            ) -> torch.Tensor:
    """:func:`visible_faces` pixel by pixel, triangle by triangle (the slow, obvious version, for tests)."""
    out = torch.full((height, width), -1, dtype=torch.long)
    best = torch.full((height, width), float("inf"), dtype=uv.dtype)
    for f, (a, b, c) in enumerate(faces.tolist()):
        if min(float(depth[a]), float(depth[b]), float(depth[c])) <= 0:
            continue
        corners = uv[[a, b, c]]
        for j in range(height):
            for i in range(width):
                w = barycentric(corners[None], torch.tensor([[float(i), float(j)]], dtype=uv.dtype))[0]
                if bool((w >= -1e-9).all()):
                    d = float((w * depth[[a, b, c]]).sum())
                    if d < best[j, i] or (d == best[j, i] and f > out[j, i]):
                        best[j, i], out[j, i] = d, f
    return out
