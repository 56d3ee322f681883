"""Joint-name maps shipped in ``rigs/maps/*.json`` (written by the build from :data:`MAPS`).

Format of a map file::

    {
      "name": "mixamo",
      "description": "...",
      "tips": "end",          # "end": tip nodes are the ends of the distal bones (the loader puts
                              #   the tip on the finger pad); "pad": already on the pad (OpenXR)
      "frames": "geometry",   # "geometry": joint frames derived from joint positions;
                              #   "openxr": the nodes' own rotations follow the OpenXR convention
      "sides": {"right": {"wrist": "mixamorig:RightHand", ...}, "left": {...}}
    }

Keys of a side are joint names of :data:`hoconv.hand.JOINTS`; joints a scheme does not have are
left out and synthesised by the loader. Node names are compared after
:func:`hoconv_plugins.rigs.loader.normalize_name` (namespace prefixes such as ``mixamorig:`` or
``mixamorig_``, Blender's ``.001`` suffixes, case and punctuation ignored).
"""
from __future__ import annotations

from hoconv.hand import FINGERS, JOINTS

LONG = FINGERS[1:]


def _openxr(side: str) -> dict:
    return {j: f"{side}_{j}" for j in JOINTS}


def _vrm1(side: str) -> dict:
    s = side
    out = {"wrist": f"{s}Hand", "thumb_metacarpal": f"{s}ThumbMetacarpal",
           "thumb_proximal": f"{s}ThumbProximal", "thumb_distal": f"{s}ThumbDistal"}
    for f in LONG:
        F = f.capitalize()
        out.update({f"{f}_proximal": f"{s}{F}Proximal", f"{f}_intermediate": f"{s}{F}Intermediate",
                    f"{f}_distal": f"{s}{F}Distal"})
    return out


def _mixamo(side: str) -> dict:
    S = side.capitalize()
    out = {"wrist": f"mixamorig:{S}Hand"}
    for k, part in enumerate(("metacarpal", "proximal", "distal", "tip")):
        out[f"thumb_{part}"] = f"mixamorig:{S}HandThumb{k + 1}"
    for f in LONG:
        F = "Pinky" if f == "little" else f.capitalize()
        for k, part in enumerate(("proximal", "intermediate", "distal", "tip")):
            out[f"{f}_{part}"] = f"mixamorig:{S}Hand{F}{k + 1}"
    return out


def _vroid(side: str) -> dict:
    s = "R" if side == "right" else "L"
    out = {"wrist": f"J_Bip_{s}_Hand"}
    for k, part in enumerate(("metacarpal", "proximal", "distal")):
        out[f"thumb_{part}"] = f"J_Bip_{s}_Thumb{k + 1}"
    for f in LONG:
        F = f.capitalize()
        for k, part in enumerate(("proximal", "intermediate", "distal")):
            out[f"{f}_{part}"] = f"J_Bip_{s}_{F}{k + 1}"
    return out


def _unreal(side: str) -> dict:
    s = "r" if side == "right" else "l"
    out = {"wrist": f"hand_{s}"}
    for k, part in enumerate(("metacarpal", "proximal", "distal")):
        out[f"thumb_{part}"] = f"thumb_0{k + 1}_{s}"
    for f in LONG:
        F = "pinky" if f == "little" else f
        out[f"{f}_metacarpal"] = f"{F}_metacarpal_{s}"
        for k, part in enumerate(("proximal", "intermediate", "distal")):
            out[f"{f}_{part}"] = f"{F}_0{k + 1}_{s}"
    return out


def _map(name, description, fn, tips="end", frames="geometry") -> dict:
    return {"name": name, "description": description, "tips": tips, "frames": frames,
            "sides": {"right": fn("right"), "left": fn("left")}}


MAPS: dict[str, dict] = {
    "openxr": _map("openxr", "hoconv / OpenXR joint names, <side>_<joint> (e.g. right_index_tip); "
                             "tips on the finger pads, frames per OpenXR", _openxr, tips="pad", frames="openxr"),
    "vrm1": _map("vrm1", "VRM 1.0 humanoid bone names (rightHand, rightThumbMetacarpal, "
                         "rightIndexProximal, ...); no palm, finger metacarpals or tips", _vrm1),
    "mixamo": _map("mixamo", "Mixamo rig (mixamorig:RightHand, RightHandThumb1-4, RightHandIndex1-4, "
                             "... Pinky; 4 = end of the finger); also mixamorig_ or no prefix", _mixamo),
    "vroid": _map("vroid", "VRoid Studio node names (J_Bip_R_Hand, J_Bip_R_Thumb1-3, J_Bip_R_Index1-3, "
                           "...)", _vroid),
    "unreal": _map("unreal", "Unreal Engine mannequin (hand_r, thumb_01_r-03_r, index_metacarpal_r, "
                             "index_01_r-03_r, ... pinky)", _unreal),
}
