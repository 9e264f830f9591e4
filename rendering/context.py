"""The one adapter that owns the offscreen OpenGL context (pyrender).

The backend is an argument (``'egl'`` works headless on Mesa; ``'osmesa'`` optional), set before
OpenGL is first imported, never read from the environment deep inside. Cameras are given in the
OpenCV convention (x right, y down, z forward); :func:`pose_gl_from_cv` here is the single place
where arcal flips axes to OpenGL's (x right, y up, looking down -z). See ``docs/conventions.md``.

pyrender facts this adapter respects (DESIGN.md): one
``OffscreenRenderer`` per process and size (a new one costs ~0.3 s; ``delete()`` terminates the
shared EGL display and breaks every other live renderer, so renderers are never deleted); one scene
is not bound to two live renderers; 4x MSAA is on.

Two fast paths over pyrender's own (installed on its renderer object, nothing else changes):

- colour-only readback: pyrender reads back and linearises the depth buffer on every frame (about a third of
  a large frame's time); :meth:`Renderer.render` reads the colour buffer alone, with the
  same blit as pyrender, as RGBA into a kept array (the framebuffer's own layout: several times
  cheaper than PyOpenGL's RGB read into a new array), alpha dropped and rows flipped by OpenCV:
  the same bytes as pyrender's image;
- a framebuffer per size: pyrender deletes and recreates its framebuffers whenever the size changes
  (+30-40 % per frame); here the last few sizes' framebuffers are kept (at most
  :data:`FRAMEBUFFER_CACHE` of them and :data:`FRAMEBUFFER_CACHE_PX` pixels beside the current one,
  least recently used evicted) and swapped back in.
"""

from __future__ import annotations

import os
import sys

import numpy as np

from arcal.conventions import T_GL_CV
from arcal.errors import ArcalError

__all__ = ["Renderer", "get_renderer", "pose_gl_from_cv", "preload_gl", "BACKENDS"]

BACKENDS = ("egl", "osmesa")
#: Framebuffers kept for sizes other than the current one (count, total pixels: ~40 bytes each with
#: 4x MSAA colour and depth).
FRAMEBUFFER_CACHE = 8
FRAMEBUFFER_CACHE_PX = 8_000_000
_FB_FIELDS = ("_main_fb", "_main_cb", "_main_db", "_main_fb_ms", "_main_cb_ms", "_main_db_ms")
_RENDERERS: dict = {}
_BACKEND: str | None = None


class RenderingUnavailable(ArcalError):
    """No offscreen OpenGL context could be created."""


def _select_backend(backend: str) -> None:
    global _BACKEND
    if backend not in BACKENDS:
        raise RenderingUnavailable(f"unknown OpenGL backend {backend!r}; choose from {', '.join(BACKENDS)}")
    if _BACKEND is not None and _BACKEND != backend:
        raise RenderingUnavailable(f"OpenGL already initialised with {_BACKEND!r}; one backend per process")
    current = os.environ.get("PYOPENGL_PLATFORM")
    if "OpenGL" in sys.modules and current not in (None, backend):
        raise RenderingUnavailable(f"OpenGL was imported with PYOPENGL_PLATFORM={current!r} before arcal chose {backend!r}")
    os.environ["PYOPENGL_PLATFORM"] = backend
    _BACKEND = backend


def preload_gl() -> bool:
    """Load PyOpenGL ahead of the first render (the command line does so for the commands that
    render, before it installs its signal handlers: the GL libraries may reset signal dispositions
    while they load), with ``PYOPENGL_PLATFORM=egl`` set first where it is unset. A platform the
    environment names otherwise is left to :class:`Renderer` to judge. Whether OpenGL was loaded."""
    if os.environ.get("PYOPENGL_PLATFORM", "egl") != "egl":
        return False
    os.environ["PYOPENGL_PLATFORM"] = "egl"
    try:
        import OpenGL.GL  # noqa: F401
    except ImportError:
        return False  # the render itself says what is missing
    return True


def pose_gl_from_cv(R_head_cv, t_head_m) -> np.ndarray:
    """4x4 pyrender camera pose from an OpenCV camera's orientation and position in the headset/world."""
    T = np.eye(4)
    T[:3, :3] = np.asarray(R_head_cv, float) @ T_GL_CV
    T[:3, 3] = np.asarray(t_head_m, float)
    return T


class Renderer:
    """Offscreen colour (and depth) rendering of a pyrender scene through a given camera."""

    def __init__(self, width_px: int, height_px: int, *, backend: str = "egl"):
        _select_backend(backend)
        try:
            import pyrender
        except Exception as exc:  # ImportError, or the GL platform failing to load
            raise RenderingUnavailable(f"pyrender/OpenGL ({backend}) could not be loaded: {exc}") from None
        self.width_px, self.height_px = int(width_px), int(height_px)
        try:
            self._r = pyrender.OffscreenRenderer(self.width_px, self.height_px)
        except Exception as exc:
            raise RenderingUnavailable(f"could not create an offscreen {backend} context: {exc}") from None
        self._pyrender = pyrender
        self._release_context()
        self._want_depth = True
        self._want_red = False
        self._fb_cache: dict = {}
        self._readback: np.ndarray | None = None  # the last size's RGBA readback array, reused
        self._install_fast_paths()

    def _release_context(self):
        """Make the EGL context current in no thread. pyrender makes it current at the start of every
        render (and at creation) but its EGL platform never releases it, so a renderer created or
        used in one thread (e.g. a Dask worker's set-up) would fail with EGL_BAD_ACCESS in another
        (the worker's task thread). Released after creation and after every render."""
        platform = getattr(self._r, "_platform", None)
        if platform is None or not hasattr(platform, "_egl_display"):
            return
        from OpenGL.EGL import EGL_NO_CONTEXT, EGL_NO_SURFACE, eglMakeCurrent

        eglMakeCurrent(platform._egl_display, EGL_NO_SURFACE, EGL_NO_SURFACE, EGL_NO_CONTEXT)

    def _install_fast_paths(self):
        """Colour-only readback and a framebuffer per size on pyrender's renderer (module notes)."""
        inner = getattr(self._r, "_renderer", None)
        if inner is None or not all(hasattr(inner, f) for f in _FB_FIELDS + ("_main_fb_dims",)):
            return  # another pyrender layout: keep its own paths
        import cv2
        from OpenGL import GL

        flags_cls = self._pyrender.RenderFlags
        read_original = inner._read_main_framebuffer
        configure_original = inner._configure_main_framebuffer
        cache = self._fb_cache

        def read(scene, flags):
            if self._want_depth or flags & (flags_cls.DEPTH_ONLY | flags_cls.RGBA | flags_cls.SEG) or sys.platform == "darwin":
                return read_original(scene, flags)
            w, h = inner._main_fb_dims
            GL.glBindFramebuffer(GL.GL_READ_FRAMEBUFFER, inner._main_fb_ms)
            GL.glBindFramebuffer(GL.GL_DRAW_FRAMEBUFFER, inner._main_fb)
            GL.glBlitFramebuffer(0, 0, w, h, 0, 0, w, h, GL.GL_COLOR_BUFFER_BIT, GL.GL_LINEAR)
            GL.glBindFramebuffer(GL.GL_READ_FRAMEBUFFER, inner._main_fb)
            # RGBA into a kept array: the framebuffer's own layout, a copy (PyOpenGL's own output
            # array and RGB or RED packing cost 3-7x as much), then OpenCV drops alpha and flips
            rgba = self._readback
            if rgba is None or rgba.shape[:2] != (h, w):
                rgba = self._readback = np.empty((h, w, 4), np.uint8)
            GL.glReadPixels(0, 0, w, h, GL.GL_RGBA, GL.GL_UNSIGNED_BYTE, rgba)
            if self._want_red:
                return cv2.flip(cv2.extractChannel(rgba, 0), 0), None
            return cv2.flip(cv2.cvtColor(rgba, cv2.COLOR_RGBA2RGB), 0), None

        def delete(fields):
            fb, cb, db, fb_ms, cb_ms, db_ms = fields
            GL.glDeleteFramebuffers(2, [fb, fb_ms])
            GL.glDeleteRenderbuffers(2, [cb, cb_ms])
            GL.glDeleteRenderbuffers(2, [db, db_ms])

        def configure():
            want = (inner.viewport_width, inner.viewport_height)
            if inner._main_fb is not None and tuple(inner._main_fb_dims) == want:
                return
            if inner._main_fb is not None:  # keep the current size's framebuffer instead of deleting it
                cache[tuple(inner._main_fb_dims)] = tuple(getattr(inner, f) for f in _FB_FIELDS)
                for f in _FB_FIELDS:
                    setattr(inner, f, None)
                inner._main_fb_dims = (None, None)
            if want in cache:
                for f, v in zip(_FB_FIELDS, cache.pop(want)):
                    setattr(inner, f, v)
                inner._main_fb_dims = want
            else:
                configure_original()
            while cache and (len(cache) > FRAMEBUFFER_CACHE
                             or sum(a * b for a, b in cache) > FRAMEBUFFER_CACHE_PX):
                delete(cache.pop(next(iter(cache))))  # least recently used first

        inner._read_main_framebuffer = read
        inner._configure_main_framebuffer = configure

    def _draw(self, scene, camera_node, size_px, flags):
        W, H = int(size_px[0]), int(size_px[1])
        if W < 1 or H < 1:
            raise RenderingUnavailable(f"cannot render a {W} x {H} px image")
        if (self._r.viewport_width, self._r.viewport_height) != (W, H):
            self._r.viewport_width, self._r.viewport_height = W, H  # EGL framebuffers resize in place
        scene.main_camera_node = camera_node
        try:
            return self._r.render(scene, flags=flags)
        finally:
            self._release_context()

    def render(self, scene, camera_node, size_px: tuple[int, int]) -> np.ndarray:
        """Render ``scene`` through ``camera_node`` (made the main camera) at ``size_px`` (width,
        height): the RGB image (H, W, 3) uint8, unlit (flat shading)."""
        self._want_depth = False
        try:
            color, _ = self._draw(scene, camera_node, size_px, self._pyrender.RenderFlags.FLAT)
        finally:
            self._want_depth = True
        return color

    def render_red(self, scene, camera_node, size_px: tuple[int, int]) -> np.ndarray:
        """As :meth:`render`, the red channel alone (H, W) uint8, read back alone: for grey scenes
        (the station's), where it is the image, a third of the readback."""
        self._want_depth, self._want_red = False, True
        try:
            color, _ = self._draw(scene, camera_node, size_px, self._pyrender.RenderFlags.FLAT)
        finally:
            self._want_depth, self._want_red = True, False
        if color.ndim == 3:  # pyrender's own path (another layout): its RGB image
            color = np.ascontiguousarray(color[..., 0])
        return color

    def render_with_depth(self, scene, camera_node, size_px: tuple[int, int]):
        """As :meth:`render`, with the metric depth (H, W) float32 (0 where nothing was drawn)."""
        return self._draw(scene, camera_node, size_px, self._pyrender.RenderFlags.FLAT)


def _release_all():  # at exit, before the interpreter tears down PyOpenGL
    for r in _RENDERERS.values():
        try:
            r._r.delete()
        except Exception:  # noqa: BLE001 - best effort at shutdown only
            pass
    _RENDERERS.clear()


def get_renderer(*, backend: str = "egl") -> Renderer:
    """The process's renderer (created once, kept: see the module notes). Every render names its
    size (:meth:`Renderer.render`)."""
    key = backend
    if key not in _RENDERERS:
        if not _RENDERERS:
            import atexit

            atexit.register(_release_all)
        _RENDERERS[key] = Renderer(640, 480, backend=backend)
    return _RENDERERS[key]
