# SPDX-License-Identifier: GPL-3.0-or-later
"""Find the left-arm and thorax IK chains in a joint hierarchy, by name and, failing that, by shape.

Works on plain lists of names and parent indices, so the same code serves BVH skeletons and
Blender armatures.

Name matching:
    A name is split into lower-case tokens: namespaces (``mixamorig:``, ``Armature|``) and
    Blender's ``.001`` suffixes are dropped, camelCase and ``_ . - space`` separate tokens,
    and rig prefixes (``DEF``, ``ORG``, ``Bip01``, ``mixamorig``...) are ignored. ``left``/``l``
    tokens (``LeftArm``, ``upper_arm.L``, ``Bip01 L UpperArm``, ``Shoulder_L``) or an ``l``
    glued to a known word (``lhumerus``, SNU/ASF style) give the side; the remaining tokens,
    joined, are the *base* (``upperarm``, ``forearm``, ``hand``...).

Chain resolution (generic over naming schemes):
    1. forearm: a left joint whose base is a forearm word (``forearm``, ``lowerarm``,
       ``lowarm``, ``radius``, ``ulna``; ``elbow`` ranks lower), the top one of a run of
       segments (``forearm.L`` rather than ``forearm.L.001``);
    2. hand: the nearest descendant of the forearm (at most 3 levels down, the forearm's own helper
       segments not counted) named ``hand``,
       ``wrist`` or ``palm``; otherwise the forearm's child with the largest subtree;
    3. upper arm: the forearm's parent, moved up past the helper segments of the upper arm
       to its first segment (see *Helpers*);
    4. clavicle: the upper arm's parent if it is a left joint or a collar word, moved up past
       any further shoulder-girdle segments (``clavicle.L`` above ``shoulder01.L``); else none;
    5. thorax: the clavicle's parent (or the upper arm's parent when there is no clavicle): the
       spine joint the girdle hangs from.
    Because the upper arm is found from the forearm's parent, the ambiguous word
    "shoulder" resolves by position: CMU ``LeftShoulder`` (clavicle) above ``LeftArm``, and
    the Biped-like ``LeftShoulder`` (upper arm) below ``LeftCollar``, both come out right.

Helpers (twist, roll and split segments, which ride along with their animated rotation):
    a joint on the arm is a helper of its parent when its name says so (``twist``, ``roll``,
    ``helper``...), when it is a further segment of the same bone (the same *segment key*:
    the base without digits and twist words, so ``upperarm02.L`` under ``upperarm01.L``,
    ``DEF-forearm.L.001`` under ``DEF-forearm.L``, ``lowerarm_twist_01_l`` of ``lowerarm_l``),
    or, for a name that is no known body word, by shape: a child no longer than its parent
    that continues it in a straight line (within 10 degrees). Every non-role joint between the
    girdle and the hand, and the twist-named children of the arm joints that hang beside the
    chain (``upperarm_twist_01_l`` under ``upperarm_l``), are listed in ``ChainJoints.helpers``.

Right side: ``RIGHT_ARM`` and ``THORAX_RIGHT`` run the same rules with the side mirrored (``right``/``r``
tokens, ``rhumerus``; the hierarchy fallback takes the other arm, the one with the smaller x).

Hierarchy fallback (no forearm name found): the thorax is the deepest joint with at least
three children of which at least two start chains of four or more joints; the left arm is
the one of those two whose rest position has the larger x (the BVH convention: a
character facing +Z has its left hand at +X), or the first listed when no positions are
given; clavicle, upper arm, forearm and hand are the first four joints of that branch
(following, at each level, the child with the largest subtree).
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from typing import NamedTuple

import numpy as np

from .errors import ChainError

__all__ = ["ChainJoints", "CHAIN_KINDS", "find_chain", "split_name"]

#: Chain kinds and the roles of their IK joints, base first.
CHAIN_KINDS = {"LEFT_ARM": ("shoulder", "elbow", "wrist"), "THORAX": ("thorax", "shoulder", "elbow", "wrist"),
               "RIGHT_ARM": ("shoulder", "elbow", "wrist"), "THORAX_RIGHT": ("thorax", "shoulder", "elbow", "wrist")}
#: The side (``split_name``'s letter) each chain kind looks for: the right-side kinds mirror the left ones.
CHAIN_SIDES = {"LEFT_ARM": "L", "THORAX": "L", "RIGHT_ARM": "R", "THORAX_RIGHT": "R"}
#: Kinds that need a thorax joint.
THORAX_KINDS = ("THORAX", "THORAX_RIGHT")

_NOISE = {"def", "org", "mch", "drv", "bip", "bip01", "bip001", "mixamorig", "b", "j", "jnt", "joint", "bn",
          "bone", "ik", "fk", "c", "cc", "base", "sk", "skel"}
_FOREARM = {"forearm": 2, "lowerarm": 2, "lowarm": 2, "radius": 2, "ulna": 2, "forarm": 2, "elbow": 1}
_HAND = {"hand", "wrist", "palm"}
_COLLAR = {"clavicle", "collar", "shoulder", "clav", "collarbone", "scapula", "shoulderblade"}
_TWIST = ("twist", "roll", "helper", "ctrl", "pole", "target")
#: Words removed from a base to get its segment key (``upperarmtwist01`` -> ``upperarm``).
_SEGMENT_NOISE = re.compile(r"twist|roll|helper|bend|\d+")  # "bend": Daz Genesis ShldrBend > ShldrTwist
#: Body words: a joint named with one of these is never merged into its parent by shape alone.
_KNOWN = {"upperarm", "uparm", "arm", "humerus", "bicep", "biceps", "shldr", "spine", "chest", "thorax", "torso",
          "neck", "ab", "abdomen", "head", "hips", "pelvis", "lowerback", "upperback"}
#: Shape rule: largest angle (degrees) between a parent and a child that continues it.
_COLLINEAR_DEG = 10.0
_GLUED = {"humerus", "radius", "ulna", "hand", "clavicle", "wrist", "elbow", "forearm", "collar", "shoulder",
          "femur", "tibia", "foot", "toes", "upperarm", "lowerarm", "shldr"}


class ChainJoints(NamedTuple):
    """Joint indices of an arm chain in a hierarchy (``-1`` when a role has no joint).

    Attributes:
        thorax: the joint the left clavicle hangs from (the clavicle's parent).
        clavicle: the left clavicle/collar, or -1 when the upper arm hangs from the spine.
        shoulder: the upper-arm joint (the IK shoulder ball joint).
        elbow: the forearm joint (the elbow hinge).
        wrist: the hand joint (the wrist hinge); the end effector is its tail.
        names: the names of (thorax, clavicle, shoulder, elbow, wrist), ``""`` for -1.
        method: ``"names"``, ``"hierarchy"`` or ``"custom"``: how the chain was found.
        helpers: twist, roll, split and further girdle segments (not IK joints) that ride along
            with their animated rotation: the joints between the clavicle and the hand that have
            no role, root first, then twist-named joints hanging beside the arm.
    """

    thorax: int
    clavicle: int
    shoulder: int
    elbow: int
    wrist: int
    names: tuple[str, ...]
    method: str = "names"
    helpers: tuple[int, ...] = ()

    def ik_joints(self, kind: str) -> tuple[int, ...]:
        """IK joint indices of ``kind``: LEFT_ARM/RIGHT_ARM (shoulder, elbow, wrist) or THORAX/THORAX_RIGHT
        (thorax first)."""
        kind = _check_kind(kind)
        if kind in THORAX_KINDS and self.thorax < 0:
            raise ChainError(f"{kind} chain needs a thorax joint (the clavicle's parent), but none was found")
        return tuple(getattr(self, role) for role in CHAIN_KINDS[kind])


def _check_kind(kind: str) -> str:
    k = str(kind).upper()
    if k not in CHAIN_KINDS:
        raise ChainError(f"unknown chain kind {kind!r}: expected one of {sorted(CHAIN_KINDS)}")
    return k


def split_name(name: str) -> tuple[str, str]:
    """Split a joint name into ``(side, base)``.

    Args:
        name: joint or bone name, e.g. ``"mixamorig:LeftForeArm"``, ``"DEF-upper_arm.L.001"``.

    Returns:
        ``side`` in ``{"L", "R", ""}`` and the lower-case ``base`` without side and rig tokens,
        e.g. ``("L", "forearm")``, ``("L", "upperarm")``.
    """
    s = re.split(r"[:|]", name.strip())[-1]
    s = re.sub(r"\.\d+$", "", s)
    s = re.sub(r"([a-z0-9])([A-Z])", r"\1 \2", s)
    s = re.sub(r"([A-Z]+)([A-Z][a-z])", r"\1 \2", s)
    tokens = [t for t in re.split(r"[^A-Za-z0-9]+", s.lower()) if t]
    side = ""
    rest = []
    for t in tokens:
        if t in ("left", "l", "lft") and not side:
            side = "L"
        elif t in ("right", "r", "rgt") and not side:
            side = "R"
        elif t not in _NOISE:
            rest.append(t)
    base = "".join(rest)
    for word, letter in (("left", "L"), ("right", "R")):
        if not side and base.startswith(word) and len(base) > len(word):  # all-caps "LEFTFOREARM"
            side, base = letter, base[len(word):]
        elif not side and base.endswith(word) and len(base) > len(word):
            side, base = letter, base[:-len(word)]
    if not side and len(base) > 1 and base[0] in "lr" and (base[1:] in _GLUED
                                                            or _SEGMENT_NOISE.sub("", base[1:]) in _GLUED):
        side, base = base[0].upper(), base[1:]
    return side, base


def _strip_digits(base: str) -> str:
    return base.rstrip("0123456789")


def _is_twist(name: str) -> bool:
    low = name.lower()
    return any(w in low for w in _TWIST)


def _children_lists(parents: Sequence[int]) -> list[list[int]]:
    kids: list[list[int]] = [[] for _ in parents]
    for i, p in enumerate(parents):
        if 0 <= p < len(parents):
            kids[p].append(i)
    return kids


def _subtree_sizes(kids: list[list[int]], parents: Sequence[int]) -> list[int]:
    size = [1] * len(parents)
    order = _topological(parents)
    for i in reversed(order):
        for c in kids[i]:
            size[i] += size[c]
    return size


def _topological(parents: Sequence[int]) -> list[int]:
    kids = _children_lists(parents)
    out, stack = [], [i for i, p in enumerate(parents) if p < 0 or p >= len(parents)]
    while stack:
        i = stack.pop()
        out.append(i)
        stack.extend(reversed(kids[i]))
    return out


class _Names:
    """Per-joint name facts of one hierarchy, computed once: side, base and segment key."""

    def __init__(self, names: Sequence[str], parents: Sequence[int], rest_positions: np.ndarray | None,
                 side: str = "L") -> None:
        self.names = names
        self.side = side  # the arm looked for: "L", or "R" for the mirrored (right-side) chains
        self.parents = parents
        self.bases = [split_name(n) for n in names]
        self.keys = [_SEGMENT_NOISE.sub("", base) for _, base in self.bases]
        self.twist = [_is_twist(n) for n in names]
        self.pos = None if rest_positions is None else np.asarray(rest_positions, dtype=np.float64)

    def known(self, i: int) -> bool:
        """The joint's name is a body word (arm, girdle, spine...): names decide, not shape."""
        key = self.keys[i]
        return (key in _KNOWN or key in _COLLAR or key in _HAND or key in _FOREARM
                or self.bases[i][1] in _GLUED or "arm" in key)

    def continues(self, child: int, parent: int, below: int) -> bool:
        """Shape rule: ``child`` (whose next joint toward the hand is ``below``) is no longer than
        ``parent`` and continues it in a straight line."""
        if self.pos is None or below < 0:
            return False
        d_parent = self.pos[child] - self.pos[parent]
        d_child = self.pos[below] - self.pos[child]
        n_parent, n_child = float(np.linalg.norm(d_parent)), float(np.linalg.norm(d_child))
        if not (np.isfinite(n_parent) and np.isfinite(n_child)) or n_parent <= 0.0 or n_child <= 0.0:
            return False  # zero-length bones (CMU clavicles) carry no direction
        if n_child > 1.05 * n_parent:
            return False
        cos = float(d_parent @ d_child) / (n_parent * n_child)
        return cos >= float(np.cos(np.radians(_COLLINEAR_DEG)))

    def rides_along(self, child: int, parent: int, below: int = -1) -> bool:
        """``child`` is a helper segment of ``parent``: twist-named, the same segment, or by shape."""
        if self.twist[child]:
            return True
        if self.keys[child] and self.keys[child] == self.keys[parent] and self.bases[child][0] == self.bases[parent][0]:
            return True
        return not self.known(child) and self.continues(child, parent, below)

    def girdle(self, i: int) -> bool:
        """A shoulder-girdle joint: a joint of the side looked for, or a collar word."""
        side, base = self.bases[i]
        return side == self.side or _strip_digits(base) in _COLLAR or self.keys[i] in _COLLAR


def _up_run(i: int, below: int, facts: _Names) -> int:
    """Move from ``i`` (whose next joint toward the hand is ``below``) up to the first segment of its bone."""
    parents = facts.parents
    while True:
        p = parents[i]
        if p < 0 or not facts.rides_along(i, p, below):
            return i
        i, below = p, i


def _finish(thorax: int, clavicle: int, shoulder: int, elbow: int, wrist: int, names: Sequence[str],
            method: str) -> ChainJoints:
    idx = (thorax, clavicle, shoulder, elbow, wrist)
    return ChainJoints(thorax, clavicle, shoulder, elbow, wrist, tuple(names[i] if i >= 0 else "" for i in idx),
                       method)


def _find_hand(elbow: int, kids: list[list[int]], sizes: list[int], facts: _Names) -> int:
    """The hand below the forearm joint ``elbow``: the nearest hand-named descendant, at most 3 levels
    down not counting the forearm's own helper segments; else the child with the largest subtree, or -1."""
    bases = facts.bases
    frontier = [(elbow, 0)]
    while frontier:
        nxt = []
        for j, depth in frontier:
            for c in kids[j]:
                if _strip_digits(bases[c][1]) in _HAND and bases[c][0] in (facts.side, "") and not facts.twist[c]:
                    return c
                step = 0 if facts.rides_along(c, j) else 1  # a forearm segment costs no level
                if depth + step < 3:
                    nxt.append((c, depth + step))
        frontier = nxt
    if not kids[elbow]:
        return -1
    return max(kids[elbow], key=lambda c: (sizes[c], -c))


def _by_names(names: Sequence[str], parents: Sequence[int], rest_positions: np.ndarray | None,
              side: str = "L") -> ChainJoints | None:
    facts = _Names(names, parents, rest_positions, side)
    bases = facts.bases
    kids = _children_lists(parents)
    sizes = _subtree_sizes(kids, parents)
    candidates = []
    for i, (side, base) in enumerate(bases):
        rank = _FOREARM.get(base, _FOREARM.get(_strip_digits(base), _FOREARM.get(facts.keys[i], 0)))
        if side == facts.side and rank and not facts.twist[i]:
            p = parents[i]
            if p >= 0 and (bases[p] == bases[i] or (facts.keys[p] == facts.keys[i] and bases[p][0] == side)):
                continue  # a lower segment of the same forearm
            candidates.append((-rank, i))
    for _, elbow in sorted(candidates):
        wrist = _find_hand(elbow, kids, sizes, facts)
        if wrist < 0:
            continue
        shoulder = parents[elbow]
        if shoulder < 0:
            continue
        shoulder = _up_run(shoulder, elbow, facts)
        clavicle = parents[shoulder]
        thorax = -1
        if clavicle >= 0:
            clavicle = _up_run(clavicle, shoulder, facts)
            if facts.girdle(clavicle):
                while parents[clavicle] >= 0 and facts.girdle(parents[clavicle]):  # further girdle segments
                    clavicle = _up_run(parents[clavicle], clavicle, facts)
                thorax = parents[clavicle]
            else:
                clavicle, thorax = -1, clavicle
        return _finish(thorax, clavicle, shoulder, elbow, wrist, names, "names")
    return None


def _helpers(chain: ChainJoints, parents: Sequence[int], kids: list[list[int]], facts: _Names) -> tuple[int, ...]:
    """Joints that ride along: the non-role joints from the clavicle (or shoulder) down to the hand,
    root first, then twist-named children of the arm joints that are not on that path."""
    top = chain.clavicle if chain.clavicle >= 0 else chain.shoulder
    roles = {chain.thorax, chain.clavicle, chain.shoulder, chain.elbow, chain.wrist}
    path = [chain.wrist]
    while path[-1] != top and parents[path[-1]] >= 0:
        path.append(parents[path[-1]])
    path.reverse()
    inside = [j for j in path if j not in roles]
    arm = path[path.index(chain.shoulder):-1] if chain.shoulder in path else []
    beside = [c for j in arm for c in kids[j] if c not in path and facts.twist[c]]
    return tuple(inside + beside)


def _by_hierarchy(names: Sequence[str], parents: Sequence[int],
                  rest_positions: np.ndarray | None, side: str = "L") -> ChainJoints | None:
    kids = _children_lists(parents)
    sizes = _subtree_sizes(kids, parents)
    depth = [0] * len(parents)
    for i in _topological(parents):
        depth[i] = depth[parents[i]] + 1 if parents[i] >= 0 else 0

    def branch(c: int) -> list[int]:
        out = [c]
        while kids[out[-1]] and len(out) < 4:
            out.append(max(kids[out[-1]], key=lambda k: (sizes[k], -k)))
        return out

    best = None
    for i in range(len(parents)):
        if len(kids[i]) < 3:
            continue
        arms = [branch(c) for c in kids[i]]
        arms = [a for a in arms if len(a) == 4]
        if len(arms) >= 2 and (best is None or depth[i] > depth[best[0]]):
            best = (i, arms)
    if best is None:
        return None
    thorax, arms = best
    arms = sorted(arms, key=lambda a: -sizes[a[0]])[:2]
    arms.sort(key=lambda a: a[0])
    if rest_positions is not None:
        pos = np.asarray(rest_positions, dtype=np.float64)
        arms.sort(key=lambda a: -float(pos[a[3], 0]))
    # the left arm has the larger x (or is listed first); the right arm is the other one
    clavicle, shoulder, elbow, wrist = arms[0 if side == "L" else 1]
    return _finish(thorax, clavicle, shoulder, elbow, wrist, names, "hierarchy")


def _custom(names: Sequence[str], parents: Sequence[int], custom: Sequence[str]) -> ChainJoints:
    index = {n: i for i, n in enumerate(names)}
    missing = [n for n in custom if n not in index]
    if missing:
        raise ChainError(f"custom chain: joint(s) {missing} not found among {len(names)} joints")
    ids = [index[n] for n in custom]
    if len(ids) not in (3, 4):
        raise ChainError(f"custom chain needs 3 names (shoulder, elbow, wrist) or 4 (thorax first), got {len(ids)}")

    def ancestors(i: int) -> list[int]:
        out = []
        while parents[i] >= 0:
            i = parents[i]
            out.append(i)
        return out

    for a, b in zip(ids[:-1], ids[1:]):
        if a not in ancestors(b):
            raise ChainError(f"custom chain: {names[a]!r} is not an ancestor of {names[b]!r}")
    shoulder, elbow, wrist = ids[-3:]
    up = parents[shoulder]
    if len(ids) == 4:
        thorax = ids[0]
        clavicle = up if up != thorax else -1
    else:
        clavicle = up
        thorax = parents[up] if up >= 0 else -1
    return _finish(thorax, clavicle, shoulder, elbow, wrist, names, "custom")


def find_chain(names: Sequence[str], parents: Sequence[int], kind: str = "LEFT_ARM", *,
               custom: Sequence[str] | None = None, rest_positions: np.ndarray | None = None) -> ChainJoints:
    """Find the left arm (and the thorax above it) in a hierarchy, or the right one (its mirror).

    Args:
        names: ``(J,)`` joint or bone names.
        parents: ``(J,)`` parent index of each joint, -1 for roots.
        kind: ``"LEFT_ARM"`` or ``"THORAX"``; THORAX additionally requires a thorax joint.
            ``"RIGHT_ARM"`` and ``"THORAX_RIGHT"`` are their mirrors: the same rules with the side
            tokens mirrored (``right``/``r``, ``.R``, ``_r``, ``rhumerus``), and the hierarchy fallback
            takes the arm with the smaller x.
        custom: explicit chain names, ``(shoulder, elbow, wrist)`` or ``(thorax, shoulder, elbow,
            wrist)``; each must be an ancestor of the next. Skips the search.
        rest_positions: optional ``(J, 3)`` rest positions (joint heads), used by the hierarchy
            fallback to tell left (+X) from right and by the shape rule for helper segments.

    Returns:
        The :class:`ChainJoints`, with the helper segments that ride along in ``helpers``.

    Raises:
        ChainError: nothing matched by name or by shape (the message says what was looked for),
            or a custom chain is not a chain.
    """
    kind = _check_kind(kind)
    names = [str(n) for n in names]
    parents = [int(p) for p in parents]
    if len(names) != len(parents):
        raise ChainError(f"{len(names)} names but {len(parents)} parent indices")
    if custom is not None:
        chain = _custom(names, parents, custom)
    else:
        side = CHAIN_SIDES[kind]
        found = _by_names(names, parents, rest_positions, side) or _by_hierarchy(names, parents, rest_positions, side)
        if found is None:
            word, name_examples = (("left", "'LeftForeArm', 'forearm.L', 'lradius', 'LowerArm_L', 'LeftLowArm', "
                                    "'LeftElbow', 'Bip01 L Forearm'") if side == "L" else
                                   ("right", "'RightForeArm', 'forearm.R', 'rradius', 'LowerArm_R', 'RightLowArm', "
                                    "'RightElbow', 'Bip01 R Forearm'"))
            raise ChainError(
                f"no {word}-arm chain found: looked for a {word} forearm joint (names like {name_examples}) with a "
                "parent (upper arm) and a hand child, and for a branch joint with two arm chains of 4 joints; "
                f"joints: {', '.join(names[:40])}{' ...' if len(names) > 40 else ''}")
        chain = found
    facts = _Names(names, parents, rest_positions, CHAIN_SIDES[kind])
    chain = chain._replace(helpers=_helpers(chain, parents, _children_lists(parents), facts))
    if kind in THORAX_KINDS and chain.thorax < 0:
        raise ChainError(f"{kind} chain: the arm ({chain.names[2]!r}) has no joint above its clavicle "
                         "to use as the thorax")
    return chain
