"""rbm.retarget: bake the solved SMPL motion of an RBM body onto a user armature, with a bone
mapping preset (Rigify, Mixamo, UE5 mannequin) or a custom mapping JSON (the core's
``rbm_addon.retarget``: rest-pose aware, translation scaled by leg length)."""
import bpy
import numpy as np
from bpy.props import BoolProperty, EnumProperty, StringProperty

from ..rbm_addon.axes import YUP_TO_ZUP
from ..rbm_addon.errors import RbmError, RbmInputError
from ..rbm_addon.retarget import Skeleton, load_mapping, retarget
from . import _body, _keys
from .solve import find_body, read_motion

MAPPINGS = [('rigify', "Rigify", "Rigify's generated deform bones (DEF-, else ORG-, else metarig names)"),
            ('mixamo', "Mixamo", "Mixamo rigs (mixamorig:Hips, ...)"),
            ('ue5', "UE5 Mannequin", "Unreal Engine 5 mannequin (pelvis, spine_01, thigh_l, ...)"),
            ('CUSTOM', "Custom", "A mapping JSON file {\"bones\": {SMPL joint: bone}}")]


def armature_skeleton(arm_obj) -> Skeleton:
    """The armature's bones, parents first, with their rest matrices (armature space)."""
    order = []

    def visit(bone):
        order.append(bone)
        for child in bone.children:
            visit(child)

    for bone in arm_obj.data.bones:
        if bone.parent is None:
            visit(bone)
    index = {b.name: i for i, b in enumerate(order)}
    parents = [index[b.parent.name] if b.parent else -1 for b in order]
    rest = np.array([np.array(b.matrix_local) for b in order])
    return Skeleton([b.name for b in order], parents, rest)


def _rotation(obj):
    m = np.array(obj.matrix_world)[:3, :3]
    return m / np.linalg.norm(m, axis=0, keepdims=True)


def find_target(context, name):
    """The user armature ``name``, else the active object (never an RBM body)."""
    obj = bpy.data.objects.get(name) if name else context.active_object
    if obj is None or obj.type != 'ARMATURE' or "rbm_body_source" in obj:
        raise RbmInputError(f"retarget target {name or (obj.name if obj else None)!r}: choose your own "
                            "armature (not the RBM body) as the target")
    return obj


def retarget_onto(context, source, target, mapping):
    """Bake ``source``'s solved motion onto ``target`` with ``mapping`` (a BoneMapping);
    returns (action, bones used, scale)."""
    motion, frames = read_motion(source)
    skeleton = armature_skeleton(target)
    bones = mapping.resolve(skeleton.names)
    # Core (Y up) -> source armature -> world -> target armature space.
    frame = _rotation(target).T @ _rotation(source) @ YUP_TO_ZUP
    result = retarget(motion, _body.reload_body(source), skeleton, bones, frame=frame)
    mapped = [b for b in skeleton.names if b in set(bones.values())]
    pelvis = bones.get("pelvis")
    if pelvis is not None:
        mapped.remove(pelvis)
        mapped.insert(0, pelvis)
    cols = [skeleton.index(b) for b in mapped]
    locations = result.locations[:, cols[0]] if pelvis is not None else None
    old = target.animation_data.action if target.animation_data else None
    action = _keys.key_pose_bones(target, frames, mapped, result.rotations[:, cols], locations)
    if old is not None and old.users == 0:
        bpy.data.actions.remove(old)
    action["rbm_retargeted_from"] = source.name
    return action, bones, result.scale


class RBM_OT_retarget(bpy.types.Operator):
    """Bake the RBM body's solved motion onto your armature (asks before replacing its animation)"""

    bl_idname = "rbm.retarget"
    bl_label = "Retarget"
    bl_options = {'REGISTER', 'UNDO'}

    source: StringProperty(name="RBM Body", default="", description="Solved RBM armature (empty: the only one)")
    target: StringProperty(name="Target", default="", description="Your armature (empty: the active object)")
    mapping: EnumProperty(name="Mapping", items=MAPPINGS, default='rigify')
    mapping_file: StringProperty(name="Mapping File", subtype='FILE_PATH', default="",
                                 description="Custom mapping JSON (with Mapping = Custom)")
    replace: BoolProperty(name="Replace Existing Keys", default=False, options={'SKIP_SAVE'})

    def invoke(self, context, event):
        try:
            target = find_target(context, self.target)
        except RbmError as exc:
            self.report({'ERROR'}, str(exc))
            return {'CANCELLED'}
        if target.animation_data and target.animation_data.action and not self.replace:
            self.replace = True
            return context.window_manager.invoke_confirm(
                self, event, title="Replace the animation?", confirm_text="Retarget",
                message=f"{target.name} already has the action {target.animation_data.action.name!r}")
        return self.execute(context)

    def execute(self, context):
        try:
            target, source = find_target(context, self.target), find_body(context, self.source)
            if target.animation_data and target.animation_data.action and not self.replace:
                raise RbmInputError(f"{target.name} already has the action "
                                    f"{target.animation_data.action.name!r}; confirm (replace=True) to replace it")
            spec = bpy.path.abspath(self.mapping_file) if self.mapping == 'CUSTOM' else self.mapping
            if not spec:
                raise RbmInputError("retarget: Mapping is Custom but no mapping file is set; choose a JSON file")
            _, bones, scale = retarget_onto(context, source, target, load_mapping(spec))
        except RbmError as exc:
            self.report({'ERROR'}, str(exc))
            return {'CANCELLED'}
        self.report({'INFO'}, f"Retargeted {source.name} onto {target.name}: {len(bones)} bones, "
                    f"translation scale {scale:.3g}")
        return {'FINISHED'}


CLASSES = (RBM_OT_retarget,)
