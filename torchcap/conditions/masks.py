"""Segmentation errors as batched, seeded functions of boolean masks ``(..., H, W)``.

Distances are between pixel centres: a pixel lies within ``r`` of a set when some pixel of the set is at most
``r`` away (a disc of radius ``r`` as structuring element). Every function leaves the input untouched and draws
from the ``torch.Generator`` it is given, so a seed gives the same masks on any machine.
"""

from __future__ import annotations

import math

import torch


def disc(radius: float) -> torch.Tensor:
    """``(2k+1, 2k+1)`` float kernel of the pixel offsets within ``radius`` (``k = floor(radius)``)."""
    k = int(math.floor(radius))
    offsets = torch.arange(-k, k + 1, dtype=torch.float64)
    return ((offsets[:, None] ** 2 + offsets[None, :] ** 2) <= radius * radius + 1e-9).to(torch.float32)


def within(masks: torch.Tensor, radius: float) -> torch.Tensor:
    """Pixels within ``radius`` of a set pixel of ``masks`` ``(..., H, W)`` (a dilation by a disc); same shape."""
    if radius < 1:
        return masks.clone()
    kernel = disc(radius)
    k = kernel.shape[0] // 2
    flat = masks.reshape(-1, 1, *masks.shape[-2:]).to(torch.float32)
    hits = torch.nn.functional.conv2d(flat, kernel[None, None], padding=k)
    return (hits > 0.5).reshape(masks.shape)


def erode(masks: torch.Tensor, radius: float) -> torch.Tensor:
    """Erosion of ``masks`` ``(..., H, W)`` by a disc of ``radius`` pixels; a negative radius dilates. Beyond the
    image counts as background (a silhouette touching the border is eroded from it too)."""
    if radius < 0:
        return within(masks, -radius)
    if radius < 1:
        return masks.clone()
    p = int(math.floor(radius))
    background = torch.nn.functional.pad((~masks).to(torch.uint8), (p, p, p, p), value=1).bool()
    return ~within(background, radius)[..., p:-p, p:-p]


def majority(masks: torch.Tensor, radius: float) -> torch.Tensor:
    """The majority filter of ``masks`` ``(..., H, W)``: each pixel takes the label of more than half of the
    pixels within ``radius`` of it (a disc; beyond the image counts as background), the binary median a
    segmentation cleans ragged outlines and specks with; same shape. A disc holds an odd number of pixels, so
    there is no tie; below 1 px nothing changes."""
    if radius < 1:
        return masks.clone()
    kernel = disc(radius)
    k = kernel.shape[0] // 2
    h, w = masks.shape[-2:]
    padded = torch.nn.functional.pad(masks.to(torch.int16), (k, k, k, k))
    votes = torch.zeros(masks.shape, dtype=torch.int16)
    # one shifted sum per offset of the disc: exact counts, several times faster than a one-channel conv2d
    for dy, dx in kernel.nonzero().tolist():
        votes += padded[..., dy:dy + h, dx:dx + w]
    return 2 * votes > int(kernel.sum())


def boundary_band(masks: torch.Tensor, band: float) -> torch.Tensor:
    """Pixels within ``band`` pixels of the silhouette boundary, on either side: a pixel whose nearest pixel of the
    other label is at most ``band + 0.5`` away (the boundary runs half a pixel from each of its pixels)."""
    radius = band + 0.5
    return (masks & within(~masks, radius)) | (~masks & within(masks, radius))


def jitter(masks: torch.Tensor, band: float, generator: torch.Generator) -> torch.Tensor:
    """Each pixel of :func:`boundary_band` flips with probability 1/2: a ragged outline ``band`` pixels wide."""
    if band <= 0:
        return masks.clone()
    flip = boundary_band(masks, band) & (torch.rand(masks.shape, generator=generator) < 0.5)
    return masks ^ flip


def holes(masks: torch.Tensor, fraction: float, generator: torch.Generator, max_blobs: int = 2000) -> torch.Tensor:
    """Round blobs cut out of each silhouette (parts whose colour is close to the background's) until at least
    ``fraction`` of its area is gone. Blob radii are drawn between 5 % and 15 % of the square root of the
    silhouette's area (at least one pixel); each centre uniformly among the pixels still set."""
    if fraction <= 0:
        return masks.clone()
    shape = masks.shape
    flat = masks.reshape(-1, *shape[-2:]).clone()
    for i in range(flat.shape[0]):
        area = int(flat[i].sum())
        target = area * (1 - fraction)
        for _ in range(max_blobs if area else 0):
            pixels = flat[i].nonzero()
            if len(pixels) <= target:
                break
            y, x = pixels[int(torch.randint(len(pixels), (1,), generator=generator))].tolist()
            radius = max(1.0, math.sqrt(area) * float(0.05 + 0.1 * torch.rand((), generator=generator)))
            k = int(radius)
            y0, x0 = max(0, y - k), max(0, x - k)
            window = flat[i, y0:y + k + 1, x0:x + k + 1]
            yy = torch.arange(y0, y0 + window.shape[0])[:, None] - y
            xx = torch.arange(x0, x0 + window.shape[1])[None, :] - x
            window &= yy * yy + xx * xx > radius * radius
    return flat.reshape(shape)


def missing(frames: int, cameras: int, probability: float, generator: torch.Generator) -> torch.Tensor:
    """``(T, C)`` True where a camera's mask is missing for a frame (each independently with ``probability``)."""
    if probability <= 0:
        return torch.zeros(frames, cameras, dtype=torch.bool)
    return torch.rand(frames, cameras, generator=generator) < probability
