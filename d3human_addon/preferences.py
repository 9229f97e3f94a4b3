"""Add-on preferences: device, cache folder, and where private dependencies live."""

import os

import bpy

from . import dependencies


def addon_package() -> str:
    """The add-on's module name ("bl_ext.<repo>.d3human" as an extension)."""
    return __package__


def get_preferences():
    addon = bpy.context.preferences.addons.get(addon_package())
    return addon.preferences if addon else None


def private_site_dir(create: bool = False) -> str:
    """Folder that "Install dependencies" fills: the extension's user folder when installed
    as an extension, else a folder under Blender's user scripts."""
    try:
        return bpy.utils.extension_path_user(addon_package(), path="site-packages",
                                             create=create)
    except (ValueError, AttributeError):
        base = bpy.utils.user_resource('SCRIPTS', path="d3human", create=create)
        path = os.path.join(base, "site-packages")
        if create:
            os.makedirs(path, exist_ok=True)
        return path


def add_private_site_packages() -> None:
    dependencies.add_to_path(private_site_dir(create=False))


class D3HUMAN_AP_preferences(bpy.types.AddonPreferences):
    bl_idname = __package__

    device: bpy.props.EnumProperty(
        name="Device",
        description="Where reconstruction runs",
        items=[("auto", "Auto", "CUDA when available, else CPU"),
               ("cpu", "CPU", "Always the CPU"),
               ("cuda", "CUDA", "An NVIDIA GPU (fails clearly when none is available)")],
        default="auto")
    cache_dir: bpy.props.StringProperty(
        name="Cache Folder",
        description="Where tet grids and other reusable data are cached "
                    "(empty: ~/.cache/d3human)",
        subtype='DIR_PATH', default="")

    def draw(self, context):
        layout = self.layout
        layout.prop(self, "device")
        layout.prop(self, "cache_dir")
        missing = dependencies.missing_modules()
        box = layout.box()
        if missing:
            box.label(text="Missing Python packages: " + ", ".join(missing), icon='ERROR')
        else:
            box.label(text="All Python dependencies are importable", icon='CHECKMARK')
        row = box.row()
        row.operator("d3human.install_dependencies", icon='IMPORT')
        row.operator("d3human.check_environment", icon='INFO')


CLASSES = (D3HUMAN_AP_preferences,)
