/* The division model of radial distortion on the device (paper eq. 3).
 *
 * Shared by every kernel, so the maths exists once on the device side. The
 * NumPy twin is zoomcorr.host.model; when the two disagree, read the twin.
 * Coordinates: pixel (0, 0) is the centre of the top-left pixel, x right, y down.
 */
#ifndef ZOOMCORR_DIVISION_H
#define ZOOMCORR_DIVISION_H

/* The compute type of the coordinate maths: float (the kernels' vectors and
 * the host's argument types are float; the NumPy twin computes in float32). */
typedef float real_t;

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

/* The inverse map (undistorted -> distorted) as a displacement t, with
 * r_d = r_u (1 + t), so that x_d = x_u + t (x_u - c) keeps the exactness of
 * x_u. The formulas are macros over the float type, so that the portable
 * kernel (scalars) and the CPU-tuned one (floatN vectors) compute the same
 * operations in the same order, as the NumPy twin (zoomcorr.host.reference)
 * does; the kernels choose between the two cases per frame (k2 == 0 or not).
 *
 * k2 = 0, eqs. (4)-(8) with the root that is positive for every sign of k1
 * (the paper's eq. 7 takes the wrong one):
 *     t = q / (1 + sqrt(1 - q))^2,   q = 4 k1 r_u^2,
 * the same number as 2 r_u / (1 + sqrt(1 - 4 k1 r_u^2)) / r_u - 1. No source
 * where 1 - q < 0 (k1 > 0 and r_u^2 > 1 / (4 k1)).
 *     ZC_CLOSED_T(q, root): t from q and root = 1 + sqrt(max(1 - q, 0)). */
#define ZC_CLOSED_T(q, root) ((q) / ((root) * (root)))

/* k2 != 0: a per-frame radial table (zoomcorr.host.model.DivisionModel.
 * radial_table: t at RADIAL_N squared radii r_u^2 = i / ru2_scale) read at
 * pos = r_u^2 ru2_scale, linearly, then one Newton step on
 *     F(t) = t - a (1+t)^2 - b (1+t)^4,   a = k1 r_u^2, b = k2 r_u^4,
 * the displacement form of r_d = r_u (1 + k1 r_d^2 + k2 r_d^4). No source
 * beyond the table's end (such a source lies outside the frame).
 *     ZC_TABLE_T(t0, t1, fr): the table between entries t0, t1 at fraction fr;
 *     ZC_F(t, a, b), ZC_DF(t, a, b): F and its derivative F' at t;
 *     ZC_NEWTON_T(t, a, b): t after one Newton step. */
#define ZC_TABLE_T(t0, t1, fr) ((t0) + (fr) * ((t1) - (t0)))
#define ZC_NEWTON_S2(t) (((real_t)1 + (t)) * ((real_t)1 + (t)))
#define ZC_F(t, a, b) ((t) - (a) * ZC_NEWTON_S2(t) - (b) * (ZC_NEWTON_S2(t) * ZC_NEWTON_S2(t)))
#define ZC_DF(t, a, b) ((real_t)1 - (real_t)2 * (a) * ((real_t)1 + (t)) - (real_t)4 * (b) * (ZC_NEWTON_S2(t) * ((real_t)1 + (t))))
#define ZC_NEWTON_T(t, a, b) ((t) - ZC_F(t, a, b) / ZC_DF(t, a, b))

/* The displacement t of one pixel (the portable kernel's form; the tuned
 * kernel writes the same in vectors). Returns -2 (t < -1) where the point has
 * no source. Defined where the includer sets RADIAL_N (the correctors). */
#ifdef RADIAL_N
inline real_t inverse_displacement(real_t k1, real_t k2, __global const float *radial, real_t ru2_scale,
                                   real_t ru2)
{
#pragma OPENCL FP_CONTRACT OFF
    if (k2 == (real_t)0) {
        const real_t q = (real_t)4 * k1 * ru2;
        const real_t disc = (real_t)1 - q;
        const real_t root = (real_t)1 + ZC_SQRT(disc > (real_t)0 ? disc : (real_t)0);
        return disc >= (real_t)0 ? ZC_CLOSED_T(q, root) : (real_t)-2;
    }
    const real_t pos = ru2 * ru2_scale;
    if (!(pos <= (real_t)(RADIAL_N - 1)))
        return (real_t)-2;
    int i = (int)pos;
    i = i < RADIAL_N - 2 ? i : RADIAL_N - 2;
    const real_t fr = pos - (real_t)i;
    const real_t t = ZC_TABLE_T((real_t)radial[i], (real_t)radial[i + 1], fr);
    const real_t a = k1 * ru2, b = k2 * ru2 * ru2;
    return ZC_NEWTON_T(t, a, b);
}
#endif

/* Square roots of eight lanes: per lane the compiler's builtin on x86 (PoCL's sqrt()
 * of a vector is a call), sqrt() elsewhere. */
#if ZC_X86_BUILTINS
#define ZC_SQRT8(v) ((float8)(ZC_SQRT((v).s0), ZC_SQRT((v).s1), ZC_SQRT((v).s2), ZC_SQRT((v).s3), \
                              ZC_SQRT((v).s4), ZC_SQRT((v).s5), ZC_SQRT((v).s6), ZC_SQRT((v).s7)))
#else
#define ZC_SQRT8(v) sqrt(v)
#endif

/* Eight edge points (px, py) with unit normals (nx, ny), distorted -> undistorted.
 * The points by eq. (3); the normals by the inverse transpose of the map's
 * Jacobian J = g I + h d d^T (g = 1 / (1 + k1 r^2), h = -2 k1 g^2, d = p - c),
 * which is symmetric: J^-1 n = (n - h (d.n) / (g + h r^2) d) / g.
 * Into (xu, yu) and (mx, my), the normals renormalised; NaN beyond the pole.
 * Eight at a time, each lane as the scalar formulas: the vote kernel's loop
 * over its points is then vector code (the compiler widens no loop whose body
 * holds vectors already). The vectors go by pointer, never by value (a call's
 * ABI would depend on the machine's vector width). */
__attribute__((always_inline)) inline void undistort_edges8(const float8 *px, const float8 *py, const float8 *nx,
        const float8 *ny, real_t k1, real_t xc, real_t yc, float8 *xu, float8 *yu, float8 *mx, float8 *my)
{
    const float8 dx = *px - (float8)xc, dy = *py - (float8)yc;
    const float8 r2 = dx * dx + dy * dy;
    const float8 g = (float8)1.f / ((float8)1.f + (float8)k1 * r2);
    const float8 h = (float8)-2.f * (float8)k1 * g * g;
    const float8 f = h * (dx * *nx + dy * *ny) / (g + h * r2);
    const float8 ex = *nx - f * dx, ey = *ny - f * dy;
    const float8 inv = (float8)1.f / ZC_SQRT8(ex * ex + ey * ey);
    const int8 ok = (float8)1.f + (float8)k1 * r2 > (float8)0.f;
    *xu = ok ? (float8)xc + dx * g : (float8)NAN;
    *yu = ok ? (float8)yc + dy * g : (float8)NAN;
    *mx = ok ? ex * inv : (float8)NAN;
    *my = ok ? ey * inv : (float8)NAN;
}

#endif
