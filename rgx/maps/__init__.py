"""Maps: ROS map_server files and the built-in simulation environments.

May import: rgx.maps, rgx.algo, rgx.fileio.
"""

from rgx.maps.builtin import (
    BUILTIN_MAPS,
    DEFAULT_SEED,
    SMALL_MAPS,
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
from rgx.maps.starts import (
    MAX_ROBOTS,
    StartPoseError,
    parse_pose,
    read_starts,
    team_start_poses,
)

__all__ = [
    "BUILTIN_MAPS",
    "DEFAULT_SEED",
    "MAX_ROBOTS",
    "SMALL_MAPS",
    "BuiltinMap",
    "MapFile",
    "MapFormatError",
    "Pose",
    "StartPoseError",
    "UnknownMapError",
    "builtin_map",
    "clearance_m",
    "default_start_poses",
    "given_map",
    "load_map",
    "parse_pose",
    "reachable_free",
    "read_starts",
    "resolve_map",
    "save_map",
    "start_pose_comment",
    "team_start_poses",
]
