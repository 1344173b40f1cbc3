/* The edge-voting search (paper section 2.2, steps 2-4): for each candidate
 * (k1, xc, yc), undistort the edge points and their normals, build an
 * orientation-restricted Hough transform, take its top lines and sum the
 * linearity votes 1/(1 + d) of the points that lie within DELTA_A of a
 * line's direction and DELTA_D of the line.
 *
 * One launch evaluates a whole level of the search: one work-group per
 * candidate at a time (groups take candidates from a shared counter), its
 * work-items sharing the edge points. The NumPy twin is zoomcorr.calib.vote_engine.NumpyVoteEngine.
 *
 * Build options shared with the NumPy steps, required (one source:
 * zoomcorr.calib.hough.KERNEL_CONSTANTS):
 *   MARK_DB, MARK_DR  the box of bins around a line whose points vote for it
 *   HOT_MIN_VOTES, HOT_DIVISOR
 *                     a bin is hot (a peak candidate) with
 *                     max(HOT_MIN_VOTES, min_votes / HOT_DIVISOR) votes
 *   MAX_HOT, MAX_PEAKS  hot bins and local maxima kept per candidate; beyond
 *                     them a candidate's line count carries TRUNCATED_HOT or
 *                     TRUNCATED_PEAKS (bits above the count)
 *   MAX_BETA          largest n_beta (the local beta tables)
 *   POINT_RUN         points per step of a work-item (8: float8 lanes); the
 *                     host pads the points to a multiple of it with NaN
 * Build options with defaults:
 *   -D WG=64          work-group size (the local arrays are sized by it)
 *   -D TOP_N=24       lines taken from the Hough transform per candidate
 *   -D SERIAL_HISTOGRAM=0|1
 *                     1: one work-item counts the Hough votes with plain
 *                     increments (CPU devices, where a locked increment
 *                     stalls on each cache miss); 0: every work-item counts
 *                     its points' votes with atomics (GPUs)
 *
 * Hough space: normal angle beta in [0, pi) in n_beta bins, signed distance
 * rho in [-rho_max, rho_max) in n_rho bins, both measured from the origin
 * (ox, oy). A point votes in the beta bin of its own undistorted normal
 * and its two neighbours (the orientation restriction). A line (beta, rho) is the line
 * (beta + pi, -rho): the beta axis wraps with rho mirrored.
 */
#include "division.h"

#ifndef WG
#define WG 64
#endif
#ifndef TOP_N
#define TOP_N 24
#endif
#if !defined(MARK_DB) || !defined(MARK_DR) || !defined(HOT_MIN_VOTES) || !defined(HOT_DIVISOR) \
    || !defined(MAX_HOT) || !defined(MAX_PEAKS) || !defined(MAX_BETA) || !defined(TRUNCATED_HOT) \
    || !defined(TRUNCATED_PEAKS)
#error "vote.cl needs the -D constants of zoomcorr.calib.hough.KERNEL_CONSTANTS"
#endif
#if !defined(POINT_RUN) || POINT_RUN != 8
#error "vote.cl reads its points in runs of 8 (float8): -D POINT_RUN=8 (OpenCLVoteEngine.POINT_RUN)"
#endif
#ifndef SERIAL_HISTOGRAM
#define SERIAL_HISTOGRAM 0
#endif

#define PI_F 3.14159265358979f

/* PoCL compiles the OpenCL builtins used below (fabs, fmin, fmax, floor,
 * min, isfinite, atomic_inc) as calls, which cost more than the arithmetic
 * of the hot loops: those loops use plain operators instead, and on x86
 * (PoCL) the compiler's own atomic builtin, which is inlined. */
#define ABS_F(v) ((v) < 0.f ? -(v) : (v))
#define MIN_(a, b) ((a) < (b) ? (a) : (b))
#define MAX_(a, b) ((a) > (b) ? (a) : (b))
#if ZC_X86_BUILTINS
#define ATOMIC_INC(p) __atomic_fetch_add((p), 1, __ATOMIC_RELAXED)
#else
#define ATOMIC_INC(p) atomic_inc(p)
#endif

/* Neighbour (b + db, r + dr) of a Hough bin with the beta axis wrapped;
 * returns -1 outside the rho range. */
inline int hough_neighbour(int b, int r, int db, int dr, int n_beta, int n_rho)
{
    int nb = b + db, nr = r + dr;
    if (nb < 0) { nb += n_beta; nr = n_rho - 1 - nr; }
    else if (nb >= n_beta) { nb -= n_beta; nr = n_rho - 1 - nr; }
    if (nr < 0 || nr >= n_rho)
        return -1;
    return nb * n_rho + nr;
}

/* The float8 helpers take and give their vectors through pointers, never by
 * value: a call's ABI would depend on the machine's vector width (clang warns
 * where eight floats are wider than the registers), and they are inlined. */
#define INLINE8 __attribute__((always_inline)) inline

/* atan2(y, x) of eight lanes to about 1e-5 rad, much cheaper than the
 * library's on CPU devices: the polynomial of Abramowitz & Stegun 4.4.47 on
 * [0, 1], then the octant. Bins are 1 degree (0.017 rad) wide, so the error
 * does not matter. The twin is zoomcorr.calib.hough.fast_atan2. */
INLINE8 void fast_atan2(const float8 *y, const float8 *x, float8 *out)
{
    const float8 ax = ABS_F(*x), ay = ABS_F(*y);
    const float8 z = MIN_(ax, ay) / MAX_(MAX_(ax, ay), (float8)1e-30f);
    const float8 z2 = z * z;
    float8 a = z * (0.9998660f + z2 * (-0.3302995f + z2 * (0.1801410f + z2 * (-0.0851330f + z2 * 0.0208351f))));
    a = ay > ax ? 0.5f * PI_F - a : a;
    a = *x < 0.f ? PI_F - a : a;
    *out = *y < 0.f ? -a : a;
}

/* Truncation of eight lanes to int (the compiler's conversion on x86: PoCL's
 * convert_int8_rtz is a call). */
#if ZC_X86_BUILTINS
#define TRUNC8(v) __builtin_convertvector((v), int8)
#else
#define TRUNC8(v) convert_int8_rtz(v)
#endif

/* Eight lanes of a local table at the indices j. */
#define LANES8(t, j) ((float8)((t)[(j).s0], (t)[(j).s1], (t)[(j).s2], (t)[(j).s3], \
                               (t)[(j).s4], (t)[(j).s5], (t)[(j).s6], (t)[(j).s7]))

/* The flat Hough bins of eight points (x, y) in beta bins b, whose centre
 * angles' cosines and sines are the tables bin_cos, bin_sin:
 * floor((rho + rho_max) / rho_step), a truncation where >= 0; -1 outside the
 * rho range. */
INLINE8 void rho_bin(const float8 *x, const float8 *y, const int8 *b, __local const float *bin_cos,
                     __local const float *bin_sin, float rho_max, float rho_step, int n_rho, int8 *out)
{
    const float8 rho = *x * LANES8(bin_cos, *b) + *y * LANES8(bin_sin, *b);
    const float8 fr = (rho + rho_max) / rho_step;
    const int8 br = TRUNC8(fr);
    *out = fr >= 0.f && br < n_rho ? *b * n_rho + br : -1;
}

/* Sum of the 3x3 bins around (b, r), the beta axis wrapped. */
inline int box_sum(__global const int *acc, int b, int r, int n_beta, int n_rho)
{
    int sum = 0;
    for (int db = -1; db <= 1; ++db)
        for (int dr = -1; dr <= 1; ++dr) {
            const int nj = hough_neighbour(b, r, db, dr, n_beta, n_rho);
            if (nj >= 0) sum += acc[nj];
        }
    return sum;
}

__kernel __attribute__((reqd_work_group_size(WG, 1, 1)))
void vote_candidates(__global const float4 *pts, int n_pts,
                     __global const float4 *cands, int n_cands,
                     float ox, float oy, float rho_max, int n_rho, int n_beta,
                     int min_votes, float delta_a, float delta_d,
                     __global int *acc_all, __global float4 *upts_all,
                     __global int4 *ubin_all, __global int *hot_all,
                     __global float *votes, __global int *n_lines_out,
                     __global float2 *lines_out, __global int *next_cand)
{
    const int lid = get_local_id(0);
    const int grp = get_group_id(0);
    __global int *acc = acc_all + (size_t)grp * n_beta * n_rho;
    __global float4 *upts = upts_all + (size_t)grp * n_pts;
    __global int4 *ubin = ubin_all + (size_t)grp * n_pts;
    __global int *hot = hot_all + (size_t)grp * MAX_HOT;

    __local int n_hot, n_peaks, n_lines;
    __local int peak_bin[MAX_PEAKS], peak_val[MAX_PEAKS];
    __local float line_c[TOP_N], line_s[TOP_N], line_b[TOP_N], line_r[TOP_N];
    __local float partial[WG];
    __local float bin_cos[MAX_BETA], bin_sin[MAX_BETA];

    const int hot_votes = max(HOT_MIN_VOTES, min_votes / HOT_DIVISOR);
    const float beta_step = PI_F / (float)n_beta;
    const float rho_step = 2.0f * rho_max / (float)n_rho;
    for (int b = lid; b < n_beta; b += WG) {
        bin_cos[b] = cos(((float)b + 0.5f) * beta_step);
        bin_sin[b] = sin(((float)b + 0.5f) * beta_step);
    }

    /* Groups take the next candidate from a shared counter (zero at launch):
     * candidates differ in cost, and a fixed share per group would leave
     * cores idle at the end of a level. */
    __local int next_c;
    if (lid == 0) next_c = atomic_inc(next_cand);
    barrier(CLK_LOCAL_MEM_FENCE);
    int c = next_c;
    while (c < n_cands) {
        const float4 cand = cands[c];
        if (lid == 0) { n_hot = 0; n_peaks = 0; }
        barrier(CLK_LOCAL_MEM_FENCE);

        /* 1. Undistort points and normals; each point votes in the beta bin
         * of its own normal and the two beside it (the orientation
         * restriction), rho computed at each bin's centre angle. Bins are
         * kept per point in the order (own, own - 1, own + 1). Eight points
         * at a time, in float8 lanes, without branches. */
        for (int i = POINT_RUN * lid; i < n_pts; i += POINT_RUN * WG) {
#define POINT_(k) const float4 p##k = pts[i + k]
            POINT_(0); POINT_(1); POINT_(2); POINT_(3); POINT_(4); POINT_(5); POINT_(6); POINT_(7);
#define FIELD_(f) ((float8)(p0.f, p1.f, p2.f, p3.f, p4.f, p5.f, p6.f, p7.f))
            const float8 px = FIELD_(x), py = FIELD_(y), nx = FIELD_(z), ny = FIELD_(w);
            float8 ux, uy, mx, my;
            undistort_edges8(&px, &py, &nx, &ny, cand.x, cand.y, cand.z, &ux, &uy, &mx, &my);
            const float8 x = ux - ox, y = uy - oy;
            /* not NaN (beyond the pole); 1 + k1 r_d^2 converts distances at
             * this point back to distorted pixels (see step 4) */
            const int8 ok = ux == ux;
            const float8 ddx = px - cand.y, ddy = py - cand.z;
            const float8 valid = ok ? 1.f + cand.x * (ddx * ddx + ddy * ddy) : 0.f;
            float8 beta;
            fast_atan2(&my, &mx, &beta);
            beta = ok ? beta : 0.f;
            beta = beta < 0.f ? beta + PI_F : beta;
            beta = beta >= PI_F ? beta - PI_F : beta;
            const int8 bb = MIN_(TRUNC8(beta / beta_step), n_beta - 1);
            const int8 bm = bb == 0 ? n_beta - 1 : bb - 1, bp = bb == n_beta - 1 ? 0 : bb + 1;
            int8 v0, v1, v2;
            rho_bin(&x, &y, &bb, bin_cos, bin_sin, rho_max, rho_step, n_rho, &v0);
            rho_bin(&x, &y, &bm, bin_cos, bin_sin, rho_max, rho_step, n_rho, &v1);
            rho_bin(&x, &y, &bp, bin_cos, bin_sin, rho_max, rho_step, n_rho, &v2);
            v0 = ok ? v0 : -1;
            v1 = ok ? v1 : -1;
            v2 = ok ? v2 : -1;
#define STORE_(k) upts[i + k] = (float4)(x.s##k, y.s##k, beta.s##k, valid.s##k); \
                  ubin[i + k] = (int4)(v0.s##k, v1.s##k, v2.s##k, -1)
            STORE_(0); STORE_(1); STORE_(2); STORE_(3); STORE_(4); STORE_(5); STORE_(6); STORE_(7);
#if !SERIAL_HISTOGRAM
            for (int k = 0; k < POINT_RUN; ++k) {
                const int4 vb = ubin[i + k];
                const int bs[3] = {vb.x, vb.y, vb.z};
                for (int o = 0; o < 3; ++o)
                    if (bs[o] >= 0 && ATOMIC_INC(&acc[bs[o]]) == hot_votes - 1) {
                        const int h = ATOMIC_INC(&n_hot);
                        if (h < MAX_HOT) hot[h] = bs[o];
                    }
            }
#endif
        }
        barrier(CLK_GLOBAL_MEM_FENCE | CLK_LOCAL_MEM_FENCE);
#if SERIAL_HISTOGRAM
        /* the votes counted by one work-item, in point order: plain
         * increments, no atomics (see SERIAL_HISTOGRAM above) */
        if (lid == 0) {
            int nh_ = 0;
            for (int i = 0; i < n_pts; ++i) {
                const int4 bins = ubin[i];
                const int bs[3] = {bins.x, bins.y, bins.z};
                for (int o = 0; o < 3; ++o) {
                    const int bin = bs[o];
                    if (bin < 0) continue;
                    if (acc[bin]++ == hot_votes - 1) {
                        if (nh_ < MAX_HOT) hot[nh_] = bin;
                        ++nh_;
                    }
                }
            }
            n_hot = nh_;
        }
        barrier(CLK_GLOBAL_MEM_FENCE | CLK_LOCAL_MEM_FENCE);
#endif

        /* 2. Peaks: local maxima of the 3x3 box sums, among the bins that
         * reached hot_votes (the hot list); a peak needs a box sum of
         * min_votes. The box sum spares a line whose angle falls on a bin
         * edge from being split below the threshold. */
        const int nh = min(n_hot, MAX_HOT);
        for (int k = lid; k < nh; k += WG) {
            const int j = hot[k];
            const int b = j / n_rho, r = j % n_rho;
            int v;
            bool is_max = true;
            if (b >= 2 && b < n_beta - 2 && r >= 2 && r < n_rho - 2) {
                /* two bins or more from every edge: the 5x5 block around the
                 * bin gives its box sum and its neighbours' (each row's sums
                 * of three taken once; nothing wraps, so a neighbour's index
                 * is below j exactly where it lies before the bin) */
                int h[5][3];
                for (int i = 0; i < 5; ++i) {
                    __global const int *row = acc + j + (i - 2) * n_rho - 2;
                    const int a0 = row[0], a1 = row[1], a2 = row[2], a3 = row[3], a4 = row[4];
                    h[i][0] = a0 + a1 + a2;
                    h[i][1] = a1 + a2 + a3;
                    h[i][2] = a2 + a3 + a4;
                }
                v = h[1][1] + h[2][1] + h[3][1];
                if (v < min_votes) continue;
                for (int db = -1; db <= 1; ++db)
                    for (int dr = -1; dr <= 1; ++dr) {
                        const int u = h[db + 1][dr + 1] + h[db + 2][dr + 1] + h[db + 3][dr + 1];
                        const bool before = db < 0 || (db == 0 && dr < 0);
                        if (u > v || (u == v && before)) is_max = false;
                    }
            } else {
                v = box_sum(acc, b, r, n_beta, n_rho);
                if (v < min_votes) continue;
                for (int db = -1; db <= 1 && is_max; ++db)
                    for (int dr = -1; dr <= 1; ++dr) {
                        if (db == 0 && dr == 0) continue;
                        const int nj = hough_neighbour(b, r, db, dr, n_beta, n_rho);
                        if (nj < 0) continue;
                        const int u = box_sum(acc, nj / n_rho, nj % n_rho, n_beta, n_rho);
                        if (u > v || (u == v && nj < j)) { is_max = false; break; }
                    }
            }
            if (is_max) {
                const int p = ATOMIC_INC(&n_peaks);
                if (p < MAX_PEAKS) { peak_bin[p] = j; peak_val[p] = v; }
            }
        }
        barrier(CLK_GLOBAL_MEM_FENCE | CLK_LOCAL_MEM_FENCE);

        /* 3. The TOP_N strongest peaks (ties: lower bin first), each moved
         * off its bin centre to the vote-weighted centroid of its 3x3 box;
         * then the bins around each peak (MARK_DB x MARK_DR) are marked
         * with -(line + 1), weakest first so that stronger lines win. */
        if (lid == 0) {
            /* one pass over the peaks, inserting into a sorted list of at
             * most TOP_N (most peaks fall below its last entry) */
            const int np = min(n_peaks, MAX_PEAKS);
            int nl = 0;
            for (int p = 0; p < np; ++p) {
                const int v = peak_val[p], bn = peak_bin[p];
                if (nl == TOP_N && (v < peak_val[nl - 1] || (v == peak_val[nl - 1] && bn > peak_bin[nl - 1])))
                    continue;
                int at = nl < TOP_N ? nl : TOP_N - 1;
                while (at > 0 && (peak_val[at - 1] < v || (peak_val[at - 1] == v && peak_bin[at - 1] > bn))) {
                    peak_val[at] = peak_val[at - 1];
                    peak_bin[at] = peak_bin[at - 1];
                    --at;
                }
                /* the list lives in the first TOP_N slots of the peak arrays:
                 * entries p' > p are unread yet, p' < p were read already */
                peak_val[at] = v;
                peak_bin[at] = bn;
                if (nl < TOP_N) ++nl;
            }
            for (int q = 0; q < nl; ++q) {
                const int b = peak_bin[q] / n_rho, r = peak_bin[q] % n_rho;
                float w = 0.f, wb = 0.f, wr = 0.f;
                for (int db = -1; db <= 1; ++db)
                    for (int dr = -1; dr <= 1; ++dr) {
                        const int nj = hough_neighbour(b, r, db, dr, n_beta, n_rho);
                        if (nj < 0) continue;
                        const float v = (float)acc[nj];
                        w += v; wb += v * (float)db; wr += v * (float)dr;
                    }
                float beta = ((float)b + 0.5f + wb / w) * beta_step;
                float rho = -rho_max + ((float)r + 0.5f + wr / w) * rho_step;
                if (beta < 0.f) { beta += PI_F; rho = -rho; }
                if (beta >= PI_F) { beta -= PI_F; rho = -rho; }
                line_b[q] = beta; line_r[q] = rho;
                line_c[q] = cos(beta); line_s[q] = sin(beta);
                lines_out[(size_t)c * TOP_N + q] = (float2)(beta, rho);
            }
            for (int q = nl - 1; q >= 0; --q) {
                const int b = peak_bin[q] / n_rho, r = peak_bin[q] % n_rho;
                for (int db = -MARK_DB; db <= MARK_DB; ++db)
                    for (int dr = -MARK_DR; dr <= MARK_DR; ++dr) {
                        const int nj = hough_neighbour(b, r, db, dr, n_beta, n_rho);
                        if (nj >= 0) acc[nj] = -(q + 1);
                    }
            }
            n_lines = nl;
            n_lines_out[c] = nl | (n_hot > MAX_HOT ? TRUNCATED_HOT : 0) | (n_peaks > MAX_PEAKS ? TRUNCATED_PEAKS : 0);
        }
        barrier(CLK_GLOBAL_MEM_FENCE | CLK_LOCAL_MEM_FENCE);

        /* 4. Linearity votes (eqs. 11-12): a point votes for the line marked
         * at the first of its bins that carries a mark, if it lies within
         * delta_a of the line's direction and delta_d of the line. */
        float sum = 0.f;
        for (int i = lid; i < n_pts; i += WG) {
            const float4 u = upts[i];
            const int4 bins = ubin[i];
            if (u.w == 0.f) continue;
            int q = -1;
            if (bins.x >= 0 && acc[bins.x] < 0) q = -acc[bins.x] - 1;
            else if (bins.y >= 0 && acc[bins.y] < 0) q = -acc[bins.y] - 1;
            else if (bins.z >= 0 && acc[bins.z] < 0) q = -acc[bins.z] - 1;
            if (q < 0) continue;
            float da = ABS_F(u.z - line_b[q]);
            da = MIN_(da, PI_F - da);
            /* the distance in distorted pixels: a candidate that shrinks the
             * image (pincushion correction) must not gain votes by it */
            const float e = u.x * line_c[q] + u.y * line_s[q] - line_r[q];
            const float d = ABS_F(e) * u.w;
            if (da < delta_a && d < delta_d) sum += 1.f / (1.f + d);
        }
        partial[lid] = sum;
        barrier(CLK_GLOBAL_MEM_FENCE | CLK_LOCAL_MEM_FENCE);

        /* 5. Clear the accumulator for the next candidate: the points' bins
         * and the marked boxes. */
        for (int i = lid; i < n_pts; i += WG) {
            const int4 b = ubin[i];
            if (b.x >= 0) acc[b.x] = 0;
            if (b.y >= 0) acc[b.y] = 0;
            if (b.z >= 0) acc[b.z] = 0;
        }
        for (int k = lid; k < n_lines * (2 * MARK_DB + 1) * (2 * MARK_DR + 1); k += WG) {
            const int q = k / ((2 * MARK_DB + 1) * (2 * MARK_DR + 1));
            const int o = k % ((2 * MARK_DB + 1) * (2 * MARK_DR + 1));
            const int nj = hough_neighbour(peak_bin[q] / n_rho, peak_bin[q] % n_rho,
                                           o / (2 * MARK_DR + 1) - MARK_DB, o % (2 * MARK_DR + 1) - MARK_DR,
                                           n_beta, n_rho);
            if (nj >= 0) acc[nj] = 0;
        }
        for (int s = WG / 2; s > 0; s >>= 1) {
            barrier(CLK_LOCAL_MEM_FENCE);
            if (lid < s) partial[lid] += partial[lid + s];
        }
        barrier(CLK_GLOBAL_MEM_FENCE | CLK_LOCAL_MEM_FENCE);
        if (lid == 0) {
            votes[c] = partial[0];
            next_c = atomic_inc(next_cand);
        }
        barrier(CLK_LOCAL_MEM_FENCE);
        c = next_c;
    }
}
