"""Geometric and numerical tolerances, in one place.

Lengths are relative to the scene's bounding-box diagonal unless a name says otherwise, so that the
same scene at 1 mm and at 10 km behaves the same (trimesh's ray module does the same).
"""

# Ray origins move off their surface by this fraction of the scene diagonal. float32 has 24
# bits of mantissa (6e-8 relative); 1e-5 of the diagonal keeps origins off the surface with a
# margin of two decades, yet stays far below a texel for any atlas up to 8k.
RAY_OFFSET = 1e-5

# A triangle whose area is below this fraction of diagonal^2 is degenerate: it is kept for the
# export but owns no texel and casts no ray.
DEGENERATE_AREA = 1e-14

# Barycentric slack when deciding that a sub-sample lies inside a triangle (texel space).
INSIDE_EPS = 1e-7

# A texel sample is inside geometry when more than this fraction of its probe rays hit back
# faces within the probe radius.
INSIDE_BACKFACE_FRACTION = 0.5

# Probe radius for the inside-geometry test, in texels (world size of the texel times this).
PROBE_RADIUS_TEXELS = 0.75

# An existing TEXCOORD_1 is reused only if at most this fraction of texel centres is covered by
# more than one triangle (shared edges make a few exact ties).
UV_OVERLAP_FRACTION = 1e-3

# Solver: default bound on the relative error of the radiosity (see solve.py).
SOLVER_TOLERANCE = 1e-5

# Diffuse albedo is clamped to this: a closed scene with albedo 1 keeps every photon forever and
# its radiosity is infinite; 0.999 is the stiffest case the solver is tested on.
ALBEDO_MAX = 0.999
