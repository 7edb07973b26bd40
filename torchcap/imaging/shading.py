"""Shaded colour images of a posed dummy: Lambertian shading under one key light, a clothing colour per segment.

The foreground of every image is the body's exact silhouette (:meth:`torchcap.bodies.base.Body.render`); the
colour inside it comes from a z-buffer of the body's triangle mesh (:mod:`.raster`), projected through the
camera's distortion, so shading and outline agree to a fraction of a pixel. Silhouette pixels that no triangle
covers (the simple dummy's mesh is inscribed in its round solids) take the colour of the nearest covered pixel.
"""

from __future__ import annotations

import math

import torch
from scipy import ndimage

from torchcap.cameras import DTYPE, Rig, RigBatch, project
from torchcap.imaging.raster import visible_faces

#: where the key light comes from: azimuth (radians from +x) and elevation above the floor; floor shadows fall
#: the other way (:data:`torchcap.conditions.shadow.LIGHT_AZIMUTH`)
LIGHT_AZIMUTH = math.radians(30.0 + 180.0)
LIGHT_ELEVATION = math.radians(50.0)
#: light that reaches every surface (a fraction of the albedo)
AMBIENT = 0.35

#: clothing colours (linear RGB in [0, 1]) by the first keyword found in a segment's name
COLOURS = (
    ("head", (0.86, 0.62, 0.48)), ("neck", (0.86, 0.62, 0.48)), ("hand", (0.86, 0.62, 0.48)),
    ("foot", (0.85, 0.72, 0.15)),
    ("thigh", (0.62, 0.16, 0.12)), ("shank", (0.62, 0.16, 0.12)), ("pelvis", (0.62, 0.16, 0.12)),
    ("arm", (0.12, 0.32, 0.72)), ("shoulder", (0.12, 0.32, 0.72)),
    ("trunk", (0.12, 0.32, 0.72)), ("breast", (0.12, 0.32, 0.72)),
)
OTHER = (0.5, 0.5, 0.5)


def light_direction() -> torch.Tensor:
    """``(3,)`` unit vector towards the key light."""
    c = math.cos(LIGHT_ELEVATION)
    return torch.tensor([c * math.cos(LIGHT_AZIMUTH), c * math.sin(LIGHT_AZIMUTH), math.sin(LIGHT_ELEVATION)],
                        dtype=DTYPE)


def segment_colours(names) -> torch.Tensor:
    """``(J, 3)`` the clothing colour of each segment (:data:`COLOURS`)."""
    return torch.tensor([next((c for key, c in COLOURS if key in name), OTHER) for name in names], dtype=DTYPE)


def body_triangles(body, poses: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """The posed surface of either dummy: vertices ``(T, V, 3)``, faces ``(F, 3)`` and each face's segment
    ``(F,)``."""
    if hasattr(body, "vertex_segments"):  # the mesh dummy: one skinned surface
        faces = body.faces.long()
        return body.vertices(poses.to(DTYPE)), faces, body.vertex_segments.long()[faces[:, 0]]
    from torchcap.bodies.simple.meshes import solid_meshes

    sk = body(poses.to(DTYPE))
    verts, faces, segs, offset = [], [], [], 0
    for j, mesh in enumerate(solid_meshes(body)):
        local = torch.tensor(mesh.vertices, dtype=DTYPE)  # (v, 3) in the solid's frame
        verts.append(torch.einsum("tij,vj->tvi", sk.frames[:, j].to(DTYPE), local) + sk.starts[:, j, None])
        faces.append(torch.tensor(mesh.faces, dtype=torch.long) + offset)
        segs.append(torch.full((len(mesh.faces),), j, dtype=torch.long))
        offset += len(mesh.vertices)
    return torch.cat(verts, 1), torch.cat(faces), torch.cat(segs)


def face_normals(vertices: torch.Tensor, faces: torch.Tensor) -> torch.Tensor:
    """``(T, F, 3)`` unit normals of the faces (the right-hand rule on their corner order)."""
    tri = vertices[:, faces]  # (T, F, 3, 3)
    n = torch.linalg.cross(tri[:, :, 1] - tri[:, :, 0], tri[:, :, 2] - tri[:, :, 0], dim=-1)
    return n / n.norm(dim=-1, keepdim=True).clamp_min(1e-15)


def shade_camera(vertices: torch.Tensor, faces: torch.Tensor, albedo: torch.Tensor, normals: torch.Tensor,
                 silhouette: torch.Tensor, rig: Rig, camera: int) -> torch.Tensor:
    """One camera's shaded foreground ``(H, W, 3)`` in [0, 1] (zero outside ``silhouette`` ``(H, W)``).

    Args:
        vertices: ``(V, 3)`` one posture's surface; faces: ``(F, 3)``; albedo: ``(F, 3)`` colours;
        normals: ``(F, 3)`` unit normals (either orientation: a face is lit on the side the camera sees).
    """
    h, w = silhouette.shape
    uv, depth = project(vertices[None], RigBatch.stack([rig[camera]]))
    face = visible_faces(uv[0, 0], depth[0, 0], faces, h, w)
    centre = rig.centres[camera]
    towards_camera = centre - vertices[faces].mean(1)  # (F, 3)
    facing = torch.where(((normals * towards_camera).sum(-1) >= 0)[:, None], normals, -normals)
    lit = AMBIENT + (1 - AMBIENT) * (facing @ light_direction()).clamp_min(0)  # (F,)
    colour = albedo * lit[:, None]  # (F, 3)
    image = torch.zeros(h, w, 3, dtype=DTYPE)
    covered = face >= 0
    image[covered] = colour[face[covered]]
    gaps = silhouette & ~covered
    if bool(gaps.any()) and bool(covered.any()):  # inscribed mesh: take the nearest covered pixel's colour
        _, (jj, ii) = ndimage.distance_transform_edt(~covered.numpy(), return_indices=True)
        image[gaps] = image[torch.from_numpy(jj)[gaps], torch.from_numpy(ii)[gaps]]
    image[~silhouette] = 0
    return image

