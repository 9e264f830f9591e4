"""The simulated eye camera and the rendered scorer: pyrender images of what it sees.

:func:`eye_cameras` places each eye's camera (a :class:`~arcal.projection.PinholeCamera`) at the
true no-parallax point N(theta), looking at the fixation; the analytic scorer and the rendered one
use the same cameras.

Per eye, three renders, all of regions of interest only:

1. the physical view: the target seen directly by the eye camera at the true N(theta);
2. the display image: the target as the renderer draws it (its mode's eye point, its model of the
   screen: Kooima off-axis projection), only over the display pixels the target covers, supersampled
   ``supersample`` x ``supersample`` and box-filtered down to display pixels (OpenCV ``INTER_AREA``,
   bit-identical to the float64 block mean rounded half to even for every factor but 2, measured
   on random images with forced exact halves; at 2 OpenCV rounds halves up, so the float path stays);
3. the overlay: those display pixels shown on the *true* screen, mapped into the eye camera by the
   exact homography of that plane (OpenCV ``warpPerspective``). Display light adds to the physical
   view (times the display's transmittance); it cannot darken it.

The dots are then detected with OpenCV (:mod:`targets.detect`) in the physical view and in the
overlay separately, and scored by :func:`arcal.scoring.metrics_from_pixels`. Compositing:
:mod:`rendering.composite`. The physical view does not depend on the mode: :func:`physical_views`
renders and detects it once per fixation, and :func:`render_eye_views` takes it for every mode.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np

from arcal.conventions import EYES
from arcal.display import Display, VirtualScreen
from arcal.projection import PinholeCamera, project
from arcal.viewer import StereoViewer
from rendering.cameras import MatrixCamera, gl_projection_from_K
from rendering.composite import composite, overlay_in_camera
from rendering.context import get_renderer, pose_gl_from_cv
from targets.card import CardTarget
from targets.detect import detect_dots

__all__ = ["eye_cameras", "look_rotation", "CardScene", "RenderedViews", "render_eye_views", "display_roi",
           "sub_screen", "PhysicalViews", "physical_views", "box_filter", "render_display_images", "finish_eye_views",
           "detect_physical", "render_display_supersampled"]


def look_rotation(direction) -> np.ndarray:
    """OpenCV camera axes (columns) looking along ``direction``: x = z cross up, y = z cross x."""
    z = np.asarray(direction, float)
    z = z / np.linalg.norm(z)
    x = np.cross(z, [0.0, 1.0, 0.0])
    x /= np.linalg.norm(x)
    return np.column_stack([x, np.cross(z, x), z])


def eye_cameras(true_viewer: StereoViewer, fixation_m, true_display: Display, *, target_radius_m: float,
                px_per_display_px: float = 2.0, margin: float = 1.35):
    """Both eye cameras for a fixation: at the true N(theta), looking at the fixation point, with
    ``px_per_display_px`` camera pixels across one display pixel's angle and a field of view just
    covering the target (regions of interest only). Returns ``(gaze_rad (2, 2), [PinholeCamera] * 2)``."""
    P = np.asarray(fixation_m, float)
    gaze, N = true_viewer.gaze(P)
    cams = []
    for i, e in enumerate(EYES):
        scr = true_display.screen(e)
        f = px_per_display_px * float(scr.distance_from(N[i])) / scr.pitch_m
        dist = float(np.linalg.norm(P - N[i]))
        half = margin * f * target_radius_m / dist
        size = max(int(2 * math.ceil(half / 8.0) * 8), 64)
        K = np.array([[f, 0.0, (size - 1) / 2.0], [0.0, f, (size - 1) / 2.0], [0.0, 0.0, 1.0]])
        cams.append(PinholeCamera(N[i], look_rotation(P - N[i]), K, (size, size)))
    return gaze, cams


class CardScene:
    """A card at a pose (headset frame) in a pyrender scene, kept for many renders."""

    def __init__(self, card: CardTarget, T_head_card, *, background=(0.35, 0.35, 0.38)):
        import pyrender

        self.card = card
        self.T = np.asarray(T_head_card, float)
        self.scene = pyrender.Scene(bg_color=[*background, 1.0])
        self.overlay_scene = pyrender.Scene(bg_color=[0.0, 0.0, 0.0, 1.0])  # the display: no light
        # one set of meshes for both scenes and every pose of this card: pyrender uploads a mesh
        # (and its face texture, with mipmaps) when a render's scene has it and the last one did not
        for mesh, T_part in _card_meshes(card):
            self.scene.add(mesh, pose=self.T @ T_part)
            self.overlay_scene.add(mesh, pose=self.T @ T_part)

    def features_m(self) -> np.ndarray:
        f = self.card.features_m()
        return f @ self.T[:3, :3].T + self.T[:3, 3]

    def corners_m(self) -> np.ndarray:
        w, h = self.card.width_m / 2, self.card.height_m / 2
        c = np.array([[-w, h, 0], [w, h, 0], [-w, -h, 0], [w, -h, 0]])
        return c @ self.T[:3, :3].T + self.T[:3, 3]


@functools.lru_cache(maxsize=4)
def _card_meshes(card: CardTarget):
    """:func:`rendering.scene.card_meshes` of ``card``, made once (a card is immutable)."""
    from rendering.scene import card_meshes

    return tuple(card_meshes(card))


def display_roi(screen: VirtualScreen, eye_point_m, corners_m, *, margin_px: int = 4):
    """Integer display-pixel box ``(x0, y0, w, h)`` covering the target's projection, clipped."""
    q = project(screen.projection_3x4(eye_point_m), corners_m)
    x0 = max(int(math.floor(q[:, 0].min())) - margin_px, 0)
    y0 = max(int(math.floor(q[:, 1].min())) - margin_px, 0)
    x1 = min(int(math.ceil(q[:, 0].max())) + margin_px, screen.width_px - 1)
    y1 = min(int(math.ceil(q[:, 1].max())) + margin_px, screen.height_px - 1)
    if x1 < x0 or y1 < y0:
        return None
    return x0, y0, x1 - x0 + 1, y1 - y0 + 1


def sub_screen(screen: VirtualScreen, roi, s: int) -> VirtualScreen:
    """The part ``roi = (x0, y0, w, h)`` of ``screen`` as a screen of its own, ``s`` x finer."""
    x0, y0, w, h = roi
    centre = screen.pixel_to_point([x0 + (w - 1) / 2.0, y0 + (h - 1) / 2.0])
    return VirtualScreen(centre, screen.R_head_screen, w * s, h * s, screen.pitch_m / s)


def render_display_supersampled(card_scene: CardScene, screen: VirtualScreen, eye_point_m, roi, *,
                                supersample: int = 4) -> np.ndarray:
    """The ``supersample``-times finer off-axis render (h*s, w*s, 3) uint8 from ``eye_point_m``
    onto the part ``roi`` of ``screen``; :func:`box_filter` by ``supersample`` gives the display pixels."""
    x0, y0, w, h = roi
    s = int(supersample)
    sub = sub_screen(screen, roi, s)
    P = sub.gl_projection(eye_point_m, znear_m=0.02, zfar_m=50.0)
    V = sub.gl_view(eye_point_m)
    cam = MatrixCamera(P, znear_m=0.02, zfar_m=50.0)
    node = card_scene.overlay_scene.add(cam, pose=np.linalg.inv(V))
    try:
        return get_renderer().render(card_scene.overlay_scene, node, (w * s, h * s))
    finally:
        card_scene.overlay_scene.remove_node(node)


def box_filter(img, s: int) -> np.ndarray:
    """(h*s, w*s, 3) uint8 -> (h, w, 3) uint8: the mean of each s x s block, rounded half to even.
    OpenCV's INTER_AREA gives exactly that for integer factors other than 2 (module notes)."""
    s = int(s)
    H, W = img.shape[:2]
    h, w = H // s, W // s
    if s == 1:
        return np.ascontiguousarray(img)
    if s != 2:
        import cv2

        return cv2.resize(img, (w, h), interpolation=cv2.INTER_AREA)
    m = img.astype(np.float64).reshape(h, s, w, s, -1).mean(axis=(1, 3))
    return np.clip(np.rint(m), 0, 255).astype(np.uint8)


def render_physical(card_scene: CardScene, cam) -> np.ndarray:
    W, H = cam.size_px
    pc = MatrixCamera(gl_projection_from_K(cam.K, W, H, znear_m=0.02, zfar_m=50.0), znear_m=0.02, zfar_m=50.0)
    node = card_scene.scene.add(pc, pose=pose_gl_from_cv(cam.R_head_cam, cam.position_m))
    try:
        return get_renderer().render(card_scene.scene, node, (W, H))
    finally:
        card_scene.scene.remove_node(node)


@dataclass
class PhysicalViews:
    """The physical view of each eye camera for one fixation, and its detected dots (mode-independent)."""

    images: list  # per eye (H, W, 3) uint8
    px: list | None  # per eye (n, 2) detected, or None without detection


def detect_physical(images, *, expected_px=None, detect: bool = True) -> PhysicalViews:
    """Both eyes' rendered physical views and (``detect``) their dots; ``expected_px`` (2, n, 2):
    the analytic physical pixels, used only to order the detected dots."""
    px = [detect_dots(img, expected_px=None if expected_px is None else expected_px[i],
                      source=f"{e} eye, physical view") for i, (e, img) in enumerate(zip(EYES, images))] if detect else None
    return PhysicalViews(list(images), px)


def physical_views(card_scene: CardScene, cams, *, expected_px=None, detect: bool = True) -> PhysicalViews:
    """Render (and ``detect``) both eyes' physical views once; ``expected_px`` (2, n, 2): the analytic
    physical pixels, used only to order the detected dots."""
    return detect_physical([render_physical(card_scene, cams[i]) for i in range(len(EYES))], expected_px=expected_px,
                           detect=detect)


@dataclass
class RenderedViews:
    physical: list  # per eye (H, W, 3) uint8
    overlay: list  # per eye: display light in the eye camera (H, W, 3) uint8
    composite: list  # per eye: transmittance * physical + overlay
    phys_px: np.ndarray  # (2, n, 2) detected
    overlay_px: np.ndarray  # (2, n, 2) detected
    rois: list


def render_display_images(card_scene: CardScene, config, eye_points_m, *, supersample: int = 4) -> list:
    """The OpenGL part of :func:`render_eye_views`: per eye ``(roi, supersampled render)``, or
    ``(None, None)`` where the target is off the display."""
    out = []
    for i, e in enumerate(EYES):
        scr = config.display.screen(e)
        if scr.optics is not None:
            out.append(_render_through_optics(card_scene, scr, eye_points_m[i], supersample))
            continue
        roi = display_roi(scr, eye_points_m[i], card_scene.corners_m())
        out.append((roi, None if roi is None else render_display_supersampled(
            card_scene, scr, eye_points_m[i], roi, supersample=supersample)))
    return out


def _render_through_optics(card_scene: CardScene, screen: VirtualScreen, eye_point_m, supersample: int):
    """A renderer that knows the display's optics: the plane's off-axis render from the eye point,
    pre-distorted per (supersampled) display pixel, so that each pixel shows what lies along the
    direction it appears in (:meth:`arcal.optics.ImageOptics.apparent_px`). ``(roi, render)`` as
    :func:`render_display_supersampled`, or ``(None, None)`` off the display."""
    import cv2

    E = np.asarray(eye_point_m, float)
    s = int(supersample)
    plane = screen.without_optics()
    qc = screen.seen_pixel(E, card_scene.corners_m(), unconverged="nan")
    if not np.all(np.isfinite(qc)):
        return None, None
    m = 4
    x0, y0 = max(int(math.floor(qc[:, 0].min())) - m, 0), max(int(math.floor(qc[:, 1].min())) - m, 0)
    x1 = min(int(math.ceil(qc[:, 0].max())) + m, screen.width_px - 1)
    y1 = min(int(math.ceil(qc[:, 1].max())) + m, screen.height_px - 1)
    if x1 < x0 or y1 < y0:
        return None, None
    roi = (x0, y0, x1 - x0 + 1, y1 - y0 + 1)
    # the supersampled display pixels' centres, and the plane pixels they appear at
    b, a = np.mgrid[0:roi[3] * s, 0:roi[2] * s].astype(np.float64)
    q = np.stack([x0 - 0.5 + (a + 0.5) / s, y0 - 0.5 + (b + 0.5) / s], -1)
    p = screen.optics.apparent_px(plane, q, E)
    sx0, sy0 = int(math.floor(p[..., 0].min())) - 2, int(math.floor(p[..., 1].min())) - 2
    sx1, sy1 = int(math.ceil(p[..., 0].max())) + 2, int(math.ceil(p[..., 1].max())) + 2
    src_roi = (sx0, sy0, sx1 - sx0 + 1, sy1 - sy0 + 1)
    src = render_display_supersampled(card_scene, plane, E, src_roi, supersample=s)
    mx = ((p[..., 0] - (sx0 - 0.5)) * s - 0.5).astype(np.float32)
    my = ((p[..., 1] - (sy0 - 0.5)) * s - 0.5).astype(np.float32)
    return roi, cv2.remap(src, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0)


def finish_eye_views(display_images, physical: PhysicalViews, cams, true_display, *, expected=None,
                     supersample: int = 4, transmittance: float = 0.6, detect: bool = True) -> RenderedViews:
    """The rest of :func:`render_eye_views`, no OpenGL (it may run in another thread): box filter,
    the display pixels into the eye camera, the composite, the dots."""
    phys_imgs, over_imgs, comp, rois = [], [], [], []
    pp, op = [], []
    for i, e in enumerate(EYES):
        cam = cams[i]
        phys = physical.images[i]
        roi, raw = display_images[i]
        W, H = cam.size_px
        over = np.zeros((H, W, 3), np.uint8)
        if roi is not None:
            over = overlay_in_camera(box_filter(raw, supersample), roi, true_display.screen(e), cam)
        c = composite(phys, over, transmittance=transmittance)
        phys_imgs.append(phys)
        over_imgs.append(over)
        comp.append(c)
        rois.append(roi)
        if detect:
            ex_o = None if expected is None else expected[1][i]
            pp.append(physical.px[i])
            op.append(detect_dots(over, expected_px=ex_o, source=f"{e} eye, overlay"))
    return RenderedViews(phys_imgs, over_imgs, comp, np.array(pp) if detect else None,
                         np.array(op) if detect else None, rois)


def render_eye_views(card_scene, config, eye_points_m, cams, true_display, *, expected=None,
                     supersample: int = 4, transmittance: float = 0.6, detect: bool = True,
                     physical: PhysicalViews | None = None) -> RenderedViews:
    """Render, composite and (``detect``) find the dots for both eyes. ``expected`` is the analytic
    ``(phys_px, overlay_px)`` used only to put detected dots in the features' order. ``physical``:
    the fixation's physical views (:func:`physical_views`), reused instead of rendered again."""
    if physical is None or (detect and physical.px is None):
        physical = physical_views(card_scene, cams, expected_px=None if expected is None else expected[0],
                                  detect=detect)
    return finish_eye_views(render_display_images(card_scene, config, eye_points_m, supersample=supersample),
                            physical, cams, true_display, expected=expected, supersample=supersample,
                            transmittance=transmittance, detect=detect)
