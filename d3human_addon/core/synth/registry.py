"""The synthetic garments of `d3human synth`: one entry per garment, everything it needs.

A garment is one or more pieces. Each piece says how it is shaped (cut out of the body
surface along hem lines, `CutSpec`, garments.py; or lofted as a skirt, `SkirtSpec`,
skirt.py), how it is textured, and which cloth kind (`core.garment_kinds`) an artist would
simulate it as, and, for a loose piece, where it is held when `--dynamics sim` simulates it
(`PinSpec`); the garment says how freely the legs may move under it. Adding a garment is
adding an entry to GARMENTS: the builder, the skinning, the renderer's materials, the motion
and the `--garment` choices all read it.

These names belong to the generator; the reconstruction never reads them (DESIGN.md
section 8). Plain data that imports nothing heavy, so the command line lists the choices
without loading numpy.
"""

from __future__ import annotations

from dataclasses import dataclass

from ..garment_kinds import GARMENT_KINDS


@dataclass(frozen=True)
class StrapSpec:
    """A sleeveless top (a tank top): a scoop neckline, deep armholes, shoulder straps. Metres.

    Lateral distances are from the body's midline. The straps run over the shoulders between
    `inner` and `outer`, fractions of the shoulder joints' (upper-arm heads') distance from
    the midline, so they follow the phenotype. The neckline lies `front_drop` under the neck
    joint at the front and `back_drop` at the back; the armholes reach `armhole_drop` under
    the shoulder joints, then follow the arms' skinning boundary. `corner`: the radius that
    rounds the neckline's and armholes' corners.
    """

    inner: float
    outer: float
    front_drop: float
    back_drop: float
    armhole_drop: float
    corner: float


@dataclass(frozen=True)
class CutSpec:
    """A piece cut out of the body surface; lengths in metres, hems as fractions of bones.

    part: "top" (neckline, lower hem above the pelvis, sleeves) | "bottom" (waist, legs).
    sleeve_end: arc-length fraction along shoulder->elbow->wrist (0..2), tops only.
    leg_end: arc-length fraction along hip->knee->ankle (0..2), bottoms only.
    ease: base offset from the body.  hem_ease: extra offset reached at the free hems.
    hem_falloff: distance over which the extra ease fades.  wrinkle: wrinkle amplitude.
    straps: a top without sleeves, held by shoulder straps (sleeve_end is then unused);
    None: a crew neck and sleeves.
    """

    part: str
    sleeve_end: float
    leg_end: float
    ease: float
    hem_ease: float
    hem_falloff: float
    wrinkle: float
    straps: StrapSpec | None = None


@dataclass(frozen=True)
class SkirtSpec:
    """A lofted skirt: rings from the top down to the hem, flaring below the hips. Metres.

    Heights are offsets from rest joints, so they follow the phenotype: the top lies
    `top_below_shoulder` under the upper-arm heads (a strapless dress), or, when it is None,
    at the waist where a cut bottom's waistband would be (a skirt; tucked under the hem of
    the garment's top, if it has one: garments.waist_height), the hips
    `hip_below_hip_joint` under the hip joints, the hem `hem_above_knee` over the knees
    (negative: under them).
    top_ease, hip_ease: offset from the body's cross-section at the top and from the hips
    down.  flare_deg: widening below the hips.  flutes, flute_depth: vertical folds that
    deepen towards the hem.  root_blend: share of the root bone's weight at the hem
    (skinning.py), so the skirt hangs between the legs instead of splitting with them.
    """

    top_below_shoulder: float | None
    hip_below_hip_joint: float
    hem_above_knee: float
    top_ease: float
    hip_ease: float
    flare_deg: float
    flutes: int
    flute_depth: float
    root_blend: float


# `--dynamics`: "skinned" poses every piece by linear blend skinning; "sim" simulates the
# pieces that declare a PinSpec with Blender's cloth solver (core/synth/dynamics.py).
DYNAMICS = ("skinned", "sim")
# `--motion`: the procedural motions of core/synth/motion.py (SPECS), each with a full turn.
MOTIONS = ("turn", "walk", "dance", "raise", "squat")
# `--appearance`: "plain" (each garment's own pattern, one sun, a grey world) or "varied"
# (patterns, skin tone, sun and a patterned backdrop drawn from the seed; sequence.py).
APPEARANCES = ("plain", "varied")


@dataclass(frozen=True)
class PinSpec:
    """Where a piece simulated under `--dynamics sim` is held (core/synth/dynamics.py).

    The piece hangs from its highest boundary loop (a skirt's waistband, a strapless
    dress's upper edge). Distances are measured along the piece's canonical surface (its
    edge graph) from that loop: within `depth` metres the cloth follows the skinned piece
    exactly (pin weight 1); over the next `falloff` metres the weight fades smoothly to 0;
    below that the cloth is free and only gravity, inertia and the body move it.
    """

    depth: float
    falloff: float


@dataclass(frozen=True)
class SynthPiece:
    """One piece of a synthetic garment.

    name: the piece's name (synth.json).  shape: how it is built.  cloth_kind: a key of
    `core.garment_kinds.GARMENT_KINDS`.  pattern: the renderer's MaterialSpec kind
    ("stripes" | "checker").  pattern_scale: pattern cells per metre.  pin: where the
    piece is held when `--dynamics sim` simulates it with Blender's cloth solver (its
    cloth kind's settings); None keeps it skinned (tight pieces).
    """

    name: str
    shape: CutSpec | SkirtSpec
    cloth_kind: str
    pattern: str
    pattern_scale: float
    pin: PinSpec | None = None

    def __post_init__(self):
        if self.cloth_kind not in GARMENT_KINDS:
            raise ValueError(f"synthetic piece {self.name!r}: cloth kind {self.cloth_kind!r} is "
                             f"not one of {', '.join(GARMENT_KINDS)}")


@dataclass(frozen=True)
class SynthGarment:
    """A `--garment` option. pieces: in piece-id order (Garment.pieces indexes them).

    leg_motion_scale: multiplies the leg rotations of the motion; a skirt is skinned partly
    to the root, so full strides would push the legs through it.
    """

    name: str
    label: str
    pieces: tuple[SynthPiece, ...]
    leg_motion_scale: float = 1.0


_TSHIRT = CutSpec("top", sleeve_end=0.5, leg_end=0, ease=0.018, hem_ease=0.012,
                  hem_falloff=0.12, wrinkle=0.003)
_LONGSLEEVE = CutSpec("top", sleeve_end=1.9, leg_end=0, ease=0.016, hem_ease=0.008,
                      hem_falloff=0.10, wrinkle=0.003)
_SHORTS = CutSpec("bottom", sleeve_end=0, leg_end=0.55, ease=0.012, hem_ease=0.014,
                  hem_falloff=0.12, wrinkle=0.0025)
_PANTS = CutSpec("bottom", sleeve_end=0, leg_end=1.9, ease=0.012, hem_ease=0.008,
                 hem_falloff=0.12, wrinkle=0.0025)
_DRESS = SkirtSpec(top_below_shoulder=0.14, hip_below_hip_joint=0.04, hem_above_knee=0.07,
                   top_ease=0.012, hip_ease=0.02, flare_deg=14.0, flutes=9, flute_depth=0.012,
                   root_blend=0.5)
# Held by the bodice down to the waist; free from the top of the hips down (the hips are
# 0.32-0.39 m below the top edge over the phenotype range), so the skirt swings and drapes.
_DRESS_PIN = PinSpec(depth=0.20, falloff=0.10)
# A tank top: straps about 4 cm wide over the shoulders, the neckline 14 cm under the neck
# joint at the front, armholes down to the armpits; loose at the hem, which hangs over the
# skirt's waistband (13-15 mm outside it on the default body).
_TANK = CutSpec("top", sleeve_end=0, leg_end=0, ease=0.014, hem_ease=0.016, hem_falloff=0.10,
                wrinkle=0.0025, straps=StrapSpec(inner=0.45, outer=0.72, front_drop=0.14,
                                                 back_drop=0.09, armhole_drop=0.07,
                                                 corner=0.03))
# Hangs from the waist (tucked OVERLAP under the tank's hem) to 12 cm under the knees, a
# quarter to a third down the shin.
_SKIRT = SkirtSpec(top_below_shoulder=None, hip_below_hip_joint=0.04, hem_above_knee=-0.12,
                   top_ease=0.007, hip_ease=0.016, flare_deg=14.0, flutes=11, flute_depth=0.014,
                   root_blend=0.5)
# Held at the waistband, 2 cm further down than the tank's hem reaches, so the free cloth
# never meets the (skinned) tank; free from the hips down (0.09-0.12 m under the waistband
# over the phenotype range).
_SKIRT_PIN = PinSpec(depth=0.05, falloff=0.06)

GARMENTS: dict[str, SynthGarment] = {garment.name: garment for garment in (
    SynthGarment("tshirt-shorts", "T-shirt and shorts", (
        SynthPiece("tshirt", _TSHIRT, "shirt", "stripes", 12.0),
        SynthPiece("shorts", _SHORTS, "shorts", "checker", 16.0))),
    SynthGarment("longsleeve-pants", "Long-sleeved top and trousers", (
        SynthPiece("longsleeve", _LONGSLEEVE, "shirt", "stripes", 12.0),
        SynthPiece("pants", _PANTS, "trousers", "checker", 16.0))),
    SynthGarment("dress", "Strapless dress to above the knees", (
        SynthPiece("dress", _DRESS, "dress", "checker", 14.0, pin=_DRESS_PIN),),
        leg_motion_scale=0.5),
    SynthGarment("tank-skirt", "Tank top and flared skirt to the calves", (
        SynthPiece("tank", _TANK, "shirt", "stripes", 12.0),
        SynthPiece("skirt", _SKIRT, "skirt", "checker", 14.0, pin=_SKIRT_PIN)),
        leg_motion_scale=0.5),
)}
