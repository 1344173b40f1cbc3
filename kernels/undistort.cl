/* Undistort frames, tuned for CPU devices (PoCL): per output pixel, output
 * geometry -> undistorted point -> inverse radial map -> bilinear sample of
 * the source. No map buffer, so the parameters may change on every frame.
 * The readable reference of the same computation, and the build for GPUs, is
 * undistort_portable.cl; both compute what the NumPy twin
 * (zoomcorr.host.reference) computes, with the maths of division.h.
 *
 * Build options (zoomcorr.host.kernelconfig.KernelConfig sets them):
 *   -D PIXEL_T=uchar|ushort|float   pixel type (required)
 *   -D CN=1|3|4                     channels per pixel (required)
 *   -D RADIAL_N=n                   entries of the radial table (required)
 *   -D PIXEL_FLOAT=0|1              1 for float pixels, 0 for integer ones,
 *                                   which are rounded to nearest (ties to
 *                                   even) and saturated (default 0)
 *   -D PIXEL_UCHAR=0|1              1 for uchar pixels (default 0)
 *   -D RUN=4|8|16                   pixels per run: the vector width, the
 *                                   device's native one (default 8)
 *   -D RUNS=n                       runs per work-item (default 1)
 *   -D ZC_GATHER=0|1                1: where the compiler targets AVX2 or
 *                                   AVX-512, gather uchar neighbours' words
 *                                   (default 0: the same words loaded lane
 *                                   by lane)
 *
 *   -D ZC_NODE_STEP=8, ZC_NODE_TOL2=t  the nodes (below; required)
 *
 * A neighbour outside the frame takes the fill value (OpenCV's
 * BORDER_CONSTANT). The bilinear weights are float, from the source position
 * (as OpenCV 5's remap with float maps; no 1/32 px quantisation). uchar
 * pixels on x86 are blended in 16-bit fixed point, away from the border: the
 * float weights rounded to 2^-14, the products summed exactly (pmaddwd) and
 * rounded half up, within 1/32 of a grey level of the float blend before the
 * rounding (fewer multiplies and no conversions to float). The inverse
 * radial map is computed exactly at every pixel where k2 = 0 (a square root
 * and a division); with k2, exactly at every 8th column of each output row and
 * by quadratics between, where a test at each interval's middle bounds their
 * error at about 1/256 px (zoomcorr.host.model.NODE_TOLERANCE), and exactly
 * elsewhere: the table's read and a Newton step per 8 pixels instead of per
 * pixel (the nodes, below).
 *
 * Each work-item computes RUNS runs of RUN consecutive pixels of one row,
 * with RUN-wide vectors. When all its runs are whole and interior (below),
 * they are sampled together, in one block; otherwise run by run, and each
 * run takes one of three paths, the same for all its lanes:
 *   - no lane has a source: the run is the fill value;
 *   - every lane's four neighbours lie inside the frame, above its last row
 *     (or the lane has no source, and takes the fill): no clamps, no masks
 *     (most of a frame);
 *   - otherwise (the frame's border): clamped addresses, masked neighbours.
 * Each path computes what the twin, which has one path only, computes for
 * its lanes. In the block (all runs interior), uint8 on AVX2 cuts the
 * neighbours of a run out of 16-byte row segments, one per half run, where
 * each half's lanes lie close together on at most two source rows, instead
 * of gathering them (USE_SEGMENTS): the same bytes.
 *
 * Argument order: source (pointer, row step, width, height), destination
 * (pointer, row step, width, height), the radial table, then per-frame
 * scalars. Steps are in elements of PIXEL_T.
 */
#include "frame.h"
#include "division.h"

#ifndef PIXEL_UCHAR
#define PIXEL_UCHAR 0
#endif
#ifndef RUN
#define RUN 8
#endif
#if RUN != 4 && RUN != 8 && RUN != 16
#error "RUN must be 4, 8 or 16"
#endif
#ifndef RUNS
#define RUNS 1
#endif
#ifndef ZC_GATHER
#define ZC_GATHER 0
#endif

/* Vector gathers of 32-bit words, where the compiler targets them: AVX-512
 * (16 lanes a gather) or AVX2 (8, or 4 for RUN == 4; a 16-wide run is two
 * gathers there). ZC_GATHER_ISA says which, 0 where there are none. */
#if ZC_X86_BUILTINS && RUN == 16 && defined(__AVX512F__)
#define ZC_GATHER_ISA 512
#elif ZC_X86_BUILTINS && defined(__AVX2__)
#define ZC_GATHER_ISA 256
#else
#define ZC_GATHER_ISA 0
#endif
#if ZC_GATHER && PIXEL_UCHAR && ZC_GATHER_ISA
#define USE_GATHER 1
#else
#define USE_GATHER 0
#endif
/* uchar pixels on x86: each lane reads its neighbours as whole words (a
 * pixel pair of a row in one 4- or 8-byte read), gathered or loaded lane by lane. */
#if PIXEL_UCHAR && ZC_X86_BUILTINS
#define USE_WORDS 1
#else
#define USE_WORDS 0
#endif

#define CAT_(a, b) a##b
#define CAT(a, b) CAT_(a, b)
#define VF CAT(float, RUN)
#define VI CAT(int, RUN)
#define VU CAT(uint, RUN)
#define VP CAT(PIXEL_T, RUN)
#define AS_U(v) CAT(as_uint, RUN)(v)
#define AS_F(v) CAT(as_float, RUN)(v)
/* Conversions. On x86 (PoCL) the compiler's own, which are instructions:
 * PoCL's convert_*() are library calls, and a call with a vector wider
 * than the machine's registers changes the ABI (the compiler warns). */
#if ZC_X86_BUILTINS
#define CVT_F(v) __builtin_convertvector((v), VF)
#define CVT_I(v) __builtin_convertvector((v), VI)
#define CVT_P(v) __builtin_convertvector((v), VP)
#else
#define CVT_F(v) CAT(convert_float, RUN)(v)
#define CVT_I(v) CAT(convert_int, RUN)(v)
#define CVT_P(v) CAT(convert_, VP)(v)
#endif

/* Helpers are inlined: PoCL would otherwise call them (and spill every
 * vector). None takes or returns a vector by value (pointers, or macros),
 * so that no call has an ABI that depends on the vector width. */
#define INLINE __attribute__((always_inline)) inline

/* Lanes of a comparison result (0 or -1 each) and-ed / or-ed together; in
 * place of all() and any(), which PoCL calls as functions. */
#define AND2_(m) ((m).s0 & (m).s1)
#define AND4_(m) AND2_((m).lo & (m).hi)
#define AND8_(m) AND4_((m).lo & (m).hi)
#define AND16_(m) AND8_((m).lo & (m).hi)
#define OR2_(m) ((m).s0 | (m).s1)
#define OR4_(m) OR2_((m).lo | (m).hi)
#define OR8_(m) OR4_((m).lo | (m).hi)
#define OR16_(m) OR8_((m).lo | (m).hi)
#define LANES_AND(m) CAT(CAT(AND, RUN), _)(m)
#define LANES_OR(m) CAT(CAT(OR, RUN), _)(m)

/* A run's pixels stored at any element offset. On x86 (PoCL) through an
 * unaligned vector type (one instruction; PoCL's vstore is a call);
 * elsewhere the standard vstore. */
#if ZC_X86_BUILTINS
typedef VP __attribute__((aligned(1))) vp_unaligned;
typedef uint __attribute__((aligned(1))) uint_unaligned;
typedef VU __attribute__((aligned(1))) vu_unaligned;
typedef const VU __attribute__((aligned(1))) vu_unaligned_c;
#define STORE_RUN(p, ptr) (*(__global vp_unaligned *)(ptr) = (p))
#else
#define STORE_RUN(p, ptr) CAT(vstore, RUN)((p), 0, (ptr))
#endif

/* FOR_LANES(M, P, A): M(k, P, A) for every lane k (a swizzle digit), comma-separated. */
#define LANES4(M, P, A) M(0, P, A), M(1, P, A), M(2, P, A), M(3, P, A)
#define LANES8(M, P, A) LANES4(M, P, A), M(4, P, A), M(5, P, A), M(6, P, A), M(7, P, A)
#define LANES16(M, P, A) LANES8(M, P, A), M(8, P, A), M(9, P, A), M(a, P, A), M(b, P, A), \
                         M(c, P, A), M(d, P, A), M(e, P, A), M(f, P, A)
#define FOR_LANES(M, P, A) CAT(LANES, RUN)(M, P, A)
#define LANE_INDEX(k, P, A) (float)0x##k
#define LANE_STEPS ((VF)(FOR_LANES(LANE_INDEX, _, _)))
#define LAST_LANE(v) CAT((v).s, CAT(LAST_, RUN))
#define LAST_4 3
#define LAST_8 7
#define LAST_16 f
/* RUN scalar loads P[A.sk] as one float vector */
#define LOAD_LANE(k, P, A) (float)(P)[(A).s##k]
#define LOADF(P, A) ((VF)(FOR_LANES(LOAD_LANE, P, A)))
/* Correctly rounded square roots. On x86 (PoCL) lane by lane with the
 * compiler's builtin, which becomes one vector instruction: PoCL's sqrt() is
 * a function call, and every vector live across it is spilled. */
#if ZC_X86_BUILTINS
#define SQRT_LANE(k, V, _) ZC_SQRT((V).s##k)
#define SQRTF(V) ((VF)(FOR_LANES(SQRT_LANE, V, _)))
#else
#define SQRTF(V) sqrt(V)
#endif

/* GATHER32(base, idx, scale): RUN 32-bit words at byte offsets idx * scale
 * from base (no bounds check), as VU. */
#if ZC_GATHER_ISA == 512
typedef int zc_v16si __attribute__((vector_size(64)));
#define GATHER32(base, idx, scale) AS_U(__builtin_ia32_gathersiv16si((zc_v16si)((int16)0), \
        (const void *)(size_t)(base), (zc_v16si)(idx), (unsigned short)0xffff, scale))
#elif ZC_GATHER_ISA == 256
typedef int zc_v8si __attribute__((vector_size(32)));
typedef int zc_v4si __attribute__((vector_size(16)));
#define GATHER8_(base, idx, scale) as_uint8(__builtin_ia32_gatherd_d256((zc_v8si)((int8)0), \
        (const int *)(size_t)(base), (zc_v8si)(idx), (zc_v8si)((int8)-1), scale))
#if RUN == 4
#define GATHER32(base, idx, scale) as_uint4(__builtin_ia32_gatherd_d((zc_v4si)((int4)0), \
        (const int *)(size_t)(base), (zc_v4si)(idx), (zc_v4si)((int4)-1), scale))
#elif RUN == 8
#define GATHER32(base, idx, scale) GATHER8_(base, idx, scale)
#else
#define GATHER32(base, idx, scale) ((VU)(GATHER8_(base, (idx).lo, scale), GATHER8_(base, (idx).hi, scale)))
#endif
#endif

/* GATHER64(base, idx, lo_, hi_): the 8 bytes at byte offset idx of every
 * lane, their first and last 4 into the VU lo_ and hi_ (a pixel pair of BGR or
 * BGRA in one read: half the gathered elements of two 32-bit gathers). */
#if ZC_GATHER_ISA == 512
typedef int zc_v8si_ __attribute__((vector_size(32)));
typedef long zc_v8di __attribute__((vector_size(64)));
#define GATHER64_8_(base, idx) as_uint16(__builtin_ia32_gathersiv8di((zc_v8di)((long8)0), \
        (const void *)(size_t)(base), (zc_v8si_)(idx), (unsigned char)0xff, 1))
#define GATHER64(base, idx, lo_, hi_) do { \
        const uint16 g0_ = GATHER64_8_(base, (idx).lo), g1_ = GATHER64_8_(base, (idx).hi); \
        (lo_) = (uint16)(g0_.even, g1_.even); (hi_) = (uint16)(g0_.odd, g1_.odd); } while (0)
#elif ZC_GATHER_ISA == 256
typedef long zc_v4di __attribute__((vector_size(32)));
#define GATHER64_4_(base, idx) as_uint8(__builtin_ia32_gatherd_q256((zc_v4di)((long4)0), \
        (const long *)(size_t)(base), (zc_v4si)(idx), (zc_v4di)((long4)-1), 1))
#if RUN == 4
#define GATHER64(base, idx, lo_, hi_) do { const uint8 g_ = GATHER64_4_(base, idx); \
        (lo_) = g_.even; (hi_) = g_.odd; } while (0)
#elif RUN == 8
#define GATHER64(base, idx, lo_, hi_) do { \
        const uint16 g_ = (uint16)(GATHER64_4_(base, (idx).lo), GATHER64_4_(base, (idx).hi)); \
        (lo_) = g_.even; (hi_) = g_.odd; } while (0)
#else
#define GATHER64(base, idx, lo_, hi_) do { \
        const uint16 g0_ = (uint16)(GATHER64_4_(base, (idx).s0123), GATHER64_4_(base, (idx).s4567)); \
        const uint16 g1_ = (uint16)(GATHER64_4_(base, (idx).s89ab), GATHER64_4_(base, (idx).scdef)); \
        (lo_) = (uint16)(g0_.even, g1_.even); (hi_) = (uint16)(g0_.odd, g1_.odd); } while (0)
#endif
#endif

/* WORDS32(base, idx): the 4 bytes at byte offset idx of every lane, as VU;
 * WORDS64(base, idx, lo_, hi_): the 8 bytes there, their first and last 4.
 * Gathered where USE_GATHER, else lane by lane. */
#if USE_GATHER
#define WORDS32(base, idx) GATHER32(base, idx, 1)
#define WORDS64(base, idx, lo_, hi_) GATHER64(base, idx, lo_, hi_)
#elif USE_WORDS
typedef uint __attribute__((aligned(1))) zc_uint_u;
typedef ulong __attribute__((aligned(1))) zc_ulong_u;
#define VL CAT(ulong, RUN)
#define LOAD32_LANE(k, P, A) *(__global const zc_uint_u *)((P) + (A).s##k)
#define LOAD64_LANE(k, P, A) *(__global const zc_ulong_u *)((P) + (A).s##k)
#define WORDS32(base, idx) ((VU)(FOR_LANES(LOAD32_LANE, base, idx)))
#define WORDS64(base, idx, lo_, hi_) do { const VL w_ = (VL)(FOR_LANES(LOAD64_LANE, base, idx)); \
        (lo_) = __builtin_convertvector(w_, VU); (hi_) = __builtin_convertvector(w_ >> (VL)32, VU); } while (0)
#endif

/* AVX2, runs of 8: lane k of PERMD(v, i) is lane i.sk of v (the dword permute across the 8
 * lanes), for the radial table below. */
#if ZC_GATHER_ISA == 256 && RUN == 8
#define USE_PERMD 1
typedef int zc_v8si_s __attribute__((vector_size(32)));
#define V8SI(v) __builtin_bit_cast(zc_v8si_s, (v))
#define PERMD(v, i) __builtin_bit_cast(VU, __builtin_ia32_permvarsi256(V8SI(v), V8SI(i)))
#else
#define USE_PERMD 0
#endif

/* uint8 on AVX2, runs of 8: a run's neighbour words cut from row segments instead of gathered
 * (gathers are slow on AMD Zen 3). Each half of the run (lanes 0-3, 4-7) reads 16 bytes of a
 * row at its first lane's pixel, the two halves in one 32-byte vector, and one in-lane byte
 * shuffle (vpshufb) picks every lane's 4-byte word out of it; the second word of BGR and BGRA
 * (a pixel pair is 8 bytes) comes the same way from the 16 bytes 4 further on. A run qualifies
 * (segment_words() returns 1) where in each half the lanes lie at most 12 bytes right of the
 * half's first lane (up to 4/3 source pixels per output pixel for BGR, 1 for BGRA, 4 for gray)
 * and on two rows from the half's upper row; elsewhere the words are gathered (WORDS32,
 * WORDS64). The same bytes either way. */
#if USE_WORDS && USE_PERMD
#define USE_SEGMENTS 1
typedef char zc_v32qi_s __attribute__((vector_size(32)));
typedef uchar16 __attribute__((aligned(1))) zc_uchar16_u;
/* the 16 bytes at pa (lanes 0-3) and at pb (lanes 4-7) */
#define HALF_ROWS(pa, pb) __builtin_shufflevector(*(__global const zc_uchar16_u *)(pa), \
        *(__global const zc_uchar16_u *)(pb), 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15, \
        16, 17, 18, 19, 20, 21, 22, 23, 24, 25, 26, 27, 28, 29, 30, 31)
#define PSHUFB(r, ctrl) __builtin_bit_cast(VU, __builtin_ia32_pshufb256(__builtin_bit_cast(zc_v32qi_s, (r)), \
        __builtin_bit_cast(zc_v32qi_s, (ctrl))))
/* a row's words at rows pa, pb: the first (lo) and, for CN > 1, the second (hi) of each lane */
#if CN == 1
#define SEGMENT_CUT(pa, pb, ctrl, lo, hi) do { (lo) = PSHUFB(HALF_ROWS(pa, pb), ctrl); (hi) = (lo); } while (0)
#else
#define SEGMENT_CUT(pa, pb, ctrl, lo, hi) do { (lo) = PSHUFB(HALF_ROWS(pa, pb), ctrl); \
        (hi) = PSHUFB(HALF_ROWS((pa) + 4, (pb) + 4), ctrl); } while (0)
#endif
/* For rows of 16 bytes and more (src_w * CN >= 16) and every lane interior (rows < h - 2): each
 * row read (the upper one and the next, and the one after where a lane lies on the next) has a
 * row after it, which holds what the up to 20 bytes read from a pixel left of the row's last
 * run past its end. words: the upper row's lo, hi, the lower row's lo, hi. */
INLINE int segment_words(__global const uchar *src, int src_step, const VI *ix, const VI *iy, VU *words)
{
    const VI off = (*ix - __builtin_shufflevector(*ix, *ix, 0, 0, 0, 0, 4, 4, 4, 4)) * (VI)CN;
    const VI first = __builtin_shufflevector(*iy, *iy, 0, 0, 0, 0, 4, 4, 4, 4);
    const VI last = __builtin_shufflevector(*iy, *iy, 3, 3, 3, 3, 7, 7, 7, 7);
    const VI base = first < last ? first : last;
    const VI lower = *iy != base;
    if (!LANES_AND((off >= (VI)0) & (off <= (VI)12) & (((*iy - base) & (VI)~1) == (VI)0)))
        return 0;
    /* lane k's byte j (of 4) is byte off_k + j of its half */
    const VU ctrl = AS_U(off) * (VU)0x01010101u + (VU)0x03020100u;
    __global const uchar *pa = src + (size_t)base.s0 * src_step + (size_t)(*ix).s0 * CN;
    __global const uchar *pb = src + (size_t)base.s4 * src_step + (size_t)(*ix).s4 * CN;
    VU a[4];
    SEGMENT_CUT(pa, pb, ctrl, a[0], a[1]);
    SEGMENT_CUT(pa + src_step, pb + src_step, ctrl, a[2], a[3]);
    if (!LANES_OR(lower)) {
        words[0] = a[0];
        words[1] = a[1];
        words[2] = a[2];
        words[3] = a[3];
        return 1;
    }
    VU b[2];
    SEGMENT_CUT(pa + 2 * (size_t)src_step, pb + 2 * (size_t)src_step, ctrl, b[0], b[1]);
    words[0] = lower ? a[2] : a[0];
    words[1] = lower ? a[3] : a[1];
    words[2] = lower ? b[0] : a[2];
    words[3] = lower ? b[1] : a[3];
    return 1;
}
#else
#define USE_SEGMENTS 0
INLINE int segment_words(__global const uchar *src, int src_step, const VI *ix, const VI *iy, VU *words)
{
    return 0;
}
#endif

/* Integer results: round to nearest, ties to even. For 0 <= v < 2^22, v +
 * 1.5 * 2^23 is rounded so, and its low mantissa bits hold the integer; the
 * convert to uchar / ushort keeps just those bits (modulo, as C). A blend of
 * in-range values and an in-range fill is never out of range, so nothing
 * needs saturating. */
#define ROUND_BITS(v) AS_U((v) + (VF)12582912.f)
#if PIXEL_FLOAT
#define TO_PIXELS(v) (v)
#else
#define TO_PIXELS(v) CVT_P(ROUND_BITS(v))
#endif

#if CN == 1
#define FILL_C(c) fill.x
#else
#define FILL_C(c) ((c) == 0 ? fill.x : (c) == 1 ? fill.y : (c) == 2 ? fill.z : fill.w)
#endif

/* Store channel plane c of a run into the interleaved row: `count` (<= RUN) pixels. */
INLINE void store_plane(__global PIXEL_T *out, int c, const VP *p, int count)
{
#if CN == 1
    if (count == RUN) {
        STORE_RUN(*p, out);
        return;
    }
#endif
    PIXEL_T lanes[RUN] __attribute__((aligned(64)));
    *(VP *)lanes = *p;
    for (int k = 0; k < count; ++k)
        out[k * CN + c] = lanes[k];
}
#define STORE_PLANE(out, c, v, count) do { const VP p_ = (v); store_plane((out), (c), &p_, (count)); } while (0)

#if USE_WORDS
typedef char zc_v64qi __attribute__((vector_size(64)));

/* The blend of uchar pixels in 16-bit fixed point. PAIR(lo, hi, c): channel c of a lane's pixel
 * pair (bytes 0-3 in the word lo, 4-7 in hi) as two 16-bit values, the left pixel's low; each
 * row's pair is then weighted by one multiply-add of 16-bit pairs into 32 bits (PMADDWD: pmaddwd
 * on x86, the same sums elsewhere), the two weights of the row side by side in each lane. */
#define PAIR_BYTE(lo, hi, j) ((j) < 4 ? ((lo) >> (VU)(8 * (j))) & (VU)0xff : ((hi) >> (VU)(8 * ((j) - 4))) & (VU)0xff)
#define PAIR(lo, hi, c) (PAIR_BYTE(lo, hi, c) | (PAIR_BYTE(lo, hi, CN + (c)) << (VU)16))
typedef short zc_v8hi __attribute__((vector_size(16)));
typedef short zc_v16hi __attribute__((vector_size(32)));
#define MADD_(f, T, a, b) __builtin_bit_cast(VU, f(__builtin_bit_cast(T, (a)), __builtin_bit_cast(T, (b))))
#if RUN == 4
#define PMADDWD(a, b) MADD_(__builtin_ia32_pmaddwd128, zc_v8hi, a, b)
#elif RUN == 8 && defined(__AVX2__)
#define PMADDWD(a, b) MADD_(__builtin_ia32_pmaddwd256, zc_v16hi, a, b)
#elif RUN == 16 && defined(__AVX512BW__)
typedef short zc_v32hi __attribute__((vector_size(64)));
#define PMADDWD(a, b) MADD_(__builtin_ia32_pmaddwd512, zc_v32hi, a, b)
#elif RUN == 16 && defined(__AVX2__)
/* two halves (taken by shuffles: .lo and .hi inside the bit casts gave the low half twice) */
#define HALF8_(v, h) __builtin_shufflevector((v), (v), 8 * (h), 8 * (h) + 1, 8 * (h) + 2, 8 * (h) + 3, \
        8 * (h) + 4, 8 * (h) + 5, 8 * (h) + 6, 8 * (h) + 7)
#define MADD8_(a, b, h) __builtin_ia32_pmaddwd256(__builtin_bit_cast(zc_v16hi, HALF8_(a, h)), \
        __builtin_bit_cast(zc_v16hi, HALF8_(b, h)))
#define PMADDWD(a, b) __builtin_bit_cast(VU, __builtin_shufflevector(MADD8_(a, b, 0), MADD8_(a, b, 1), \
        0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15))
#else
#define PMADDWD(a, b) (((a) & (VU)0xffff) * ((b) & (VU)0xffff) + ((a) >> (VU)16) * ((b) >> (VU)16))
#endif
/* Weights (float, 0..1) in units of 2^-BLEND_BITS, rounded to nearest: v * 2^14 < 2^22, so
 * ROUND_BITS' low 16 bits hold it (the high lane half takes them shifted up). */
#define BLEND_BITS 14
#define BLEND_ONE ((float)(1 << BLEND_BITS))
#define WEIGHT_PAIR(w0, w1) ((ROUND_BITS(w0) & (VU)0xffff) | (ROUND_BITS(w1) << (VU)16))
/* sum of the two rows' multiply-adds, rounded (half up) from 2^-BLEND_BITS to the pixel's unit */
#define BLEND(top, bottom, wt, wb) ((PMADDWD(top, wt) + PMADDWD(bottom, wb) + (VU)(1u << (BLEND_BITS - 1))) \
        >> (VU)BLEND_BITS)

/* STORE_PACKED3(out, w): the first three bytes of each of the RUN words of w, one pixel after
 * another (3 * RUN bytes): one byte shuffle drops every fourth byte, then whole 16- and 8-byte stores. */
typedef uchar16 __attribute__((aligned(1))) uchar16_unaligned;
typedef ulong __attribute__((aligned(1))) ulong_unaligned;
#define PACK3_0_15 0, 1, 2, 4, 5, 6, 8, 9, 10, 12, 13, 14, 16, 17, 18, 20
#if RUN == 4
#define STORE_PACKED3(out, w) do { const uchar16 b_ = as_uchar16(w); \
        const uchar16 c_ = __builtin_shufflevector(b_, b_, 0, 1, 2, 4, 5, 6, 8, 9, 10, 12, 13, 14, -1, -1, -1, -1); \
        *(__global ulong_unaligned *)(out) = as_ulong(c_.s01234567); \
        *(__global uint_unaligned *)((out) + 8) = as_uint(c_.s89ab); } while (0)
#elif RUN == 8
typedef uchar zc_uchar32 __attribute__((ext_vector_type(32)));
#define STORE_PACKED3(out, w) do { const zc_uchar32 b_ = __builtin_bit_cast(zc_uchar32, (w)); \
        const uchar16 c0_ = __builtin_shufflevector(b_, b_, PACK3_0_15); \
        const uchar8 c1_ = __builtin_shufflevector(b_, b_, 21, 22, 24, 25, 26, 28, 29, 30); \
        *(__global uchar16_unaligned *)(out) = c0_; \
        *(__global ulong_unaligned *)((out) + 16) = as_ulong(c1_); } while (0)
#else
typedef uchar zc_uchar64 __attribute__((ext_vector_type(64)));
#define STORE_PACKED3(out, w) do { const zc_uchar64 b_ = __builtin_bit_cast(zc_uchar64, (w)); \
        const uchar16 c0_ = __builtin_shufflevector(b_, b_, PACK3_0_15); \
        const uchar16 c1_ = __builtin_shufflevector(b_, b_, 21, 22, 24, 25, 26, 28, 29, 30, 32, 33, 34, 36, 37, 38, \
                                                    40, 41); \
        const uchar16 c2_ = __builtin_shufflevector(b_, b_, 42, 44, 45, 46, 48, 49, 50, 52, 53, 54, 56, 57, 58, 60, \
                                                    61, 62); \
        *(__global uchar16_unaligned *)(out) = c0_; \
        *(__global uchar16_unaligned *)((out) + 16) = c1_; \
        *(__global uchar16_unaligned *)((out) + 32) = c2_; } while (0)
#endif

/* Store the packed uchar pixels of a run (channel c in byte c of each lane's word). */
INLINE void store_packed(__global uchar *out, const VU *bits, int count)
{
#if CN == 3 && ZC_GATHER_ISA == 512 && defined(__AVX512VBMI__)
    if (count == RUN) {
        /* interleave the low bytes: (c0, c1) by one byte permute, then c2; one 48-byte store */
        const zc_v64qi pick01 = {0, 64, 0, 4, 68, 0, 8, 72, 0, 12, 76, 0, 16, 80, 0, 20, 84, 0, 24, 88, 0, 28, 92, 0, 32, 96, 0, 36, 100, 0, 40, 104, 0, 44, 108, 0, 48, 112, 0, 52, 116, 0, 56, 120, 0, 60, 124, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0}, pick2 = {0, 1, 64, 3, 4, 68, 6, 7, 72, 9, 10, 76, 12, 13, 80, 15, 16, 84, 18, 19, 88, 21, 22, 92, 24, 25, 96, 27, 28, 100, 30, 31, 104, 33, 34, 108, 36, 37, 112, 39, 40, 116, 42, 43, 120, 45, 46, 124, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0};
        const zc_v64qi c01 = __builtin_ia32_vpermi2varqi512((zc_v64qi)bits[0], pick01, (zc_v64qi)bits[1]);
        __builtin_ia32_storedquqi512_mask((zc_v64qi *)(size_t)out,
                                          __builtin_ia32_vpermi2varqi512(c01, pick2, (zc_v64qi)bits[2]),
                                          0xffffffffffffULL);
        return;
    }
#endif
    VU packed = (VU)0;
#pragma unroll
    for (int c = 0; c < CN; ++c)
        packed |= (bits[c] & (VU)0xff) << (uint)(8 * c);
    if (count < RUN) {
        uint lanes[RUN] __attribute__((aligned(64)));
        *(VU *)lanes = packed;
        for (int k = 0; k < count; ++k)
            for (int c = 0; c < CN; ++c)
                out[k * CN + c] = (uchar)(lanes[k] >> (8 * c));
        return;
    }
#if CN == 4
    *(__global vu_unaligned *)out = packed;
#else
    STORE_PACKED3(out, packed);
#endif
}
#endif

/* Source positions of a run of RUN output pixels of row Y from X0: NaN where a
 * pixel has no source (k1 > 0 leaves none beyond a radius), so that such a lane
 * fails every comparison of VALID_LANES and INTERIOR_LANES, as the twin's t = -2
 * fails its. */
typedef struct {
    VF xd, yd;   /* distorted source position (x, y), px */
} run_source;

/* The radial table at RUN indices: gathered where the compiler targets
 * gathers (every index lies in the table), else lane by lane. */
#if ZC_GATHER_ISA
#define TABLE_AT(radial, i) AS_F(GATHER32(radial, i, 4))
#else
#define TABLE_AT(radial, i) LOADF(radial, i)
#endif
/* TABLE_PAIR(radial, i, t0, t1): the table at i and i + 1. On AVX2, where a run's
 * indices lie within 6 of the smaller end's (most runs: r_u^2 changes little along
 * 8 pixels), both from one 8-entry read and two permutes instead of two gathers. */
#if USE_PERMD
#define TABLE_PAIR(radial, i, t0, t1) do { \
        const int i0_ = (i).s0 < (i).s7 ? (i).s0 : (i).s7; \
        const VI di_ = (i) - (VI)i0_; \
        if (LANES_AND((di_ >= (VI)0) & (di_ <= (VI)6)) & (i0_ <= RADIAL_N - 8)) { \
            const VU seg_ = *(__global vu_unaligned_c *)((radial) + i0_); \
            (t0) = AS_F(PERMD(seg_, di_)); (t1) = AS_F(PERMD(seg_, di_ + (VI)1)); \
        } else { (t0) = TABLE_AT(radial, i); (t1) = TABLE_AT((radial) + 1, i); } } while (0)
#else
#define TABLE_PAIR(radial, i, t0, t1) do { (t0) = TABLE_AT(radial, i); (t1) = TABLE_AT((radial) + 1, i); } while (0)
#endif

/* inverse_displacement() of division.h at RUN squared radii: NaN where a
 * point has no source. k2 is the same for the whole frame, so the branch goes
 * the same way for every call of a launch. */
INLINE void displacement_at(VF *t, const VF *ru2_, __global const float *radial,
                            real_t k1, real_t k2, real_t ru2_scale)
{
    /* Plain operators rather than select/min/max/floor builtins: PoCL calls
     * those as functions, which costs more than the arithmetic here. No
     * fused multiply-adds: each operation rounds as the twin's does, whatever
     * the compiler would contract. */
#pragma OPENCL FP_CONTRACT OFF
    const VF ru2 = *ru2_;
    if (k2 == 0.f) {
        /* the square root of 1 - q < 0 is NaN, and so is t: no source */
        const VF q = (VF)(4.f * k1) * ru2;
        const VF root = (VF)1.f + SQRTF((VF)1.f - q);
        *t = ZC_CLOSED_T(q, root);
    } else {
        const VF pos = ru2 * (VF)ru2_scale;
        const VI has_source = pos <= (VF)(float)(RADIAL_N - 1);
        VI i = CVT_I(has_source ? pos : (VF)0.f);
        i = i < (VI)(RADIAL_N - 2) ? i : (VI)(RADIAL_N - 2);
        const VF fr = pos - CVT_F(i);
        VF ta, tb;
        TABLE_PAIR(radial, i, ta, tb);
        const VF t0 = ZC_TABLE_T(ta, tb, fr);
        const VF a = (VF)k1 * ru2, b = (VF)k2 * ru2 * ru2;
        *t = has_source ? ZC_NEWTON_T(t0, a, b) : (VF)NAN;
    }
}

/* Nodes: the displacement t is computed exactly at every ZC_NODE_STEP-th
 * output column (8) of a row, the nodes, and between them by the quadratic
 * through the three nodes of each group of two intervals (16 columns from a
 * multiple of 16), where the interval passes a test at its middle: there the
 * quadratic's t leaves the residual F(t) = t - a (1+t)^2 - b (1+t)^4 of the
 * map's equation (division.h), and F / F' is, to first order, how far t is
 * off, so an interval passes where F^2 r_u^2 <= ZC_NODE_TOL2 F'^2 (F' > 0): the
 * source position off by at most about the tolerance, sqrt(ZC_NODE_TOL2) px (an
 * interval without a source at one of its group's nodes fails it). The other intervals' pixels are
 * computed exactly. Nodes and groups are the same columns for every shape, so
 * every shape computes what the twin computes (zoomcorr.host.reference,
 * nodes=True). Lane p of the vectors below is interval p of the work-item's
 * nodes, which start at the multiple of 16 at or left of X0; a run lies in
 * one group. */
#if ZC_NODE_STEP != 8
#error "the tuned kernel interpolates between nodes 8 columns apart (-D ZC_NODE_STEP=8)"
#endif
#if RUN == 4 && RUNS == 7
#error "runs of 4 pixels take 1-6 or 8 runs per work-item (the nodes of 7 fill more than one vector)"
#endif
typedef struct {
    VF t0, d1, d2;   /* interval p's group: t = t0 + j (d1 + (j - 8) d2) at its column j (0..16) */
    VI passes;       /* interval p passes the test */
    int p0;          /* the first node's index (column 8 p0) */
    int exact;       /* some interval of the item fails the test */
} item_nodes;

#if RUN == 4
#define SHIFT_IN(v, e) ((VF)((v).s123, (e)))
#define GROUP_FIRST(v) ((v).s0022)
#define GROUP_MIDDLE(v) ((v).s1133)
#elif RUN == 8
#define SHIFT_IN(v, e) ((VF)((v).s1234, (v).s567, (e)))
#define GROUP_FIRST(v) ((v).s00224466)
#define GROUP_MIDDLE(v) ((v).s11335577)
#else
#define SHIFT_IN(v, e) ((VF)((v).s12345678, (v).s9abc, (v).sdef, (e)))
#define GROUP_FIRST(v) ((v).s0022446688aaccee)
#define GROUP_MIDDLE(v) ((v).s1133557799bbddff)
#endif
#define LANE_I(k, P, A) 0x##k
/* the column of interval k's middle in its group: 4 or 12 */
#define INTERVAL_MIDDLE(k, P, A) (float)(0x##k & 1 ? 12 : 4)
#define GROUP_T(t0, d1, d2, j) ((t0) + (j) * ((d1) + ((j) - 8.f) * (d2)))

/* The nodes of the work-item from X0 in a row with (y_u - y_c)^2 = dy2. */
INLINE void nodes_of_item(item_nodes *n, int X0, float dy2, __global const float *radial,
                          real_t k1, real_t k2, real_t ru2_scale, real_t xc, real_t x0, real_t sx)
{
#pragma OPENCL FP_CONTRACT OFF
    n->p0 = 2 * (X0 >> 4);
    const VF X = (VF)((float)(8 * n->p0)) + LANE_STEPS * (VF)8.f;
    const VF dx = (VF)x0 + (VF)sx * X - (VF)xc;
    const VF ru2 = dx * dx + (VF)dy2;
    VF left;
    displacement_at(&left, &ru2, radial, k1, k2, ru2_scale);
    const float dx_last = x0 + sx * (float)(8 * (n->p0 + RUN)) - xc;
    const real_t last = inverse_displacement(k1, k2, radial, ru2_scale, dx_last * dx_last + dy2);
    const VF right = SHIFT_IN(left, last < -1.f ? NAN : last);
    n->t0 = GROUP_FIRST(left);
    const VF t1 = GROUP_MIDDLE(left), t2 = GROUP_MIDDLE(right);
    n->d1 = (t1 - n->t0) * (VF)0.125f;
    n->d2 = ((t2 - t1) * (VF)0.125f - n->d1) * (VF)0.0625f;
    /* the test at the intervals' middles */
    const VF jm = (VF)(FOR_LANES(INTERVAL_MIDDLE, _, _));
    const VF t = GROUP_T(n->t0, n->d1, n->d2, jm);
    const VF dm = (VF)x0 + (VF)sx * (X + (VF)4.f) - (VF)xc;
    const VF mid_ru2 = dm * dm + (VF)dy2;
    const VF a = (VF)k1 * mid_ru2, b = (VF)k2 * mid_ru2 * mid_ru2;
    const VF f = ZC_F(t, a, b), df = ZC_DF(t, a, b);
    n->passes = (df > (VF)0.f) & (f * f * mid_ru2 <= (VF)ZC_NODE_TOL2 * (df * df));
    const VI beyond = (VI)(FOR_LANES(LANE_I, _, _)) > (VI)(((X0 + RUN * RUNS - 1) >> 3) - n->p0);
    n->exact = !LANES_AND(n->passes | beyond);
}

/* How source_of_run() takes t: exactly (k2 = 0), from the nodes (every interval
 * of the item passes), or from the nodes where the interval passes. */
#define SOURCE_EXACT 0
#define SOURCE_NODES 1
#define SOURCE_CHECKED 2

/* The run's source positions into *s. */
INLINE void source_of_run(run_source *s, const item_nodes *n, int how, int X0, int Y,
                          __global const float *radial, real_t k1, real_t k2, real_t ru2_scale,
                          real_t xc, real_t yc, real_t x0, real_t y0, real_t sx, real_t sy)
{
#pragma OPENCL FP_CONTRACT OFF
    const VF X = (VF)((float)X0) + LANE_STEPS;
    const VF xu = (VF)x0 + (VF)sx * X;
    const float yu = y0 + sy * (float)Y;
    const float dy = yu - yc;
    const VF dx = xu - (VF)xc;
    const VF ru2 = dx * dx + (VF)(dy * dy);
    VF t;
    if (how == SOURCE_EXACT) {
        displacement_at(&t, &ru2, radial, k1, k2, ru2_scale);
    } else {
        /* the run's first interval, and each lane's column in the group */
        const int i = (X0 >> 3) - n->p0;
        const VF j = (VF)(float)(X0 & 15) + LANE_STEPS;
        t = GROUP_T((VF)n->t0[i], (VF)n->d1[i], (VF)n->d2[i], j);
#if RUN == 16
        const VI passes = (VI)((int8)n->passes[i], (int8)n->passes[i + 1]);
#else
        const VI passes = (VI)n->passes[i];
#endif
        if (how == SOURCE_CHECKED && !LANES_AND(passes)) {
            VF exact;
            displacement_at(&exact, &ru2, radial, k1, k2, ru2_scale);
            t = passes ? t : exact;
        }
    }
    s->xd = xu + t * dx;
    s->yd = (VF)yu + t * (VF)dy;
}

/* Lanes of run_source s with a source and at least one neighbour in the frame (the others take the fill). */
#define VALID_LANES(s, src_w, src_h) (((s).xd > (VF)-1.f) & ((s).yd > (VF)-1.f) \
        & ((s).xd < (VF)(float)(src_w)) & ((s).yd < (VF)(float)(src_h)))

/* Lanes whose four neighbours lie inside the frame, in rows < h - 2:
 * 0 <= ix <= w - 2 and 0 <= iy <= h - 3 (a word read there stays in the buffer). */
#define INTERIOR_LANES(s, src_w, src_h) (((s).xd >= (VF)0.f) & ((s).yd >= (VF)0.f) \
        & ((s).xd < (VF)(float)((src_w) - 1)) & ((s).yd < (VF)(float)((src_h) - 2)))

/* A run whose lanes are interior where *use is set, and take the fill
 * elsewhere; use_ NULL: every lane interior (the common case: the selects fold
 * away, and only there BGR runs may be cut from row segments, which keeps the
 * code to build smaller). */
INLINE void sample_interior(const run_source *s, const VI *use_, __global const PIXEL_T *src, int src_step,
                            int src_w, __global PIXEL_T *out, int count, float4 fill)
{
    const VI use = use_ ? *use_ : (VI)-1;
    /* xd, yd >= 0: floor is truncation; lanes not used read pixel (0, 0) */
    const VF xs = use ? s->xd : (VF)0.f, ys = use ? s->yd : (VF)0.f;
    const VI ix = CVT_I(xs), iy = CVT_I(ys);
    const VF ax = xs - CVT_F(ix), ay = ys - CVT_F(iy);
    const VI a00 = iy * (VI)src_step + ix * (VI)CN;
#if USE_WORDS
    /* Each row's neighbour pair as 32-bit words from the left neighbour's first byte (rows < h - 1
     * keep them in the buffer): gray one word (bytes 0, 1), BGR and BGRA two (lo: bytes 0-3 of the
     * pair, hi: 4-7). w: the upper row's lo, hi, the lower row's lo, hi. */
    VU w[4];
    if (use_ || src_w * CN < 16 || !segment_words(src, src_step, &ix, &iy, w)) {
#if CN == 1
        w[0] = w[1] = WORDS32(src, a00);
        w[2] = w[3] = WORDS32(src, a00 + (VI)src_step);
#else
        WORDS64(src, a00, w[0], w[1]);
        WORDS64(src, a00 + (VI)src_step, w[2], w[3]);
#endif
    }
    /* w00..w11 in 2^-14 (their sum within 2 of 2^14): the result within 1/32 of the float blend's
     * before rounding, so within one grey level of the twin's */
    const VF axs = ax * (VF)BLEND_ONE, bxs = (VF)BLEND_ONE - axs, ay1 = (VF)1.f - ay;
    const VU wt = WEIGHT_PAIR(bxs * ay1, axs * ay1), wb = WEIGHT_PAIR(bxs * ay, axs * ay);
#if CN == 1
    const VU v = BLEND(PAIR(w[0], w[0], 0), PAIR(w[2], w[2], 0), wt, wb);
    STORE_PLANE(out, 0, CVT_P(use ? v : (VU)(uint)fill.x), count);
#else
    VU bits[CN];   /* per channel: the result, 0..255 */
#pragma unroll
    for (int c = 0; c < CN; ++c)
        bits[c] = use ? BLEND(PAIR(w[0], w[1], c), PAIR(w[2], w[3], c), wt, wb) : (VU)(uint)FILL_C(c);
    store_packed(out, bits, count);
#endif
#else
    const VF w00 = ((VF)1.f - ax) * ((VF)1.f - ay), w01 = ax * ((VF)1.f - ay);
    const VF w10 = ((VF)1.f - ax) * ay, w11 = ax * ay;
    const VI a10 = a00 + (VI)src_step;
#pragma unroll
    for (int c = 0; c < CN; ++c) {
        const VF v = w00 * LOADF(src + c, a00) + w01 * LOADF(src + (CN + c), a00)
                     + w10 * LOADF(src + c, a10) + w11 * LOADF(src + (CN + c), a10);
        STORE_PLANE(out, c, TO_PIXELS(use ? v : (VF)FILL_C(c)), count);
    }
#endif
}

/* Sample a run (see the file comment) and store its `count` (<= RUN) pixels at `out`. */
INLINE void sample_run(const run_source *s, __global const PIXEL_T *src, int src_step, int src_w, int src_h,
                       __global PIXEL_T *out, int count, float4 fill)
{
    const VI valid = VALID_LANES(*s, src_w, src_h);
    if (!LANES_OR(valid)) {
#pragma unroll
        for (int c = 0; c < CN; ++c)
            STORE_PLANE(out, c, TO_PIXELS((VF)FILL_C(c)), count);
        return;
    }
    /* every lane interior, or without a source (as at the edge of a pincushion's canvas) */
    const VI interior = INTERIOR_LANES(*s, src_w, src_h);
    if (LANES_AND(interior | ~valid)) {
        sample_interior(s, &interior, src, src_step, src_w, out, count, fill);
        return;
    }

    /* the border: clamped addresses, neighbours outside the frame take the fill */
    /* xs, ys in (-1, w) x (-1, h): floor(v) = (int)(v + 1) - 1 */
    const VF xs = valid ? s->xd : (VF)0.f, ys = valid ? s->yd : (VF)0.f;
    const VI ix = CVT_I(xs + (VF)1.f) - (VI)1, iy = CVT_I(ys + (VF)1.f) - (VI)1;
    const VF ax = xs - CVT_F(ix), ay = ys - CVT_F(iy);
    const VF w00 = ((VF)1.f - ax) * ((VF)1.f - ay), w01 = ax * ((VF)1.f - ay);
    const VF w10 = ((VF)1.f - ax) * ay, w11 = ax * ay;
    const VI in_x0 = ix >= (VI)0, in_x1 = ix + (VI)1 < (VI)src_w;
    const VI in_y0 = iy >= (VI)0, in_y1 = iy + (VI)1 < (VI)src_h;
    const VI cx0 = (in_x0 ? ix : (VI)0) * (VI)CN, cx1 = (in_x1 ? ix + (VI)1 : (VI)(src_w - 1)) * (VI)CN;
    const VI ry0 = (in_y0 ? iy : (VI)0) * (VI)src_step;
    const VI ry1 = (in_y1 ? iy + (VI)1 : (VI)(src_h - 1)) * (VI)src_step;
    const VI a00 = ry0 + cx0, a01 = ry0 + cx1, a10 = ry1 + cx0, a11 = ry1 + cx1;
    const VI m00 = in_y0 & in_x0, m01 = in_y0 & in_x1, m10 = in_y1 & in_x0, m11 = in_y1 & in_x1;
#pragma unroll
    for (int c = 0; c < CN; ++c) {
        const VF fc = (VF)FILL_C(c);
        const VF v00 = m00 ? LOADF(src + c, a00) : fc;
        const VF v01 = m01 ? LOADF(src + c, a01) : fc;
        const VF v10 = m10 ? LOADF(src + c, a10) : fc;
        const VF v11 = m11 ? LOADF(src + c, a11) : fc;
        const VF v = valid ? w00 * v00 + w01 * v01 + w10 * v10 + w11 * v11 : fc;
        STORE_PLANE(out, c, TO_PIXELS(v), count);
    }
}


/* RUNS runs of one row from X0, their coordinate maths first: the runs are
 * independent, so the CPU overlaps one's long chain of latencies (square
 * root, division) with the other's. */
INLINE void undistort_item(__global const PIXEL_T *src, int src_step, int src_w, int src_h,
                           __global PIXEL_T *dst, int dst_step, int dst_w,
                           int X0, int Y, __global const float *radial,
                           real_t k1, real_t k2, real_t ru2_scale, real_t xc, real_t yc,
                           real_t x0, real_t y0, real_t sx, real_t sy, float4 fill)
{
    run_source s[RUNS];
    VI interior[RUNS];
    VI inside = (VI)-1;
    /* the same loop three times, each with its way to t: the branches go the
     * same way for every run of a work-item (k2 for a whole frame) */
    item_nodes nodes;
    if (k2 == 0.f) {
#pragma unroll
        for (int r = 0; r < RUNS; ++r)
            source_of_run(&s[r], &nodes, SOURCE_EXACT, X0 + r * RUN, Y, radial, k1, k2, ru2_scale,
                          xc, yc, x0, y0, sx, sy);
    } else {
        {
#pragma OPENCL FP_CONTRACT OFF
            const float dy = (y0 + sy * (float)Y) - yc;
            nodes_of_item(&nodes, X0, dy * dy, radial, k1, k2, ru2_scale, xc, x0, sx);
        }
        if (!nodes.exact) {
#pragma unroll
            for (int r = 0; r < RUNS; ++r)
                source_of_run(&s[r], &nodes, SOURCE_NODES, X0 + r * RUN, Y, radial, k1, k2, ru2_scale,
                              xc, yc, x0, y0, sx, sy);
        } else {
            /* some interval fails its test (rare): a loop, not unrolled, so that the kernel is
             * shorter to build (and to hold in the instruction cache) */
#pragma unroll 1
            for (int r = 0; r < RUNS; ++r)
                source_of_run(&s[r], &nodes, SOURCE_CHECKED, X0 + r * RUN, Y, radial, k1, k2, ru2_scale,
                              xc, yc, x0, y0, sx, sy);
        }
    }
#pragma unroll
    for (int r = 0; r < RUNS; ++r) {
        interior[r] = INTERIOR_LANES(s[r], src_w, src_h);
        inside &= interior[r];
    }
    __global PIXEL_T *row = dst + (size_t)Y * dst_step;
    if (X0 + RUNS * RUN <= dst_w) {
        const VI all = (VI)-1;
        if (LANES_AND(inside)) {
#if USE_WORDS
            /* a hint for the next item's source lines: right of this item's last lane, both rows */
            __global const uchar *next = src + (size_t)(int)LAST_LANE(s[RUNS - 1].yd) * src_step
                                         + (size_t)(int)LAST_LANE(s[RUNS - 1].xd) * CN;
#pragma unroll
            for (int k = 1; k <= 3; ++k) {
                __builtin_prefetch(next + 64 * k, 0, 3);
                __builtin_prefetch(next + src_step + 64 * k, 0, 3);
            }
#endif
            /* the common case, in one block */
#pragma unroll
            for (int r = 0; r < RUNS; ++r)
                sample_interior(&s[r], 0, src, src_step, src_w, row + (size_t)(X0 + r * RUN) * CN, RUN, fill);
            return;
        }
#if USE_WORDS
        /* lanes interior or without a source (a pincushion's canvas edge): together too */
        VI ok = all;
#pragma unroll
        for (int r = 0; r < RUNS; ++r)
            ok &= interior[r] | ~VALID_LANES(s[r], src_w, src_h);
        if (LANES_AND(ok)) {
#pragma unroll
            for (int r = 0; r < RUNS; ++r)
                sample_interior(&s[r], &interior[r], src, src_step, src_w, row + (size_t)(X0 + r * RUN) * CN, RUN, fill);
            return;
        }
#endif
    }
    /* near the border: run by run (a loop, not unrolled: the code is long and rarely run) */
#pragma unroll 1
    for (int r = 0; r < RUNS; ++r) {
        const int x = X0 + r * RUN;
        if (x < dst_w)
            sample_run(&s[r], src, src_step, src_w, src_h, row + (size_t)x * CN,
                       dst_w - x < RUN ? dst_w - x : RUN, fill);
    }
}

/* One frame; the parameters are scalars (the radial table is read only
 * where k2 != 0). Global size (>= dst_w / (RUN * RUNS), >= dst_h). */
__kernel void undistort(__global const PIXEL_T *src, int src_step, int src_w, int src_h,
                        __global PIXEL_T *dst, int dst_step, int dst_w, int dst_h,
                        __global const float *radial,
                        real_t k1, real_t k2, real_t ru2_scale, real_t xc, real_t yc,
                        real_t x0, real_t y0, real_t sx, real_t sy, float4 fill)
{
    const int X0 = get_global_id(0) * (RUN * RUNS), Y = get_global_id(1);
    if (X0 >= dst_w || Y >= dst_h)
        return;
    undistort_item(src, src_step, src_w, src_h, dst, dst_step, dst_w, X0, Y, radial,
                   k1, k2, ru2_scale, xc, yc, x0, y0, sx, sy, fill);
}

/* A batch of frames, one per index of dimension 2, each with its own
 * parameters (ZC_PARAM_* of the host's layout) and radial table. */
__kernel void undistort_batch(__global const PIXEL_T *src, int src_step, int src_w, int src_h,
                              __global PIXEL_T *dst, int dst_step, int dst_w, int dst_h,
                              int src_frame_step, int dst_frame_step,
                              __global const float *radial, __global const real_t *params, float4 fill)
{
    const int X0 = get_global_id(0) * (RUN * RUNS), Y = get_global_id(1), n = get_global_id(2);
    if (X0 >= dst_w || Y >= dst_h)
        return;
    __global const real_t *p = params + ZC_NPARAMS * n;
    __global const PIXEL_T *s = src + (size_t)n * src_frame_step;
    __global PIXEL_T *d = dst + (size_t)n * dst_frame_step;
    undistort_item(s, src_step, src_w, src_h, d, dst_step, dst_w, X0, Y, radial + RADIAL_N * n,
                   ZC_FRAME_PARAMS(p), fill);
}

/* How this program was built, as the preprocessor saw it (for `zoomcorr info`
 * and the benchmark record): out = {USE_GATHER, RUN, RUNS, ZC_ISA_BITS}. */
__kernel void build_info(__global int *out)
{
    out[0] = USE_GATHER;
    out[1] = RUN;
    out[2] = RUNS;
    out[3] = ZC_ISA_BITS;
}
