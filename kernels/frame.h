/* What the two corrector kernels (undistort.cl, undistort_portable.cl) share
 * besides the maths of division.h: their required build options, and the
 * per-frame parameters of a batch. Included before division.h (RADIAL_N
 * enables its inverse_displacement()).
 *
 * A batch row holds one frame's scalars in the order of the single-frame
 * kernel's scalar arguments: k1, k2, ru2_scale, xc, yc, x0, y0, sx, sy. The
 * host writes rows in the order of zoomcorr.host.kernelconfig.FRAME_PARAMS and
 * passes its length as -D ZC_NPARAMS, so that the two cannot drift apart.
 */
#ifndef ZOOMCORR_FRAME_H
#define ZOOMCORR_FRAME_H

#ifndef PIXEL_T
#error "PIXEL_T (the pixel type: uchar, ushort or float) must be defined"
#endif
#ifndef CN
#error "CN (channels per pixel: 1, 3 or 4) must be defined"
#endif
#if CN != 1 && CN != 3 && CN != 4
#error "CN must be 1, 3 or 4"
#endif
#ifndef RADIAL_N
#error "RADIAL_N (entries of the radial table, zoomcorr.host.model.RADIAL_N) must be defined"
#endif
#ifndef PIXEL_FLOAT
#define PIXEL_FLOAT 0
#endif

#ifndef ZC_NPARAMS
#error "ZC_NPARAMS (the length of zoomcorr.host.kernelconfig.FRAME_PARAMS) must be defined"
#endif
#if ZC_NPARAMS != 9
#error "ZC_NPARAMS must be 9: k1, k2, ru2_scale, xc, yc, x0, y0, sx, sy"
#endif
/* The vector ISA the kernel compiler targets, as bits (zoomcorr.host.corrector.ISA_BITS). */
#if defined(__SSE4_2__)
#define ZC_ISA_SSE42 1
#else
#define ZC_ISA_SSE42 0
#endif
#if defined(__AVX__)
#define ZC_ISA_AVX 2
#else
#define ZC_ISA_AVX 0
#endif
#if defined(__AVX2__)
#define ZC_ISA_AVX2 4
#else
#define ZC_ISA_AVX2 0
#endif
#if defined(__FMA__)
#define ZC_ISA_FMA 8
#else
#define ZC_ISA_FMA 0
#endif
#if defined(__AVX512F__)
#define ZC_ISA_AVX512F 16
#else
#define ZC_ISA_AVX512F 0
#endif
#if defined(__AVX512BW__)
#define ZC_ISA_AVX512BW 32
#else
#define ZC_ISA_AVX512BW 0
#endif
#if defined(__AVX512VBMI__)
#define ZC_ISA_AVX512VBMI 64
#else
#define ZC_ISA_AVX512VBMI 0
#endif
#if defined(__ARM_NEON) || defined(__ARM_NEON__)
#define ZC_ISA_NEON 128
#else
#define ZC_ISA_NEON 0
#endif
#define ZC_ISA_BITS (ZC_ISA_SSE42 | ZC_ISA_AVX | ZC_ISA_AVX2 | ZC_ISA_FMA | ZC_ISA_AVX512F | ZC_ISA_AVX512BW \
                     | ZC_ISA_AVX512VBMI | ZC_ISA_NEON)

#define ZC_FRAME_PARAMS(p) (p)[0], (p)[1], (p)[2], (p)[3], (p)[4], (p)[5], (p)[6], (p)[7], (p)[8]
#define ZC_K2_OF(p) (p)[1]

#endif
