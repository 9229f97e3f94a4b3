"""core.synth: synthetic clothed-human sequences with exact ground truth (`d3human synth`).

registry.py declares the garments; garments.py and skirt.py build them over the body (rig.py),
skinning.py skins them, motion.py moves the body, sequence.py puts it all together (it loads
the body model, torch, when called). Rendering is done by scene/render_synth.py (bpy), which
takes the `scene_spec.RenderSpec` built here. Nothing is imported here, so `d3human --help`
reads the registry without loading numpy.
"""
