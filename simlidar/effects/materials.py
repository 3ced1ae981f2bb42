"""Surface materials and their near-infrared reflectivity.

One rule for a name the table does not know (a scene's or a user's own material): it reflects
like concrete, the commonest surface of the built scenes. :func:`material_reflectivity` is the
strict lookup for a name a user typed, :func:`reflectivity_table` the lenient one a capture
applies to whatever materials its meshes carry.
"""
from __future__ import annotations

from types import MappingProxyType
from typing import Mapping, Sequence

import numpy as np

# Diffuse reflectivity near the 865-905 nm wavelengths of Ouster, Velodyne and Livox lasers.
# Approximate figures from the remote-sensing literature (unverified): skin and vegetation are
# bright in the near infrared; glass sends most light through or away (specular), so it
# returns little; car paint depends on its colour.
MATERIALS: Mapping[str, float] = MappingProxyType({
    "skin": 0.50,
    "skin_light": 0.60,
    "skin_dark": 0.40,
    "clothing": 0.40,
    "clothing_white": 0.80,
    "clothing_dark": 0.12,
    "denim": 0.30,
    "asphalt": 0.10,
    "concrete": 0.30,
    "brick": 0.35,
    "plaster": 0.60,
    "wood": 0.45,
    "glass": 0.05,
    "metal": 0.50,
    "car_paint": 0.30,
    "car_paint_white": 0.70,
    "car_paint_black": 0.05,
    "vegetation": 0.50,
    "grass": 0.45,
    "soil": 0.25,
    "rubber": 0.05,
})


# What a material the table does not know reflects (module docstring).
UNKNOWN_MATERIAL = "concrete"


def material_reflectivity(name: str) -> float:
    """The reflectivity in [0, 1] of material ``name``; ValueError listing the known names."""
    if name not in MATERIALS:
        raise ValueError(f"unknown material {name!r}; known materials: {', '.join(MATERIALS)}")
    return MATERIALS[name]


def reflectivity_table(names: Sequence[str]) -> np.ndarray:
    """(M,) material names -> (M,) float32 reflectivities, e.g. one per material index of a
    cast's hits; a name not in MATERIALS takes UNKNOWN_MATERIAL's."""
    default = MATERIALS[UNKNOWN_MATERIAL]
    return np.array([MATERIALS.get(str(n), default) for n in names], dtype=np.float32)
