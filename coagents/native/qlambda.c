/*
 * Q(lambda) / Sarsa(lambda) populations: coagents.units.q_lambda.QLambda.
 *
 * act:   q_cur = Q(x_cur, .), q_prev = Q(x_prev, .) in one pass over the
 *        weights; epsilon-greedy actions; q_max, greedy_cur and
 *        q_sa_prev = Q(x_prev, a_prev) for the next learn.
 * learn: the TD errors, then the update of the weights and traces.
 *
 * The arithmetic follows the eager code operation by operation
 * (-ffp-contract=off: no fused multiply-adds) except the order of the sums of
 * products: Q values add up the inputs in index order, the |x|^2 of the
 * normalised step in LANES partial sums (kernels.h).
 */
#include <math.h>

#include "kernels.h"

typedef struct qlambda {
    i64 D, n, A, k; /* input length (bias included), units, actions, draws per unit */
    inputs_t in;
    float *x_prev, *x_cur;                      /* [B, D] */
    float *weight, *trace;                      /* [B, D, n * A] */
    const float *alpha, *gamma, *lam, *epsilon; /* [B, n] */
    i64 *a_prev, *a_cur;                        /* [B, n] */
    float *q_cur;                               /* [B, n, A] */
    float *q_max, *q_sa_prev;                   /* [B, n] */
    uint8_t *greedy_cur;                        /* [B, n] */
    const float *noise;                         /* [B, n, k]: draw 0 explores, 1..A break ties */
    i64 tie_random, replacing, normalize, sarsa;
    /* learn */
    const uint8_t *active; /* [B, n] credit gates, or NULL: all */
    const float *final;    /* [B, n] bootstrap targets of truncated replicas (set per call) */
    float *delta;          /* [B, n] out: the TD errors */
} qlambda_t;

/*
 * Vector paths: AVX-512 where the CPU has it, else AVX2, else the plain
 * loops. Each computes exactly what the plain loop beside it does (the same
 * operations in the same order, lane by lane), so every build gives the same
 * bits: tests/test_native.py builds the library for each instruction set the
 * CPU has and compares whole runs.
 */
#if defined(__AVX512F__) || defined(__AVX2__)
#include <immintrin.h>
#endif

#if !defined(__AVX512F__) && defined(__AVX2__)
/* lanes [0, count) of 8 (count clamped to 0..8) as a maskload/maskstore mask */
static inline __m256i first_lanes(i64 count)
{
    const __m256i index = _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7);
    return _mm256_cmpgt_epi32(_mm256_set1_epi32((int)(count < 0 ? 0 : count > 8 ? 8 : count)),
                              index);
}

/* the even and odd entries of v[0..16): (v0, v2, ..., v14) and (v1, v3, ..., v15) */
static inline void deinterleave(const float *v, __m256 *even, __m256 *odd)
{
    const __m256 lo = _mm256_loadu_ps(v), hi = _mm256_loadu_ps(v + 8);
    /* per 128-bit half: (lo0 lo2 hi0 hi2 | lo4 lo6 hi4 hi6); then the halves' middles swapped */
    const __m256 e = _mm256_shuffle_ps(lo, hi, _MM_SHUFFLE(2, 0, 2, 0));
    const __m256 o = _mm256_shuffle_ps(lo, hi, _MM_SHUFFLE(3, 1, 3, 1));
    *even = _mm256_castpd_ps(_mm256_permute4x64_pd(_mm256_castps_pd(e), _MM_SHUFFLE(3, 1, 2, 0)));
    *odd = _mm256_castpd_ps(_mm256_permute4x64_pd(_mm256_castps_pd(o), _MM_SHUFFLE(3, 1, 2, 0)));
}

/* (acc_lo, acc_hi) += x row[0..16), the lanes lo and hi of the row loaded (masked) */
static inline void add_row(__m256 *acc_lo, __m256 *acc_hi, float x, const float *row, __m256i lo,
                           __m256i hi)
{
    const __m256 xv = _mm256_set1_ps(x);
    *acc_lo = _mm256_add_ps(*acc_lo, _mm256_mul_ps(xv, _mm256_maskload_ps(row, lo)));
    *acc_hi = _mm256_add_ps(*acc_hi, _mm256_mul_ps(xv, _mm256_maskload_ps(row + 8, hi)));
}

/* byte k of left_pack[m]: the index of the k-th set bit of m (for nonzero_rows) */
static uint64_t left_pack[256];

__attribute__((constructor)) static void fill_left_pack(void)
{
    for (int m = 0; m < 256; m++) {
        uint64_t entry = 0;
        for (int i = 0, k = 0; i < 8; i++)
            if (m >> i & 1) entry |= (uint64_t)i << (8 * k++);
        left_pack[m] = entry;
    }
}
#endif

/*
 * The indices of the nonzero entries of x [D] (binary feature inputs are half
 * zero). rows must have room for D + 8 (the AVX2 path stores 8 at a time).
 */
static i64 nonzero_rows(const float *x, i64 D, int32_t *rows)
{
    i64 m = 0, d = 0;
#ifdef __AVX512F__
    const __m512i step = _mm512_set1_epi32(16);
    __m512i index = _mm512_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15);
    for (; d + 16 <= D; d += 16) { /* 16 at a time: compare, then compress the indices */
        const __mmask16 on = _mm512_cmp_ps_mask(_mm512_loadu_ps(x + d), _mm512_setzero_ps(),
                                                _CMP_NEQ_UQ);
        _mm512_mask_compressstoreu_epi32(rows + m, on, index);
        m += __builtin_popcount(on);
        index = _mm512_add_epi32(index, step);
    }
#elif defined(__AVX2__)
    const __m256i step = _mm256_set1_epi32(8);
    __m256i index = _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7);
    for (; d + 8 <= D; d += 8) { /* 8 at a time: compare, then move the indices left */
        const int on = _mm256_movemask_ps(
            _mm256_cmp_ps(_mm256_loadu_ps(x + d), _mm256_setzero_ps(), _CMP_NEQ_UQ));
        const __m256i order = _mm256_cvtepu8_epi32(_mm_cvtsi64_si128((long long)left_pack[on]));
        _mm256_storeu_si256((__m256i *)(rows + m), _mm256_permutevar8x32_epi32(index, order));
        m += __builtin_popcount(on);
        index = _mm256_add_epi32(index, step);
    }
#endif
    for (; d < D; d++) {
        rows[m] = (int32_t)d;
        m += x[d] != 0.0f; /* branch-free: the pattern of zeros is random */
    }
    return m;
}

/*
 * out[c] = sum_d x[d] w[d, c] over the m rows listed, for w [D, C] input-major:
 * row by row, so the weights stream through once in memory order.
 */
static void input_major_product(const float *x, const int32_t *rows, i64 m, const float *w,
                                i64 C, float *restrict out)
{
    for (i64 c = 0; c < C; c++) out[c] = 0.0f;
    for (i64 r = 0; r < m; r++) {
        const float xd = x[rows[r]];
        const float *restrict row = w + rows[r] * C;
        for (i64 c = 0; c < C; c++) out[c] += xd * row[c];
    }
}

/*
 * input_major_product for two inputs at once (an agent's q_cur and q_prev):
 * the same sums in the same order, as two independent chains of additions
 * that the CPU overlaps.
 */
static void two_sparse_products(const float *xa, const int32_t *ra, i64 ma, const float *xb,
                                const int32_t *rb, i64 mb, const float *w, i64 C,
                                float *restrict qa, float *restrict qb)
{
#ifdef __AVX512F__
    if (C <= 16) {
        const __mmask16 lanes = (__mmask16)((1u << C) - 1u);
        __m512 acc_a = _mm512_setzero_ps(), acc_b = _mm512_setzero_ps();
        const i64 m = ma < mb ? ma : mb;
        for (i64 r = 0; r < m; r++) {
            const __m512 row_a = _mm512_maskz_loadu_ps(lanes, w + ra[r] * C);
            const __m512 row_b = _mm512_maskz_loadu_ps(lanes, w + rb[r] * C);
            acc_a = _mm512_add_ps(acc_a, _mm512_mul_ps(_mm512_set1_ps(xa[ra[r]]), row_a));
            acc_b = _mm512_add_ps(acc_b, _mm512_mul_ps(_mm512_set1_ps(xb[rb[r]]), row_b));
        }
        for (i64 r = m; r < ma; r++) {
            const __m512 row = _mm512_maskz_loadu_ps(lanes, w + ra[r] * C);
            acc_a = _mm512_add_ps(acc_a, _mm512_mul_ps(_mm512_set1_ps(xa[ra[r]]), row));
        }
        for (i64 r = m; r < mb; r++) {
            const __m512 row = _mm512_maskz_loadu_ps(lanes, w + rb[r] * C);
            acc_b = _mm512_add_ps(acc_b, _mm512_mul_ps(_mm512_set1_ps(xb[rb[r]]), row));
        }
        _mm512_mask_storeu_ps(qa, lanes, acc_a);
        _mm512_mask_storeu_ps(qb, lanes, acc_b);
        return;
    }
#elif defined(__AVX2__)
    if (C <= 16) { /* the same, each row in two masked 8-lane vectors */
        const __m256i lo = first_lanes(C), hi = first_lanes(C - 8);
        __m256 a_lo = _mm256_setzero_ps(), a_hi = _mm256_setzero_ps();
        __m256 b_lo = _mm256_setzero_ps(), b_hi = _mm256_setzero_ps();
        const i64 m = ma < mb ? ma : mb;
        for (i64 r = 0; r < m; r++) { /* (the two chains interleaved, then the longer's rest) */
            add_row(&a_lo, &a_hi, xa[ra[r]], w + ra[r] * C, lo, hi);
            add_row(&b_lo, &b_hi, xb[rb[r]], w + rb[r] * C, lo, hi);
        }
        for (i64 r = m; r < ma; r++) add_row(&a_lo, &a_hi, xa[ra[r]], w + ra[r] * C, lo, hi);
        for (i64 r = m; r < mb; r++) add_row(&b_lo, &b_hi, xb[rb[r]], w + rb[r] * C, lo, hi);
        _mm256_maskstore_ps(qa, lo, a_lo);
        _mm256_maskstore_ps(qa + 8, hi, a_hi);
        _mm256_maskstore_ps(qb, lo, b_lo);
        _mm256_maskstore_ps(qb + 8, hi, b_hi);
        return;
    }
#endif
    input_major_product(xa, ra, ma, w, C, qa);
    input_major_product(xb, rb, mb, w, C, qb);
}

/*
 * q_cur = x_cur . w and q_prev = x_prev . w [C] in one pass over w [D, C],
 * each column's sum in row order. Two rows at a time: two streams of loads
 * keep more of the memory system busy than one (the sums are unchanged:
 * (q + x_d w_d) + x_{d+1} w_{d+1}, as row after row).
 */
static void two_products(const float *x_cur, const float *x_prev, const float *w, i64 D, i64 C,
                         float *restrict q_cur, float *restrict q_prev)
{
    for (i64 c = 0; c < C; c++) q_cur[c] = q_prev[c] = 0.0f;
    i64 d = 0;
    for (; d + 2 <= D; d += 2) {
        const float xc0 = x_cur[d], xp0 = x_prev[d], xc1 = x_cur[d + 1], xp1 = x_prev[d + 1];
        const float *restrict r0 = w + d * C, *restrict r1 = r0 + C;
        for (i64 c = 0; c < C; c++) {
            q_cur[c] = (q_cur[c] + xc0 * r0[c]) + xc1 * r1[c];
            q_prev[c] = (q_prev[c] + xp0 * r0[c]) + xp1 * r1[c];
        }
    }
    for (; d < D; d++) {
        const float xc = x_cur[d], xp = x_prev[d];
        const float *restrict row = w + d * C;
        for (i64 c = 0; c < C; c++) {
            q_cur[c] += xc * row[c];
            q_prev[c] += xp * row[c];
        }
    }
}

/*
 * The loop below (qlambda_act) for binary units with one draw each, 16 units
 * at a time in AVX-512 registers, 8 in AVX2 ones: the same comparisons and
 * the same arithmetic, lane by lane (strict > for the first maximum;
 * exploring where z < eps, then action 1 iff z / max(eps, 1e-30) * 2 >= 1).
 * Returns how many units it did (a multiple of the width; the loop does the
 * rest).
 */
static i64 select_binary(i64 n, const float *q, const float *qp, const float *noise,
                         const float *eps, i64 *a_prev, i64 *action, float *q_max,
                         uint8_t *greedy_cur, float *q_sa_prev)
{
#if defined(__AVX512F__) && defined(__AVX512BW__) && defined(__AVX512VL__)
    const __m512i even = _mm512_setr_epi32(0, 2, 4, 6, 8, 10, 12, 14, 16, 18, 20, 22, 24, 26, 28,
                                           30);
    const __m512i odd = _mm512_add_epi32(even, _mm512_set1_epi32(1));
    const __m512 tiny = _mm512_set1_ps(1e-30f), two = _mm512_set1_ps(2.0f);
    const __m512 one = _mm512_set1_ps(1.0f);
    const __m512i ones = _mm512_set1_epi64(1);
    i64 u = 0;
    for (; u + 16 <= n; u += 16) {
        const __m512 lo = _mm512_loadu_ps(q + 2 * u), hi = _mm512_loadu_ps(q + 2 * u + 16);
        const __m512 q0 = _mm512_permutex2var_ps(lo, even, hi);
        const __m512 q1 = _mm512_permutex2var_ps(lo, odd, hi);
        const __mmask16 better = _mm512_cmp_ps_mask(q1, q0, _CMP_GT_OQ);
        const __m512 best = _mm512_mask_blend_ps(better, q0, q1);
        const __m512 e = _mm512_loadu_ps(eps + u), z = _mm512_loadu_ps(noise + u);
        const __mmask16 explore = _mm512_cmp_ps_mask(z, e, _CMP_LT_OQ);
        const __m512 floor_e = _mm512_mask_blend_ps(_mm512_cmp_ps_mask(e, tiny, _CMP_LT_OQ), e, tiny);
        const __m512 r = _mm512_mul_ps(_mm512_div_ps(z, floor_e), two);
        const __mmask16 random1 = _mm512_cmp_ps_mask(r, one, _CMP_NLT_UQ); /* !(r < 1) */
        const __mmask16 chosen = (explore & random1) | (~explore & better);
        /* the previous actions, as a mask, and moved to a_prev */
        const __m512i p0 = _mm512_loadu_si512(action + u), p1 = _mm512_loadu_si512(action + u + 8);
        _mm512_storeu_si512(a_prev + u, p0);
        _mm512_storeu_si512(a_prev + u + 8, p1);
        const __mmask16 before = (__mmask16)(_mm512_test_epi64_mask(p0, p0) |
                                             (_mm512_test_epi64_mask(p1, p1) << 8));
        _mm512_storeu_si512(action + u, _mm512_maskz_mov_epi64((__mmask8)chosen, ones));
        _mm512_storeu_si512(action + u + 8, _mm512_maskz_mov_epi64((__mmask8)(chosen >> 8), ones));
        _mm512_storeu_ps(q_max + u, best);
        const __m512 taken = _mm512_mask_blend_ps(chosen, q0, q1);
        const __mmask16 greedy = _mm512_cmp_ps_mask(taken, best, _CMP_GE_OQ);
        _mm_storeu_si128((__m128i *)(greedy_cur + u), _mm_maskz_set1_epi8(greedy, 1));
        const __m512 plo = _mm512_loadu_ps(qp + 2 * u), phi = _mm512_loadu_ps(qp + 2 * u + 16);
        const __m512 p_0 = _mm512_permutex2var_ps(plo, even, phi);
        const __m512 p_1 = _mm512_permutex2var_ps(plo, odd, phi);
        _mm512_storeu_ps(q_sa_prev + u, _mm512_mask_blend_ps(before, p_0, p_1));
    }
    return u;
#elif defined(__AVX2__)
    /* 8 units at a time; a comparison's result is a lane of all ones or zeros */
    const __m256 tiny = _mm256_set1_ps(1e-30f), two = _mm256_set1_ps(2.0f);
    const __m256 one = _mm256_set1_ps(1.0f);
    const __m256i low_dwords = _mm256_setr_epi32(0, 2, 4, 6, 0, 2, 4, 6);
    const __m256i bit = _mm256_set1_epi32(1);
    i64 u = 0;
    for (; u + 8 <= n; u += 8) {
        __m256 q0, q1;
        deinterleave(q + 2 * u, &q0, &q1);
        const __m256 better = _mm256_cmp_ps(q1, q0, _CMP_GT_OQ);
        const __m256 best = _mm256_blendv_ps(q0, q1, better);
        const __m256 e = _mm256_loadu_ps(eps + u), z = _mm256_loadu_ps(noise + u);
        const __m256 explore = _mm256_cmp_ps(z, e, _CMP_LT_OQ);
        const __m256 floor_e = _mm256_blendv_ps(e, tiny, _mm256_cmp_ps(e, tiny, _CMP_LT_OQ));
        const __m256 r = _mm256_mul_ps(_mm256_div_ps(z, floor_e), two);
        const __m256 random1 = _mm256_cmp_ps(r, one, _CMP_NLT_UQ); /* !(r < 1) */
        const __m256 chosen = _mm256_or_ps(_mm256_and_ps(explore, random1),
                                           _mm256_andnot_ps(explore, better));
        /* the previous actions (int64), moved to a_prev, as a lane mask "was 1" */
        const __m256i p0 = _mm256_loadu_si256((const __m256i *)(action + u));
        const __m256i p1 = _mm256_loadu_si256((const __m256i *)(action + u + 4));
        _mm256_storeu_si256((__m256i *)(a_prev + u), p0);
        _mm256_storeu_si256((__m256i *)(a_prev + u + 4), p1);
        const __m256i zero = _mm256_setzero_si256();
        const __m256i nz0 = _mm256_permutevar8x32_epi32(_mm256_cmpeq_epi64(p0, zero), low_dwords);
        const __m256i nz1 = _mm256_permutevar8x32_epi32(_mm256_cmpeq_epi64(p1, zero), low_dwords);
        const __m256 before = _mm256_castsi256_ps(  /* lanes 0-3 from p0, 4-7 from p1, negated */
            _mm256_xor_si256(_mm256_blend_epi32(nz0, nz1, 0xF0), _mm256_set1_epi32(-1)));
        /* the new actions: 0 or 1 as int64 */
        const __m256i chosen01 = _mm256_and_si256(_mm256_castps_si256(chosen), bit);
        _mm256_storeu_si256((__m256i *)(action + u),
                            _mm256_cvtepi32_epi64(_mm256_castsi256_si128(chosen01)));
        _mm256_storeu_si256((__m256i *)(action + u + 4),
                            _mm256_cvtepi32_epi64(_mm256_extracti128_si256(chosen01, 1)));
        _mm256_storeu_ps(q_max + u, best);
        const __m256 taken = _mm256_blendv_ps(q0, q1, chosen);
        const __m256i greedy = _mm256_and_si256(
            _mm256_castps_si256(_mm256_cmp_ps(taken, best, _CMP_GE_OQ)), bit);
        const __m128i greedy16 = _mm_packs_epi32(_mm256_castsi256_si128(greedy),
                                                 _mm256_extracti128_si256(greedy, 1));
        _mm_storel_epi64((__m128i *)(greedy_cur + u), _mm_packs_epi16(greedy16, greedy16));
        __m256 p_0, p_1;
        deinterleave(qp + 2 * u, &p_0, &p_1);
        _mm256_storeu_ps(q_sa_prev + u, _mm256_blendv_ps(p_0, p_1, before));
    }
    return u;
#else
    (void)n, (void)q, (void)qp, (void)noise, (void)eps, (void)a_prev, (void)action;
    (void)q_max, (void)greedy_cur, (void)q_sa_prev;
    return 0;
#endif
}

void qlambda_act(const void *args, const call_t *call, i64 b0, i64 b1)
{
    (void)call;
    const qlambda_t *g = args;
    const i64 D = g->D, n = g->n, A = g->A, C = n * A, k = g->k;
    float *qp = malloc(sizeof(float) * C);
    int32_t *rows = malloc(sizeof(int32_t) * (2 * D + 8));
    for (i64 b = b0; b < b1; b++) {
        float *xp = g->x_prev + b * D, *xc = g->x_cur + b * D;
        read_inputs(&g->in, xp, xc, D, b);
        const float *w = g->weight + b * D * C;
        float *qc = g->q_cur + b * C;
        if (n > 1) {
            two_products(xc, xp, w, D, C, qc, qp);
        } else { /* one unit over many (binary) inputs: over the nonzero rows */
            const i64 mc = nonzero_rows(xc, D, rows), mp = nonzero_rows(xp, D, rows + D);
            two_sparse_products(xc, rows, mc, xp, rows + D, mp, w, C, qc, qp);
        }
        const float *restrict eps = g->epsilon + b * n;
        const float *restrict noise = g->noise + b * n * k;
        i64 *restrict a_prev = g->a_prev + b * n, *restrict action = g->a_cur + b * n;
        float *restrict q_max = g->q_max + b * n, *restrict q_sa_prev = g->q_sa_prev + b * n;
        uint8_t *restrict greedy_cur = g->greedy_cur + b * n;
        i64 u = 0;
        if (A == 2 && k == 1 && !g->tie_random) /* binary units, one draw each (the features) */
            u = select_binary(n, qc, qp, noise, eps, a_prev, action, q_max, greedy_cur, q_sa_prev);
        for (; u < n; u++) {
            a_prev[u] = action[u];
            const float *q = qc + u * A;
            const float *z = noise + u * k;
            /* branch-free (which action is greedy is a coin flip for the
             * predictor): strict >, so the first maximum, as torch.max */
            float best = q[0];
            i64 greedy = 0;
            for (i64 a = 1; a < A; a++) {
                const int better = q[a] > best;
                best = better ? q[a] : best;
                greedy = better ? a : greedy;
            }
            if (g->tie_random) { /* argmax of the tie-breaking draws over the tied actions */
                float rank = -INFINITY;
                for (i64 a = 0; a < A; a++) {
                    const float r = (q[a] == best) ? z[1 + a] : -1.0f;
                    const int better = r > rank;
                    rank = better ? r : rank;
                    greedy = better ? a : greedy;
                }
            }
            i64 chosen = greedy;
            if (z[0] < eps[u]) { /* explore (rare: a predictable branch); the same
                                    draw, rescaled, picks the action uniformly */
                const float r = z[0] / (eps[u] < 1e-30f ? 1e-30f : eps[u]) * (float)A;
                chosen = r < (float)(A - 1) ? (i64)r : A - 1;
            }
            action[u] = chosen;
            q_max[u] = best;
            greedy_cur[u] = q[chosen] >= best;
            q_sa_prev[u] = qp[u * A + a_prev[u]];
        }
    }
    free(rows);
    free(qp);
}

/* The per-unit TD errors, step sizes and trace decays of one replica. (A
 * separate function: GCC trusts `restrict` on parameters, so this loop vectorises.) */
static void unit_factors(i64 n, float r, float not_done, float keep, float norm, float learns,
                         const float *restrict alpha, const float *restrict gamma,
                         const float *restrict lam, const float *restrict q_sa_prev,
                         const float *restrict target, const float *restrict cut,
                         float *restrict delta, float *restrict step, float *restrict decay)
{
    for (i64 u = 0; u < n; u++) {
        const float d = (r + gamma[u] * not_done * target[u]) - q_sa_prev[u];
        delta[u] = d;
        step[u] = alpha[u] / norm * learns * d;
        decay[u] = gamma[u] * lam[u] * keep * cut[u];
    }
}

/*
 * One input row of the update, entry by entry (taken-action indicators t,
 * step sizes s and trace decays dc per column): trace += xd t (accumulating);
 * weight += s trace; trace *= dc. (A function of its own, as the two below:
 * GCC trusts `restrict` on parameters, so the loop vectorises without
 * run-time checks of overlap.)
 */
static void update_row(i64 C, float xd, const float *restrict t, const float *restrict s,
                       const float *restrict dc, float *restrict w, float *restrict z)
{
    for (i64 c = 0; c < C; c++) {
        const float e = z[c] + xd * t[c];
        w[c] += e * s[c];
        z[c] = e * dc[c];
    }
}

/* The row update after a replacing trace's reset: weight += s trace; trace *= dc. */
static void decay_row(i64 C, const float *restrict s, const float *restrict dc, float *restrict w,
                      float *restrict z)
{
    for (i64 c = 0; c < C; c++) {
        w[c] += z[c] * s[c];
        z[c] *= dc[c];
    }
}

/* decay_row for one step size and decay (a lone unit): weight += s trace; trace *= dc. */
static void decay_all(i64 count, float s, float dc, float *restrict w, float *restrict z)
{
    for (i64 j = 0; j < count; j++) {
        w[j] += z[j] * s;
        z[j] *= dc;
    }
}

/*
 * The per-unit factors of the update spread over the columns [n * A]: the
 * taken-action indicator (times the credit gate), the step size, the decay.
 * Without a branch or a float conversion per column: which action a unit
 * took is a coin flip for the branch predictor, and a conversion per column
 * makes one long chain of dependent instructions; either costs as much as
 * the whole update of the paper's features.
 */
static void per_column(i64 n, i64 A, const i64 *restrict a, const uint8_t *restrict active,
                       const float *restrict step_u, const float *restrict decay_u,
                       float *restrict taken, float *restrict step, float *restrict decay)
{
    for (i64 c = 0; c < n * A; c++) taken[c] = 0.0f;
    for (i64 u = 0; u < n; u++) /* (an action out of range, which act never makes, takes none) */
        if ((uint64_t)a[u] < (uint64_t)A) taken[u * A + a[u]] = active ? (float)active[u] : 1.0f;
    if (A == 2) { /* (pairs: a loop the compiler vectorises) */
        for (i64 u = 0; u < n; u++) {
            step[2 * u] = step[2 * u + 1] = step_u[u];
            decay[2 * u] = decay[2 * u + 1] = decay_u[u];
        }
        return;
    }
    for (i64 u = 0; u < n; u++)
        for (i64 k = 0; k < A; k++) {
            step[u * A + k] = step_u[u];
            decay[u * A + k] = decay_u[u];
        }
}

/*
 * The update of one replica, for per-unit step sizes `step` and trace decays
 * `decay` [n]:
 *   traces of the taken action += x (accumulating) or = x where x != 0 (replacing);
 *   weight += step * trace;   trace *= decay.
 * x [D] is the input the actions a [n] were taken at; active [n] or NULL.
 * scratch: 3 * n * A floats.
 */
static void update(i64 D, i64 n, i64 A, const float *x, const i64 *a, const uint8_t *active,
                   const float *step_u, const float *decay_u, int replacing, float *w, float *z,
                   float *scratch)
{
    const i64 C = n * A;
    if (n == 1) {
        /* one unit (an agent): the trace increment touches one column and the
         * step and decay are scalars; rows in blocks that stay in L1 between
         * the increment and the update, so the traces stream from memory once */
        const float on = active ? (float)active[0] : 1.0f;
        const float s = step_u[0], dc = decay_u[0];
        const i64 rows = 64;
        for (i64 d0 = 0; d0 < D; d0 += rows) {
            const i64 d1 = d0 + rows < D ? d0 + rows : D;
            for (i64 d = d0; d < d1; d++) {
                float *zd = z + d * C;
                if (!replacing)
                    zd[a[0]] += x[d] * on;
                else if (x[d] != 0.0f && on != 0.0f)
                    for (i64 c = 0; c < C; c++) zd[c] = (c == a[0] ? on : 0.0f) * x[d];
            }
            decay_all((d1 - d0) * C, s, dc, w + d0 * C, z + d0 * C);
        }
        return;
    }
    float *taken = scratch, *step = scratch + C, *decay = scratch + 2 * C;
    per_column(n, A, a, active, step_u, decay_u, taken, step, decay);
    for (i64 d = 0; d < D; d++) {
        const float xd = x[d];
        float *wr = w + d * C, *zr = z + d * C;
        if (!replacing) { /* one pass: the trace's increment, then its use, per entry */
            update_row(C, xd, taken, step, decay, wr, zr);
            continue;
        }
        if (xd != 0.0f) {
            for (i64 u = 0; u < n; u++) {
                if (active && !active[u]) continue;
                for (i64 k = 0; k < A; k++) zr[u * A + k] = taken[u * A + k] * xd;
            }
        }
        decay_row(C, step, decay, wr, zr);
    }
}

/*
 * learn, per replica b (coagents.units.q_lambda.QLambda.learn):
 *   delta = r + gamma (1 - terminated) target - q_sa_prev,
 *       target = q_max_cur (Watkins) or q_cur[a_cur] (Sarsa), or, for a
 *       truncated replica, final[b] (the same target at the final
 *       observation of its episode, computed by QLambda.act_final);
 *   step = alpha [/ |x|^2] [* mask] * delta;
 *   decay = gamma lambda (1 - terminated) (1 - truncated)
 *           [* greedy_cur (Watkins: cut after exploring)];
 * then the update at x_prev for the actions a_prev.
 */
void qlambda_learn(const void *args, const call_t *call, i64 b0, i64 b1)
{
    const qlambda_t *g = args;
    const i64 D = g->D, n = g->n, A = g->A, C = n * A;
    /* the per-unit loop is branch-free so that it vectorises: an absent mask
     * or cut multiplies by 1 and no normalisation divides by 1, both exact */
    float *scratch = malloc(sizeof(float) * (4 * n + 3 * C));
    float *target = scratch, *cut = scratch + n, *step = scratch + 2 * n, *decay = scratch + 3 * n;
    for (i64 b = b0; b < b1; b++) {
        const i64 o = b * n;
        const float *x = g->x_prev + b * D;
        const float not_done = call->terminated[b] ? 0.0f : 1.0f, r = call->reward[b];
        const int cut_here = call->truncated && call->truncated[b]; /* bootstrap at s_final */
        const float keep = cut_here ? 0.0f : not_done;
        float learns = call->mask ? (float)call->mask[b] : 1.0f;
        float norm = 1.0f;
        if (g->normalize) {
            const float ss = dot(x, x, D);
            norm = ss < 1e-12f ? 1e-12f : ss;
            if (!(ss > 0.0f)) learns *= 0.0f; /* an all-zero input: no step (_step_size) */
        }
        if (g->sarsa) {
            for (i64 u = 0; u < n; u++) {
                target[u] = g->q_cur[(o + u) * A + g->a_cur[o + u]];
                cut[u] = 1.0f;
            }
        } else { /* (vectorised) */
            const float *restrict q_max = g->q_max + o;
            const uint8_t *restrict greedy = g->greedy_cur + o;
            for (i64 u = 0; u < n; u++) {
                target[u] = q_max[u];
                cut[u] = (float)greedy[u];
            }
        }
        if (cut_here)
            for (i64 u = 0; u < n; u++) target[u] = g->final[o + u];
        unit_factors(n, r, not_done, keep, norm, learns, g->alpha + o, g->gamma + o, g->lam + o,
                     g->q_sa_prev + o, target, cut, g->delta + o, step, decay);
        update(D, n, A, x, g->a_prev + o, g->active ? g->active + o : NULL, step, decay,
               (int)g->replacing, g->weight + b * D * C, g->trace + b * D * C, scratch + 4 * n);
    }
    free(scratch);
}

const i64 QLAMBDA_SIZE = sizeof(qlambda_t); /* checked against the ctypes mirror */
