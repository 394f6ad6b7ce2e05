"""Robot: a URDF (+SRDF) as a pinocchio model with a planning group, limits, FK and Jacobians."""

from __future__ import annotations

import io
import logging
import xml.etree.ElementTree as ET
from collections.abc import Iterable
from pathlib import Path

import numpy as np
import pinocchio as pin
import yourdfpy

from armopt._validate import as_float_array, as_positive_vector
from armopt.errors import InvalidInputError, RobotModelError, UnknownNameError
from armopt.groups import MOVABLE, Srdf, Tree, group_model, resolve_group
from armopt.kinematics import KinematicChain
from armopt.robot_files import MeshResolver

logger = logging.getLogger(__name__)

#: URDF has no acceleration limits; by default a joint may reach its velocity limit in 0.5 s,
#: i.e. acceleration limit = 2.0 [1/s] × velocity limit. Set ``robot.acceleration_limits`` to override.
DEFAULT_ACCELERATION_SCALE = 2.0  # [1/s]
#: Velocity used when a URDF joint gives none (or 0), with a warning.
DEFAULT_VELOCITY_LIMIT = 1.0  # [rad/s] or [m/s]
#: Limits of a continuous joint (URDF gives none).
CONTINUOUS_RANGE = 2 * np.pi  # [rad], the joint spans [-2π, 2π]


class Robot:
    """A kinematic model for planning: the joints of a planning group are planned, all others held.

    Build it with :meth:`from_urdf` (or :meth:`from_urdf_string`). Every joint vector in armopt
    follows :attr:`joint_names`.

    Attributes:
        name: the URDF robot name.
        joint_names: the planning group's joints, in the order given (parents before children).
        group_name: the SRDF group planned, if the group came from the SRDF.
        fixed_joints: every movable joint outside the group, with the value it is held at.
        lower, upper: position limits [rad] or [m].
        velocity_limits: [rad/s] or [m/s], from the URDF.
        acceleration_limits: [rad/s²] or [m/s²]; settable (default: ``DEFAULT_ACCELERATION_SCALE`` × velocity).
        base_link: the deepest link above every group joint; tip_links: one tip per branch of the
            group (the SRDF chain's tip, or the flange after its last joint); ``tip_link``, the
            first of them, is the default frame.
        named_states: the SRDF's ``group_state`` entries that cover the group, name → joint vector.
        disabled_collision_pairs: link pairs never checked (SRDF ``disable_collisions``), as sorted tuples.

    The robot holds no collision geometry: :mod:`armopt.collision` builds it from the robot's URDF
    (``armopt.collision.robot_geometry.link_geometry(robot)``, ``collision_bodies(robot)``) and
    keeps it with the robot.
    """

    def __init__(
        self,
        urdf_xml: str,
        *,
        srdf_xml: str | None = None,
        urdf_dir: Path | None = None,
        package_dirs: tuple[Path, ...] = (),
        base_link: str | None = None,
        tip_link: str | None = None,
        joints: list[str] | None = None,
        group: str | None = None,
        fixed_joints: dict[str, float] | None = None,
        source: str | None = None,
        warn_self_collision: bool = True,
        srdf_source: str | None = None,
    ):
        self.source = source
        self.srdf_source = srdf_source  # the SRDF file read, if it came from one
        self.urdf_xml = urdf_xml
        self.srdf_xml = srdf_xml
        self.package_dirs = tuple(Path(p) for p in package_dirs)
        self.urdf_dir = urdf_dir
        self.mesh_resolver = MeshResolver(urdf_dir, self.package_dirs)
        self._urdf = _parse_urdf(urdf_xml)
        self.name = self._urdf.name
        tree = Tree.of(self._urdf)
        self._tree = tree
        self.root_link = tree.root
        srdf = Srdf.parse(srdf_xml) if srdf_xml is not None else None
        grp = resolve_group(tree, srdf, joints=joints, group=group, base_link=base_link, tip_link=tip_link)
        self.group_name = grp.name
        self.base_link, self.tip_links = grp.base_link, list(grp.tip_links)
        self.tip_link = self.tip_links[0]
        self.joint_names = list(grp.joints)
        self.n = len(self.joint_names)
        planned = [tree.joints[n] for n in self.joint_names]

        lower, upper, vel = [], [], []
        for j in planned:
            lo, hi = _joint_range(j)
            lim = j.limit
            v = float(lim.velocity) if lim is not None and lim.velocity else 0.0
            if v <= 0:
                logger.warning("joint %s has no velocity limit; using %s", j.name, DEFAULT_VELOCITY_LIMIT)
                v = DEFAULT_VELOCITY_LIMIT
            lower.append(lo)
            upper.append(hi)
            vel.append(v)
        self.lower = np.array(lower)
        self.upper = np.array(upper)
        self.velocity_limits = np.array(vel)
        self._acceleration_limits = DEFAULT_ACCELERATION_SCALE * self.velocity_limits
        self.fixed_joints = _held_values(tree, self.joint_names, fixed_joints)

        # pinocchio: the full model with every joint outside the group locked, in the group's order.
        self.model = group_model(urdf_xml, tree, self.joint_names, self.fixed_joints)
        self.data = self.model.createData()
        self.chain = KinematicChain(self.model)
        self._frame_ids: dict[str, int] = {}
        for fid, f in enumerate(self.model.frames):
            # Prefer BODY frames over same-named joint frames.
            if f.name not in self._frame_ids or f.type == pin.FrameType.BODY:
                self._frame_ids[f.name] = fid
        self.frame_names = [n for n in self._frame_ids if n != "universe"]
        self.link_names = tree.links

        self.named_states: dict[str, np.ndarray] = {}
        self.disabled_collision_pairs: set[tuple[str, str]] = set()
        if srdf is not None:
            self._read_srdf(srdf)
        if warn_self_collision:
            self._warn_self_collisions(srdf is not None)

    def _warn_self_collisions(self, has_srdf: bool) -> None:
        from armopt.srdf import self_collisions_at_rest

        for state, pairs in self_collisions_at_rest(self).items():
            shown = ", ".join(f"{a}–{b}" for a, b in pairs[:6]) + (f" and {len(pairs) - 6} more" if len(pairs) > 6 else "")
            hint = (
                "derive disabled pairs with armopt.srdf.derive_disabled_pairs(robot) and write_srdf()"
                if not has_srdf
                else "the SRDF may lack disable_collisions entries for them"
            )
            # Without an SRDF this is what a user must act on; with one, the SRDF's authors chose
            # these states (MoveIt's Panda SRDF keeps a 'transport' pose in contact): say it once, quietly.
            log = logger.warning if not has_srdf else logger.info
            log("robot %s self-collides at its %s configuration (%s): %s", self.name, state, shown, hint)

    # ------------------------------------------------------------------ construction
    @classmethod
    def from_urdf(
        cls,
        urdf_path: str | Path,
        srdf: str | Path | None = None,
        package_dirs: str | Path | tuple[str | Path, ...] | list[str | Path] = (),
        base_link: str | None = None,
        tip_link: str | None = None,
        *,
        joints: list[str] | None = None,
        group: str | None = None,
        fixed_joints: dict[str, float] | None = None,
    ) -> Robot:
        """Load a robot from a URDF file (and optionally its SRDF).

        The planning group is the first of: ``joints``, ``group``, ``base_link``/``tip_link``, the
        SRDF's largest group, the chain from the root to the flange (see :func:`armopt.groups.resolve_group`).

        Args:
            urdf_path: the URDF file (expanded: a ``.xacro`` must be run through xacro first).
            srdf: an SRDF file (or its XML text): groups, disabled collision pairs, named states.
            package_dirs: a folder or a list of folders where ``package://`` mesh names are looked
                up (besides the URDF's folder): each package's own folder, or a folder holding packages.
            base_link, tip_link: the planning group as a chain.
            joints: the planning group as movable joint names, in the order of every joint vector
                (any subset: one arm, arm + torso, both arms of a two-armed robot).
            group: the planning group as an SRDF group name (chain, joint list or subgroups).
            fixed_joints: ``{joint: value}`` for movable joints outside the group; the others are
                held at 0 clamped into their limits. Held joints still collide.

        Raises:
            RobotModelError: unreadable or malformed URDF/SRDF, missing meshes.
            UnknownNameError: a link, joint or SRDF group not in the robot.
            InvalidInputError: arguments of the wrong type.
        """
        if not isinstance(urdf_path, (str, Path)):
            raise InvalidInputError(f"urdf_path must be a path to a URDF file; got {type(urdf_path).__name__}")
        urdf_path = Path(urdf_path)
        if urdf_path.name.endswith(".xacro"):
            raise RobotModelError(
                f"{urdf_path.name} is a xacro file: expand it to a URDF first (`xacro {urdf_path.name} > robot.urdf`, "
                "or the `xacro` Python package)"
            )
        try:
            urdf_xml = urdf_path.read_bytes().decode("utf-8")
        except OSError as exc:
            raise RobotModelError(f"cannot read robot file: {exc}") from exc
        except UnicodeDecodeError as exc:
            raise RobotModelError(f"{urdf_path.name} is not UTF-8 text: {exc}") from exc
        return cls(
            urdf_xml,
            srdf_xml=_srdf_text(srdf),
            urdf_dir=urdf_path.parent,
            package_dirs=_package_dirs(package_dirs),
            base_link=base_link,
            tip_link=tip_link,
            joints=joints,
            group=group,
            fixed_joints=fixed_joints,
            source=str(urdf_path.resolve()),
            srdf_source=str(Path(srdf).resolve()) if isinstance(srdf, (str, Path)) and not str(srdf).lstrip().startswith("<") else None,
        )

    @classmethod
    def from_urdf_string(
        cls,
        urdf_xml: str,
        srdf_xml: str | None = None,
        package_dirs: str | Path | tuple[str | Path, ...] | list[str | Path] = (),
        base_link: str | None = None,
        tip_link: str | None = None,
        *,
        joints: list[str] | None = None,
        group: str | None = None,
        fixed_joints: dict[str, float] | None = None,
    ) -> Robot:
        """Build a robot from URDF (and SRDF) text; meshes are looked up in ``package_dirs`` only.
        The other arguments are those of :meth:`from_urdf`."""
        if isinstance(urdf_xml, bytes):
            urdf_xml = urdf_xml.decode("utf-8")
        if not isinstance(urdf_xml, str):
            raise InvalidInputError(f"urdf_xml must be URDF text; got {type(urdf_xml).__name__}")
        if srdf_xml is not None and not isinstance(srdf_xml, str):
            raise InvalidInputError(f"srdf_xml must be SRDF text; got {type(srdf_xml).__name__}")
        return cls(
            urdf_xml,
            srdf_xml=srdf_xml,
            urdf_dir=None,
            package_dirs=_package_dirs(package_dirs),
            base_link=base_link,
            tip_link=tip_link,
            joints=joints,
            group=group,
            fixed_joints=fixed_joints,
        )

    def _read_srdf(self, srdf: Srdf) -> None:
        links = set(self.link_names)
        for a, b in srdf.disabled_pairs:
            if a in links and b in links:
                self.disabled_collision_pairs.add((a, b) if a <= b else (b, a))
        for name, _group, values in srdf.group_states:
            if all(n in values for n in self.joint_names):
                try:
                    q = np.array([float(values[n] or "") for n in self.joint_names])  # a missing value="" fails as non-numeric
                except ValueError as exc:
                    raise RobotModelError(f"SRDF group_state {name!r} has a non-numeric value") from exc
                self.named_states[name] = q

    @property
    def urdf(self) -> yourdfpy.Robot:
        """The parsed URDF (links with their collision and visual elements, joints), as yourdfpy reads it."""
        return self._urdf

    # ------------------------------------------------------------------ limits and checks
    @property
    def acceleration_limits(self) -> np.ndarray:
        """Acceleration limits [rad/s²]; URDF has none, see ``DEFAULT_ACCELERATION_SCALE``."""
        return self._acceleration_limits

    @acceleration_limits.setter
    def acceleration_limits(self, value: object) -> None:
        self._acceleration_limits = as_positive_vector(value, "acceleration_limits", self.n)

    def check_configuration(self, q: object, name: str = "q") -> np.ndarray:
        """``q`` as a float array of shape (n,) or (k, n); raises InvalidInputError otherwise."""
        try:
            arr = np.asarray(q, dtype=float) if not isinstance(q, np.ndarray) else q
        except (TypeError, ValueError) as exc:
            raise InvalidInputError(
                f"{name} must be {self.n} numbers (joint values in the order {self.joint_names}); got {q!r:.80}"
            ) from exc
        if np.ndim(arr) == 2:
            return as_float_array(arr, name, (None, self.n))
        if np.ndim(arr) != 1 or np.shape(arr)[0] != self.n:
            raise InvalidInputError(f"{name} must have {self.n} joint values in the order {self.joint_names}; got shape {np.shape(arr)}")
        return as_float_array(arr, name, (self.n,))

    def within_limits(self, q: object, tolerance: float = 1e-9) -> bool | np.ndarray:
        """True where ``q`` (n,) or (k, n) lies inside the position limits (with ``tolerance``)."""
        Q = self.check_configuration(q)
        ok = np.all((Q >= self.lower - tolerance) & (Q <= self.upper + tolerance), axis=-1)
        return bool(ok) if Q.ndim == 1 else ok

    def clip(self, q: object) -> np.ndarray:
        return np.clip(self.check_configuration(q), self.lower, self.upper)

    def random_configurations(self, k: int, rng: np.random.Generator | int | None = None) -> np.ndarray:
        """(k, n) configurations drawn uniformly within the limits."""
        rng = np.random.default_rng(rng)
        return rng.uniform(self.lower, self.upper, size=(k, self.n))

    def frame_id(self, frame: str | None) -> int:
        name = self.tip_link if frame is None else frame
        try:
            return self._frame_ids[name]
        except KeyError:
            raise UnknownNameError("frame", name, self.frame_names) from None

    # ------------------------------------------------------------------ kinematics
    def fk(self, q: object, frame: str | None = None) -> np.ndarray:
        """World pose ``T_world_frame`` of ``frame`` (default: ``tip_link``).

        Args:
            q: (n,) configuration, or (k, n) for a batch.
        Returns:
            (4, 4), or (k, 4, 4) for a batch.
        """
        Q = self.check_configuration(q)
        fid = self.frame_id(frame)
        T = self.chain.frame_poses(np.atleast_2d(Q), np.array([fid]))[:, 0]
        return T[0] if Q.ndim == 1 else T

    def jacobian(self, q: object, frame: str | None = None) -> np.ndarray:
        """World-aligned Jacobian of ``frame``'s origin: (6, n) [v; ω], or (k, 6, n) for a batch."""
        Q = self.check_configuration(q)
        J = self.chain.jacobian(np.atleast_2d(Q), self.frame_id(frame))
        return J[0] if Q.ndim == 1 else J

    def _pin_q(self, q: np.ndarray) -> np.ndarray:
        """q as pinocchio's configuration vector ((cos, sin) for a continuous joint), for its dynamics."""
        out = np.empty(self.model.nq)
        for j, jt in enumerate(self.chain.joints):
            idx = self.model.joints[j + 1].idx_q
            if jt.continuous:
                out[idx], out[idx + 1] = np.cos(q[j]), np.sin(q[j])
            else:
                out[idx] = q[j]
        return out

    def __repr__(self) -> str:
        return f"Robot({self.name!r}, joints={self.joint_names}, tip={self.tip_link!r})"


_XACRO = "this URDF still holds xacro macros (<xacro:...> elements): expand it first (`xacro robot.urdf.xacro > robot.urdf`)"


def _parse_urdf(urdf_xml: str) -> yourdfpy.Robot:
    data = urdf_xml.encode("utf-8")  # bytes, so that an encoding declaration (<?xml ... encoding=...?>) is read
    try:  # strictly first: yourdfpy falls back to a recovering parser that accepts broken XML
        root = ET.fromstring(data)
    except ET.ParseError as exc:
        if "unbound prefix" in str(exc) and "<xacro:" in urdf_xml:
            raise RobotModelError(_XACRO) from exc
        raise RobotModelError(f"malformed URDF: not well-formed XML ({exc})") from exc
    if any(el.tag.startswith(("{http://www.ros.org/wiki/xacro}", "{http://ros.org/wiki/xacro}")) for el in root.iter()):
        raise RobotModelError(_XACRO)
    if root.tag != "robot":
        raise RobotModelError(f"malformed URDF: the root element is <{root.tag}>, not <robot>")
    try:
        urdf = yourdfpy.URDF.load(
            io.BytesIO(data),
            build_scene_graph=False,
            build_collision_scene_graph=False,
            load_meshes=False,
            load_collision_meshes=False,
        )
    except Exception as exc:
        raise RobotModelError(f"malformed URDF: {exc}") from exc
    if urdf.robot is None or not urdf.robot.links:
        raise RobotModelError("malformed URDF: no <robot> with links")
    return urdf.robot


def _srdf_text(srdf: object) -> str | None:
    """An SRDF argument as XML text: a path to read, or the text itself."""
    if srdf is None:
        return None
    if isinstance(srdf, Path) or (isinstance(srdf, str) and not srdf.lstrip().startswith("<")):
        try:
            return Path(srdf).read_bytes().decode("utf-8")
        except OSError as exc:
            raise RobotModelError(f"cannot read SRDF file: {exc}") from exc
        except UnicodeDecodeError as exc:
            raise RobotModelError(f"SRDF {srdf} is not UTF-8 text: {exc}") from exc
    if isinstance(srdf, str):
        return srdf
    raise InvalidInputError(f"srdf must be a path to an SRDF file or its XML text; got {type(srdf).__name__}")


def _package_dirs(package_dirs: object) -> tuple[Path, ...]:
    """``package_dirs`` as folders: one path, or a list of paths (never a string read letter by letter)."""
    if isinstance(package_dirs, (str, Path)):
        package_dirs = [package_dirs]
    if not isinstance(package_dirs, Iterable):
        raise InvalidInputError(f"package_dirs must be a folder or a list of folders; got {type(package_dirs).__name__}")
    items = list(package_dirs)
    bad = [p for p in items if not isinstance(p, (str, Path)) or not str(p)]
    if bad:
        raise InvalidInputError(f"package_dirs must hold folder paths; got {bad[0]!r}")
    return tuple(Path(p) for p in items)


def _joint_range(j) -> tuple[float, float]:
    if j.type == "continuous":
        return -CONTINUOUS_RANGE, CONTINUOUS_RANGE
    lim = j.limit
    if lim is None or lim.lower is None or lim.upper is None or not lim.lower < lim.upper:
        raise RobotModelError(f"joint {j.name!r} needs <limit lower=... upper=...> with lower < upper")
    return float(lim.lower), float(lim.upper)


def _held_values(tree: Tree, planned: list[str], given: object) -> dict[str, float]:
    """Every movable joint outside the group with the value it is held at: ``given``'s, else 0
    clamped into its limits."""
    if given is None:
        given = {}
    if not isinstance(given, dict):
        raise InvalidInputError(f"fixed_joints must be a dict {{joint name: value}}; got {type(given).__name__}")
    held: dict[str, float] = {}
    for name, value in given.items():
        if name not in tree.joints or tree.joints[name].type not in MOVABLE:
            raise UnknownNameError("movable joint", name, tree.movable)
        if name in planned:
            raise InvalidInputError(f"fixed_joints names {name!r}, which is in the planning group; hold only joints outside it")
        try:
            v = float(value)
        except (TypeError, ValueError):
            raise InvalidInputError(f"fixed_joints[{name!r}] must be a number; got {value!r}") from None
        if not np.isfinite(v):
            raise InvalidInputError(f"fixed_joints[{name!r}] must be finite; got {v}")
        j = tree.joints[name]
        if j.type != "continuous":
            lo, hi = _joint_range(j)
            if not lo - 1e-9 <= v <= hi + 1e-9:
                raise InvalidInputError(f"fixed_joints[{name!r}] = {v} is outside its limits [{lo}, {hi}]")
        held[name] = v
    for name in tree.movable:
        if name in planned or name in held:
            continue
        j = tree.joints[name]
        lim = j.limit
        lo = float(lim.lower) if lim is not None and lim.lower is not None and j.type != "continuous" else -np.inf
        hi = float(lim.upper) if lim is not None and lim.upper is not None and j.type != "continuous" else np.inf
        held[name] = min(max(0.0, lo), hi) if lo <= hi else 0.0
    return held
