"""Factored observations (protocol §P5): side views, per-object crops, coordinate channels, in-hand views.

Per state and object k (slot k = cube k, fixed colour), per side view v (A then B)::

    crops  uint8 [6, 2, 3, 18, 18]   RGB crop of the object's box, resized (bilinear, antialiased)
    boxes  int16 [6, 2, 4]           (row0, col0, row1, col1) in the 90 x 90 image, rows/cols end-exclusive
    held   uint8 [6]                 1 for the cube in the hand
    fallback bool [6, 2]             the box came from the projected 3D corners (< 4 visible px)

The model input is :func:`factored_state`: float32 [6, 14, 18, 18] = per view [R, G, B, X, Y, -X, -Y], RGB
in [0, 1] and the coordinate channels regenerated from the boxes (bilinear, ``align_corners=False``, no
antialiasing). A held cube's slot instead holds the two in-hand views (front, side) as its RGB, its boxes
are the whole image (0, 0, 90, 90) and all its coordinate channels are 0.

Resizing follows PyTorch's ``F.interpolate(mode="bilinear", align_corners=False)`` with
``antialias=True`` for RGB and ``antialias=False`` for coordinates, written as 1-D weight matrices
(:func:`resize_matrix`) so the model side can reproduce it exactly.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from actionbind.envs.pickplace import config as C
from actionbind.envs.pickplace.scene import Scene

HELD_BOX = (0, 0, C.IMAGE_SIZE, C.IMAGE_SIZE)
COORDS = np.linspace(-1.0, 1.0, C.IMAGE_SIZE)   # X along columns, Y along rows


# -- resizing --------------------------------------------------------------------------------------------

@lru_cache(maxsize=4096)
def resize_matrix(n_in: int, n_out: int, antialias: bool) -> np.ndarray:
    """float64 [n_out, n_in]: 1-D bilinear resampling weights, PyTorch ``align_corners=False`` semantics.

    With ``antialias`` (and ``n_in > n_out``) the triangle filter is widened by the scale, as in PIL's
    BILINEAR and PyTorch's ``antialias=True``.
    """
    scale = n_in / n_out
    w = np.zeros((n_out, n_in))
    for o in range(n_out):
        if antialias:
            support = scale if scale >= 1 else 1.0
            inv = 1.0 / scale if scale >= 1 else 1.0
            center = scale * (o + 0.5)
            lo = max(int(center - support + 0.5), 0)
            hi = min(int(center + support + 0.5), n_in)
            j = np.arange(lo, hi)
            f = np.clip(1.0 - np.abs((j - center + 0.5) * inv), 0.0, None)
            w[o, lo:hi] = f / f.sum()
        else:
            src = max(scale * (o + 0.5) - 0.5, 0.0)
            i0 = int(src)
            i1 = i0 + 1 if i0 < n_in - 1 else i0
            lam = src - i0
            w[o, i0] += 1.0 - lam
            w[o, i1] += lam
    w.setflags(write=False)
    return w


def resize_rgb(img: np.ndarray, size: int = C.CROP_SIZE) -> np.ndarray:
    """uint8 [H, W, 3] -> uint8 [3, size, size], antialiased bilinear."""
    wr = resize_matrix(img.shape[0], size, True)
    wc = resize_matrix(img.shape[1], size, True)
    out = wr @ np.moveaxis(img, -1, 0).astype(np.float64) @ wc.T            # [3, size, size]
    return np.clip(np.rint(out), 0, 255).astype(np.uint8)


@lru_cache(maxsize=1)
def coord_table(image: int = C.IMAGE_SIZE, size: int = C.CROP_SIZE) -> np.ndarray:
    """float32 [image + 1, image + 1, size]: ``t[a, b]`` = ``linspace(-1, 1, image)[a:b]`` resized to ``size``."""
    t = np.zeros((image + 1, image + 1, size), dtype=np.float32)
    for a in range(image):
        for b in range(a + 1, image + 1):
            t[a, b] = resize_matrix(b - a, size, False) @ COORDS[a:b]
    t.setflags(write=False)
    return t


def coord_channels(boxes: np.ndarray, held: np.ndarray | None = None) -> np.ndarray:
    """float32 [..., 4, 18, 18] coordinate channels [X, Y, -X, -Y] of crop boxes [..., 4].

    ``held`` (broadcastable to ``boxes.shape[:-1]``) zeroes the channels of held objects; an empty box
    (row1 <= row0, from ``occlusion="zeros"``) gives zeros too.
    """
    boxes = np.asarray(boxes, dtype=np.int64)
    t = coord_table()
    x = t[boxes[..., 1], boxes[..., 3]]                       # [..., 18] along columns
    y = t[boxes[..., 0], boxes[..., 2]]                       # [..., 18] along rows
    n = C.CROP_SIZE
    X = np.broadcast_to(x[..., None, :], x.shape[:-1] + (n, n))
    Y = np.broadcast_to(y[..., :, None], y.shape[:-1] + (n, n))
    out = np.stack([X, Y, -X, -Y], axis=-3)                   # [..., 4, 18, 18]
    zero = boxes[..., 2] <= boxes[..., 0]
    if held is not None:
        zero = zero | np.broadcast_to(np.asarray(held, bool), zero.shape)
    return np.where(zero[..., None, None, None], np.float32(0), out).astype(np.float32)


def factored_state(crops: np.ndarray, boxes: np.ndarray, held: np.ndarray) -> np.ndarray:
    """float32 [..., 6, 14, 18, 18] model input from stored uint8 crops [..., 6, 2, 3, 18, 18], boxes
    [..., 6, 2, 4] and held flags [..., 6]: per view [R, G, B, X, Y, -X, -Y], view A then view B."""
    rgb = np.asarray(crops, dtype=np.float32) / 255.0                       # [..., 6, 2, 3, 18, 18]
    xy = coord_channels(boxes, np.asarray(held, bool)[..., None])           # [..., 6, 2, 4, 18, 18]
    per_view = np.concatenate([rgb, xy], axis=-3)                           # [..., 6, 2, 7, 18, 18]
    return per_view.reshape(per_view.shape[:-4] + (C.CHANNELS, C.CROP_SIZE, C.CROP_SIZE))


# -- boxes -----------------------------------------------------------------------------------------------

def _grow_1d(lo: int, hi: int, n: int) -> tuple[int, int]:
    """Inclusive [lo, hi] padded, grown to the minimum size, shifted inside [0, n) -> end-exclusive."""
    lo, hi = lo - C.CROP_PAD, hi + C.CROP_PAD
    size = hi - lo + 1
    if size < C.CROP_MIN:
        grow = C.CROP_MIN - size
        lo, hi = lo - grow // 2, hi + grow - grow // 2
    if lo < 0:
        hi, lo = hi - lo, 0
    if hi > n - 1:
        lo, hi = lo - (hi - (n - 1)), n - 1
    return max(lo, 0), min(hi, n - 1) + 1


def crop_box(rows: tuple[int, int], cols: tuple[int, int], n: int = C.IMAGE_SIZE) -> tuple[int, int, int, int]:
    """(row0, col0, row1, col1), end-exclusive, from the tight inclusive pixel ranges of an object."""
    r0, r1 = _grow_1d(*rows, n)
    c0, c1 = _grow_1d(*cols, n)
    return r0, c0, r1, c1


# -- cameras ---------------------------------------------------------------------------------------------

def camera_matrices(scene: Scene, cam: C.CameraSpec) -> tuple[list, list]:
    view = scene.bc.computeViewMatrix(cam.eye, cam.target, cam.up)
    proj = scene.bc.computeProjectionMatrixFOV(cam.fov, 1.0, cam.near, cam.far)
    return view, proj


def render(scene: Scene, cam: C.CameraSpec, size: int = C.IMAGE_SIZE) -> tuple[np.ndarray, np.ndarray]:
    """RGB uint8 [size, size, 3] and segmentation int32 [size, size] (body id or -1) of one camera."""
    view, proj = camera_matrices(scene, cam)
    _, _, rgba, _, seg = scene.bc.getCameraImage(size, size, view, proj, renderer=scene.pb.ER_TINY_RENDERER)
    rgb = np.asarray(rgba, dtype=np.uint8).reshape(size, size, 4)[..., :3]
    return rgb.copy(), np.asarray(seg, dtype=np.int32).reshape(size, size)


def project_cube(scene: Scene, cube: int, cam: C.CameraSpec, size: int = C.IMAGE_SIZE) -> tuple[tuple, tuple]:
    """Inclusive (row range, col range) of a cube's 8 corners projected into the image (occlusion fallback)."""
    bc = scene.bc
    pos, orn = bc.getBasePositionAndOrientation(scene.cubes[cube])
    rot = np.array(bc.getMatrixFromQuaternion(orn)).reshape(3, 3)
    signs = np.array([[i, j, k] for i in (-1, 1) for j in (-1, 1) for k in (-1, 1)], dtype=float)
    corners = np.asarray(pos) + (signs * C.CUBE_SIZE / 2) @ rot.T              # [8, 3]
    view, proj = camera_matrices(scene, cam)
    m = np.array(proj).reshape(4, 4).T @ np.array(view).reshape(4, 4).T       # column-major -> row-major
    clip = np.c_[corners, np.ones(8)] @ m.T                                   # [8, 4]
    ndc = clip[:, :2] / clip[:, 3:4]
    col = (ndc[:, 0] + 1) / 2 * size
    row = (1 - ndc[:, 1]) / 2 * size
    clamp = lambda v: int(np.clip(v, 0, size - 1))  # noqa: E731
    return ((clamp(np.floor(row.min())), clamp(np.ceil(row.max()) - 1)),
            (clamp(np.floor(col.min())), clamp(np.ceil(col.max()) - 1)))


def inhand_cameras(scene: Scene, config: C.PickPlaceConfig) -> tuple[C.CameraSpec, C.CameraSpec]:
    """Front (along TCP y, between the fingers) and side (along TCP x) cameras on the held cube."""
    pos, orn = scene.tcp_pose()
    rot = np.array(scene.bc.getMatrixFromQuaternion(orn)).reshape(3, 3)       # columns: TCP x, y, z
    c = np.asarray(pos) - 0.01 * rot[:, 2]                                    # the held cube's centre
    up = tuple(-rot[:, 2])
    d = config.inhand_distance
    return (C.CameraSpec(tuple(c + d * rot[:, 1]), tuple(c), up, config.inhand_fov),
            C.CameraSpec(tuple(c + d * rot[:, 0]), tuple(c), up, config.inhand_fov))


# -- the observation -------------------------------------------------------------------------------------

@dataclass
class Observation:
    """One factored state plus the full images it was cut from."""

    crops: np.ndarray       # uint8 [6, 2, 3, 18, 18]
    boxes: np.ndarray       # int16 [6, 2, 4]
    held: np.ndarray        # uint8 [6]
    fallback: np.ndarray    # bool [6, 2]
    views: np.ndarray       # uint8 [2, 90, 90, 3] side views A, B
    segs: np.ndarray        # int32 [2, 90, 90]
    inhand: np.ndarray | None = None  # uint8 [2, 90, 90, 3] front, side; only while holding

    def as_dict(self) -> dict[str, np.ndarray]:
        """The Gymnasium observation."""
        return {"crops": self.crops, "boxes": self.boxes, "held": self.held}

    def factored(self) -> np.ndarray:
        """float32 [6, 14, 18, 18]."""
        return factored_state(self.crops, self.boxes, self.held)


def observe(scene: Scene, config: C.PickPlaceConfig) -> Observation:
    """Render both side views (and the in-hand views while holding) and cut the per-object crops."""
    K = C.NUM_CUBES
    crops = np.zeros((K, 2, 3, C.CROP_SIZE, C.CROP_SIZE), dtype=np.uint8)
    boxes = np.zeros((K, 2, 4), dtype=np.int16)
    fallback = np.zeros((K, 2), dtype=bool)
    views, segs = zip(*(render(scene, cam) for cam in config.cameras))
    for v, (img, seg) in enumerate(zip(views, segs)):
        for k, body in enumerate(scene.cubes):
            if k == scene.held:
                continue
            rows, cols = np.nonzero(seg == body)
            if len(rows) >= C.MIN_VISIBLE_PX:
                box = crop_box((rows.min(), rows.max()), (cols.min(), cols.max()))
            else:
                fallback[k, v] = True
                if config.occlusion == "zeros":
                    continue
                box = crop_box(*project_cube(scene, k, config.cameras[v]))
            r0, c0, r1, c1 = box
            boxes[k, v] = box
            crops[k, v] = resize_rgb(img[r0:r1, c0:c1])
    inhand = None
    if scene.held is not None:
        inhand = np.stack([render(scene, cam)[0] for cam in inhand_cameras(scene, config)])
        crops[scene.held] = np.stack([resize_rgb(im) for im in inhand])
        boxes[scene.held] = HELD_BOX
    held = scene.held_mask().astype(np.uint8)
    return Observation(crops, boxes, held, fallback, np.stack(views), np.stack(segs), inhand)
