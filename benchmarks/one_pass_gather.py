"""The gather's cosine rays in one compiled loop a ray, against lightbake's passes over arrays
(issue 7, item 1): is the time around Embree's casts memory traffic between the passes, or
arithmetic?

    python benchmarks/one_pass_gather.py [SCENE] [--resolution 256] [--texels 4096] [--repeat 10]

gather_rays.gather_rays_cast runs a block of texels through passes over arrays (kernels.gather_rays,
Embree's cast, hits, patch_of_hits, gather_hits, mean_and_var_of_mean), each
writing arrays of the block's size that the next reads back. `one_pass` below does the same
arithmetic on scalars, in the same order, calling Embree inside the loop (rays.rtcore's ray
layout), so that nothing but the outputs touches memory. Both run on one thread on the same
random numbers; their outputs are checked to be bit for bit the same. Printed: median
nanoseconds a ray of the passes, of the one pass, and of Embree's cast alone on the same rays
(the near-geometry sight lines, cast afterwards by both, are left out), and the floor: the one pass
with each cast replaced by reading Embree's recorded answer for that ray, which is the work around
the rays alone.

On this machine the one pass was no faster than the passes (within a few per cent, either way):
the time around the casts is the arithmetic itself, so lightbake keeps the passes, which the other
stages share. Since the passes' direction loop compiles to SIMD (kernels.gather_rays), they are
faster than the one pass, whose loop a ray cannot be.
"""

from __future__ import annotations

import math
import statistics
import time

import numpy as np
from numba import njit
from ray_costs import arguments, gather_setup  # benchmarks/ray_costs.py, beside this script

from lightbake.rays import estimates, kernels
from lightbake.rays.estimates import mean_and_var
from lightbake.rays.kernels import cosine_dir, emitter_hit_weight, pixel, shuffle, slots
from lightbake.rays.rtcore import INVALID, ray_buffer
from lightbake.stages import gather_rays


@njit(nogil=True, cache=True, error_model="numpy")
def one_pass(fn, scene, rows, per, keys, jitter, sample_triangle, sample_position, sample_normal, normals,
             offset, centre, scale, twin, atlas_uv, atlas_of, sizes, tex_offset, pixels, tri_chart,
             triangle_patch, base, power, double_sided, areas, total, le, samples, sky, miss,
             kept, check, point, hit_tri, mean, var, recorded, r_prim, r_u, r_v, r_t):
    """Cosine gather rays, `per` a texel of rows, the random numbers keys (len(rows), per) and
    jitter (len(rows) * per, 2) used as kernels.ray_origins and kernels.cosine_rays use them.
    Outputs, a ray: kept (the patch front met, `miss` for an escape, -1 for anything else),
    check (the texel to test the hit against, near other geometry, else -1), point (m, 3), the
    hit point, written only where check >= 0, hit_tri (the triangle met, -1 for a miss); a texel:
    mean and var (len(rows), 3) of the MIS-weighted emission and sky the rays brought back. With
    recorded, each cast is replaced by reading Embree's answer for the ray from r_prim, r_u, r_v,
    r_t (m,) (prim -1: a miss), so that the loop times the work around the rays alone."""
    live = np.empty(sample_triangle.shape[1], np.int64)
    rank = np.empty(per, np.int64)
    slot_of = np.empty(per, np.int64)
    ray = ray_buffer()
    word = ray.view(np.uint32)
    addr = ray.ctypes.data
    inv_scale = 1.0 / scale
    side = int(round(math.sqrt(per)))
    square = side * side == per
    inv_side, inv_per = 1.0 / side, 1.0 / per
    has_twin = twin.shape[0] > 0
    for r in range(rows.shape[0]):
        row = rows[r]
        slots(sample_triangle, row, live, slot_of)  # once a texel, as the passes do
        shuffle(rank, keys[r])
        s0 = s1 = s2 = 0.0
        q0 = q1 = q2 = 0.0
        gx = gy = 0
        for k in range(per):
            i = r * per + k
            # The origin (kernels.ray_origins).
            s = slot_of[rank[k]]
            tr = sample_triangle[row, s]
            g0 = normals[tr, 0] if tr >= 0 else 0.0
            g1 = normals[tr, 1] if tr >= 0 else 0.0
            g2 = normals[tr, 2] if tr >= 0 else 0.0
            n0 = np.float64(sample_normal[row, s, 0])
            n1 = np.float64(sample_normal[row, s, 1])
            n2 = np.float64(sample_normal[row, s, 2])
            o0 = sample_position[row, s, 0] + g0 * offset
            o1 = sample_position[row, s, 1] + g1 * offset
            o2 = sample_position[row, s, 2] + g2 * offset
            # The direction (kernels.cosine_rays).
            if square:
                u1, u2 = (gx + jitter[i, 0]) * inv_side, (gy + jitter[i, 1]) * inv_side
                gx += 1
                if gx == side:
                    gx, gy = 0, gy + 1
            else:
                u1, u2 = (k + jitter[i, 0]) * inv_per, jitter[i, 1]
            d0, d1, d2 = cosine_dir(n0, n1, n2, g0, g1, g2, u1, u2)
            # Embree's frame (kernels.to_local) and cast (rtcore._intersect).
            nn = math.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
            nn = 1.0 / nn if nn > 1e-300 else 0.0
            l0, l1, l2 = np.float32(d0 * nn), np.float32(d1 * nn), np.float32(d2 * nn)
            ray[0] = (o0 - centre[0]) * inv_scale
            ray[1] = (o1 - centre[1]) * inv_scale
            ray[2] = (o2 - centre[2]) * inv_scale
            ray[3] = 0.0
            ray[4], ray[5], ray[6], ray[7] = l0, l1, l2, 0.0
            ray[8] = np.inf
            word[9], word[10], word[11] = np.uint32(INVALID), 0, 0
            word[17], word[18], word[19] = np.uint32(INVALID), np.uint32(INVALID), np.uint32(INVALID)
            if recorded:  # the floor: Embree's answer read from its recorded hits instead of cast
                word[18] = np.uint32(INVALID) if r_prim[i] < 0 else np.uint32(0)
                word[17] = np.uint32(max(r_prim[i], 0))
                ray[15], ray[16], ray[8] = r_u[i], r_v[i], r_t[i]
            else:
                fn(scene, addr, 0)
            check[i] = -1
            c0 = c1 = c2 = 0.0
            if word[18] == np.uint32(INVALID):
                hit_tri[i] = -1
                kept[i] = miss
                c0, c1, c2 = sky[0], sky[1], sky[2]
            else:
                # The hit (kernels.hits).
                p = np.int32(word[17])
                hu, hv = ray[15], ray[16]
                t = np.float64(ray[8]) * scale
                f = (normals[p, 0] * l0 + normals[p, 1] * l1 + normals[p, 2] * l2) < 0
                if not f and has_twin and twin[p] >= 0:
                    p, hu, hv, f = twin[p], hv, hu, True
                hit_tri[i] = p
                # The patch met (kernels.patch_of_hits).
                pk = -1
                a = atlas_of[p]
                if a >= 0:
                    wd = sizes[a, 0]
                    x, y = pixel(hu, hv, atlas_uv[p, 0, 0], atlas_uv[p, 0, 1], atlas_uv[p, 1, 0], atlas_uv[p, 1, 1],
                                  atlas_uv[p, 2, 0], atlas_uv[p, 2, 1], wd, sizes[a, 1])
                    pk = tex_offset[a] + y * wd + x
                    if pixels[pk, 0] < 0 or pixels[pk, 1] != tri_chart[p]:
                        pk = -1
                if pk >= 0:
                    patch = pixels[pk, 2]
                    if pixels[pk, 3]:
                        check[i] = pixels[pk, 0]
                        point[i, 0], point[i, 1], point[i, 2] = o0 + d0 * t, o1 + d1 * t, o2 + d2 * t
                else:
                    patch = triangle_patch[p]
                # What the ray brings back (kernels.gather_hits).
                kept[i] = patch if (f and patch >= 0) else -1
                if total > 0:
                    b = base[p]
                    if power[b] > 0 and (f or double_sided[b]):
                        wt = emitter_hit_weight(n0, n1, n2, d0, d1, d2, t, normals[p, 0], normals[p, 1],
                                                 normals[p, 2], power[b], areas[b], total, per, samples)
                        c0, c1, c2 = le[p, 0] * wt, le[p, 1] * wt, le[p, 2] * wt
            s0 += c0
            s1 += c1
            s2 += c2
            q0 += c0 * c0
            q1 += c1 * c1
            q2 += c2 * c2
        mean[r, 0], var[r, 0] = mean_and_var(s0, q0, per)
        mean[r, 1], var[r, 1] = mean_and_var(s1, q1, per)
        mean[r, 2], var[r, 2] = mean_and_var(s2, q2, per)


def main(argv=None) -> int:
    ap = arguments(__doc__.split("\n\n")[0])
    ap.add_argument("--samples", type=int, default=16, help="emitter samples a texel (for the MIS weights)")
    a = ap.parse_args(argv)
    scene, atlas, tracer, tx, pt, lights, pixels = gather_setup(a.scene, a.resolution)
    if tracer.embree.__class__.__name__ != "Scene":
        print("Embree's C API is not usable directly here (rays.rtcore): nothing to compare")
        return 1
    per, rows = a.rays, np.flatnonzero(tx.valid)[:a.texels]
    b, m = len(rows), len(rows) * a.rays
    twin, sky, scale = np.zeros(0, np.int32), np.zeros(3), float(tracer.scale)
    rng = np.random.default_rng(1)
    times: dict[str, list] = {"passes": [], "one pass": [], "Embree's cast alone": [], "one pass, no cast": []}
    for it in range(a.repeat + 1):
        keys, jitter = rng.random((b, per)), rng.random((m, 2))
        # The passes (gather_rays.gather_rays_cast's block, without the sight lines).
        t0 = time.perf_counter()
        origin, ns, d = np.empty((m, 3)), np.empty((m, 3)), np.empty((m, 3))
        o32, d32 = np.empty((m, 3), np.float32), np.empty((m, 3), np.float32)
        kernels.gather_rays(rows, per, keys, jitter, tx.sample_triangle, tx.sample_position, tx.sample_normal,
                            tracer.geometric_normals, float(tracer.offset), tracer.centre, scale, origin, ns, d,
                            o32, d32)
        prim, u, v, tf = np.empty(m, np.int32), np.empty(m, np.float32), np.empty(m, np.float32), np.empty(m, np.float32)
        t_cast = time.perf_counter()
        tracer.embree.intersect(o32, d32, np.zeros(0, np.float32), prim, u, v, tf)
        cast = time.perf_counter() - t_cast
        r_prim, r_u, r_v, r_t = prim.copy(), u.copy(), v.copy(), tf.copy()  # Embree's answers, for the floor
        tri, t, front = np.empty(m, np.int32), np.empty(m), np.empty(m, bool)
        kernels.hits(prim, prim, u, v, tf, d32, scale, tracer.geometric_normals, twin, tri, u, v, t, front)
        patch, check = np.empty(m, np.int32), np.empty(m, np.int64)
        kernels.patch_of_hits(tri, u, v, atlas.uv, atlas.atlas, atlas.sizes, tx.offset, pixels, atlas.chart,
                              pt.triangle_patch, patch, check)
        kept, weight, contrib = np.empty(m, np.int32), np.empty(m), np.empty((m, 3))
        kernels.gather_hits(tri, front, t, patch, ns, d, lights.base, lights.power, lights.double_sided, lights.areas,
                            lights.total, tracer.geometric_normals, lights.le, per, a.samples, sky, gather_rays.MISS,
                            kept, weight, contrib)
        mean, var = np.empty((b, 3)), np.empty((b, 3))
        estimates.mean_and_var_of_mean(contrib, per, mean, var)
        t1 = time.perf_counter()
        # The one pass, on the same random numbers.
        kept1, check1, tri1 = np.empty(m, np.int32), np.empty(m, np.int64), np.empty(m, np.int32)
        point, mean1, var1 = np.empty((m, 3)), np.empty((b, 3)), np.empty((b, 3))

        def run(recorded):
            one_pass(tracer.embree._api.intersect1, tracer.embree.ptr, rows, per, keys, jitter, tx.sample_triangle,
                     tx.sample_position, tx.sample_normal, tracer.geometric_normals, float(tracer.offset),
                     tracer.centre, scale, twin, atlas.uv, atlas.atlas, atlas.sizes, tx.offset, pixels, atlas.chart,
                     pt.triangle_patch, lights.base, lights.power, lights.double_sided, lights.areas, lights.total,
                     lights.le, a.samples, sky, gather_rays.MISS, kept1, check1, point, tri1, mean1, var1, recorded,
                     r_prim, r_u, r_v, r_t)
        run(False)
        t2 = time.perf_counter()
        same = (np.array_equal(kept, kept1) and np.array_equal(check, check1) and np.array_equal(tri, tri1)
                and np.array_equal(mean, mean1) and np.array_equal(var, var1))
        if not same:
            print("the one pass's outputs differ from the passes'")
            return 1
        # The floor: the one pass with each cast replaced by reading Embree's recorded answer.
        t3 = time.perf_counter()
        run(True)
        t4 = time.perf_counter()
        if not (np.array_equal(kept, kept1) and np.array_equal(mean, mean1)):
            print("the one pass on recorded hits differs from the passes")
            return 1
        if it:  # the first round compiles or loads the loops
            times["passes"].append(t1 - t0)
            times["one pass"].append(t2 - t1)
            times["Embree's cast alone"].append(cast)
            times["one pass, no cast"].append(t4 - t3)
    med = {k: statistics.median(v) / m * 1e9 for k, v in times.items()}
    print(f"scene {a.scene}: {b} texels x {per} gather rays, one thread, median of {a.repeat}; outputs bit for bit "
          f"the same")
    for k, v in med.items():
        print(f"{k:<22}{v:8.1f} ns a ray")
    cast = med["Embree's cast alone"]
    for k in ("passes", "one pass"):
        print(f"{k}: {med[k] - cast:.0f} ns a ray around the cast; Embree's share {cast / med[k]:.0%}")
    floor = med["one pass, no cast"]
    print(f"floor: the work around a ray alone (the one pass, Embree's answers read instead of cast) {floor:.0f} ns; "
          f"80% of Embree's rate would leave {cast / 0.8 - cast:.0f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
