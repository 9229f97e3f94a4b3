"""Pixel formats of the sequence folder: RGB frames, label maps, normal maps.

Conventions (DESIGN.md sections 3 and 6):
- images: (H, W, 3) uint8 RGB.
- label maps: (H, W) uint8, 0 background, 1 body (skin, hair, face), 2 clothing.
- normals: camera space, OpenCV axes (x right, y down, z forward), stored as
  RGB = (n + 1) / 2 in 8 or 16 bits. A normal facing the camera has n_z < 0.
"""

from __future__ import annotations

import cv2
import numpy as np

from .layout import LABEL_BACKGROUND, LABEL_BODY, LABEL_CLOTH

# A decoded normal is "valid" when its length is within this of 1; other pixels (black
# background, masked-out areas) mean "no normal here".
NORMAL_VALID_TOLERANCE = 0.25

# OpenGL camera axes (x right, y up, z towards the viewer) -> OpenCV (x right, y down, z forward).
OPENGL_TO_OPENCV = np.diag([1.0, -1.0, -1.0])


def to_rgb8(image: np.ndarray) -> np.ndarray:
    """Any decoded image (gray, BGR, BGRA; 8 or 16 bit) -> (H, W, 3) uint8 RGB."""
    if image.dtype == np.uint16:
        # Rounded, not truncated: 65535 -> 255 and 32896 -> 128 exactly.
        image = ((image.astype(np.uint32) * 255 + 32767) // 65535).astype(np.uint8)
    elif image.dtype != np.uint8:
        raise ValueError(f"unsupported pixel type {image.dtype}")
    if image.ndim == 2:
        return np.repeat(image[:, :, None], 3, axis=2)
    if image.shape[2] == 1:
        return np.repeat(image, 3, axis=2)
    if image.shape[2] == 4:
        return cv2.cvtColor(image, cv2.COLOR_BGRA2RGB)
    return cv2.cvtColor(image, cv2.COLOR_BGR2RGB)


def to_binary(image: np.ndarray) -> np.ndarray:
    """A decoded mask image -> (H, W) bool, thresholded at half the pixel range.

    Half range rather than > 0 so that JPEG-compressed masks do not grow a halo of noise.
    Colour masks use the brightest channel; RGBA masks use alpha unless alpha is constant.
    """
    full = 65535 if image.dtype == np.uint16 else 255
    if image.ndim == 3:
        if image.shape[2] == 4 and not np.all(image[:, :, 3] == image[0, 0, 3]):
            image = image[:, :, 3]
        else:
            image = image[:, :, :3].max(axis=2) if image.shape[2] >= 3 else image[:, :, 0]
    return image > full // 2


def labels_from_binary(full: np.ndarray | None, cloth: np.ndarray,
                       body: np.ndarray) -> np.ndarray:
    """Combine three binary masks into one label map (the documented overlap rule).

    Rule (docs/sequence_folder.md):
    1. The person silhouette is `full`; without a full mask it is `cloth | body`.
       Cloth or body pixels outside the silhouette are background.
    2. Inside the silhouette, clothing wins where both masks claim a pixel: the method
       supervises the garment/body split with the clothing mask, and SAM2's garment masks
       are the more reliable of the two along the garment border.
    3. Silhouette pixels that neither mask claims take the label of the nearest claimed
       pixel (SAM2 leaves thin gaps between the two part masks); if nothing is claimed at
       all they are body.

    Args:
        full, cloth, body: (H, W) bool masks of the same size (`full` may be None).
    Returns:
        (H, W) uint8 label map with values in {0, 1, 2}.
    """
    person = full if full is not None else (cloth | body)
    labels = np.full(person.shape, LABEL_BACKGROUND, np.uint8)
    labels[person & body] = LABEL_BODY
    labels[person & cloth] = LABEL_CLOTH
    gaps = person & ~(cloth | body)
    if gaps.any():
        claimed = person & (cloth | body)
        if not claimed.any():
            labels[gaps] = LABEL_BODY
        else:
            # distanceTransformWithLabels gives each pixel the id of its nearest zero pixel;
            # zero pixels are the claimed ones, each its own id (DIST_LABEL_PIXEL).
            src = np.where(claimed, 0, 255).astype(np.uint8)
            _, nearest = cv2.distanceTransformWithLabels(
                src, cv2.DIST_L2, 5, labelType=cv2.DIST_LABEL_PIXEL)
            ids = nearest[claimed]
            lut = np.zeros(int(nearest.max()) + 1, np.uint8)
            lut[ids] = labels[claimed]
            labels[gaps] = lut[nearest[gaps]]
    return labels


def decode_normals(image: np.ndarray) -> np.ndarray:
    """A decoded normal-map image (BGR, 8 or 16 bit) -> raw (H, W, 3) float32 vectors.

    Vectors are `2 * value / max - 1` in RGB = xyz order, not renormalized.
    Raises ValueError for images that are not 3- or 4-channel 8/16-bit.
    """
    if image.ndim != 3 or image.shape[2] not in (3, 4) or image.dtype not in (np.uint8, np.uint16):
        raise ValueError("a normal map must be an 8- or 16-bit RGB image")
    full = 65535.0 if image.dtype == np.uint16 else 255.0
    rgb = image[:, :, 2::-1].astype(np.float32)  # BGR(A) -> RGB
    return rgb * np.float32(2.0 / full) - np.float32(1.0)


def normalize_normals(vectors: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Renormalize decoded normals; pixels with no usable normal become zero vectors.

    Args:
        vectors: (H, W, 3) float32.
    Returns:
        unit: (H, W, 3) float32, unit length where valid, 0 elsewhere.
        valid: (H, W) bool, decoded length within NORMAL_VALID_TOLERANCE of 1.
    """
    length = np.linalg.norm(vectors, axis=2)
    valid = np.abs(length - 1.0) <= NORMAL_VALID_TOLERANCE
    unit = np.zeros_like(vectors, dtype=np.float32)
    unit[valid] = vectors[valid] / length[valid, None]
    return unit, valid


def encode_normals(unit: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """(H, W, 3) unit normals (RGB = xyz) -> (H, W, 3) uint8 BGR for PNG; invalid pixels black."""
    rgb = np.clip(np.rint((unit + 1.0) * 127.5), 0, 255).astype(np.uint8)
    rgb[~valid] = 0
    return np.ascontiguousarray(rgb[:, :, ::-1])


def interpolation(src_size: tuple[int, int], dst_size: tuple[int, int]) -> int:
    """OpenCV interpolation for a resize (W, H) -> (W, H): area when shrinking, else linear."""
    shrinking = dst_size[0] * dst_size[1] < src_size[0] * src_size[1]
    return cv2.INTER_AREA if shrinking else cv2.INTER_LINEAR


def resize_rgb(image: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """Resize an (H, W, 3) uint8 image to size = (W, H)."""
    if (image.shape[1], image.shape[0]) == tuple(size):
        return image
    return cv2.resize(image, size, interpolation=interpolation(image.shape[1::-1], size))


def resize_binary(mask: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """Resize an (H, W) bool mask to size = (W, H) by area coverage > 1/2 (no staircase)."""
    if (mask.shape[1], mask.shape[0]) == tuple(size):
        return mask
    cover = cv2.resize(mask.astype(np.float32), size,
                       interpolation=interpolation(mask.shape[1::-1], size))
    return cover > 0.5


def resize_labels(labels: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """Resize an (H, W) uint8 label map to size = (W, H), nearest neighbour (labels stay exact)."""
    if (labels.shape[1], labels.shape[0]) == tuple(size):
        return labels
    return cv2.resize(labels, size, interpolation=cv2.INTER_NEAREST)


def resize_normals(unit: np.ndarray, valid: np.ndarray,
                   size: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """Resize unit normals to size = (W, H): average vectors, renormalize, keep validity."""
    if (unit.shape[1], unit.shape[0]) == tuple(size):
        return unit, valid
    method = interpolation(unit.shape[1::-1], size)
    vectors = cv2.resize(unit.astype(np.float32), size, interpolation=method)
    cover = cv2.resize(valid.astype(np.float32), size, interpolation=method)
    # Average only over valid pixels (invalid ones are zero vectors), then renormalize.
    length = np.linalg.norm(vectors, axis=2)
    keep = (cover > 0.5) & (length > 1e-6)
    out = np.zeros_like(vectors)
    out[keep] = vectors[keep] / length[keep, None]
    return out, keep
