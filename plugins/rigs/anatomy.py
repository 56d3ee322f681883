"""Hand anatomies of the bundled rigs: joint centres, phalanx lengths and skin radii.

All figures describe a right hand in rig space (metres): wrist joint at the origin, fingers along
-Z, back of the hand +Y, thumb on the -X side. ``ADULT`` is an average adult male hand (hand length,
wrist crease to middle fingertip, 19.0 cm; breadth across the knuckles 8.6 cm), with joint
positions after Buchholz et al. 1992 segment proportions. Other anatomies are derived from it by
:func:`derive` with separate scale factors for palm length, finger length, palm breadth and girth.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

MM = 1e-3


@dataclass(frozen=True)
class Finger:
    """A long finger: CMC and MCP joint centres, the phalanges' splay (degrees about +Y, positive
    towards the little finger), phalanx lengths (the distal one to the end of the skin) and skin
    radii at the MCP, PIP, DIP and at the round fingertip."""

    cmc: tuple[float, float, float]
    mcp: tuple[float, float, float]
    splay: float
    lengths: tuple[float, float, float]
    radii: tuple[float, float, float, float]


@dataclass(frozen=True)
class Thumb:
    """The thumb: CMC joint centre, bone directions (metacarpal, proximal, distal), bone lengths
    (the distal one to the end of the skin) and skin radii at CMC, MCP, IP and the tip."""

    cmc: tuple[float, float, float]
    dirs: tuple[tuple[float, float, float], ...]
    lengths: tuple[float, float, float]
    radii: tuple[float, float, float, float]


@dataclass(frozen=True)
class Anatomy:
    name: str
    description: str
    fingers: dict  # index, middle, ring, little -> Finger
    thumb: Thumb
    palm_radius: tuple[float, float]      # metacarpal skin radius at the CMC and at the MCP
    palm_drop: float                      # palm mass below (palmar of) the bone line
    wrist: tuple[float, float, float]     # forearm stub: half breadth, half thickness, length
    thenar: tuple[tuple[float, float, float], tuple[float, float, float], float, float]
    hypothenar: tuple[tuple[float, float, float], tuple[float, float, float], float, float]
    voxel: float                          # surface-nets grid spacing
    blend: tuple[float, float, float]     # smooth-union radii: palm parts, fingers with palm,
                                          # fingers with each other


def _mm(v):
    return tuple(float(x) * MM for x in v) if isinstance(v, (tuple, list)) else float(v) * MM


ADULT = Anatomy(
    name="adult",
    description="average adult male hand: 19.0 cm long, 8.6 cm across the knuckles",
    fingers={
        "index": Finger(_mm((-13.0, 0.0, -14.0)), _mm((-21.0, -1.5, -84.0)), -7.0,
                        _mm((44.0, 26.0, 22.5)), _mm((10.3, 9.4, 8.4, 7.3))),
        "middle": Finger(_mm((-2.0, 0.0, -14.0)), _mm((0.0, 0.0, -88.0)), -1.0,
                         _mm((48.0, 30.0, 24.0)), _mm((10.5, 9.6, 8.6, 7.5))),
        "ring": Finger(_mm((8.0, 0.0, -13.0)), _mm((19.0, -1.0, -84.0)), 6.0,
                       _mm((45.0, 28.5, 23.0)), _mm((10.0, 9.2, 8.2, 7.1))),
        "little": Finger(_mm((16.0, -1.0, -11.0)), _mm((37.0, -1.5, -75.0)), 13.0,
                         _mm((36.0, 21.0, 20.5)), _mm((8.9, 8.1, 7.3, 6.4))),
    },
    thumb=Thumb(_mm((-19.0, -7.0, -21.0)),
                ((-0.58, -0.16, -0.80), (-0.40, -0.08, -0.91), (-0.30, -0.05, -0.95)),
                _mm((46.0, 32.0, 29.0)), _mm((13.0, 11.2, 10.8, 9.2))),
    palm_radius=_mm((15.5, 15.0)),
    palm_drop=_mm(5.0),
    wrist=_mm((30.0, 19.0, 45.0)),
    thenar=(_mm((-14.0, -10.0, -20.0)), _mm((-31.0, -15.0, -46.0)), _mm(13.0), _mm(11.0)),
    hypothenar=(_mm((21.0, -8.0, -20.0)), _mm((32.0, -8.0, -60.0)), _mm(12.0), _mm(11.0)),
    voxel=_mm(2.2),
    blend=_mm((8.0, 6.0, 4.0)),
)


def derive(base: Anatomy, name: str, description: str, *, length: float, palm: float,
           fingers: float, breadth: float, girth: float, voxel: float) -> Anatomy:
    """A new anatomy from ``base``: everything scaled by ``length``; then palm lengths (z of the
    palm) by ``palm``, finger and thumb bone lengths by ``fingers``, palm breadth (x) by
    ``breadth`` and skin radii and thickness (y) by ``girth``."""
    sz = length * palm
    sx = length * breadth
    sy = length * girth
    sr = length * girth

    def p(v):
        return (v[0] * sx, v[1] * sy, v[2] * sz)

    fin = {}
    for k, f in base.fingers.items():
        fin[k] = Finger(p(f.cmc), p(f.mcp), f.splay, tuple(x * length * fingers for x in f.lengths),
                        tuple(r * sr for r in f.radii))
    th = base.thumb
    thumb = Thumb(p(th.cmc), th.dirs, tuple(x * length * fingers for x in th.lengths),
                  tuple(r * sr for r in th.radii))
    return Anatomy(
        name=name, description=description, fingers=fin, thumb=thumb,
        palm_radius=tuple(r * length * (girth + breadth) / 2 for r in base.palm_radius),
        palm_drop=base.palm_drop * sy,
        wrist=(base.wrist[0] * sx, base.wrist[1] * sy, base.wrist[2] * length),
        thenar=(p(base.thenar[0]), p(base.thenar[1]), base.thenar[2] * sr, base.thenar[3] * sr),
        hypothenar=(p(base.hypothenar[0]), p(base.hypothenar[1]), base.hypothenar[2] * sr,
                    base.hypothenar[3] * sr),
        voxel=voxel, blend=tuple(b * length * girth for b in base.blend),
    )


#: slender small hand: 15.5 cm long, narrower palm, relatively longer fingers, thinner digits
SMALL = derive(ADULT, "small", "small slender hand: 15.5 cm long, 6.4 cm across the knuckles, "
               "narrow palm, relatively long fingers",
               length=155.0 / 190.0, palm=0.94, fingers=1.052, breadth=0.92, girth=0.88,
               voxel=1.8 * MM)

ANATOMIES: dict[str, Anatomy] = {"adult": ADULT, "small": SMALL}


def unit(v) -> np.ndarray:
    v = np.asarray(v, dtype=np.float64)
    return v / np.linalg.norm(v)


def splay_dir(deg: float) -> np.ndarray:
    a = np.radians(deg)
    return np.array([np.sin(a), 0.0, -np.cos(a)])

