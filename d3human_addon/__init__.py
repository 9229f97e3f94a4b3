"""D3-Human Reconstruct: separate clothing and body meshes from one monocular video.

Only register()/unregister() live here. The Blender-side modules are imported inside
them, so `import d3human_addon.core` (the CLI, a GPU server) never loads bpy, and
registration never imports torch: the add-on loads in a Blender without the heavy
dependencies and offers to install them.
"""


def _modules():
    from . import operators, panels, preferences, properties

    return (preferences, properties, operators, panels)


def register():
    import bpy

    from . import preferences, properties

    preferences.add_private_site_packages()
    for module in _modules():
        for cls in module.CLASSES:
            if cls.__doc__ and "bl_description" not in cls.__dict__:
                # Blender shows a docstring as the tooltip verbatim: one line, no indents.
                cls.bl_description = " ".join(cls.__doc__.split())
            bpy.utils.register_class(cls)
    properties.attach()


def unregister():
    import bpy

    from . import properties

    from .panels.previews import release_previews

    properties.detach()
    release_previews()
    for module in reversed(_modules()):
        for cls in reversed(module.CLASSES):
            bpy.utils.unregister_class(cls)
