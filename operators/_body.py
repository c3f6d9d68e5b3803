"""The RBM body in Blender: skinned mesh with β shape keys, 24-bone armature, RBM site gizmos.

β is edited on the mesh's shape keys ``beta_00`` ... (SMPL shape blend shapes, exact for the
mesh); the bones follow through :func:`set_skeleton_shape`, which re-regresses the joints from
the body model named in the armature's ``rbm_body_source``.
"""
import bpy
import numpy as np

from ..rbm_addon.axes import points_to_blender
from ..rbm_addon.body import JOINT_NAMES, load_body
from ..rbm_addon.rig import armature_heads, bone_tails
from . import _scene

NUM_SHAPE_KEYS = 10
SHAPE_KEY_NAMES = tuple(f"beta_{k:02d}" for k in range(NUM_SHAPE_KEYS))
SITE_SIZE = 0.04  # metres, display size of a site's axes


def build_body(context, body, source, layout=None, binding=None, name="RBM Body"):
    """Create and link a new collection holding the skinned body mesh, its armature and (with
    ``layout``/``binding``) one axes Empty per RBM site, vertex-parented to the mesh at the
    site's vertex. Returns the armature object; on failure nothing is left behind."""
    made = []
    try:
        collection = bpy.data.collections.new(name)
        made.append(collection)
        arm = bpy.data.armatures.new(name + " Armature")
        made.append(arm)
        arm_obj = bpy.data.objects.new(name + " Armature", arm)
        made.append(arm_obj)
        mesh = _scene.new_mesh(name, points_to_blender(body.v_template), body.faces)
        made.append(mesh)
        mesh_obj = bpy.data.objects.new(name, mesh)
        made.append(mesh_obj)

        k = min(NUM_SHAPE_KEYS, body.num_betas)
        deltas = points_to_blender(np.moveaxis(body.shapedirs[:, :, :k], 2, 0))
        _scene.add_shape_keys(mesh_obj, points_to_blender(body.v_template), deltas, SHAPE_KEY_NAMES[:k])
        _scene.add_vertex_groups(mesh_obj, body.weights, JOINT_NAMES)

        context.scene.collection.children.link(collection)
        collection.objects.link(arm_obj)
        collection.objects.link(mesh_obj)
        arm_obj["rbm_body_source"] = str(source)
        arm_obj["rbm_betas"] = [0.0] * NUM_SHAPE_KEYS
        mesh_obj["rbm_body_mesh"] = True
        set_skeleton_shape(context, arm_obj, body, np.zeros(body.num_betas))

        mesh_obj.parent = arm_obj
        modifier = mesh_obj.modifiers.new("Armature", 'ARMATURE')
        modifier.object = arm_obj
        if binding is not None:
            arm_obj["rbm_layout"] = layout.name
            for site, vertex in zip(binding.names, binding.vertex_ids):
                made.append(add_site(collection, mesh_obj, site, int(vertex)))
    except Exception:
        _scene.remove_ids(made)
        raise
    return arm_obj


def add_site(collection, mesh_obj, site, vertex):
    """An axes Empty for the RBM ``site``, following ``vertex`` of the (deformed) mesh."""
    empty = _scene.new_empty(f"RBM {site}", 'ARROWS', SITE_SIZE)
    empty["rbm_site"] = site
    collection.objects.link(empty)
    empty.parent = mesh_obj
    empty.parent_type = 'VERTEX'
    empty.parent_vertices[0] = vertex
    return empty


def set_skeleton_shape(context, arm_obj, body, betas):
    """Move the bones of ``arm_obj`` to the joints of ``body`` shaped by ``betas``."""
    heads = armature_heads(body.rest_joints(betas)[0])
    tails = bone_tails(heads, body.parents)
    _scene.set_edit_bones(context, arm_obj, JOINT_NAMES, heads, tails, body.parents)
    full = np.zeros(NUM_SHAPE_KEYS)
    n = min(NUM_SHAPE_KEYS, len(betas))
    full[:n] = np.asarray(betas)[:n]
    arm_obj["rbm_betas"] = full.tolist()


def body_mesh(arm_obj):
    """The RBM body mesh skinned to ``arm_obj`` (its child with ``rbm_body_mesh``), or None."""
    return next((c for c in arm_obj.children if c.get("rbm_body_mesh")), None)


def body_armature(obj):
    """The RBM armature of ``obj`` (itself or the parent of its body mesh), or None."""
    for candidate in (obj, getattr(obj, "parent", None)):
        if candidate is not None and candidate.type == 'ARMATURE' and "rbm_body_source" in candidate:
            return candidate
    return None


def reload_body(arm_obj):
    """The body model ``arm_obj`` was built from."""
    return load_body(arm_obj["rbm_body_source"])
