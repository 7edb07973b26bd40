"""The paper's published figures (Bottino and Laurentini), for side-by-side reports.

Keys are ``(motion, rig, voxel_mm)`` with our motion and rig names; values are the
Table 1 / Table 3 statistics of the per-frame posture error in mm, and for the mesh dummy
Tables 4-7's statistics of the per-frame vertex error in mm. The paper's
"five cameras" are P1 plus the overhead camera (``P1+top``), its "four cameras" P1.
"""

from __future__ import annotations

STATS = ("mean", "std", "variance", "min", "max")


def _table(columns: list[tuple[str, str, int]], rows: dict) -> dict:
    return {key: {stat: rows[stat][i] for stat in STATS} for i, key in enumerate(columns)}


#: Table 1: the walk (42 frames), five and four cameras, 50, 35 and 20 mm voxels.
TABLE1 = _table(
    [("walk", "P1+top", 50), ("walk", "P1+top", 35), ("walk", "P1+top", 20),
     ("walk", "P1", 50), ("walk", "P1", 35), ("walk", "P1", 20)],
    {"mean": (10.259, 11.910, 11.900, 14.492, 15.944, 15.717),
     "std": (1.721, 2.673, 1.715, 2.747, 3.498, 3.447),
     "variance": (2.965, 7.147, 2.942, 7.550, 12.236, 11.883),
     "min": (7.160, 7.896, 9.070, 9.921, 9.982, 10.184),
     "max": (15.300, 20.761, 16.812, 21.023, 25.567, 23.637)},
)

#: Table 3: the run (32 frames) and the gymnastics (40 frames), five cameras.
TABLE3 = _table(
    [("run", "P1+top", 50), ("run", "P1+top", 35), ("run", "P1+top", 20),
     ("gymnastics", "P1+top", 50), ("gymnastics", "P1+top", 35), ("gymnastics", "P1+top", 20)],
    {"mean": (13.578, 12.953, 12.511, 14.310, 12.425, 11.280),
     "std": (2.682, 2.529, 2.270, 5.219, 5.857, 7.433),
     "variance": (7.193, 6.400, 5.157, 27.244, 34.308, 55.253),
     "min": (8.252, 8.211, 7.870, 2.955, 4.280, 3.401),
     "max": (18.613, 18.027, 16.790, 23.774, 23.083, 23.718)},
)

#: Table 2: mean error per body part (mm), walk, five cameras, 50 mm voxels (our segment names).
TABLE2 = {
    "neck": 11.27, "breast": 7.86, "right shoulder": 8.09, "right pelvis": 8.70, "left shoulder": 8.62,
    "left pelvis": 8.44, "right upper arm": 9.16, "right thigh": 8.12, "left upper arm": 9.43,
    "left thigh": 8.61, "right forearm": 12.91, "right shank": 10.22, "left forearm": 13.70, "left shank": 10.42,
}

def _mesh_table(motion: str, rows: dict) -> dict:
    """Tables 4-7: mean, maximum, minimum and standard deviation per voxel size (no variance)."""
    return {(motion, "P1+top", voxel): {"mean": mean, "max": mx, "min": mn, "std": std}
            for voxel, (mean, mx, mn, std) in rows.items()}


#: Tables 4-7: the mesh dummy (section 4.4), five cameras (P1 + overhead), vertex error (mm).
TABLE4 = _mesh_table("walk", {25: (17.05, 21.54, 12.61, 2.37), 35: (16.31, 23.25, 9.91, 3.23),
                              45: (18.69, 23.93, 11.60, 3.36)})
TABLE5 = _mesh_table("circular-walk", {25: (22.54, 34.18, 13.51, 3.99), 35: (21.67, 29.68, 12.07, 3.91),
                                       45: (22.90, 33.55, 12.64, 3.69)})
TABLE6 = _mesh_table("run", {25: (24.34, 37.22, 16.37, 5.03), 35: (18.44, 25.57, 9.20, 3.79),
                             45: (22.10, 31.61, 12.32, 4.55)})
TABLE7 = _mesh_table("gymnastics", {25: (18.57, 29.42, 12.22, 1.28), 35: (17.93, 32.65, 11.65, 3.97),
                                    45: (18.57, 30.90, 9.52, 4.42)})
MESH_TABLES = {**TABLE4, **TABLE5, **TABLE6, **TABLE7}

#: Where each published figure comes from, for captions: keys ``(body, motion, rig, voxel_mm)``.
SOURCES = {**{("simple", *k): "Table 1" for k in TABLE1}, **{("simple", *k): "Table 3" for k in TABLE3},
           **{("mesh", *k): "Table 4" for k in TABLE4}, **{("mesh", *k): "Table 5" for k in TABLE5},
           **{("mesh", *k): "Table 6" for k in TABLE6}, **{("mesh", *k): "Table 7" for k in TABLE7}}

#: What the paper reports about the arrangements (Fig. 11 gives D curves without units, so no numbers).
ARRANGEMENTS = (
    "three cameras in the plane: no satisfactory positioning; arm errors above 10 cm in many frames",
    "a fourth camera in the plane improves accuracy markedly, the overhead camera (top) again",
    "several four-camera arrangements give similar accuracy provided no two optical axes are close (P3 is worse)",
    "accuracy is better when the optical axes converge at the gait-cycle centre (hence ORT)",
)


#: The paper's experiments by the body it ran them with (a body the paper did not have has none).
PUBLISHED = {"simple": {**TABLE1, **TABLE3}, "mesh": MESH_TABLES}


def published(motion: str, rig: str, voxel_mm: float, body: str = "simple") -> dict | None:
    """The paper's statistics for a configuration, or None when the paper has no such experiment.

    For the simple dummy they are posture errors (Tables 1 and 3), for the mesh dummy vertex errors (Tables 4-7).
    """
    key = (motion, rig, int(voxel_mm)) if float(voxel_mm).is_integer() else None
    return PUBLISHED.get(body, {}).get(key)


def published_parts(motion: str, rig: str, voxel_mm: float, body: str = "simple") -> dict | None:
    """Table 2's per-part means when the configuration is the one it reports (walk, P1+top, 50 mm)."""
    return TABLE2 if (body, motion, rig, float(voxel_mm)) == ("simple", "walk", "P1+top", 50.0) else None
