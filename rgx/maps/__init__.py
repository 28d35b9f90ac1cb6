"""Maps: ROS map_server files and the built-in simulation environments.

May import: rgx.maps, rgx.algo, rgx.fileio.
"""

from rgx.maps.builtin import (
    BUILTIN_MAPS,
    DEFAULT_SEED,
    BuiltinMap,
    UnknownMapError,
    builtin_map,
    clearance_m,
    default_start_poses,
    given_map,
    reachable_free,
    resolve_map,
)
from rgx.maps.mapserver import (
    MapFile,
    MapFormatError,
    Pose,
    load_map,
    save_map,
    start_pose_comment,
)

__all__ = [
    "BUILTIN_MAPS",
    "DEFAULT_SEED",
    "BuiltinMap",
    "MapFile",
    "MapFormatError",
    "Pose",
    "UnknownMapError",
    "builtin_map",
    "clearance_m",
    "default_start_poses",
    "given_map",
    "load_map",
    "reachable_free",
    "resolve_map",
    "save_map",
    "start_pose_comment",
]
