"""rbm.calibrate and rbm.solve: T-pose calibration of an imported take, then the network solve
keyed on the RBM body's armature (the skinned body follows).

The take is read back from the keys of its Empties (what the scene shows, gap fills and edits
included): a sample with no key on an Empty is invalid for that rigid body.
"""
import json

import bpy
import numpy as np
from bpy.props import BoolProperty, IntProperty, StringProperty

from ..rbm_addon.axes import points_from_blender, quats_from_blender
from ..rbm_addon.body import JOINT_NAMES
from ..rbm_addon.calibration import Calibration, calibrate
from ..rbm_addon.errors import RbmError, RbmInputError
from ..rbm_addon.frames import sample_frames
from ..rbm_addon.layout import RbmLayout, preset
from ..rbm_addon.rig import (pose_bone_quaternions, root_bone_locations, smpl_local_quaternions,
                             trans_from_root_locations)
from ..rbm_addon.rotations import axis_angle_to_quat, quat_to_axis_angle
from ..rbm_addon.tracks import RigidBodyTracks, SmplMotion
from . import _body, _keys, _scene

CALIBRATION_KEY = "rbm_calibration"


def scene_fps(scene):
    return scene.render.fps / scene.render.fps_base


def find_take(context, name=""):
    """The take collection ``name``, else the one holding the active object, else the only take."""
    takes = [c for c in bpy.data.collections if "rbm_source" in c]
    if name:
        take = bpy.data.collections.get(name)
        if take is None or "rbm_source" not in take:
            raise RbmInputError(f"take {name!r}: no imported take of that name; takes: "
                                f"{[c.name for c in takes]}")
        return take
    active = context.active_object
    if active is not None:
        for coll in active.users_collection:
            if "rbm_source" in coll:
                return coll
    if len(takes) == 1:
        return takes[0]
    raise RbmInputError(f"no take chosen: {len(takes)} imported takes ({[c.name for c in takes]}); "
                        "select one of its Empties or name it in the 'Take' field")


def find_body(context, name=""):
    """The RBM armature ``name``, else the active object's, else the only one in the file."""
    if name:
        obj = bpy.data.objects.get(name)
        arm = None if obj is None else _body.body_armature(obj)
        if arm is None:
            raise RbmInputError(f"armature {name!r}: not an RBM body armature; add one with Add RBM Body")
        return arm
    arm = _body.body_armature(context.active_object) if context.active_object else None
    if arm is not None:
        return arm
    bodies = [o for o in bpy.data.objects if o.type == 'ARMATURE' and "rbm_body_source" in o]
    if len(bodies) == 1:
        return bodies[0]
    raise RbmInputError(f"no RBM body chosen: {len(bodies)} in the file; select one or add one "
                        "with Add RBM Body")


def _keys_of(fc):
    co = np.empty(2 * len(fc.keyframe_points), dtype=np.float32)   # the property's own type: fast path
    fc.keyframe_points.foreach_get("co", co)
    return co.reshape(-1, 2)


def read_take(take, scene) -> RigidBodyTracks:
    """The take's tracks (core frame) from its Empties' location and quaternion keys."""
    fps = float(take["rbm_fps"])
    start = float(take["rbm_frame_start"])
    ratio = fps / scene_fps(scene)
    empties = [o for o in take.objects if "rbm_name" in o]
    if not empties:
        raise RbmInputError(f"take {take.name!r}: no rigid-body Empties left in the collection; import it again")
    per_body = []
    for obj in empties:
        curves = _keys.object_fcurves(obj)
        channels = [("location", i) for i in range(3)] + [("rotation_quaternion", i) for i in range(4)]
        if any(c not in curves for c in channels):
            raise RbmInputError(f"take {take.name!r}: Empty {obj.name!r} lost its location/quaternion "
                                "keys; import the take again")
        keys = [_keys_of(curves[c]) for c in channels]
        samples = np.rint((keys[0][:, 0] - start) * ratio).astype(np.int64)
        if any(len(k) != len(samples) or np.any(k[:, 0] != keys[0][:, 0]) for k in keys):
            raise RbmInputError(f"take {take.name!r}: Empty {obj.name!r} has location and rotation keys "
                                "on different frames; key all seven channels together or import again")
        per_body.append((obj["rbm_name"], samples, np.stack([k[:, 1] for k in keys], axis=1)))
    frames = max((int(s.max()) + 1 for _, s, _ in per_body if len(s)), default=0)
    n = len(per_body)
    pos, quat = np.zeros((frames, n, 3)), np.zeros((frames, n, 4))
    quat[..., 0] = 1.0
    valid = np.zeros((frames, n), dtype=bool)
    for k, (_, samples, values) in enumerate(per_body):
        ok = (samples >= 0) & (samples < frames)
        s = samples[ok]
        pos[s, k] = points_from_blender(values[ok, :3])
        q = quats_from_blender(values[ok, 3:])
        quat[s, k] = q / np.linalg.norm(q, axis=1, keepdims=True)
        valid[s, k] = True
    meta = dict(json.loads(take.get("rbm_metadata", "{}")), source=take["rbm_source"])
    return RigidBodyTracks(names=[b for b, _, _ in per_body], fps=fps, positions=pos,
                           quaternions=quat, valid=valid, metadata=meta)


def sample_of_frame(take, scene, frame):
    """The take sample shown at scene ``frame`` (the current frame when ``frame`` < 0)."""
    frame = scene.frame_current if frame < 0 else frame
    return int(round((frame - float(take["rbm_frame_start"])) * float(take["rbm_fps"]) / scene_fps(scene)))


def body_layout(arm_obj, model_layout=None):
    """The layout of the RBM body (placed sites, else its preset), or the model's when the
    body's sites are not the model's."""
    if "rbm_layout_json" in arm_obj:
        layout = RbmLayout.from_json(arm_obj["rbm_layout_json"], source=f"{arm_obj.name} sites")
    elif "rbm_layout" in arm_obj:
        layout = preset(arm_obj["rbm_layout"])
    else:
        layout = model_layout or preset("rbm-all")
    if model_layout is not None and list(layout.names) != list(model_layout.names):
        return model_layout
    return layout


def run_calibration(context, take, arm_obj, frame=-1, model_layout=None, tracks=None) -> Calibration:
    """Calibration of the take on the T-pose at scene ``frame`` (stores nothing)."""
    tracks = read_take(take, context.scene) if tracks is None else tracks
    sample = sample_of_frame(take, context.scene, frame)
    return calibrate(tracks, body_layout(arm_obj, model_layout), _body.reload_body(arm_obj), sample)


def key_motion(context, arm_obj, motion, frame_start):
    """Shape the body to ``motion.betas`` and key its armature with the motion; returns the action."""
    body = _body.reload_body(arm_obj)
    _body.set_skeleton_shape(context, arm_obj, body, motion.betas)
    mesh_obj = _body.body_mesh(arm_obj)
    if mesh_obj is not None and mesh_obj.data.shape_keys is not None:
        blocks = mesh_obj.data.shape_keys.key_blocks
        for name, value in zip(_body.SHAPE_KEY_NAMES, motion.betas):
            if name in blocks:
                blocks[name].value = float(value)
    rest = _scene.bone_rest_quaternions(arm_obj, JOINT_NAMES)
    quats = pose_bone_quaternions(axis_angle_to_quat(motion.poses), rest[None])
    locs = root_bone_locations(motion.trans, rest[0])
    frames = sample_frames(motion.num_frames, motion.fps, scene_fps(context.scene), frame_start)
    action = _keys.key_pose_bones(arm_obj, frames, JOINT_NAMES, quats, locs)
    action["rbm_solved"] = True
    action["rbm_fps"] = float(motion.fps)
    return action


def read_motion(arm_obj):
    """The SmplMotion keyed on an RBM armature (by :func:`key_motion`) and its scene frames [T]."""
    action = arm_obj.animation_data.action if arm_obj.animation_data else None
    if action is None or "rbm_fps" not in action:
        raise RbmInputError(f"{arm_obj.name}: no solved motion on this armature; run Solve first")
    curves = _keys.object_fcurves(arm_obj)
    quats, frames = [], None
    for name in JOINT_NAMES:
        path = f'pose.bones["{bpy.utils.escape_identifier(name)}"].rotation_quaternion'
        if any((path, i) not in curves for i in range(4)):
            raise RbmInputError(f"{arm_obj.name}: bone {name!r} lost its rotation keys; solve again")
        keys = [_keys_of(curves[(path, i)]) for i in range(4)]
        frames = keys[0][:, 0] if frames is None else frames
        if any(len(k) != len(frames) for k in keys):
            raise RbmInputError(f"{arm_obj.name}: bone {name!r} has keys on other frames than the "
                                "rest of the solve; solve again")
        quats.append(np.stack([k[:, 1] for k in keys], axis=1))
    root = f'pose.bones["{bpy.utils.escape_identifier(JOINT_NAMES[0])}"].location'
    if any((root, i) not in curves or len(curves[(root, i)].keyframe_points) != len(frames) for i in range(3)):
        raise RbmInputError(f"{arm_obj.name}: the root bone lost its location keys; solve again")
    locs = np.stack([_keys_of(curves[(root, i)])[:, 1] for i in range(3)], axis=1)
    rest = _scene.bone_rest_quaternions(arm_obj, JOINT_NAMES)
    local = smpl_local_quaternions(np.stack(quats, axis=1), rest[None])
    motion = SmplMotion(betas=np.asarray(arm_obj["rbm_betas"], dtype=np.float64),
                        poses=quat_to_axis_angle(local), trans=trans_from_root_locations(locs, rest[0]),
                        fps=float(action["rbm_fps"]), metadata={"armature": arm_obj.name})
    return motion, frames


class _Progress:
    """Progress bar and status-bar text (the status bar only with a UI)."""

    def __init__(self, context):
        self.wm, self.workspace = context.window_manager, context.workspace
        self.wm.progress_begin(0, 100)

    def __call__(self, percent, text):
        self.wm.progress_update(percent)
        if self.workspace is not None and not bpy.app.background:
            self.workspace.status_text_set(text)

    def end(self):
        self.wm.progress_end()
        if self.workspace is not None and not bpy.app.background:
            self.workspace.status_text_set(None)


def solve_take(context, take, arm_obj, frame=-1, model=None, threads=None, progress=None, calibrate=True):
    """Calibrate (unless the take has a calibration; with ``calibrate`` False an uncalibrated
    take is solved as it is), solve, and key ``arm_obj``; returns the SmplMotion. The scene is
    written only after the solve succeeded."""
    from ..rbm_addon.solver import load_model, solve

    say = progress or (lambda percent, text: None)
    say(5, "RBM: loading the model")
    _, _, model_layout = load_model(model, threads)
    say(10, f"RBM: reading take {take.name}")
    tracks = read_take(take, context.scene)
    cal = None
    if CALIBRATION_KEY in take:
        cal = Calibration.from_json(take[CALIBRATION_KEY])
    elif calibrate:
        say(20, "RBM: calibrating")
        cal = run_calibration(context, take, arm_obj, frame, model_layout, tracks)
    if cal is not None:
        tracks = cal.apply(tracks)
    say(40, f"RBM: solving {tracks.num_frames} frames")
    motion = solve(tracks, model, threads=threads)
    say(85, "RBM: keying the armature")
    old = arm_obj.animation_data.action if arm_obj.animation_data else None
    action = key_motion(context, arm_obj, motion, float(take["rbm_frame_start"]))
    if old is not None and old.users == 0:
        bpy.data.actions.remove(old)
    if cal is not None:
        take[CALIBRATION_KEY] = cal.to_json()
    arm_obj["rbm_take"] = take.name
    action["rbm_take"] = take.name
    say(100, "RBM: solved")
    return motion


class _TakeAndBody:
    take: StringProperty(name="Take", default="", description="Imported take collection (empty: the "
                         "active object's take, or the only one)")
    armature: StringProperty(name="Body", default="", description="RBM body armature (empty: the active "
                             "one, or the only one)")
    frame: IntProperty(name="T-Pose Frame", default=-1, min=-1,
                       description="Scene frame where the performer stands in a T-pose (-1: current frame)")


class RBM_OT_calibrate(_TakeAndBody, bpy.types.Operator):
    """Calibrate the take's rigid bodies on a T-pose frame (current frame by default)"""

    bl_idname = "rbm.calibrate"
    bl_label = "Calibrate"
    bl_options = {'REGISTER', 'UNDO'}

    def execute(self, context):
        try:
            take, arm_obj = find_take(context, self.take), find_body(context, self.armature)
            cal = run_calibration(context, take, arm_obj, self.frame)
            take[CALIBRATION_KEY] = cal.to_json()
        except RbmError as exc:
            self.report({'ERROR'}, str(exc))
            return {'CANCELLED'}
        self.report({'INFO'}, f"Calibrated {take.name} on sample {cal.frames[0]}: plates "
                    f"{1000 * cal.residuals.mean():.1f} mm from their virtual RBMs on average")
        return {'FINISHED'}


class RBM_OT_solve(_TakeAndBody, bpy.types.Operator):
    """Solve the take to SMPL motion and key it on the RBM body (asks before replacing keys)"""

    bl_idname = "rbm.solve"
    bl_label = "Solve"
    bl_options = {'REGISTER', 'UNDO'}

    model: StringProperty(name="Model", subtype='FILE_PATH', default="",
                          description="ONNX regressor with its .json card (empty: the shipped RBM-All model)")
    threads: IntProperty(name="Threads", default=0, min=0, description="Solver threads (0: automatic)")
    replace: BoolProperty(name="Replace Existing Keys", default=False, options={'SKIP_SAVE'},
                          description="Replace the armature's animation if it already has one")

    def invoke(self, context, event):
        try:
            arm_obj = find_body(context, self.armature)
        except RbmError as exc:
            self.report({'ERROR'}, str(exc))
            return {'CANCELLED'}
        if arm_obj.animation_data and arm_obj.animation_data.action and not self.replace:
            self.replace = True
            return context.window_manager.invoke_confirm(
                self, event, title="Replace the animation?", confirm_text="Re-solve",
                message=f"{arm_obj.name} already has the action {arm_obj.animation_data.action.name!r}")
        return self.execute(context)

    def execute(self, context):
        progress = _Progress(context)
        try:
            take, arm_obj = find_take(context, self.take), find_body(context, self.armature)
            if arm_obj.animation_data and arm_obj.animation_data.action and not self.replace:
                raise RbmInputError(f"{arm_obj.name} already has the action "
                                    f"{arm_obj.animation_data.action.name!r}; confirm the re-solve "
                                    "(replace=True) to replace it")
            model = bpy.path.abspath(self.model) if self.model else None
            motion = solve_take(context, take, arm_obj, self.frame, model, self.threads or None, progress)
        except RbmError as exc:
            self.report({'ERROR'}, str(exc))
            return {'CANCELLED'}
        finally:
            progress.end()
        self.report({'INFO'}, f"Solved {motion.num_frames} frames of {take.name} onto {arm_obj.name}")
        return {'FINISHED'}


CLASSES = (RBM_OT_calibrate, RBM_OT_solve)
