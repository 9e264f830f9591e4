"""Scene pieces: flat (unlit) textured quads for boards, cards, display images, and the card target
(targets give geometry as images and trimesh meshes; only this package turns them into pyrender
meshes)."""

from __future__ import annotations

import numpy as np

__all__ = ["new_scene", "textured_quad", "card_meshes"]


def new_scene(background_rgb=(0.0, 0.0, 0.0)):
    """An empty scene with a background colour (RGB, 0-1): the object renders go through
    (:meth:`rendering.context.Renderer.render`); add meshes, cameras with ``scene.add``."""
    import pyrender

    return pyrender.Scene(bg_color=[*background_rgb, 1.0])


def textured_quad(image, width_m: float, height_m: float, *, emissive: bool = True, red_only: bool = False):
    """A pyrender mesh: a ``width_m`` x ``height_m`` rectangle in its own x-y plane, image pixel
    (0, 0) at the origin, image columns along +x and rows along +y (the board-frame convention of
    :mod:`targets.charuco`), visible from both sides, unlit (rendered with RenderFlags.FLAT).

    ``red_only``: a grey ``image`` (H, W) as a one-channel texture, seen in the red channel alone
    (green and blue render 0): for scenes read back with
    :meth:`rendering.context.Renderer.render_red`, whose images are then the same bytes as with
    the grey image in all three channels, for a third of the texture's upload and mipmaps."""
    import pyrender

    img = np.asarray(image)
    if img.dtype != np.uint8:
        from arcal.errors import ArcalValueError

        raise ArcalValueError("texture must be uint8")
    if red_only:
        if img.ndim != 2:
            from arcal.errors import ArcalValueError

            raise ArcalValueError("a red-only texture must be a grey (H, W) image")
        channels = "R"
    else:
        channels = "RGB"
        if img.ndim == 2:
            img = np.repeat(img[..., None], 3, axis=2)
    v = np.array([[0, 0, 0], [width_m, 0, 0], [width_m, height_m, 0], [0, height_m, 0]], float)
    # pyrender samples the image's first row at t = 1 (measured: t = 0 there renders it mirrored)
    uv = np.array([[0, 1], [1, 1], [1, 0], [0, 0]], float)
    faces = np.array([[0, 1, 2], [0, 2, 3]])
    tex = pyrender.Texture(source=img, source_channels=channels,
                           sampler=pyrender.Sampler(magFilter=0x2601, minFilter=0x2703))  # LINEAR, LINEAR_MIPMAP_LINEAR
    mat = pyrender.MetallicRoughnessMaterial(baseColorTexture=tex, doubleSided=True, metallicFactor=0.0,
                                             roughnessFactor=1.0)
    prim = pyrender.Primitive(positions=v, indices=faces, texcoord_0=uv, material=mat, mode=4)
    return pyrender.Mesh([prim])


def textured_grid(image, vertices_m, *, red_only: bool = False):
    """A pyrender mesh of a grid of vertices (gh, gw, 3: any surface, e.g. a display's image seen
    through its optics) textured with ``image`` spread over it: vertex (i, j) takes the image's
    point at fraction (j / (gw - 1), i / (gh - 1)) of its width and height. ``red_only`` as
    :func:`textured_quad`. Between vertices the surface is flat and the texture affine (two
    triangles a cell): a grid fine against the surface's curvature renders it within the error
    its caller measures."""
    import pyrender

    img = np.asarray(image)
    if red_only:
        channels = "R"
    else:
        channels = "RGB"
        if img.ndim == 2:
            img = np.repeat(img[..., None], 3, axis=2)
    V = np.asarray(vertices_m, float)
    gh, gw = V.shape[:2]
    jj, ii = np.meshgrid(np.arange(gw), np.arange(gh))
    uv = np.column_stack([(jj / (gw - 1)).ravel(), (1.0 - ii / (gh - 1)).ravel()])  # first row at t = 1
    idx = (ii * gw + jj)[:-1, :-1].ravel()
    faces = np.concatenate([np.column_stack([idx, idx + 1, idx + gw + 1]), np.column_stack([idx, idx + gw + 1, idx + gw])])
    tex = pyrender.Texture(source=img, source_channels=channels,
                           sampler=pyrender.Sampler(magFilter=0x2601, minFilter=0x2703))
    mat = pyrender.MetallicRoughnessMaterial(baseColorTexture=tex, doubleSided=True, metallicFactor=0.0,
                                             roughnessFactor=1.0)
    prim = pyrender.Primitive(positions=V.reshape(-1, 3), indices=faces, texcoord_0=uv, material=mat, mode=4)
    return pyrender.Mesh([prim])


def card_meshes(card):
    """pyrender meshes of a :class:`targets.card.CardTarget` and their poses in the card frame:
    ``[(mesh, T_card_part), ...]`` (the textured face, then the dots)."""
    import pyrender

    face_img, (w, h), T_face, dots = card.parts()
    out = [(textured_quad(face_img, w, h), T_face)]
    cache = {}
    for tm, grey, T in dots:
        key = (id(tm), grey)
        if key not in cache:
            mat = pyrender.MetallicRoughnessMaterial(baseColorFactor=[grey, grey, grey, 1.0], doubleSided=True,
                                                     metallicFactor=0.0)
            cache[key] = pyrender.Mesh.from_trimesh(tm, material=mat, smooth=False)
        out.append((cache[key], T))
    return out
