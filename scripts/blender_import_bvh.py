"""Import a BVH file with Blender's own importer, headless, and report what it built.

    blender -b --python scripts/blender_import_bvh.py -- out/demo/walk_fullbody.bvh

Prints ``BLENDER_OK bones=N frames=(first, last)``; Blender raises on a file its
importer rejects.
"""

import builtins
import sys

import bpy

# Debian's Blender 3.4 opens BVH files with mode "rU", which Python 3.11 removed.
_open = builtins.open
builtins.open = lambda file, mode="r", *a, **k: _open(file, mode.replace("U", ""), *a, **k)

path = sys.argv[sys.argv.index("--") + 1]
bpy.ops.wm.read_factory_settings(use_empty=True)
bpy.ops.import_anim.bvh(filepath=path)
armature = next(o for o in bpy.data.objects if o.type == "ARMATURE")
action = armature.animation_data.action
print(f"BLENDER_OK bones={len(armature.data.bones)} frames={tuple(action.frame_range)}")
