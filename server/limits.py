"""Every bound the service puts on a request, in one place.

A request past any of these gets a 4xx whose ``detail`` names the field and the limit (413 for the
body size, 422 for everything else); nothing past them reaches a solver process. They are chosen so
that every route answers within its time limit on a 2-core machine (a plan within
``options.time_limit`` + 10 %) and no reply grows past a few tens of MB. The README's "Service
limits" table lists them.
"""

from __future__ import annotations

# The bounds of the library's own types where they cross a boundary (joint vectors, coordinates,
# names, meshes, PlanOptions.n_waypoints and time_limit, rates) are defined once, with the types.
from armopt.problem import MAX_GOAL_FRAMES  # noqa: F401
from armopt.schema import (  # noqa: F401
    MAX_COORDINATE,
    MAX_FLOAT,
    MAX_JOINTS,
    MAX_LINKS,
    MAX_MESH_VERTICES,
    MAX_NAME,
    MAX_PLAN_WAYPOINTS,
    MAX_RATE,
    MAX_TIME_LIMIT,
    MIN_RATE,
    MIN_TIME_LIMIT,
)

#: Largest request body [bytes], counted as it streams in (chunked bodies too). Robot registration
#: carries its meshes base64-encoded.
MAX_BODY = 200 * 1024 * 1024
#: Deepest nesting of JSON arrays/objects anywhere in a request body (the deepest legitimate one,
#: a mesh obstacle's vertex list inside a plan request, is 5).
MAX_DEPTH = 16
#: Waypoints of a path given to /v1/timing or /v1/check [1].
MAX_PATH_WAYPOINTS = 10_000
#: Path constraints of one plan request [1].
MAX_CONSTRAINTS = 16
#: Attached (grasped) objects of one request [1].
MAX_ATTACHED = 16
#: Obstacles of one request [1].
MAX_OBSTACLES = 256
#: Seconds a solve may overrun its own time limit before its solver process is killed and the
#: request answered 504 (a backstop: a plan still running at its time limit is interrupted first, server/worker.py ``deadline``).
TIME_LIMIT_MARGIN = 10.0
#: Wall-clock limit of one /v1/ik, /v1/timing or /v1/check request [s]: interrupted then, 422
#: (the heaviest IK the bounds allow, 32 solutions x 1000 attempts x 10,000 iterations, ~10-15 s here).
ROUTE_TIME_LIMIT = 30.0
#: Wall-clock limit of building one registered robot's collision geometry [s] (the convex
#: decomposition of its meshes: tens of seconds for a mesh-heavy robot, cold). Past it the build
#: process is ended and the registration fails with a message, so one pathological mesh cannot
#: hold back every registration after it.
GEOMETRY_BUILD_TIME_LIMIT = 600.0
#: Samples of a /v1/timing reply (``duration / sample_period + 1``) [1]: 4 arrays of
#: 20,000 x joints numbers, ~10 MB of JSON for 7 joints.
MAX_SAMPLES = 20_000
#: Length of a URDF or SRDF text [characters].
MAX_ROBOT_TEXT = 5_000_000
#: Files of one registered robot [1]; their total decoded size [bytes].
MAX_ROBOT_FILES = 2_000
MAX_ROBOT_BYTES = 100 * 1024 * 1024
#: ``GET /v1/plans``: page size and offset [1].
MAX_PAGE, MAX_OFFSET = 500, 1_000_000_000
#: Robot ids: letters, digits, ``_``, ``-`` and ``.``, not starting with ``.`` or ``-``.
ROBOT_ID_PATTERN = r"^[A-Za-z0-9_][A-Za-z0-9_.-]{0,63}$"
#: A registered robot's file names: relative POSIX paths of such characters (no NUL, no ``\\``).
FILE_PATH_PATTERN = r"^[A-Za-z0-9_.][A-Za-z0-9_./+-]{0,255}$"


def json_depth_exceeds(value, limit: int = MAX_DEPTH) -> bool:
    """Whether ``value`` (parsed JSON) nests arrays/objects deeper than ``limit`` (iterative: any depth)."""
    stack = [(value, 1)]
    while stack:
        v, d = stack.pop()
        if isinstance(v, dict):
            v = v.values()
        elif not isinstance(v, list):
            continue
        if d > limit:
            return True
        stack.extend((x, d + 1) for x in v if isinstance(x, (dict, list)))
    return False
