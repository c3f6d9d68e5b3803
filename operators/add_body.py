"""rbm.add_body: the body (open body, or the SMPL file set in the preferences), its armature
and the RBM sites of a layout preset."""
import bpy
from bpy.props import EnumProperty

from ..rbm_addon.body import load_body
from ..rbm_addon.errors import RbmError
from ..rbm_addon.layout import PRESET_NAMES, preset
from . import _body, _scene

LAYOUT_ITEMS = [(n, n if n != "rbm-all" else "RBM-All", f"RBM layout {n} (paper Table 1)")
                for n in PRESET_NAMES] + [('NONE', "No Sites", "The body and armature only")]


class RBM_OT_add_body(bpy.types.Operator):
    """Add the RBM body mesh, its 24-bone SMPL armature and the RBM sites of a layout"""

    bl_idname = "rbm.add_body"
    bl_label = "Add RBM Body"
    bl_options = {'REGISTER', 'UNDO'}

    layout: EnumProperty(name="Layout", items=LAYOUT_ITEMS, default="rbm-all",
                         description="RBM sites to show on the body")

    def execute(self, context):
        path = _scene.preferences(context).smpl_path
        source = bpy.path.abspath(path) if path else "open"
        try:
            body = load_body(source)
            sites = None if self.layout == 'NONE' else preset(self.layout)
            binding = None if sites is None else sites.bind(body)
        except RbmError as exc:
            self.report({'ERROR'}, str(exc))
            return {'CANCELLED'}
        arm_obj = _body.build_body(context, body, source, sites, binding)
        for obj in context.view_layer.objects:
            obj.select_set(False)
        arm_obj.select_set(True)
        context.view_layer.objects.active = arm_obj
        self.report({'INFO'}, f"Added body {body.name!r} with {0 if binding is None else len(binding.names)} RBM sites")
        return {'FINISHED'}


CLASSES = (RBM_OT_add_body,)
