/* Undistort frames, in standard OpenCL C: the readable reference build, and
 * the one for GPUs. One output pixel per work-item, as OpenCV's remap.cl;
 * the CPU-tuned undistort.cl computes the same in vectors.
 *
 * Per output pixel (X, Y): the undistorted point it shows (the output
 * geometry: x_u = x0 + sx X, y_u = y0 + sy Y), its source x_d = x_u + t (x_u - c)
 * by the inverse radial map (inverse_displacement() of division.h), then the
 * bilinear sample of the source there; a neighbour outside the frame takes
 * the fill value (OpenCV's BORDER_CONSTANT), a pixel without a source too.
 * The NumPy twin is zoomcorr.host.reference.undistort_reference.
 *
 * Build options (zoomcorr.host.kernelconfig.KernelConfig sets them):
 *   -D PIXEL_T=uchar|ushort|float   pixel type (required)
 *   -D CN=1|3|4                     channels per pixel (required)
 *   -D RADIAL_N=n                   entries of the radial table (required)
 *   -D PIXEL_FLOAT=0|1              1 for float pixels; integer ones are
 *                                   rounded to nearest, ties to even, and
 *                                   saturated (default 0)
 *   -D ZC_PORTABLE=1                standard OpenCL C in division.h too
 *
 * Argument order: source (pointer, row step, width, height), destination
 * (pointer, row step, width, height), the radial table, then per-frame
 * scalars. Steps are in elements of PIXEL_T.
 */
#include "frame.h"
#include "division.h"

/* each operation rounds as the twin's does */
#pragma OPENCL FP_CONTRACT OFF

#if PIXEL_FLOAT
#define TO_PIXEL(v) (v)
#else
#define CAT_(a, b) a##b
#define CAT(a, b) CAT_(a, b)
#define TO_PIXEL(v) CAT(CAT(convert_, PIXEL_T), _sat_rte)(v)
#endif

inline float fill_of(float4 fill, int c)
{
    return c == 0 ? fill.x : c == 1 ? fill.y : c == 2 ? fill.z : fill.w;
}

/* Neighbour (x, y)'s channel c, or the fill outside the frame. */
inline float neighbour(__global const PIXEL_T *src, int src_step, int src_w, int src_h,
                       int x, int y, int c, float fc)
{
    return (x >= 0 && x < src_w && y >= 0 && y < src_h) ? (float)src[y * src_step + x * CN + c] : fc;
}

inline void undistort_pixel(__global const PIXEL_T *src, int src_step, int src_w, int src_h,
                            __global PIXEL_T *dst, int dst_step, int X, int Y,
                            __global const float *radial,
                            real_t k1, real_t k2, real_t ru2_scale, real_t xc, real_t yc,
                            real_t x0, real_t y0, real_t sx, real_t sy, float4 fill)
{
    const real_t xu = x0 + sx * (real_t)X, yu = y0 + sy * (real_t)Y;
    const real_t dx = xu - xc, dy = yu - yc;
    const real_t t = inverse_displacement(k1, k2, radial, ru2_scale, dx * dx + dy * dy);
    const real_t xd = xu + t * dx, yd = yu + t * dy;
    const int valid = t > (real_t)-1 && xd > (real_t)-1 && yd > (real_t)-1
                      && xd < (real_t)src_w && yd < (real_t)src_h;
    __global PIXEL_T *out = dst + Y * dst_step + X * CN;
    if (!valid) {
        for (int c = 0; c < CN; ++c)
            out[c] = TO_PIXEL(fill_of(fill, c));
        return;
    }
    const real_t fx = floor(xd), fy = floor(yd);
    const int ix = (int)fx, iy = (int)fy;
    const float ax = xd - fx, ay = yd - fy;
    const float w00 = (1.f - ax) * (1.f - ay), w01 = ax * (1.f - ay), w10 = (1.f - ax) * ay, w11 = ax * ay;
    for (int c = 0; c < CN; ++c) {
        const float fc = fill_of(fill, c);
        const float v = w00 * neighbour(src, src_step, src_w, src_h, ix, iy, c, fc)
                        + w01 * neighbour(src, src_step, src_w, src_h, ix + 1, iy, c, fc)
                        + w10 * neighbour(src, src_step, src_w, src_h, ix, iy + 1, c, fc)
                        + w11 * neighbour(src, src_step, src_w, src_h, ix + 1, iy + 1, c, fc);
        out[c] = TO_PIXEL(v);
    }
}

/* One frame. Global size (>= dst_w, >= dst_h). */
__kernel void undistort(__global const PIXEL_T *src, int src_step, int src_w, int src_h,
                        __global PIXEL_T *dst, int dst_step, int dst_w, int dst_h,
                        __global const float *radial,
                        real_t k1, real_t k2, real_t ru2_scale, real_t xc, real_t yc,
                        real_t x0, real_t y0, real_t sx, real_t sy, float4 fill)
{
    const int X = get_global_id(0), Y = get_global_id(1);
    if (X >= dst_w || Y >= dst_h)
        return;
    undistort_pixel(src, src_step, src_w, src_h, dst, dst_step, X, Y, radial,
                    k1, k2, ru2_scale, xc, yc, x0, y0, sx, sy, fill);
}

/* A batch of frames, one per index of dimension 2 (frame.h: the parameter rows). */
__kernel void undistort_batch(__global const PIXEL_T *src, int src_step, int src_w, int src_h,
                              __global PIXEL_T *dst, int dst_step, int dst_w, int dst_h,
                              int src_frame_step, int dst_frame_step,
                              __global const float *radial, __global const real_t *params, float4 fill)
{
    const int X = get_global_id(0), Y = get_global_id(1), n = get_global_id(2);
    if (X >= dst_w || Y >= dst_h)
        return;
    __global const real_t *p = params + ZC_NPARAMS * n;
    undistort_pixel(src + (size_t)n * src_frame_step, src_step, src_w, src_h,
                    dst + (size_t)n * dst_frame_step, dst_step, X, Y, radial + RADIAL_N * n,
                    ZC_FRAME_PARAMS(p), fill);
}

/* How this program was built (zoomcorr info, the benchmark record): {gathers, pixels per run, runs, ISA bits}. */
__kernel void build_info(__global int *out)
{
    out[0] = 0;
    out[1] = 1;
    out[2] = 1;
    out[3] = ZC_ISA_BITS;
}
