"""Inside Blender: import an FBX and describe it as JSON (tests, diagnostics).

Args: input (FBX); times (seconds, optional): sample every armature's bone heads and every
object's world matrix there (glTF axes: metres, +Y up); export_glb (optional path): also export
the imported scene as GLB the way hoconv reads FBX.
Result: fps, frame_range, armatures [{name, bones [{name, parent}], parent}], meshes [{name,
vertices, vertex_groups, armature_modifiers, parent}], actions [{name, fcurves, keyframes_min,
keyframes_max, frame_range, users}], objects {name: {type, props}}, samples {times, bones
{armature: {bone: [[x, y, z] per time]}}, bone_matrices {armature: {bone: [4x4 per time]}} (the
pose bone's frame, FBX bone axes Y/X, i.e. the FBX node's frame), objects {name: [4x4 per time]}}.
"""
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import _bcommon as bc  # noqa: E402


def _props(idb):
    out = {}
    for k in idb.keys():
        v = idb[k]
        if isinstance(v, (str, int, float, bool)):
            out[k] = v
        else:
            out[k] = bc._plain(v)
    return out


def run(a):
    import bpy
    from mathutils import Matrix

    with bc.timed("import_fbx"):
        objs = bc.import_fbx(a["input"], anim_offset=0.0)
    scene = bpy.context.scene
    fps = scene.render.fps / scene.render.fps_base
    out = {"fps": fps, "armatures": [], "meshes": [], "actions": [], "objects": {}}
    for o in objs:
        out["objects"][o.name] = {"type": o.type, "parent": o.parent.name if o.parent else None,
                                  "props": _props(o),
                                  "action": o.animation_data.action.name if o.animation_data and o.animation_data.action else None}
        if o.type == "ARMATURE":
            out["armatures"].append({
                "name": o.name, "parent": o.parent.name if o.parent else None,
                "bones": [{"name": b.name, "parent": b.parent.name if b.parent else None, "props": _props(b)}
                          for b in o.data.bones]})
        elif o.type == "MESH":
            out["meshes"].append({
                "name": o.name, "parent": o.parent.name if o.parent else None, "vertices": len(o.data.vertices),
                "polygons": len(o.data.polygons),
                "vertex_groups": [g.name for g in o.vertex_groups],
                "weighted_vertices": sum(1 for v in o.data.vertices if any(g.weight > 0 for g in v.groups)),
                "armature_modifiers": [m.object.name if m.object else None for m in o.modifiers if m.type == "ARMATURE"]})
    for act in bpy.data.actions:
        if hasattr(act, "layers") and len(act.layers):  # slotted actions (Blender 4.4+)
            fcs = [fc for layer in act.layers for strip in layer.strips for bag in strip.channelbags
                   for fc in bag.fcurves]
        else:
            fcs = list(getattr(act, "fcurves", []))
        counts = [len(fc.keyframe_points) for fc in fcs]
        out["actions"].append({"name": act.name, "fcurves": len(fcs),
                               "keyframes_min": min(counts) if counts else 0,
                               "keyframes_max": max(counts) if counts else 0,
                               "frame_range": list(act.frame_range), "users": act.users})
    rng = bc.action_frame_range(objs)
    out["frame_range"] = list(rng) if rng else None
    times = a.get("times") or []
    if times:
        c = Matrix(((1, 0, 0, 0), (0, 0, 1, 0), (0, -1, 0, 0), (0, 0, 0, 1)))  # Blender Z up -> glTF Y up
        bones = {o.name: {pb.name: [] for pb in o.pose.bones} for o in objs if o.type == "ARMATURE"}
        frames = {o.name: {pb.name: [] for pb in o.pose.bones} for o in objs if o.type == "ARMATURE"}
        worlds = {o.name: [] for o in objs}
        with bc.timed("sample"):
            for t in times:
                f = t * fps
                scene.frame_set(int(f // 1), subframe=float(f - f // 1))
                for o in objs:
                    worlds[o.name].append([list(r) for r in (c @ o.matrix_world)])
                    if o.type == "ARMATURE":
                        for pb in o.pose.bones:
                            bones[o.name][pb.name].append(bc.gltf_from_blender(o.matrix_world @ pb.head))
                            frames[o.name][pb.name].append([list(r) for r in (c @ o.matrix_world @ pb.matrix)])
        out["samples"] = {"times": times, "bones": bones, "bone_matrices": frames, "objects": worlds}
    if a.get("export_glb"):
        with bc.timed("export_gltf"):
            res = bpy.ops.export_scene.gltf(filepath=a["export_glb"], check_existing=False, export_format="GLB",
                                            export_extras=True, export_animation_mode="ACTIVE_ACTIONS",
                                            export_force_sampling=True, export_optimize_animation_size=False)
        if "FINISHED" not in res:
            raise bc.ScriptError(f"glTF export returned {sorted(res)}")
    return out


bc.main(run)
