"""Error against run time, measured: one scene baked at a ladder of settings.

Each series holds the form factor method and denoising fixed and raises the rays together (form
factor rays per patch, gather rays and emitter samples per texel) step by step; one more series
varies the patch size. Every bake's lightmap is compared with a reference: a constant (a closed
form, e.g. a white furnace's Le / (1 - rho)), an EXR lightmap of the same unwrap, or 'auto', a bake
with RAYS_AUTO_FACTOR times the ladder's top rays. The error is the relative RMSE of luminance over
covered texels: sqrt(mean (L - L_ref)^2) / mean L_ref.
"""

from __future__ import annotations

import csv
import logging
import os
import tempfile
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from lightbake.core.colour import LUMINANCE
from lightbake.core.errors import SettingsError
from lightbake.core.settings import Settings
from lightbake.io.images import read_exr
from lightbake.run.bake import bake

log = logging.getLogger(__name__)
# (ff_rays, gather_rays, emitter_samples) per ladder step, coarse to fine.
LADDER = [(16, 4, 1), (64, 16, 4), (256, 64, 16), (1024, 256, 64)]
PATCH_SIZES = (8, 4, 2)
RAYS_AUTO_FACTOR = 4


@dataclass
class Point:
    series: str
    form_factors: str
    denoise: bool
    ff_rays: int
    gather_rays: int
    emitter_samples: int
    patch_texels: int
    seconds: float
    rays: int
    rel_rmse: float
    solver_error_bound: float
    gather_rel_std_error: float


def relative_rmse(images, coverage, reference) -> float:
    """Relative RMSE of luminance over covered texels; reference: list of images or a number."""
    err, ref_sum, n = 0.0, 0.0, 0
    for k, (img, cov) in enumerate(zip(images, coverage)):
        lum = img[cov] @ LUMINANCE
        ref = np.full_like(lum, float(reference)) if np.isscalar(reference) else reference[k][cov] @ LUMINANCE
        err += float(((lum - ref) ** 2).sum())
        ref_sum += float(ref.sum())
        n += len(lum)
    return float(np.sqrt(err / max(n, 1)) / (ref_sum / max(n, 1))) if ref_sum > 0 else float("inf")


def run(scene: str | os.PathLike, reference: str, out: str | os.PathLike, base: Settings | None = None,
        ladder=LADDER, patch_sizes=PATCH_SIZES, methods=("montecarlo", "hemicube"), denoise=(False, True)) -> list:
    """Bake the ladder, write out/convergence.csv and out/convergence.png; return the points."""
    base = base or Settings()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    points = []
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        ref = _reference(scene, reference, base, ladder, tmp)

        def one(series, method, dn, rays, patch):
            ff, g, e = rays
            s = base.replace(form_factors=method, denoise=dn, ff_rays=ff, gather_rays=g, emitter_samples=e,
                             patch_texels=patch, quality="medium")
            res = bake(scene, tmp / "b.glb", s, tmp / "b.json")
            rep = res.report
            rel = relative_rmse(res.lightmaps.images, res.lightmaps.coverage, ref)
            p = Point(series, method, dn, ff, g, e, patch, rep["seconds_total"], rep["rays"]["total"], rel,
                      rep["error"]["solver_error_bound"], rep["error"]["gather_relative_rms_std_error"])
            log.info("convergence: %s", p)
            points.append(p)

        for method in methods:
            for dn in denoise:
                for rays in ladder:
                    one(f"{method}{' + denoise' if dn else ''}", method, dn, rays, base.patch_texels)
        for patch in patch_sizes:
            one("patch size", "montecarlo", False, ladder[min(2, len(ladder) - 1)], patch)
    with open(out / "convergence.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(asdict(points[0])))
        w.writeheader()
        for p in points:
            w.writerow(asdict(p))
    plot(points, out / "convergence.png", Path(scene).name)
    return points


def _reference(scene, reference, base, ladder, tmp):
    try:
        return float(reference)
    except ValueError:
        pass
    if reference == "auto":
        ff, g, e = ladder[-1]
        s = base.replace(quality="high", ff_rays=ff * RAYS_AUTO_FACTOR, gather_rays=g * RAYS_AUTO_FACTOR,
                         emitter_samples=e * RAYS_AUTO_FACTOR, denoise=False, seed=base.seed + 1)
        res = bake(scene, tmp / "ref.glb", s, tmp / "ref.json")
        return res.lightmaps.images
    p = Path(reference)
    if p.suffix.lower() != ".exr" or not p.is_file():
        raise SettingsError("convergence", f"reference {reference!r} is neither a number, 'auto' nor an EXR file")
    return [read_exr(str(p))]


def plot(points, out: Path, title: str) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(7.5, 5), dpi=120)
    for series in dict.fromkeys(p.series for p in points):
        pts = [p for p in points if p.series == series]
        ax.loglog([p.seconds for p in pts], [max(p.rel_rmse, 1e-12) for p in pts], "o-" if series != "patch size" else "s:",
                  label=series)
        if series == "patch size":
            for p in pts:
                ax.annotate(f"{p.patch_texels}", (p.seconds, p.rel_rmse), fontsize=7, xytext=(3, 3),
                            textcoords="offset points")
    ax.set_xlabel("bake seconds")
    ax.set_ylabel("relative RMSE of the lightmap (luminance)")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    ax.set_title(f"{title}: error against run time", fontsize=10)
    fig.tight_layout()
    fig.savefig(out)
    plt.close(fig)
