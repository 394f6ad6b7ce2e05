"""Robot: a URDF (+SRDF) as a pinocchio model with a planning group, limits, FK and Jacobians."""

from __future__ import annotations

import io
import logging
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pinocchio as pin
import yourdfpy

from armopt._validate import as_float_array, as_positive_vector
from armopt.collision.geometry import MeshResolver
from armopt.collision.robot_geometry import collision_bodies, robot_link_geometry
from armopt.errors import InvalidInputError, RobotModelError, UnknownNameError
from armopt.kinematics import KinematicChain

logger = logging.getLogger(__name__)

#: URDF has no acceleration limits; by default a joint may reach its velocity limit in 0.5 s,
#: i.e. acceleration limit = 2.0 [1/s] × velocity limit. Set ``robot.acceleration_limits`` to override.
DEFAULT_ACCELERATION_SCALE = 2.0  # [1/s]
#: Velocity used when a URDF joint gives none (or 0), with a warning.
DEFAULT_VELOCITY_LIMIT = 1.0  # [rad/s] or [m/s]
#: Limits of a continuous joint (URDF gives none).
CONTINUOUS_RANGE = 2 * np.pi  # [rad], the joint spans [-2π, 2π]

_MOVABLE = ("revolute", "continuous", "prismatic")


class Robot:
    """A kinematic model for planning: the joints on one chain are planned, all others held fixed.

    Build it with :meth:`from_urdf` (or :meth:`from_urdf_string`). Every joint vector in armopt
    follows :attr:`joint_names`.

    Attributes:
        name: the URDF robot name.
        joint_names: the planning group's joints, base to tip.
        lower, upper: position limits [rad] or [m].
        velocity_limits: [rad/s] or [m/s], from the URDF.
        acceleration_limits: [rad/s²] or [m/s²]; settable (default: ``DEFAULT_ACCELERATION_SCALE`` × velocity).
        base_link, tip_link: ends of the planning chain; ``tip_link`` is the default frame.
        named_states: the SRDF's ``group_state`` entries that cover the group, name → joint vector.
        disabled_collision_pairs: link pairs never checked (SRDF ``disable_collisions``), as sorted tuples.
        collision_links: the convex collision bodies, one :class:`LinkCollision` per piece of every
            link with collision geometry (read from the disk cache once built).
        link_geometry: each such link's pieces, excess and exact mesh (:class:`LinkGeometry`).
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
        source: str | None = None,
    ):
        self.source = source
        self.urdf_xml = urdf_xml
        self.srdf_xml = srdf_xml
        self.package_dirs = tuple(Path(p) for p in package_dirs)
        self.urdf_dir = urdf_dir
        self.mesh_resolver = MeshResolver(urdf_dir, self.package_dirs)
        self._urdf = _parse_urdf(urdf_xml)
        self.name = self._urdf.name
        links = [link.name for link in self._urdf.links]
        joints = {j.name: j for j in self._urdf.joints}
        parent_joint = {j.child: j for j in self._urdf.joints}
        roots = [name for name in links if name not in parent_joint]
        if len(roots) != 1:
            raise RobotModelError(f"URDF must have exactly one root link; found {roots}")
        self.root_link = roots[0]
        base = base_link or self.root_link
        tip = tip_link or _default_tip(links, parent_joint)
        for kind, name in (("link", base), ("link", tip)):
            if name not in links:
                raise UnknownNameError(kind, name, links)
        chain = []
        link = tip
        while link != base:
            if link not in parent_joint:
                raise RobotModelError(f"base_link {base!r} is not an ancestor of tip_link {tip!r}")
            chain.append(parent_joint[link])
            link = parent_joint[link].parent
        chain.reverse()
        group = [j for j in chain if j.type in _MOVABLE]
        bad = [j.name for j in chain if j.type not in _MOVABLE + ("fixed",)]
        if bad:
            raise RobotModelError(
                f"joints {bad} on the chain are floating/planar; armopt plans revolute, continuous and prismatic joints only"
            )
        if not group:
            raise RobotModelError(f"no movable joint between {base!r} and {tip!r}")
        self.base_link, self.tip_link = base, tip
        self.joint_names = [j.name for j in group]
        self.n = len(group)

        lower, upper, vel = [], [], []
        for j in group:
            lim = j.limit
            if j.type == "continuous":
                lo, hi = -CONTINUOUS_RANGE, CONTINUOUS_RANGE
            else:
                if lim is None or lim.lower is None or lim.upper is None or not lim.lower < lim.upper:
                    raise RobotModelError(f"joint {j.name!r} needs <limit lower=... upper=...> with lower < upper")
                lo, hi = float(lim.lower), float(lim.upper)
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

        # pinocchio: the full model, then every joint outside the group locked.
        try:
            full = pin.buildModelFromXML(urdf_xml)
        except Exception as exc:
            raise RobotModelError(f"pinocchio cannot build a model from this URDF: {exc}") from exc
        q_ref = pin.neutral(full)
        lock = []
        for jid in range(1, full.njoints):
            jname = full.names[jid]
            if jname in self.joint_names:
                continue
            lock.append(jid)
            uj = joints.get(jname)
            jm = full.joints[jid]
            if uj is not None and jm.nq == 1 and uj.limit is not None and uj.limit.lower is not None:
                lo, hi = float(uj.limit.lower), float(uj.limit.upper)
                q_ref[jm.idx_q] = min(max(0.0, lo), hi)
        self.model = pin.buildReducedModel(full, lock, q_ref) if lock else full
        if list(self.model.names)[1:] != self.joint_names:
            raise RobotModelError(f"pinocchio's group joints {list(self.model.names)[1:]} differ from the URDF chain {self.joint_names}")
        self.data = self.model.createData()
        self.chain = KinematicChain(self.model)
        self._frame_ids = {}
        for fid, f in enumerate(self.model.frames):
            # Prefer BODY frames over same-named joint frames.
            if f.name not in self._frame_ids or f.type == pin.FrameType.BODY:
                self._frame_ids[f.name] = fid
        self.frame_names = [n for n in self._frame_ids if n != "universe"]
        self.link_names = links

        self.named_states: dict[str, np.ndarray] = {}
        self.disabled_collision_pairs: set[tuple[str, str]] = set()
        if srdf_xml is not None:
            self._read_srdf(srdf_xml)
        self.link_geometry = robot_link_geometry(self)  # from the disk cache once built (armopt.collision.robot_geometry)
        self.collision_links = collision_bodies(self, self.link_geometry)

    # ------------------------------------------------------------------ construction
    @classmethod
    def from_urdf(
        cls,
        urdf_path: str | Path,
        srdf: str | Path | None = None,
        package_dirs: tuple[str | Path, ...] | list[str | Path] = (),
        base_link: str | None = None,
        tip_link: str | None = None,
    ) -> Robot:
        """Load a robot from a URDF file (and optionally its SRDF).

        Args:
            urdf_path: the URDF file.
            srdf: an SRDF file: disabled collision pairs and named states.
            package_dirs: where ``package://`` mesh names are looked up (besides the URDF's folder).
            base_link, tip_link: the planning chain (defaults: the root, and the last link of the
                longest chain).

        Raises:
            RobotModelError: unreadable or malformed URDF/SRDF, missing meshes.
            UnknownNameError: ``base_link``/``tip_link`` not in the URDF.
        """
        urdf_path = Path(urdf_path)
        try:
            urdf_xml = urdf_path.read_text()
            srdf_xml = Path(srdf).read_text() if srdf is not None else None
        except OSError as exc:
            raise RobotModelError(f"cannot read robot file: {exc}") from exc
        return cls(
            urdf_xml,
            srdf_xml=srdf_xml,
            urdf_dir=urdf_path.parent,
            package_dirs=tuple(Path(p) for p in package_dirs),
            base_link=base_link,
            tip_link=tip_link,
            source=str(urdf_path.resolve()),
        )

    @classmethod
    def from_urdf_string(
        cls,
        urdf_xml: str,
        srdf_xml: str | None = None,
        package_dirs: tuple[str | Path, ...] | list[str | Path] = (),
        base_link: str | None = None,
        tip_link: str | None = None,
    ) -> Robot:
        """Build a robot from URDF (and SRDF) text; meshes are looked up in ``package_dirs`` only."""
        return cls(
            urdf_xml,
            srdf_xml=srdf_xml,
            urdf_dir=None,
            package_dirs=tuple(Path(p) for p in package_dirs),
            base_link=base_link,
            tip_link=tip_link,
        )

    def _read_srdf(self, srdf_xml: str) -> None:
        try:
            root = ET.fromstring(srdf_xml)
        except ET.ParseError as exc:
            raise RobotModelError(f"SRDF is not valid XML: {exc}") from exc
        links = set(self.link_names)
        for el in root.iter("disable_collisions"):
            a, b = el.get("link1"), el.get("link2")
            if a in links and b in links:
                self.disabled_collision_pairs.add(tuple(sorted((a, b))))
        for el in root.iter("group_state"):
            values = {j.get("name"): j.get("value") for j in el.iter("joint")}
            if all(n in values for n in self.joint_names):
                try:
                    q = np.array([float(values[n]) for n in self.joint_names])
                except (TypeError, ValueError) as exc:
                    raise RobotModelError(f"SRDF group_state {el.get('name')!r} has a non-numeric value") from exc
                self.named_states[el.get("name")] = q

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
        arr = np.asarray(q, dtype=float) if not isinstance(q, np.ndarray) else q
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
        if Q.ndim == 1:
            pin.framesForwardKinematics(self.model, self.data, self._pin_q(Q))
            return np.asarray(self.data.oMf[fid].homogeneous).copy()
        return self.chain.frame_poses(Q, np.array([fid]))[:, 0]

    def jacobian(self, q: object, frame: str | None = None) -> np.ndarray:
        """World-aligned Jacobian of ``frame``'s origin: (6, n) [v; ω], or (k, 6, n) for a batch."""
        Q = self.check_configuration(q)
        fid = self.frame_id(frame)
        if Q.ndim == 1:
            J = pin.computeFrameJacobian(self.model, self.data, self._pin_q(Q), fid, pin.LOCAL_WORLD_ALIGNED)
            return np.asarray(J).copy()
        return self.chain.jacobian(Q, fid)

    def link_poses(self, Q: np.ndarray) -> np.ndarray:
        """World poses (k, L, 4, 4) of :attr:`collision_links` for configurations (k, n)."""
        ids = np.array([c.frame_id for c in self.collision_links])
        return self.chain.frame_poses(Q, ids)

    def _pin_q(self, q: np.ndarray) -> np.ndarray:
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


def _parse_urdf(urdf_xml: str) -> yourdfpy.Robot:
    try:
        urdf = yourdfpy.URDF.load(
            io.StringIO(urdf_xml),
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


def _default_tip(links: list[str], parent_joint: dict) -> str:
    """The last link of the longest chain: most movable joints from the root, then most joints, then last declared."""

    def depth(link: str) -> tuple[int, int]:
        movable = total = 0
        while link in parent_joint:
            j = parent_joint[link]
            movable += j.type in _MOVABLE
            total += 1
            link = j.parent
        return movable, total

    best = max(range(len(links)), key=lambda i: (*depth(links[i]), i))
    return links[best]
