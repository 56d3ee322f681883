"""Inside Blender: import a hoconv glTF (GLB) and export it as FBX.

Args: input (GLB), output (FBX), fps (int), fps_base (float), frame_start, frame_end (ints),
take (animation / FBX take name), record (JSON string of asset.extras.hoconv or null),
record_carrier (object name that receives the record as custom property ``hoconv_asset``).
"""
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import _bcommon as bc  # noqa: E402


def run(a):
    import bpy

    scene = bpy.context.scene
    scene.render.fps = int(a["fps"])
    scene.render.fps_base = float(a.get("fps_base", 1.0))
    before = set(bpy.data.objects)
    with bc.timed("import_gltf"):
        bpy.ops.import_scene.gltf(filepath=a["input"], bone_heuristic="BLENDER", disable_bone_shape=True,
                                  import_scene_extras=False, import_select_created_objects=False,
                                  import_scene_as_collection=False, merge_vertices=False)
    objs = [o for o in bpy.data.objects if o not in before]
    # custom properties FBX cannot hold (groups) become JSON strings: objects, bones, data
    for o in objs:
        bc.props_to_json(o)
        if o.data is not None and hasattr(o.data, "keys"):
            bc.props_to_json(o.data)
        if o.type == "ARMATURE":
            for b in o.data.bones:
                bc.props_to_json(b)
            for pb in o.pose.bones:
                bc.props_to_json(pb)
    record = a.get("record")
    carrier = a.get("record_carrier")
    if record is not None:
        if carrier not in bpy.data.objects:
            raise bc.ScriptError(f"no object {carrier!r} to carry the hoconv record")
        bpy.data.objects[carrier]["hoconv_asset"] = record
    scene.frame_start = int(a["frame_start"])
    scene.frame_end = max(int(a["frame_end"]), int(a["frame_start"]))
    if a.get("take"):
        scene.name = a["take"]
    bc.deterministic_fbx_export()
    with bc.timed("export_fbx"):
        res = bpy.ops.export_scene.fbx(
            filepath=a["output"], check_existing=False, use_selection=False, use_visible=False,
            object_types={"EMPTY", "CAMERA", "LIGHT", "ARMATURE", "MESH", "OTHER"},
            global_scale=1.0, apply_unit_scale=True, apply_scale_options="FBX_SCALE_ALL",
            axis_forward="-Z", axis_up="Y", use_space_transform=True, bake_space_transform=False,
            use_mesh_modifiers=False, mesh_smooth_type="FACE", use_triangles=False, use_tspace=False,
            use_custom_props=True, add_leaf_bones=False, primary_bone_axis="Y", secondary_bone_axis="X",
            use_armature_deform_only=False, armature_nodetype="NULL",
            bake_anim=True, bake_anim_use_all_bones=True, bake_anim_use_nla_strips=False,
            bake_anim_use_all_actions=False, bake_anim_force_startend_keying=True, bake_anim_step=1.0,
            bake_anim_simplify_factor=0.0, path_mode="COPY", embed_textures=True, use_metadata=True)
    if "FINISHED" not in res:
        raise bc.ScriptError(f"Blender's FBX exporter returned {sorted(res)}")
    out = {"objects": sorted(o.name for o in objs),
           "armatures": sorted(o.name for o in objs if o.type == "ARMATURE"),
           "frames": [scene.frame_start, scene.frame_end], "fps": scene.render.fps / scene.render.fps_base}
    return out


bc.main(run)
