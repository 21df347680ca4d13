"""How the fields of a per-method result merge: roles in :func:`dataclasses.field` metadata.

A dataclass whose fields each carry ``metadata={MERGE: role}`` can be merged and
split by method from :func:`dataclasses.fields` alone (as
:meth:`ppnn.eval.evaluation.Evaluation.merge` and ``select`` do), so a new field
cannot be dropped: :func:`merge_roles` refuses a field without a role.
"""

from __future__ import annotations

import dataclasses

from ppnn.core.errors import PPNNError

__all__ = ["MERGE", "KEY", "SHARED", "FIRST", "METHODS", "PER_METHOD", "SOME_METHODS", "META", "MERGE_ROLES",
           "merge_roles"]

#: key of a field's metadata naming how :meth:`Evaluation.merge` / :meth:`Evaluation.select` treat it
MERGE = "merge"
#: the roles: equal in every evaluation merged (KEY: compared with ``==``, SHARED: arrays,
#: compared element-wise); taken from the first (FIRST); the method names (METHODS); a
#: ``{method: value}`` dict of every method (PER_METHOD) or of some (SOME_METHODS); provenance (META)
KEY, SHARED, FIRST, METHODS, PER_METHOD, SOME_METHODS, META = (
    "key", "shared", "first", "methods", "per_method", "some_methods", "meta")
MERGE_ROLES = (KEY, SHARED, FIRST, METHODS, PER_METHOD, SOME_METHODS, META)


def merge_roles(cls: type) -> dict[str, str]:
    """``{field name: merge role}`` of a dataclass, from :func:`dataclasses.fields`.

    Raises
    ------
    PPNNError
        If a field has no role or an unknown one (a new field must say how it merges).
    """
    roles = {f.name: f.metadata.get(MERGE) for f in dataclasses.fields(cls)}
    bad = [name for name, r in roles.items() if r not in MERGE_ROLES]
    if bad:
        raise PPNNError(f"{cls.__name__}: fields {bad} have no merge role (one of {MERGE_ROLES})")
    return roles
