"""View3D > Sidebar > RBM: import a take; add the body and edit its shape."""
import bpy

from ..operators import _body


class _RbmPanel:
    bl_space_type = 'VIEW_3D'
    bl_region_type = 'UI'
    bl_category = "RBM"


class VIEW3D_PT_rbm_take(_RbmPanel, bpy.types.Panel):
    bl_label = "Take"

    def draw(self, context):
        self.layout.operator("import_anim.rbm_tracks", text="Import Tracks", icon='IMPORT')


class VIEW3D_PT_rbm_body(_RbmPanel, bpy.types.Panel):
    bl_label = "Body"

    def draw(self, context):
        col = self.layout.column()
        col.operator("rbm.add_body", icon='OUTLINER_OB_ARMATURE')
        arm_obj = _body.body_armature(context.active_object)
        mesh_obj = None if arm_obj is None else _body.body_mesh(arm_obj)
        if mesh_obj is None or mesh_obj.data.shape_keys is None:
            return
        col.label(text="Shape (β)")
        blocks = mesh_obj.data.shape_keys.key_blocks
        for name in _body.SHAPE_KEY_NAMES:
            if name in blocks:
                col.prop(blocks[name], "value", text=name)
        col.operator("rbm.update_body_shape")


CLASSES = (VIEW3D_PT_rbm_take, VIEW3D_PT_rbm_body)
