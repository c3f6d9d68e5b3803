"""RBM Mocap, a Blender extension: rigid-body-marker mocap to SMPL body motion.

register() / unregister() only; everything else lives in operators/, panels/ and the core
rbm_addon/ (which never imports bpy).
"""
import bpy

from .operators import add_body, import_tracks, update_body_shape
from .operators import solve
from .operators import retarget
from .operators import export
from .operators import cli
from .operators import place_sites
from .panels import menus, preferences, sidebar

_MODULES = (preferences, import_tracks, add_body, update_body_shape, sidebar)
_MODULES += (solve,)
_MODULES += (retarget,)
_MODULES += (export,)
_MODULES += (place_sites,)


def _classes():
    return [cls for module in _MODULES for cls in module.CLASSES]


def register():
    for cls in _classes():
        bpy.utils.register_class(cls)
    menus.register()
    cli.register()
    retarget.register_properties()


def unregister():
    retarget.unregister_properties()
    cli.unregister()
    menus.unregister()
    for cls in reversed(_classes()):
        bpy.utils.unregister_class(cls)
