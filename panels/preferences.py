"""The extension's preferences: the user's own (licensed) SMPL model file."""
import bpy
from bpy.props import StringProperty

from ..operators._scene import ROOT_PACKAGE


class RbmPreferences(bpy.types.AddonPreferences):
    bl_idname = ROOT_PACKAGE

    smpl_path: StringProperty(
        name="SMPL Model File", subtype='FILE_PATH', default="",
        description="Your licensed SMPL model (.npz or .pkl); empty uses the built-in open body")

    def draw(self, context):
        self.layout.prop(self, "smpl_path")


CLASSES = (RbmPreferences,)
