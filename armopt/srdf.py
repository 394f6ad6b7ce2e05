"""Disabled collision pairs for a robot that has no SRDF, found as MoveIt's setup assistant does.

A pair of links is never checked for self-collision when it is

* ``adjacent``: one link's pose relative to the other depends on at most one joint (parent and
  child, or links rigidly attached) — the checker skips these itself;
* ``default``: in collision at the default configuration (every joint at 0 clamped into its limits);
* ``always``: in collision in at least :data:`ALWAYS_FRACTION` of random configurations;
* ``never``: in collision in none of them.

Sampling covers every movable joint of the URDF (not only a planning group), so the pairs hold for
any group planned on the robot. :func:`write_srdf` writes them (with the reasons as comments) as an
SRDF that :meth:`armopt.Robot.from_urdf` reads back.
"""

from __future__ import annotations

import xml.sax.saxutils as su
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from armopt.errors import InvalidInputError

#: Random configurations sampled per robot (MoveIt's assistant offers 1,000–100,000; at 1,000 a
#: pair that collides in 0.3 % of the joint space is missed with probability 5 %).
DEFAULT_SAMPLES = 1000
#: A pair in collision in at least this fraction of the samples counts as always in collision
#: (MoveIt's assistant uses 95 %).
ALWAYS_FRACTION = 0.95


@dataclass
class DisabledPairs:
    """Link pairs to skip in self-collision checks, each with the reason it was found.

    Attributes:
        pairs: sorted (link, link) -> "adjacent", "default", "always" or "never".
        samples: random configurations the sampling used.
    """

    pairs: dict[tuple[str, str], str] = field(default_factory=dict)
    samples: int = 0

    def by_reason(self, reason: str) -> list[tuple[str, str]]:
        return sorted(p for p, r in self.pairs.items() if r == reason)


def derive_disabled_pairs(robot, samples: int = DEFAULT_SAMPLES, rng: np.random.Generator | int | None = 0) -> DisabledPairs:
    """The disabled collision pairs of ``robot``'s URDF, by sampling every movable joint.

    Args:
        robot: an :class:`armopt.Robot` (its SRDF, if any, is ignored: the pairs come from the geometry).
        samples: random configurations to sample.
        rng: seed or generator.
    """
    from armopt.collision import CollisionChecker
    from armopt.groups import MOVABLE
    from armopt.robot import Robot
    from armopt.scene import Scene

    if not isinstance(samples, int) or samples < 10:
        raise InvalidInputError(f"samples must be an integer >= 10; got {samples!r}")
    movable = [n for n, j in robot._tree.joints.items() if j.type in MOVABLE and getattr(j, "mimic", None) is None]
    whole = Robot(
        robot.urdf_xml,
        urdf_dir=robot.urdf_dir,
        package_dirs=robot.package_dirs,
        joints=_tree_sorted(robot, movable),
        warn_self_collision=False,
    )
    whole.disabled_collision_pairs = set()
    checker = CollisionChecker(whole, Scene())
    names = checker.link_names
    out = DisabledPairs(samples=samples)
    checked = {_pair(*p) for p in checker.self_pairs}
    for a in range(len(names)):
        for b in range(a + 1, len(names)):
            p = _pair(names[a], names[b])
            if p[0] != p[1] and p not in checked:
                out.pairs[p] = "adjacent"

    def colliding(q) -> set[tuple[str, str]]:
        return _self_contacts(checker, q)

    for p in colliding(whole.clip(np.zeros(whole.n))):
        out.pairs[p] = "default"
    gen = np.random.default_rng(rng)
    counts = dict.fromkeys(checked - set(out.pairs), 0)
    for q in whole.random_configurations(samples, gen):
        for p in colliding(q):
            if p in counts:
                counts[p] += 1
    for p, k in counts.items():
        if k == 0:
            out.pairs[p] = "never"
        elif k >= ALWAYS_FRACTION * samples:
            out.pairs[p] = "always"
    return out


def write_srdf(robot, pairs: DisabledPairs, path: str | Path | None = None) -> str:
    """An SRDF holding ``pairs`` (and the robot's planning group as a joint list); written to
    ``path`` if given. Returns the XML text."""
    lines = [
        '<?xml version="1.0" encoding="utf-8"?>',
        f"<!-- Disabled collision pairs derived by armopt from {pairs.samples} random configurations. -->",
        f'<robot name="{su.escape(robot.name)}">',
        '  <group name="armopt_group">',
        *(f'    <joint name="{su.escape(n)}"/>' for n in robot.joint_names),
        "  </group>",
    ]
    for (a, b), reason in sorted(pairs.pairs.items()):
        lines.append(f'  <disable_collisions link1="{su.escape(a)}" link2="{su.escape(b)}" reason="{reason}"/>')
    lines.append("</robot>")
    text = "\n".join(lines) + "\n"
    if path is not None:
        Path(path).write_text(text, encoding="utf-8")
    return text


def self_collisions_at_rest(robot) -> dict[str, list[tuple[str, str]]]:
    """Link pairs in self-collision at the default configuration and at each SRDF named state."""
    from armopt.collision import CollisionChecker
    from armopt.scene import Scene

    checker = CollisionChecker(robot, Scene())
    out = {}
    for state, q in {"default": robot.clip(np.zeros(robot.n)), **robot.named_states}.items():
        if not robot.within_limits(q, 1e-6):
            continue
        hits = sorted(_self_contacts(checker, q))
        if hits:
            out[state] = hits
    return out


def _self_contacts(checker, q: np.ndarray) -> set[tuple[str, str]]:
    """Link pairs in self-collision at q: contacts of the convex pieces confirmed on the exact geometry."""
    names = checker.link_names
    c = checker.distances(q, 0.0)
    pairs = {_pair(names[i], names[j]) for i, j, s in zip(c.link.tolist(), c.other.tolist(), c.other_is_link.tolist()) if s}
    return {p for p in pairs if checker.exact_clearance(q, p[0], p[1]) <= 0.0}


def _tree_sorted(robot, names: list[str]) -> list[str]:
    from armopt.groups import _tree_order

    return _tree_order(robot._tree, names)


__all__ = ["ALWAYS_FRACTION", "DEFAULT_SAMPLES", "DisabledPairs", "derive_disabled_pairs", "self_collisions_at_rest", "write_srdf"]


def _pair(a: str, b: str) -> tuple[str, str]:
    """The pair of link names in sorted order, as disabled pairs are keyed."""
    return (a, b) if a <= b else (b, a)
