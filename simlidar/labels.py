"""Point labels shared by every part of simlidar: semantic classes and instance ids.

Every ray-cast point carries three labels:

- ``semantic``: a :class:`Semantic` class (``Semantic.UNLABELLED`` where nothing was hit).
- ``instance``: who or what was hit.
    * ``NO_HIT`` (0): nothing within range.
    * ``SUBJECT`` (1): the person being captured.
    * ``FIRST_OTHER_PERSON`` (2) and up: the other people, ``2, 3, ...`` in the order the
      capture poses them (at most ``GEOM_INSTANCE_OFFSET - 2`` of them).
    * ``GEOM_INSTANCE_OFFSET + geom id`` (1000 and up): a background MuJoCo geom; the geom is
      ``mujoco.mj_id2name(model, mjOBJ_GEOM, instance - GEOM_INSTANCE_OFFSET)``.
- ``part``: the SMPL body part of a person (the part label passed with the person's mesh),
  ``NO_PART`` (-1) for everything that is not a person.

A geom's semantic class comes from its MJCF name: the text before the first ``_`` (or the
whole name) is matched against the lower-case class names, so ``building_facade_3`` is a
building and ``vehicle_car_body`` a vehicle. Unnamed geoms and unknown prefixes are ``OTHER``.
"""
from __future__ import annotations

from enum import IntEnum


class Semantic(IntEnum):
    """Semantic class of a point; stored as int16 in hit arrays and datasets."""

    UNLABELLED = 0  # no hit
    GROUND = 1
    BUILDING = 2
    VEHICLE = 3
    VEGETATION = 4
    POLE = 5
    PERSON = 6
    CLUTTER = 7
    OTHER = 8


NO_HIT = 0
SUBJECT = 1
FIRST_OTHER_PERSON = 2
# Background instances sit far above any plausible number of people, so an id alone tells
# people from geoms.
GEOM_INSTANCE_OFFSET = 1000
NO_PART = -1

SEMANTIC_NAMES: tuple[str, ...] = tuple(s.name.lower() for s in Semantic)


def semantic_from_name(name: str | None) -> Semantic:
    """The semantic class named by a geom's name prefix (see the module docstring).

    Parameters
    ----------
    name : str or None
        MJCF geom name, e.g. ``"pole_lamp_2"``.

    Returns
    -------
    Semantic
        ``Semantic.OTHER`` for None, empty names and unknown prefixes; a name never maps to
        ``UNLABELLED`` (that is reserved for misses).
    """
    if not name:
        return Semantic.OTHER
    prefix = name.split("_", 1)[0].lower()
    if prefix in SEMANTIC_NAMES and prefix != "unlabelled":
        return Semantic[prefix.upper()]
    return Semantic.OTHER


def geom_instance(geom_id: int) -> int:
    """Instance id of a background geom: ``GEOM_INSTANCE_OFFSET + geom_id``."""
    if geom_id < 0:
        raise ValueError(f"geom_id must be >= 0, got {geom_id}")
    return GEOM_INSTANCE_OFFSET + int(geom_id)


def person_instance(index: int) -> int:
    """Instance id of a person: ``SUBJECT`` for index 0, ``FIRST_OTHER_PERSON + index - 1`` after."""
    if not 0 <= index < GEOM_INSTANCE_OFFSET - 1:
        raise ValueError(f"person index must be in [0, {GEOM_INSTANCE_OFFSET - 2}], got {index}")
    return SUBJECT + int(index)
