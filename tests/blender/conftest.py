"""bpy-module fixtures. BLENDER_USER_RESOURCES points at a temporary folder BEFORE bpy is
imported, so no test writes preferences, extensions or caches into the home directory."""
import os
import shutil
import sys
import tempfile

import pytest

if "bpy" in sys.modules:
    raise RuntimeError("bpy was imported before tests/blender/conftest.py could redirect "
                       "BLENDER_USER_RESOURCES; import bpy only inside tests/blender")
USER_RESOURCES = tempfile.mkdtemp(prefix="rbm_blender_user_")
os.environ["BLENDER_USER_RESOURCES"] = USER_RESOURCES

import bpy  # noqa: E402
import addon_utils  # noqa: E402  (on the path once bpy is imported)

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
EXTENSION_ID = "rbm_mocap"
DEV_REPO = "rbm_dev"
MODULE = f"bl_ext.{DEV_REPO}.{EXTENSION_ID}"


def pytest_sessionfinish(session, exitstatus):
    shutil.rmtree(USER_RESOURCES, ignore_errors=True)


def enable_extension():
    """Enable the checkout as an extension of a development repo (a symlink to the tree)."""
    repos = bpy.context.preferences.extensions.repos
    if DEV_REPO not in [r.module for r in repos]:
        directory = os.path.join(USER_RESOURCES, "dev_repo")
        os.makedirs(directory, exist_ok=True)
        link = os.path.join(directory, EXTENSION_ID)
        if not os.path.exists(link):
            os.symlink(ROOT, link, target_is_directory=True)
        repos.new(name=DEV_REPO, module=DEV_REPO, custom_directory=directory, source='USER')
    module = addon_utils.enable(MODULE, default_set=True, handle_error=_raise)
    assert module is not None, f"could not enable {MODULE}"
    return module


def disable_extension():
    addon_utils.disable(MODULE, default_set=True, handle_error=_raise)


def _raise(exc):
    raise exc


@pytest.fixture(scope="session")
def extension():
    """The extension, enabled for the test session; returns its root module."""
    module = enable_extension()
    yield module
    disable_extension()


@pytest.fixture
def empty_scene():
    """A scene with no objects, collections, actions, meshes or armatures."""
    for data in (bpy.data.objects, bpy.data.collections, bpy.data.actions, bpy.data.meshes,
                 bpy.data.armatures):
        for idb in list(data):
            data.remove(idb)
    scene = bpy.context.scene
    scene.render.fps, scene.render.fps_base = 24, 1.0
    scene.frame_start, scene.frame_end = 1, 250
    return scene
