"""The kinds of garment piece an artist simulates as cloth, and Blender cloth settings of each.

These are artist-facing kinds (shirt, trousers, ...), not the synthetic generator's garment
names. Build Scene names each reconstructed piece by what it covers
(`core/body/garment_pieces.py`), and the artist can pick another in "Prepare Cloth
Simulation"; `scene/cloth.py` applies the settings and the operator's menu lists the kinds;
`core/synth/registry.py` says which kind each synthetic piece is. Plain data that imports
nothing heavy, so the Blender side reads it at module import time, before torch is installed.
"""

from __future__ import annotations

from dataclasses import dataclass

from .errors import InputError


@dataclass(frozen=True)
class ClothPreset:
    """Blender cloth-modifier settings (`ClothSettings` fields of the same meaning).

    mass: kg per vertex.  tension, compression, shear, bending: stiffnesses (Blender's
    units).  air_damping: Blender's air viscosity.  quality: solver steps per frame.
    """

    mass: float
    tension: float
    compression: float
    shear: float
    bending: float
    air_damping: float
    quality: int


@dataclass(frozen=True)
class GarmentKind:
    """One entry of the cloth menu. name: its id; label, description: what the menu shows."""

    name: str
    label: str
    description: str
    cloth: ClothPreset


# Lighter, looser garments bend more; the numbers follow Blender's own cloth presets
# (cotton for shirts, denim for trousers and shorts, silk for skirts and dresses).
_COTTON = ClothPreset(0.3, 15.0, 15.0, 5.0, 0.5, 1.0, 6)
_DENIM = ClothPreset(1.0, 40.0, 40.0, 40.0, 10.0, 1.0, 8)
_SILK = ClothPreset(0.15, 5.0, 5.0, 5.0, 0.05, 1.0, 8)

GARMENT_KINDS: dict[str, GarmentKind] = {kind.name: kind for kind in (
    GarmentKind("shirt", "Shirt", "T-shirt, shirt or long-sleeved top (cotton)", _COTTON),
    GarmentKind("trousers", "Trousers", "Full-length trousers (denim)", _DENIM),
    GarmentKind("shorts", "Shorts", "Shorts (denim)", _DENIM),
    GarmentKind("skirt", "Skirt", "A skirt hanging from the waist (silk)", _SILK),
    GarmentKind("dress", "Dress", "A dress hanging from the chest or shoulders (silk)", _SILK),
)}


def garment_kind(name: str) -> GarmentKind:
    """The kind called `name`; InputError listing the kinds otherwise."""
    if name not in GARMENT_KINDS:
        raise InputError(f"unknown garment kind {name!r}; choose one of "
                         f"{', '.join(GARMENT_KINDS)}")
    return GARMENT_KINDS[name]
