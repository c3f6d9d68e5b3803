"""Menu entries: File > Import > Rigid Body Tracks."""
import bpy


def menu_import(self, context):
    self.layout.operator("import_anim.rbm_tracks", text="Rigid Body Tracks (.c3d/.csv/.tsv)")


def register():
    bpy.types.TOPBAR_MT_file_import.append(menu_import)


def unregister():
    bpy.types.TOPBAR_MT_file_import.remove(menu_import)
