"""The random-dot stereogram triangle wave of the paper's Sec. 5 (after Glennerster et al. 1996).

A surface whose depth is a triangle wave across x: amplitude (peak to trough, in depth) equal to
half the period, so that correct depth rendering shows 90-degree dihedral angles at the peaks and
troughs. Textured with random dots. Frame: origin at the centre of the wave's mean plane, x right,
y up, z towards the viewer (peaks at +amplitude/2).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["TriangleWaveRDS"]


@dataclass(frozen=True)
class TriangleWaveRDS:
    width_m: float = 0.3
    height_m: float = 0.2
    period_m: float = 0.05
    dot_density_per_m2: float = 40000.0
    seed: int = 0

    @property
    def amplitude_m(self) -> float:
        """Peak-to-trough depth: half the period (Sec. 5)."""
        return self.period_m / 2

    def depth_at(self, x_m):
        """z (towards the viewer) of the surface at x: a triangle wave of the period, peaks at x = 0."""
        x = np.asarray(x_m, float)
        phase = np.mod(x / self.period_m + 0.5, 1.0) - 0.5  # [-0.5, 0.5)
        return self.amplitude_m / 2 - 2 * self.amplitude_m * np.abs(phase)

    def trimesh(self):
        """The surface as a trimesh mesh with random-dot texture coordinates and image."""
        import trimesh
        from PIL import Image

        half = self.width_m / 2
        xs = np.arange(-half, half + 1e-12, self.period_m / 2)
        if xs[-1] < half - 1e-12:
            xs = np.append(xs, half)
        z = self.depth_at(xs)
        top = np.column_stack([xs, np.full_like(xs, self.height_m / 2), z])
        bot = np.column_stack([xs, np.full_like(xs, -self.height_m / 2), z])
        v = np.vstack([top, bot])
        n = len(xs)
        faces = []
        for i in range(n - 1):
            faces += [[i, n + i, n + i + 1], [i, n + i + 1, i + 1]]
        uv = np.column_stack([(v[:, 0] + half) / self.width_m, (v[:, 1] + self.height_m / 2) / self.height_m])
        tex = self.texture()
        visual = trimesh.visual.TextureVisuals(uv=uv, image=Image.fromarray(tex))
        return trimesh.Trimesh(vertices=v, faces=np.array(faces), visual=visual, process=False)

    def texture(self, px_per_m: int = 4000) -> np.ndarray:
        rng = np.random.default_rng(self.seed)
        w, h = int(self.width_m * px_per_m), int(self.height_m * px_per_m)
        img = np.zeros((h, w, 3), np.uint8)
        n = int(self.dot_density_per_m2 * self.width_m * self.height_m)
        xs, ys = rng.integers(0, w - 3, n), rng.integers(0, h - 3, n)
        for dx in range(3):
            for dy in range(3):
                img[ys + dy, xs + dx] = 255
        return img
