"""Planning groups: which joints of a robot are planned, the way users define them.

A group is any set of movable joints — one arm, an arm with a torso, both arms of a two-armed
robot — given as a joint list, as an SRDF ``<group>`` (``<chain>``, ``<joint>``, ``<link>`` and
nested ``<group>`` entries, as MoveIt reads them), or as a chain ``base_link`` → ``tip_link``.
Every other movable joint is held at a value and still collides.

The pinocchio model of a group is the URDF's model with every other joint locked
(``buildReducedModel``), its joints then put in the group's order, so every joint vector in armopt
follows the order the user gave.
"""

from __future__ import annotations

import functools
import logging
import re
import xml.etree.ElementTree as ET
from collections.abc import Container
from dataclasses import dataclass, field

import numpy as np
import pinocchio as pin

from armopt.errors import InvalidInputError, RobotModelError, UnknownNameError

logger = logging.getLogger("armopt")

MOVABLE = ("revolute", "continuous", "prismatic")

#: Words in a joint's or link's name that mark a gripper joint (a finger, a jaw), not an arm joint.
GRIPPER_WORDS = re.compile(r"finger|gripper|jaw|claw|grasp|thumb|knuckle|pinch|tong", re.IGNORECASE)
#: The largest stroke [m] of a prismatic joint taken for a gripper finger: a Panda finger moves
#: 0.04 m, Baxter's 0.02 m, Tiago's 0.045 m; no arm in example-robot-data or pybullet_data has a
#: prismatic joint this short except in its hand (measured by tests/test_groups.py's robots).
GRIPPER_STROKE = 0.1
#: The largest range [rad] of a revolute joint named like a gripper that is taken for one: jaws
#: open less than half a turn (SO-101 1.9 rad, z1 1.6 rad), wrist rolls on links named "gripper"
#: turn more (SO-101 5.6 rad, SO-100 6.3 rad).
GRIPPER_ANGLE = np.pi


class JointOrderError(InvalidInputError):
    """A group's joints listed with a joint before one it hangs from; ``tree_order`` is a valid order."""

    def __init__(self, message: str, tree_order: list[str]):
        super().__init__(message)
        self.tree_order = tree_order


@dataclass
class Srdf:
    """What armopt reads from an SRDF: groups (in declaration order), disabled pairs, named states."""

    groups: dict[str, ET.Element] = field(default_factory=dict)
    disabled_pairs: list[tuple[str, str]] = field(default_factory=list)
    group_states: list[tuple[str, str | None, dict[str, str | None]]] = field(default_factory=list)

    robot_name: str = ""

    def names(self) -> tuple[set[str], set[str]]:
        """Every link and every joint name the SRDF refers to: (links, joints)."""
        links: set[str] = set()
        joints: set[str] = set()
        for el in self.groups.values():
            for child in el:
                name = child.get("name")
                if child.tag == "chain":
                    links.update(n for n in (child.get("base_link"), child.get("tip_link")) if n)
                elif child.tag == "joint" and name:
                    joints.add(name)
                elif child.tag == "link" and name:
                    links.add(name)
        for a, b in self.disabled_pairs:
            links.update((a, b))
        for _name, _group, values in self.group_states:
            joints.update(n for n in values if n)
        links.update(self.end_effector_links)
        return links, joints

    end_effector_links: list[str] = field(default_factory=list)

    def check_names(self, tree: Tree) -> None:
        """Raise if this SRDF names no link or joint of ``tree``'s URDF (another robot's SRDF), or
        most of them are unknown and the robot names differ; warn with the unknown names if a few
        do not match (many shipped SRDFs have a stray entry: those entries are then ignored).

        Raises:
            RobotModelError: the SRDF does not describe this URDF.
        """
        links, joints = self.names()
        bad_links, bad_joints = sorted(links - set(tree.links)), sorted(joints - set(tree.joints))
        unknown = len(bad_links) + len(bad_joints)
        if not unknown:
            return
        known = len(links) + len(joints) - unknown
        about = f"robot {tree.name!r}" + (f" (the SRDF is for robot {self.robot_name!r})" if self.robot_name != tree.name else "")
        listing = "; ".join(
            f"{len(bad)} unknown {kind}s: {', '.join(map(repr, bad[:10]))}{' ...' if len(bad) > 10 else ''}"
            for kind, bad in (("link", bad_links), ("joint", bad_joints))
            if bad
        )
        if known == 0 or (known < unknown and self.robot_name != tree.name):
            raise RobotModelError(
                f"the SRDF does not fit the URDF of {about}: {listing}; {known} of its {known + unknown} names match. "
                "Give the SRDF written for this URDF (or none: armopt then picks the arm's chain and derives collision pairs)"
            )
        logger.warning("the SRDF of %s names what its URDF does not have, ignored: %s", about, listing)

    @staticmethod
    def parse(text: str) -> Srdf:
        if not isinstance(text, str):
            raise InvalidInputError(f"SRDF must be XML text; got {type(text).__name__}")
        try:
            root = ET.fromstring(text.encode("utf-8") if text.lstrip().startswith("<?xml") else text)
        except ET.ParseError as exc:
            raise RobotModelError(f"SRDF is not valid XML: {exc}") from exc
        if root.tag != "robot":
            raise RobotModelError(f"SRDF must have <robot> as its root element; found <{root.tag}>")
        out = Srdf(robot_name=root.get("name") or "")
        out.end_effector_links = [link for el in root.iter("end_effector") if (link := el.get("parent_link"))]
        for el in root.findall("group"):
            name = el.get("name")
            if name:
                out.groups[name] = el
        for el in root.iter("disable_collisions"):
            a, b = el.get("link1"), el.get("link2")
            if a and b:
                out.disabled_pairs.append((a, b))
        for el in root.iter("group_state"):
            state = el.get("name")
            if not state:
                continue  # a state without a name cannot be asked for
            values = {joint: j.get("value") for j in el.iter("joint") if (joint := j.get("name"))}
            out.group_states.append((state, el.get("group"), values))
        return out


@dataclass(frozen=True)
class Tree:
    """The URDF's kinematic tree: links, joints by name, each link's parent joint, children."""

    links: list[str]
    joints: dict  # name -> yourdfpy joint
    parent_joint: dict  # child link -> yourdfpy joint
    children: dict  # link -> [yourdfpy joint]
    root: str
    name: str = ""  # the URDF's robot name

    @staticmethod
    def of(urdf) -> Tree:
        links = [link.name for link in urdf.links]
        joints = {j.name: j for j in urdf.joints}
        parent_joint = {j.child: j for j in urdf.joints}
        children: dict[str, list] = {name: [] for name in links}
        for j in urdf.joints:
            children.setdefault(j.parent, []).append(j)
        roots = [name for name in links if name not in parent_joint]
        if len(roots) != 1:
            raise RobotModelError(f"URDF must have exactly one root link; found {roots}")
        return Tree(links, joints, parent_joint, children, roots[0], str(getattr(urdf, "name", "") or ""))

    @property
    def movable(self) -> list[str]:
        return [n for n, j in self.joints.items() if j.type in MOVABLE]

    def chain(self, base: str, tip: str) -> list:
        """Joints from ``base`` to ``tip`` (every type), base first."""
        for name in (base, tip):
            if name not in self.parent_joint and name != self.root:
                raise UnknownNameError("link", name, self.links)
        out, link = [], tip
        while link != base:
            if link not in self.parent_joint:
                raise RobotModelError(f"base_link {base!r} is not an ancestor of tip_link {tip!r}")
            out.append(self.parent_joint[link])
            link = self.parent_joint[link].parent
        return out[::-1]

    def movable_ancestors(self, joint) -> list[str]:
        out, link = [], joint.parent
        while link in self.parent_joint:
            j = self.parent_joint[link]
            if j.type in MOVABLE:
                out.append(j.name)
            link = j.parent
        return out

    def has_movable_below(self, link: str, ignore: Container[str] = frozenset()) -> bool:
        """Whether a movable joint not in ``ignore`` hangs below ``link``."""
        return any(
            (j.type in MOVABLE and j.name not in ignore) or self.has_movable_below(j.child, ignore) for j in self.children.get(link, [])
        )

    def below(self, link: str) -> list:
        """Every joint below ``link`` (every type)."""
        out = []
        for j in self.children.get(link, []):
            out += [j, *self.below(j.child)]
        return out

    @functools.cached_property
    def gripper_joints(self) -> dict[str, str]:
        """The movable joints of the robot's hands (fingers, jaws), each with the reason it counts as one.

        A joint is gripper-like when it is mimicked or mimics another (finger pairs); when its
        name or its child link's name has a word of :data:`GRIPPER_WORDS` and it moves less than
        :data:`GRIPPER_ANGLE` rad or :data:`GRIPPER_STROKE` m; or when it is prismatic with a stroke
        under :data:`GRIPPER_STROKE` m and hangs from a revolute joint. It is a gripper joint when it
        and every movable joint below it are gripper-like, and it hangs from at least one movable
        joint that is not (an arm carries it). A default planning group never holds these
        joints: its tip is the link the hand hangs from.
        """
        mimicked = {j.mimic.joint for j in self.joints.values() if getattr(j, "mimic", None) is not None}
        like = {}
        for n, j in self.joints.items():
            if j.type in MOVABLE:
                reason = _gripper_like(self, j, mimicked)
                if reason:
                    like[n] = reason
        out = {}
        for n, reason in like.items():
            j = self.joints[n]
            if any(b.type in MOVABLE and b.name not in like for b in self.below(j.child)):
                continue
            if any(a not in like for a in self.movable_ancestors(j)):
                out[n] = reason
        return out

    def flange(self, link: str) -> str:
        """``link`` extended along fixed joints while there is exactly one child (a flange, a tool frame)."""
        seen = {link}
        while len(self.children.get(link, [])) == 1 and self.children[link][0].type == "fixed":
            link = self.children[link][0].child
            if link in seen:
                break
            seen.add(link)
        return link


@dataclass(frozen=True)
class Group:
    """A resolved planning group: joint names in order, the base link and one tip link per branch."""

    joints: list[str]
    base_link: str
    tip_links: list[str]
    name: str | None = None


def resolve_group(
    tree: Tree,
    srdf: Srdf | None,
    *,
    joints=None,
    group: str | None = None,
    base_link: str | None = None,
    tip_link: str | None = None,
) -> Group:
    """The group a robot plans, from the first of: ``joints``, ``group``, ``base_link``/``tip_link``,
    the SRDF's default group, the URDF's flange chain.

    The SRDF's default group is its largest one-limbed group that is not made of other groups
    (most movable joints; the first declared on a tie), e.g. Fetch's ``arm_with_torso``, the
    Panda's ``panda_arm``. One-limbed: its joints lie on one chain (one tip), so that a group of
    several limbs written out joint by joint (b1-z1's ``whole_body``, its four legs) is never the
    default over its arm (without an SRDF, a robot with two arms has no default at all); only an
    SRDF whose every group has several limbs has one of those as its default.
    Without an SRDF, the chain runs from the root to the last movable joint before the tree
    branches (a hand with two fingers, a torso with two arms) or ends, extended along fixed
    joints to the flange: never a finger chosen for being on the longest chain.
    """
    if srdf is not None:
        srdf.check_names(tree)
    given = [k for k, v in (("joints", joints), ("group", group)) if v is not None]
    if len(given) > 1 or (given and (base_link or tip_link)):
        raise InvalidInputError("give one of joints=, group= or base_link/tip_link to choose the planning group, not several")
    if joints is not None:
        names = _joint_list(joints, "joints")
        return _group_of(tree, names, None, None)
    if group is not None:
        if not isinstance(group, str):
            raise InvalidInputError(f"group must be an SRDF group name (a string); got {type(group).__name__}")
        if srdf is None:
            raise InvalidInputError(f"group={group!r} needs an SRDF that defines it; this robot was loaded without one")
        if group not in srdf.groups:
            raise UnknownNameError("SRDF group", group, srdf.groups)
        names, tips = _srdf_group(tree, srdf, group, ())
        if not names:
            raise RobotModelError(
                f"SRDF group {group!r} has no movable joint of robot {tree.name!r} (names it refers to that the URDF lacks are ignored)"
            )
        return _group_of(tree, names, tips, group)
    if base_link is not None or tip_link is not None:
        base = base_link or tree.root
        tip = tip_link or _flange_tip(tree, base)
        chain = tree.chain(base, tip)
        bad = [j.name for j in chain if j.type not in MOVABLE + ("fixed",)]
        if bad:
            raise RobotModelError(
                f"joints {bad} on the chain are floating/planar; armopt plans revolute, continuous and prismatic joints only"
            )
        names = [j.name for j in chain if j.type in MOVABLE]
        if not names:
            raise RobotModelError(f"no movable joint between {base!r} and {tip!r}")
        return Group(_check_planned(tree, names), base, [tip])
    if srdf is not None:
        default = _default_srdf_group(tree, srdf)
        if default is not None:
            names, tips = _srdf_group(tree, srdf, default, ())
            return _group_of(tree, names, tips, default)
    tip = _flange_tip(tree, tree.root)
    chain = tree.chain(tree.root, tip)
    names = [j.name for j in chain if j.type in MOVABLE]
    if not tree.movable:
        raise RobotModelError("the robot has no movable joint (revolute, continuous or prismatic): there is nothing to plan")
    if not names:
        branches = [j.name for j in tree.children.get(tip, []) if j.type in MOVABLE or tree.has_movable_below(j.child)]
        raise RobotModelError(
            f"the robot branches at {tip!r} before any movable joint ({len(branches)} branches: {branches}); "
            "choose the planning group with joints=[...], group=<SRDF group> or tip_link="
        )
    return Group(_check_planned(tree, names), tree.root, [tip])


def _joint_list(joints, what: str) -> list[str]:
    if isinstance(joints, str) or not all(isinstance(j, str) for j in joints):
        raise InvalidInputError(f"{what} must be a list of joint names; got {joints!r}")
    names = list(joints)
    if not names:
        raise InvalidInputError(f"{what} must name at least one joint")
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise InvalidInputError(f"{what} names {dup} more than once")
    return names


def _check_planned(tree: Tree, names: list[str]) -> list[str]:
    for n in names:
        if n not in tree.joints:
            raise UnknownNameError("joint", n, tree.movable)
        j = tree.joints[n]
        if j.type not in MOVABLE:
            raise InvalidInputError(f"joint {n!r} is {j.type}; a planning group holds revolute, continuous and prismatic joints only")
        if getattr(j, "mimic", None) is not None:
            raise InvalidInputError(
                f"joint {n!r} mimics {j.mimic.joint!r}; armopt plans independent joints only (leave it out of the group)"
            )
    index = {n: i for i, n in enumerate(names)}
    for n in names:
        for a in tree.movable_ancestors(tree.joints[n]):
            if a in index and index[a] > index[n]:
                raise JointOrderError(
                    f"joint {n!r} is listed before {a!r}, which moves it; list every joint after the joints it hangs from",
                    _tree_order(tree, names),
                )
    return names


def _tree_order(tree: Tree, names: list[str]) -> list[str]:
    """``names`` reordered as little as needed for every joint to follow the joints it hangs from."""
    left, out = list(names), list[str]()
    while left:
        placed = set(out)
        k = next(i for i, n in enumerate(left) if all(a in placed or a not in left for a in tree.movable_ancestors(tree.joints[n])))
        out.append(left.pop(k))
    return out


def _group_of(tree: Tree, names: list[str], tips: list[str] | None, name: str | None) -> Group:
    names = _check_planned(tree, names)
    planned = set(names)
    if tips is None:  # one tip per leaf of the group: the child of a joint no other group joint hangs from
        below = {a for n in names for a in tree.movable_ancestors(tree.joints[n]) if a in planned}
        tips = [tree.flange(tree.joints[n].child) for n in names if n not in below]
    # The base: the deepest link above every group joint.
    paths = []
    for n in names:
        path, link = [], tree.joints[n].parent
        while True:
            path.append(link)
            if link not in tree.parent_joint:
                break
            link = tree.parent_joint[link].parent
        paths.append(path[::-1])
    base = paths[0][0]
    for k in range(min(map(len, paths))):
        if len({p[k] for p in paths}) == 1:
            base = paths[0][k]
        else:
            break
    return Group(names, base, tips, name)


def _srdf_group(tree: Tree, srdf: Srdf, name: str, stack: tuple) -> tuple[list[str], list[str]]:
    if name in stack:
        raise RobotModelError(f"SRDF group {name!r} contains itself (through {' -> '.join(stack)})")
    if name not in srdf.groups:
        raise RobotModelError(f"SRDF group {stack[-1]!r} refers to the undefined group {name!r}")
    names: list[str] = []
    tips: list[str] = []

    def add(joint_names):
        for n in joint_names:
            if n not in names:
                names.append(n)

    for el in srdf.groups[name]:
        if el.tag == "chain":
            base, tip = el.get("base_link"), el.get("tip_link")
            if base is None or tip is None:
                raise RobotModelError(f"SRDF group {name!r}: <chain> needs base_link and tip_link")
            if not {base, tip} <= set(tree.links):
                continue  # a stray entry, reported by Srdf.check_names
            add(j.name for j in tree.chain(base, tip) if j.type in MOVABLE)
            tips.append(tip)
        elif el.tag == "joint":
            n = el.get("name")
            if n not in tree.joints:
                continue  # a stray entry, reported by Srdf.check_names
            if tree.joints[n].type in MOVABLE and getattr(tree.joints[n], "mimic", None) is None:
                add([n])
        elif el.tag == "link":
            j = tree.parent_joint.get(el.get("name"))
            if j is not None and j.type in MOVABLE and getattr(j, "mimic", None) is None:
                add([j.name])
        elif el.tag == "group":
            sub_name = el.get("name")
            if sub_name is None:
                raise RobotModelError(f"SRDF group {name!r}: <group> inside it needs name=<the group it includes>")
            sub, sub_tips = _srdf_group(tree, srdf, sub_name, (*stack, name))
            add(sub)
            tips.extend(t for t in sub_tips if t not in tips)
    names = _tree_order(tree, names)  # as MoveIt orders a group's joints: along the tree
    if not tips and names:
        tips = _group_of(tree, names, None, name).tip_links
    return names, tips


def _default_srdf_group(tree: Tree, srdf: Srdf) -> str | None:
    """The SRDF's default group (see :func:`resolve_group`): one-limbed before several limbs, then
    the most joints, then the first declared."""
    best, rank = None, (False, 0)
    for name, el in srdf.groups.items():
        if any(child.tag == "group" for child in el):
            continue
        try:
            names = _srdf_group(tree, srdf, name, ())[0]
        except (RobotModelError, UnknownNameError):
            continue
        if not names:
            continue
        r = (_limbs(tree, names) == 1, len(names))
        if r > rank:
            best, rank = name, r
    return best


def _limbs(tree: Tree, names: list[str]) -> int:
    """How many tips the joints ``names`` end in: joints of the set that no other joint of it hangs from."""
    planned = set(names)
    above = {a for n in names for a in tree.movable_ancestors(tree.joints[n]) if a in planned}
    return sum(n not in above for n in names)


def _flange_tip(tree: Tree, start: str) -> str:
    """From ``start``, down the only branch that has arm joints (movable joints that are not
    :attr:`Tree.gripper_joints`): to the link where the tree branches, or past the last arm joint
    along fixed joints to the flange, stopping at the link a hand's joints hang from.

    Raises:
        RobotModelError: the tree branches into two or more arms (2+ independent joints each).
    """
    hand = tree.gripper_joints
    link, last = start, None
    while True:
        branches = [
            j for j in tree.children.get(link, []) if (j.type in MOVABLE and j.name not in hand) or tree.has_movable_below(j.child, hand)
        ]
        if len(branches) != 1:
            break
        j = branches[0]
        link = j.child
        if j.type in MOVABLE:
            last = link
    arms = [j.name for j in branches if _independent_joints(tree, j, hand) >= 2]
    if len(arms) >= 2:
        raise RobotModelError(
            f"the robot branches at {link!r} into {len(arms)} arms (through {arms}); choose the planning group "
            "with joints=[...] (one arm, or both as one group), group=<SRDF group> or tip_link="
        )
    if last is None or branches:
        return link
    return tree.flange(last)


def _independent_joints(tree: Tree, joint, ignore=frozenset()) -> int:
    """Movable joints that mimic none and are not in ``ignore``, in ``joint`` and below it."""
    own = int(joint.type in MOVABLE and getattr(joint, "mimic", None) is None and joint.name not in ignore)
    return own + sum(_independent_joints(tree, j, ignore) for j in tree.children.get(joint.child, []))


def _gripper_like(tree: Tree, j, mimicked: set[str]) -> str | None:
    """Why joint ``j`` looks like a finger or a jaw (see :attr:`Tree.gripper_joints`), or None."""
    if getattr(j, "mimic", None) is not None:
        return f"mimics {j.mimic.joint}"
    if j.name in mimicked:
        return "mimicked by a finger"
    lim = j.limit
    span = None
    if j.type != "continuous" and lim is not None and lim.lower is not None and lim.upper is not None:
        span = float(lim.upper) - float(lim.lower)
    small = span is not None and span <= (GRIPPER_STROKE if j.type == "prismatic" else GRIPPER_ANGLE)
    word = GRIPPER_WORDS.search(j.name) or GRIPPER_WORDS.search(j.child)
    if word and small:
        return f"named {word.group(0)!r}, range {span:.3g}"
    if j.type == "prismatic" and small and any(tree.joints[a].type != "prismatic" for a in tree.movable_ancestors(j)):
        return f"prismatic stroke {span:.3g} m after a revolute joint"
    return None


# ---------------------------------------------------------------------------------- pinocchio
def group_model(urdf_xml: str, tree: Tree, planned: list[str], held: dict[str, float]) -> pin.Model:
    """pinocchio's model of the group: every joint but ``planned`` locked (at ``held`` values, or at
    0 clamped into the joint's limits), the remaining joints in the order of ``planned``."""
    xml, renamed = _distinct_frame_names(urdf_xml, tree, planned)
    try:
        full = pin.buildModelFromXML(xml)
    except Exception as exc:
        raise RobotModelError(f"pinocchio cannot build a model from this URDF: {exc}") from exc
    q_ref = pin.neutral(full)
    lock = []
    for jid in range(1, full.njoints):
        jname = renamed.get(full.names[jid], full.names[jid])
        if jname in planned:
            continue
        lock.append(jid)
        jm = full.joints[jid]
        if jname in held:
            value = held[jname]
        else:
            value = 0.0
        if jm.nq == 2:  # continuous: (cos, sin)
            q_ref[jm.idx_q], q_ref[jm.idx_q + 1] = np.cos(value), np.sin(value)
        elif jm.nq == 1:
            q_ref[jm.idx_q] = value
    try:
        model = pin.buildReducedModel(full, lock, q_ref) if lock else full
    except ValueError as exc:  # (pinocchio's: e.g. a frame name it finds twice)
        raise RobotModelError(f"pinocchio cannot hold the joints outside the group {planned}: {exc}") from exc
    order = list(model.names)[1:]
    if sorted(order) != sorted(planned):
        raise RobotModelError(f"pinocchio's group joints {order} differ from the group {planned}")
    return model if order == planned else _reordered(model, planned)


def _distinct_frame_names(urdf_xml: str, tree: Tree, planned: list[str]) -> tuple[str, dict[str, str]]:
    """The URDF with each joint that shares its name with a link and is locked (fixed, or movable
    but held) renamed ``<name>__joint``, and those new names -> the URDF's: pinocchio makes a frame
    of both the joint and the link, and its model reduction then refuses the ambiguous name
    (Baxter's fixed ``left_hand``; SO-100's jaw joint ``gripper`` on the link ``gripper``, held)."""
    links = set(tree.links)
    clash = {n for n, j in tree.joints.items() if n in links and (j.type == "fixed" or n not in planned)}
    if not clash:
        return urdf_xml, {}
    root = ET.fromstring(urdf_xml.encode("utf-8"))
    for el in root.iter("joint"):
        name = el.get("name")
        if name in clash and el.find("parent") is not None:
            el.set("name", f"{name}__joint")
        mimic = el.find("mimic")
        if mimic is not None and (followed := mimic.get("joint")) in clash:
            mimic.set("joint", f"{followed}__joint")
    return ET.tostring(root, encoding="unicode"), {n + "__joint": n for n in clash}


def _reordered(model: pin.Model, names: list[str]) -> pin.Model:
    """The same kinematic tree with its joints numbered in the order of ``names`` (parents first)."""
    new = pin.Model()
    new.name = model.name
    new.gravity = model.gravity
    old_id = {n: i for i, n in enumerate(model.names)}
    new_id = {0: 0}
    for name in names:
        j = old_id[name]
        jm = model.joints[j]
        qs, vs = slice(jm.idx_q, jm.idx_q + jm.nq), slice(jm.idx_v, jm.idx_v + jm.nv)
        jid = new.addJoint(
            new_id[model.parents[j]],
            jm,
            model.jointPlacements[j],
            name,
            model.effortLimit[vs],
            model.velocityLimit[vs],
            model.lowerPositionLimit[qs],
            model.upperPositionLimit[qs],
        )
        new_id[j] = jid
        new.inertias[jid] = model.inertias[j]
        njm = new.joints[jid]
        new.armature[njm.idx_v : njm.idx_v + njm.nv] = model.armature[vs]
        new.rotorInertia[njm.idx_v : njm.idx_v + njm.nv] = model.rotorInertia[vs]
        new.rotorGearRatio[njm.idx_v : njm.idx_v + njm.nv] = model.rotorGearRatio[vs]
    for fid in range(1, model.nframes):  # frame 0 is the universe, which a new model has already
        f = model.frames[fid]
        new.addFrame(pin.Frame(f.name, new_id[f.parentJoint], f.parentFrame, f.placement, f.type, f.inertia), False)
    return new
