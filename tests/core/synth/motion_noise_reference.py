"""The i.i.d. estimator noise exactly as `core.synth.motion.add_noise` drew it before
`--motion-noise drift` existed (never used by the package): `--motion-noise iid` must stay
bit-identical to it, random draws and their order included."""

from __future__ import annotations

import numpy as np

from d3human_addon.core.synth.motion import MAJOR_BONES, axis_angle_matrix


def add_noise_reference(rotations, root_offset, phenotype, bone_labels, noise, rng):
    """Bias + jitter on the root and MAJOR_BONES, root translation, phenotype; float64."""
    n = rotations.shape[0]
    index = {name: i for i, name in enumerate(bone_labels)}
    bones = [0] + [index[b] for b in MAJOR_BONES]
    bias = np.radians([noise.root_bias_deg] + [noise.rotation_bias_deg] * len(MAJOR_BONES))
    jitter = np.radians([noise.root_jitter_deg] + [noise.rotation_jitter_deg] * len(MAJOR_BONES))
    aa = (rng.normal(size=(1, len(bones), 3)) * bias[None, :, None]
          + rng.normal(size=(n, len(bones), 3)) * jitter[None, :, None])
    noisy = rotations.copy()
    noisy[:, bones] = axis_angle_matrix(aa) @ noisy[:, bones]
    offset = root_offset + (rng.normal(size=(1, 3)) * noise.translation_bias_m
                            + rng.normal(size=(n, 3)) * noise.translation_jitter_m)
    shape = np.clip(phenotype + rng.normal(size=phenotype.shape) * noise.phenotype_sigma, 0, 1)
    return noisy, offset, shape
