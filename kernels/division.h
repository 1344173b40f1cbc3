/* The division model of radial distortion on the device (paper eq. 3).
 *
 * Shared by every kernel, so the maths exists once on the device side. The
 * NumPy twin is zoomcorr.host.model; when the two disagree, read the twin.
 * Coordinates: pixel (0, 0) is the centre of the top-left pixel, x right, y down.
 */
#ifndef ZOOMCORR_DIVISION_H
#define ZOOMCORR_DIVISION_H

/* The compute type of the coordinate maths. */
#ifndef REAL_T
#define REAL_T float
#endif
typedef REAL_T real_t;

/* Compiler builtins in place of OpenCL ones where PoCL would call a
 * function (x86 CPU devices); -D ZC_PORTABLE=1 (the build for GPUs) keeps
 * to standard OpenCL C everywhere. */
#ifndef ZC_PORTABLE
#define ZC_PORTABLE 0
#endif
#if defined(__clang__) && defined(__x86_64__) && !ZC_PORTABLE
#define ZC_X86_BUILTINS 1
#else
#define ZC_X86_BUILTINS 0
#endif

/* Correctly rounded square root. On x86 (PoCL) the compiler's builtin,
 * which is one instruction: PoCL's sqrt() is a function call. */
#if ZC_X86_BUILTINS
#define ZC_SQRT(v) __builtin_sqrtf(v)
#else
#define ZC_SQRT(v) sqrt(v)
#endif

/* Forward map (distorted -> undistorted): x_u - c = (x_d - c) * forward_scale. */
inline real_t forward_scale(real_t k1, real_t rd2)
{
    return (real_t)1 / ((real_t)1 + k1 * rd2);
}

/* Inverse map (undistorted -> distorted), eqs. (4)-(8) with the root that is
 * positive for every sign of k1 (the paper's eq. 7 takes the wrong one):
 *     r_d = r_u * (1 + t),   t = 4 k1 r_u^2 / (1 + sqrt(1 - 4 k1 r_u^2))^2,
 * the same number as 2 r_u / (1 + sqrt(1 - 4 k1 r_u^2)), written as a
 * displacement so that x_d = x_u + t (x_u - c) keeps the exactness of x_u.
 * Returns a negative number when the point has no source (k1 > 0 and
 * r_u^2 > 1 / (4 k1)); t itself is always > -1. */
inline real_t inverse_displacement(real_t k1, real_t ru2)
{
    real_t q = (real_t)4 * k1 * ru2;
    real_t disc = (real_t)1 - q;
    real_t root = (real_t)1 + ZC_SQRT(disc > (real_t)0 ? disc : (real_t)0);
    return disc >= (real_t)0 ? q / (root * root) : (real_t)-2;
}

/* An edge point (x, y) with unit normal (nx, ny), distorted -> undistorted.
 * The point by eq. (3); the normal by the inverse transpose of the map's
 * Jacobian J = g I + h d d^T (g = 1 / (1 + k1 r^2), h = -2 k1 g^2, d = p - c),
 * which is symmetric: J^-1 n = (n - h (d.n) / (g + h r^2) d) / g.
 * Returns (xu, yu, mx, my), the normal renormalised; NaN beyond the pole. */
inline float4 undistort_edge(float4 p, real_t k1, real_t xc, real_t yc)
{
    const real_t dx = p.x - xc, dy = p.y - yc;
    const real_t r2 = dx * dx + dy * dy;
    const real_t den = (real_t)1 + k1 * r2;
    if (!(den > (real_t)0))
        return (float4)(NAN, NAN, NAN, NAN);
    const real_t g = forward_scale(k1, r2);
    const real_t h = (real_t)-2 * k1 * g * g;
    const real_t f = h * (dx * p.z + dy * p.w) / (g + h * r2);
    real_t mx = p.z - f * dx, my = p.w - f * dy;
    const real_t inv = (real_t)1 / ZC_SQRT(mx * mx + my * my);
    return (float4)(xc + dx * g, yc + dy * g, mx * inv, my * inv);
}

#endif
