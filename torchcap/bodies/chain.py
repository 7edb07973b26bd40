"""A body's kinematic chain as retargeting sees it: which joint angles turn which segment, and which landmarks of
a recorded skeleton each segment follows.

Convention (both dummies follow it): segment ``j``'s world rotation is ``W_j = W_parent @ L_j`` with ``L_j`` the
product, in listed order, of rotations about the fixed axes ``axes`` (``"x"``, ``"y"``, ``"z"`` of the parent's
frame) by the parameters ``params``; at zero angles every ``W`` is the identity; the segment's axis points along
``W_j @ rest`` (``rest`` a unit vector in the parent's frame). The root's parent is the world.

Landmarks are the points a recorded motion names (:mod:`torchcap.motions.names` maps a source's joints onto
them): ``root`` (hip centre), ``spine`` (the lower back, optional), ``neck`` (its base, between the shoulders),
``head`` (top of the head, or the head joint), and per side ``shoulder``, ``elbow``, ``wrist``, ``hip``, ``knee``,
``ankle`` and ``toe`` with ``_l`` or ``_r``.
"""

from __future__ import annotations

from dataclasses import dataclass

LANDMARKS = ("root", "spine", "neck", "head") + tuple(
    f"{part}_{side}" for part in ("shoulder", "elbow", "wrist", "hip", "knee", "ankle", "toe") for side in "lr")
#: landmarks a segment may do without (its parent's value, or a neighbour, stands in: :mod:`torchcap.motions.retarget`)
OPTIONAL = ("spine", "toe_l", "toe_r")


@dataclass(frozen=True)
class Link:
    """One segment of the chain.

    Attributes:
        segment: its index in the body's ``segment_names``; ``parent``: its parent's (-1: the world).
        params: indices of the posture parameters that turn it, one per letter of ``axes``.
        axes: the rotation axes in the parent's frame, applied in order (``L = R_a0 @ R_a1 @ ...``).
        rest: ``(3,)`` unit direction of the segment's axis in the parent's frame at zero angles.
        start, end: the landmarks the segment's axis follows (None: the segment keeps zero angles).
        twist: how the rotation about its own axis is set, where its joint can turn there: ``"left"`` (its frame's
            +y follows the left-minus-right lines of ``pairs``), ``"bend"`` (the plane in which its child link
            bends), or None (the least rotation from the parent's frame).
        pairs: ``(left, right)`` landmark pairs of a ``"left"`` twist.
        limits: ``(len(axes), 2)`` the joint limits of its angles (rad).
        from_rest: a one-angle link measured from the source's rest pose rather than from its landmarks' line
            (a foot: every skeleton draws its ankle-to-toe line at its own pitch).
    """

    segment: int
    parent: int
    params: tuple[int, ...]
    axes: str
    rest: tuple[float, float, float]
    start: str | None
    end: str | None
    limits: tuple[tuple[float, float], ...]
    twist: str | None = None
    pairs: tuple[tuple[str, str], ...] = ()
    from_rest: bool = False


@dataclass(frozen=True)
class Chain:
    """The links in tree order (every parent before its children), the root's position parameters and the
    landmarks the root follows, and the legs' segments (the clip is scaled by their length)."""

    links: tuple[Link, ...]
    position_params: tuple[int, int, int]
    legs: tuple[tuple[int, ...], ...]

    def link(self, segment: int) -> Link:
        return next(link for link in self.links if link.segment == segment)

    def children(self, segment: int) -> list[Link]:
        return [link for link in self.links if link.parent == segment]
