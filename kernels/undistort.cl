/* Undistort frames: per output pixel, output geometry -> undistorted point ->
 * inverse radial map -> bilinear sample of the source. No map buffer, so the
 * parameters may change on every frame.
 *
 * Build options:
 *   -D PIXEL_T=uchar|ushort|float   pixel type (required)
 *   -D CN=1|3|4                     channels per pixel (required)
 *   -D PIXEL_FLOAT=0|1              1 for float pixels, 0 for integer ones,
 *                                   which are rounded to nearest (ties to
 *                                   even) and saturated (default 0)
 *
 * The bilinear weights are float, from the exact source position (as
 * OpenCV 5's remap with float maps; no 1/32 px quantisation).
 *
 * Argument order: source (pointer, row step, width, height), destination
 * (pointer, row step, width, height), then per-frame scalars. Steps are in
 * elements of PIXEL_T. The NumPy twin is zoomcorr.host.reference.
 */
#include "division.h"

#ifndef PIXEL_T
#error "PIXEL_T (the pixel type: uchar, ushort or float) must be defined"
#endif
#ifndef CN
#error "CN (channels per pixel: 1, 3 or 4) must be defined"
#endif
#if CN != 1 && CN != 3 && CN != 4
#error "CN must be 1, 3 or 4"
#endif
#ifndef PIXEL_FLOAT
#define PIXEL_FLOAT 0
#endif

#if PIXEL_FLOAT
#define TO_PIXEL(v) (v)
#else
#define CONVERT_SAT_RTE_(T) convert_##T##_sat_rte
#define CONVERT_SAT_RTE(T) CONVERT_SAT_RTE_(T)
#define TO_PIXEL(v) CONVERT_SAT_RTE(PIXEL_T)(v)
#endif

/* One output pixel (X, Y) of one frame. `fill` holds the border value per
 * channel, already rounded and in range for PIXEL_T. */
inline void undistort_pixel(__global const PIXEL_T *src, int src_step, int src_w, int src_h,
                            __global PIXEL_T *dst, int dst_step,
                            int X, int Y,
                            real_t k1, real_t xc, real_t yc,
                            real_t x0, real_t y0, real_t sx, real_t sy, float4 fill)
{
    const float f[4] = {fill.x, fill.y, fill.z, fill.w};
    __global PIXEL_T *out = dst + (size_t)Y * dst_step + (size_t)X * CN;
    const real_t xu = x0 + sx * (real_t)X;
    const real_t yu = y0 + sy * (real_t)Y;
    const real_t dx = xu - xc, dy = yu - yc;
    const real_t t = inverse_displacement(k1, dx * dx + dy * dy);
    const real_t xd = xu + t * dx;
    const real_t yd = yu + t * dy;
    /* No source, or all four neighbours outside the frame (NaN fails too). */
    if (!(t > (real_t)-1 && xd > (real_t)-1 && yd > (real_t)-1
          && xd < (real_t)src_w && yd < (real_t)src_h)) {
#pragma unroll
        for (int c = 0; c < CN; ++c)
            out[c] = TO_PIXEL(f[c]);
        return;
    }
    const real_t fx = floor(xd), fy = floor(yd);
    const int ix = (int)fx, iy = (int)fy;
    const float ax = (float)(xd - fx), ay = (float)(yd - fy);
    const float w00 = (1.f - ax) * (1.f - ay), w01 = ax * (1.f - ay);
    const float w10 = (1.f - ax) * ay, w11 = ax * ay;
    if (ix >= 0 && iy >= 0 && ix + 1 < src_w && iy + 1 < src_h) {
        __global const PIXEL_T *p0 = src + (size_t)iy * src_step + (size_t)ix * CN;
        __global const PIXEL_T *p1 = p0 + src_step;
#pragma unroll
        for (int c = 0; c < CN; ++c)
            out[c] = TO_PIXEL(w00 * (float)p0[c] + w01 * (float)p0[c + CN]
                              + w10 * (float)p1[c] + w11 * (float)p1[c + CN]);
        return;
    }
    /* Border: a neighbour outside the frame takes the fill value (OpenCV's
     * BORDER_CONSTANT). Addresses are formed only for neighbours inside. */
    const bool in_x0 = ix >= 0, in_x1 = ix + 1 < src_w;
    const bool in_y0 = iy >= 0, in_y1 = iy + 1 < src_h;
    const size_t r0 = (size_t)max(iy, 0) * src_step, r1 = (size_t)min(iy + 1, src_h - 1) * src_step;
    const size_t c0 = (size_t)max(ix, 0) * CN, c1 = (size_t)min(ix + 1, src_w - 1) * CN;
#pragma unroll
    for (int c = 0; c < CN; ++c) {
        const float v00 = (in_y0 && in_x0) ? (float)src[r0 + c0 + c] : f[c];
        const float v01 = (in_y0 && in_x1) ? (float)src[r0 + c1 + c] : f[c];
        const float v10 = (in_y1 && in_x0) ? (float)src[r1 + c0 + c] : f[c];
        const float v11 = (in_y1 && in_x1) ? (float)src[r1 + c1 + c] : f[c];
        out[c] = TO_PIXEL(w00 * v00 + w01 * v01 + w10 * v10 + w11 * v11);
    }
}

/* One frame; the parameters are scalars. Global size (>= dst_w, >= dst_h). */
__kernel void undistort(__global const PIXEL_T *src, int src_step, int src_w, int src_h,
                        __global PIXEL_T *dst, int dst_step, int dst_w, int dst_h,
                        real_t k1, real_t xc, real_t yc,
                        real_t x0, real_t y0, real_t sx, real_t sy, float4 fill)
{
    const int X = get_global_id(0), Y = get_global_id(1);
    if (X >= dst_w || Y >= dst_h)
        return;
    undistort_pixel(src, src_step, src_w, src_h, dst, dst_step, X, Y,
                    k1, xc, yc, x0, y0, sx, sy, fill);
}

/* A batch of frames, one per index of dimension 2, each with its own
 * parameters: params[8 n + (0..6)] = k1, xc, yc, x0, y0, sx, sy. */
__kernel void undistort_batch(__global const PIXEL_T *src, int src_step, int src_w, int src_h,
                              __global PIXEL_T *dst, int dst_step, int dst_w, int dst_h,
                              int src_frame_step, int dst_frame_step,
                              __global const real_t *params, float4 fill)
{
    const int X = get_global_id(0), Y = get_global_id(1), n = get_global_id(2);
    if (X >= dst_w || Y >= dst_h)
        return;
    __global const real_t *p = params + 8 * n;
    undistort_pixel(src + (size_t)n * src_frame_step, src_step, src_w, src_h,
                    dst + (size_t)n * dst_frame_step, dst_step, X, Y,
                    p[0], p[1], p[2], p[3], p[4], p[5], p[6], fill);
}
