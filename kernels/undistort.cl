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
 * Per output pixel: output geometry -> undistorted point -> inverse radial
 * map (division.h) -> bilinear sample; a neighbour outside the frame takes
 * the fill value (OpenCV's BORDER_CONSTANT). The bilinear weights are float,
 * from the exact source position (as OpenCV 5's remap with float maps; no
 * 1/32 px quantisation). Each work-item computes 8 pixels of a row with
 * float8 vectors; there are no data-dependent branches but the tail store.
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


#define CAT_(a, b) a##b
#define CAT(a, b) CAT_(a, b)
#define PIXEL8_T CAT(PIXEL_T, 8)
#define VSTORE8(v, o, p) vstore8(v, o, p)
#if PIXEL_FLOAT
#define TO_PIXEL8(v) (v)
#else
#define TO_PIXEL8(v) CAT(CAT(convert_, PIXEL8_T), _sat_rte)(v)
#endif
/* Eight scalar loads at element offsets `a` (+ channel c), as a float8. */
#define GATHER8(p, a, c) ((float8)((float)p[a.s0 + c], (float)p[a.s1 + c], (float)p[a.s2 + c], \
                                   (float)p[a.s3 + c], (float)p[a.s4 + c], (float)p[a.s5 + c], \
                                   (float)p[a.s6 + c], (float)p[a.s7 + c]))

/* Eight consecutive output pixels of row Y from X0 (a work-item's run), the coordinate maths in
 * float8 vectors: per-row terms once, then the inverse map and the weights
 * for 8 pixels at a time. The neighbour loads are gathers; the stores are
 * one vstore8 per channel plane for gray and per pixel otherwise. */
__attribute__((always_inline)) inline void undistort_run8(__global const PIXEL_T *src, int src_step, int src_w, int src_h,
                           __global PIXEL_T *dst, int dst_step, int dst_w,
                           int X0, int Y,
                           real_t k1, real_t xc, real_t yc,
                           real_t x0, real_t y0, real_t sx, real_t sy, float4 fill)
{
    const float f[4] = {fill.x, fill.y, fill.z, fill.w};
    /* Plain operators rather than select/min/max/floor builtins: PoCL calls
     * those as functions, which costs more than the arithmetic here. */
    const float8 X = (float8)((float)X0) + (float8)(0.f, 1.f, 2.f, 3.f, 4.f, 5.f, 6.f, 7.f);
    const float8 xu = (float8)x0 + (float8)sx * X;
    const float yu = y0 + sy * (float)Y;
    const float dy = yu - yc;
    const float8 dx = xu - (float8)xc;
    const float8 q = (float8)(4.f * k1) * (dx * dx + (float8)(dy * dy));
    const float8 disc = (float8)1.f - q;
    const int8 has_source = disc >= (float8)0.f;
    const float8 root = (float8)1.f + native_sqrt(has_source ? disc : (float8)0.f);
    const float8 t = has_source ? q / (root * root) : (float8)-2.f;
    const float8 xd = xu + t * dx;
    const float8 yd = (float8)yu + t * (float8)dy;
    const int8 valid = (t > (float8)-1.f) & (xd > (float8)-1.f) & (yd > (float8)-1.f)
                       & (xd < (float8)(float)src_w) & (yd < (float8)(float)src_h);
    /* xs, ys in (-1, w) x (-1, h): floor(v) = (int)(v + 1) - 1 */
    const float8 xs = valid ? xd : (float8)0.f, ys = valid ? yd : (float8)0.f;
    const int8 ix = convert_int8(xs + (float8)1.f) - (int8)1, iy = convert_int8(ys + (float8)1.f) - (int8)1;
    const float8 ax = xs - convert_float8(ix), ay = ys - convert_float8(iy);
    const float8 w00 = ((float8)1.f - ax) * ((float8)1.f - ay), w01 = ax * ((float8)1.f - ay);
    const float8 w10 = ((float8)1.f - ax) * ay, w11 = ax * ay;
    const int8 in_x0 = ix >= (int8)0, in_x1 = ix + (int8)1 < (int8)src_w;
    const int8 in_y0 = iy >= (int8)0, in_y1 = iy + (int8)1 < (int8)src_h;
    const int8 cx0 = (in_x0 ? ix : (int8)0) * CN, cx1 = (in_x1 ? ix + (int8)1 : (int8)(src_w - 1)) * CN;
    const int8 ry0 = (in_y0 ? iy : (int8)0) * src_step, ry1 = (in_y1 ? iy + (int8)1 : (int8)(src_h - 1)) * src_step;
    const int8 a00 = ry0 + cx0, a01 = ry0 + cx1, a10 = ry1 + cx0, a11 = ry1 + cx1;
    const int8 m00 = in_y0 & in_x0, m01 = in_y0 & in_x1, m10 = in_y1 & in_x0, m11 = in_y1 & in_x1;
    __global PIXEL_T *out = dst + (size_t)Y * dst_step + (size_t)X0 * CN;
    const bool full = X0 + 8 <= dst_w;
#pragma unroll
    for (int c = 0; c < CN; ++c) {
        const float8 fc = (float8)f[c];
        const float8 v00 = m00 ? GATHER8(src, a00, c) : fc;
        const float8 v01 = m01 ? GATHER8(src, a01, c) : fc;
        const float8 v10 = m10 ? GATHER8(src, a10, c) : fc;
        const float8 v11 = m11 ? GATHER8(src, a11, c) : fc;
        const float8 v = valid ? w00 * v00 + w01 * v01 + w10 * v10 + w11 * v11 : fc;
        PIXEL8_T p = TO_PIXEL8(v);
#if CN == 1
        if (full) {
            VSTORE8(p, 0, out);
            continue;
        }
#endif
        PIXEL_T lanes[8];
        VSTORE8(p, 0, lanes);
        for (int k = 0; k < 8; ++k)
            if (X0 + k < dst_w) out[k * CN + c] = lanes[k];
    }
}

/* One frame; the parameters are scalars. Global size (>= dst_w / 8, >= dst_h). */
__kernel void undistort(__global const PIXEL_T *src, int src_step, int src_w, int src_h,
                        __global PIXEL_T *dst, int dst_step, int dst_w, int dst_h,
                        real_t k1, real_t xc, real_t yc,
                        real_t x0, real_t y0, real_t sx, real_t sy, float4 fill)
{
    const int X0 = get_global_id(0) * 8, Y = get_global_id(1);
    if (X0 >= dst_w || Y >= dst_h)
        return;
    undistort_run8(src, src_step, src_w, src_h, dst, dst_step, dst_w, X0, Y,
                   k1, xc, yc, x0, y0, sx, sy, fill);
}

/* A batch of frames, one per index of dimension 2, each with its own
 * parameters: params[8 n + (0..6)] = k1, xc, yc, x0, y0, sx, sy. */
__kernel void undistort_batch(__global const PIXEL_T *src, int src_step, int src_w, int src_h,
                              __global PIXEL_T *dst, int dst_step, int dst_w, int dst_h,
                              int src_frame_step, int dst_frame_step,
                              __global const real_t *params, float4 fill)
{
    const int X0 = get_global_id(0) * 8, Y = get_global_id(1), n = get_global_id(2);
    if (X0 >= dst_w || Y >= dst_h)
        return;
    __global const real_t *p = params + 8 * n;
    undistort_run8(src + (size_t)n * src_frame_step, src_step, src_w, src_h,
                   dst + (size_t)n * dst_frame_step, dst_step, dst_w, X0, Y,
                   p[0], p[1], p[2], p[3], p[4], p[5], p[6], fill);
}
