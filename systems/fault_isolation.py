"""Fault isolation from residual signs: the thesis's decision tables.

Tables 3-2 (one faulty wheel) and 3-3 (one or two faulty wheels) map, for
each first-motion direction, the sign of the heading residual and of the
cross-track residual to the faulty wheel set(s). Signs are +1, -1 or 0
(residual inside its threshold). Here the cross-track residual is taken in
the body frame at the start of the motion (y for 1a/1b, x for 2a/2b), so
the tables apply whatever the start heading.
"""

from systems.diagnostic_motion import ORTHOGONAL

F = frozenset

#: Thesis Table 3-3: direction -> (heading sign, cross-track sign) ->
#: candidate fault sets. Missing keys are the table's "-" (no entry).
THESIS_TABLE_3_3 = {
    "1a": {(1, 1): (F({1}), F({1, 3})), (1, -1): (F({3}),),
           (-1, 1): (F({4}),), (-1, -1): (F({2}), F({2, 4})),
           (0, 1): (F({1, 4}),), (0, -1): (F({2, 3}),),
           (0, 0): (F({1, 2}), F({3, 4}))},
    "1b": {(1, 1): (F({2}),), (1, -1): (F({4}), F({2, 4})),
           (-1, 1): (F({3}), F({1, 3})), (-1, -1): (F({1}),),
           (0, 1): (F({2, 3}),), (0, -1): (F({1, 4}),),
           (0, 0): (F({1, 2}), F({3, 4}))},
    "2a": {(1, 1): (F({4}),), (1, -1): (F({3}), F({3, 4})),
           (-1, 1): (F({1}), F({1, 2})), (-1, -1): (F({2}),),
           (0, 1): (F({1, 4}),), (0, -1): (F({2, 3}),),
           (0, 0): (F({1, 3}), F({2, 4}))},
    "2b": {(1, 1): (F({2}), F({1, 2})), (1, -1): (F({1}),),
           (-1, 1): (F({3}),), (-1, -1): (F({4}), F({3, 4})),
           (0, 1): (F({2, 3}),), (0, -1): (F({1, 4}),),
           (0, 0): (F({1, 3}), F({2, 4}))},
}

#: Thesis Table 3-2 (only one wheel can fail).
THESIS_TABLE_3_2 = {
    "1a": {(1, 1): F({1}), (1, -1): F({3}), (-1, 1): F({4}), (-1, -1): F({2})},
    "1b": {(1, 1): F({2}), (1, -1): F({4}), (-1, 1): F({3}), (-1, -1): F({1})},
    "2a": {(1, 1): F({4}), (1, -1): F({3}), (-1, 1): F({1}), (-1, -1): F({2})},
    "2b": {(1, 1): F({2}), (1, -1): F({1}), (-1, 1): F({3}), (-1, -1): F({4})},
}

#: Index of the cross-track body residual for each direction.
CROSS_TRACK = {"1a": 1, "1b": 1, "2a": 0, "2b": 0}
ALONG_TRACK = {"1a": 0, "1b": 0, "2a": 1, "2b": 1}


def signature(direction: str, flags) -> tuple[int, int]:
    """(heading sign, cross-track sign) from the flags (3) of a motion."""
    return int(flags[2]), int(flags[CROSS_TRACK[direction]])


def _cell(direction: str, key):
    """Table 3-3's entry, or for its "-" cells the union of the row."""
    table = THESIS_TABLE_3_3[direction]
    if key in table:
        return table[key]
    row = [sets for (heading, _), sets in table.items() if heading == key[0]]
    return tuple(dict.fromkeys(s for sets in row for s in sets))


def table_candidates(direction: str, flags, single_fault: bool = False):
    """Candidate fault sets of the thesis's table for one motion's flags;
    () when no residual is active (no fault detected)."""
    if not any(flags):
        return ()
    key = signature(direction, flags)
    if single_fault:
        entry = THESIS_TABLE_3_2[direction].get(key)
        return () if entry is None else (entry,)
    return _cell(direction, key)


def second_motion(direction: str) -> str:
    return ORTHOGONAL[direction]


def resolve(candidates, direction2: str, flags2):
    """Keeps the candidates that the second motion's signature agrees with
    (no active residual counts as the (0, 0) cell)."""
    second = set(_cell(direction2, signature(direction2, flags2)))
    return tuple(c for c in candidates if c in second)
