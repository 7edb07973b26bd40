"""Cameras: the rig containers (:mod:`~torchcap.cameras.rig`, where the conventions are written down), the one
projection path (:mod:`~torchcap.cameras.projection`), the paper's rigs (:mod:`~torchcap.cameras.presets`) and
calibration files (anipose TOML :mod:`~torchcap.cameras.calibration`, EasyMocap YAML
:mod:`~torchcap.cameras.easymocap`, either through :func:`~torchcap.cameras.formats.read_rig_file`)."""

from torchcap.cameras.projection import (
    UNDISTORT_TOLERANCE,
    UndistortError,
    distort,
    nearest_pixel,
    normalised_to_pixels,
    perspective,
    pixel_coordinates,
    pixel_rays,
    pixels_to_normalised,
    project,
    project_coordinates,
    safe_depth,
    to_camera,
    undistort,
)
from torchcap.cameras.rig import DTYPE, Rig, RigBatch, intrinsics, look_at_rotation, make_rig

__all__ = ["DTYPE", "Rig", "RigBatch", "intrinsics", "look_at_rotation", "make_rig", "UNDISTORT_TOLERANCE",
           "UndistortError", "distort", "nearest_pixel", "normalised_to_pixels", "perspective", "pixel_coordinates",
           "pixel_rays", "pixels_to_normalised", "project", "project_coordinates", "safe_depth", "to_camera",
           "undistort"]
