"""The figures of issue 8 (materials, transparency, sides, sky), from the fixtures of
fixtures/make_materials.py; tests/test_materials.py asserts them.

    python benchmarks/materials.py
"""

import tempfile
from pathlib import Path

import numpy as np

from lightbake import Settings, bake
from lightbake.fixtures import analytic
from lightbake.fixtures import make_materials as mm

DRAFT = Settings(quality="draft", resolution=48, denoise=False)


def sun_floor(r):
    """The floor's texels and their first sample's position."""
    floor = r.texels_of("floor")
    return floor, r.texels.sample_position[floor, 0]


def under_grille(p):
    return (np.abs(p[:, 0]) < 0.9) & (np.abs(p[:, 2]) < 0.9)


def main() -> None:
    d = Path(tempfile.mkdtemp())
    r = bake(mm.textured_floor(d / "t.glb"), d / "o.glb", DRAFT)
    v, left, right = r.gathered.indirect, r.texels_of("left_wall"), r.texels_of("right_wall")
    print("carpet: indirect R/G on the wall by the red half %.2f, by the white half %.2f"
          % (v[left, 0].sum() / v[left, 1].sum(), v[right, 0].sum() / v[right, 1].sum()))
    r = bake(mm.fence(d / "f.glb"), d / "o.glb", DRAFT.replace(resolution=160))
    floor, p = sun_floor(r)
    print("fence: lit fraction under the grille %.3f (bars half)"
          % (r.gathered.direct[floor, 1][under_grille(p)].mean() * np.pi))
    r = bake(mm.fence(d / "g.glb", "BLEND", 0.5, (1.0, 0.2, 0.2)), d / "o.glb", DRAFT)
    floor, p = sun_floor(r)
    print("tinted glass: floor under it x pi =", np.round(r.gathered.direct[floor[under_grille(p)]].mean(0) * np.pi, 4),
          "expected [0.4995 0.1 0.1]")
    s = Settings(quality="medium", resolution=128, gather_rays=1024, denoise=False, sky=(2.0, 2.0, 2.0))
    r = bake(mm.window_room(d / "w.glb"), d / "o.glb", s)
    b, a = r.texels_of("b-y"), r.texels_of("a-y")
    p = r.texels.sample_position[a, 0]
    c = a[np.hypot(p[:, 0] - 1, p[:, 2] - 1) < 0.15]
    print("window: room B max", np.abs(r.gathered.value[b]).max(), "direct under window %.4f vs L F = %.4f"
          % (r.gathered.direct[c, 1].mean(), 2 * analytic.window_view_factor(0.3, 2.0)))
    r = bake(mm.two_sided_sheet(d / "s.glb"), d / "o.glb", DRAFT.replace(resolution=64))
    top, under = r.texels_of("sheet"), r.texels_of("sheet", "back")
    e = 0.8 / np.pi * (analytic.window_view_factor(2.0, 1.0) - analytic.window_view_factor(0.5, 1.0))
    print("sheet: top %.4f (1/pi %.4f), underside %.4f vs view-factor estimate %.4f"
          % (r.gathered.value[top, 1].mean(), 1 / np.pi, r.gathered.value[under, 1].mean(), e))
    r = bake(mm.sphere_torus(d / "st.glb"), d / "o.glb", DRAFT)
    floor = r.patches_of("floor")
    t = (r.patches.centre[floor, 2] + 2) / 4
    expect = 0.8 * (np.array([0.6, 0.6, 1.0]) + t[:, None] * np.array([0.4, 0, -0.4]))
    print("COLOR_0: max |patch albedo - 0.8 x colour| = %.4f" % np.abs(r.patches.albedo[floor] - expect).max())


if __name__ == "__main__":
    main()
