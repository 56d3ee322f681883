"""Inside Blender: import an FBX and export it as GLB (what hoconv reads FBX with).

Args: input (FBX), output (GLB). Result: fps, frames, takes, objects.
"""
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import _bcommon as bc  # noqa: E402


def run(a):
    import bpy

    with bc.timed("import_fbx"):
        objs = bc.import_fbx(a["input"], anim_offset=0.0, primary_bone_axis=a.get("primary", "Y"),
                             secondary_bone_axis=a.get("secondary", "X"))
    if not objs:
        raise bc.ScriptError("the FBX holds no objects")
    scene = bpy.context.scene
    fps = scene.render.fps / scene.render.fps_base
    rng = bc.action_frame_range(objs)
    takes = sorted({act.name.split("|", 1)[1] for act in bpy.data.actions if "|" in act.name})
    used = sorted({o.animation_data.action.name for o in objs if o.animation_data and o.animation_data.action})
    if rng is not None:
        scene.frame_start, scene.frame_end = int(rng[0]), max(int(rng[0]), int(round(rng[1])))
    # one glTF animation from the active actions, named after the FBX take
    anim_name = takes[0] if len(takes) == 1 else (scene.name or "Animation")
    with bc.timed("export_gltf"):
        res = bpy.ops.export_scene.gltf(
            filepath=a["output"], check_existing=False, export_format="GLB", export_extras=True, export_yup=True,
            export_nla_strips_merged_animation_name=anim_name,
            export_cameras=True, export_lights=False, export_apply=False, export_skins=True, export_morph=True,
            export_animations=True, export_animation_mode="ACTIVE_ACTIONS", export_force_sampling=True,
            export_frame_range=False, export_anim_slide_to_zero=False, export_negative_frame="SLIDE",
            export_optimize_animation_size=False, export_leaf_bone=False, export_def_bones=False,
            export_rest_position_armature=True, export_current_frame=False, export_materials="EXPORT",
            export_image_format="AUTO", use_selection=False, use_visible=False, use_renderable=False)
    if "FINISHED" not in res:
        raise bc.ScriptError(f"Blender's glTF exporter returned {sorted(res)}")
    return {"fps": fps, "frames": list(rng) if rng else None, "takes": takes, "actions": used,
            "objects": sorted(o.name for o in objs)}


bc.main(run)
