/*
 * The plan and the structural ops of a fused network (coagents/native/fused.py):
 * running a plan's ops over the replicas, reading a population's inputs, the
 * uniform draws (coagents.noise), the identity basis (coagents.nodes.BasisNode),
 * the multiplexer and its credit gates (coagents.nodes.Multiplexer).
 */
#include <math.h>
#include <string.h>

#include "kernels.h"

#if defined(__AVX2__)
#include <immintrin.h>
#endif

/* ------------------------------------------------------------------ plan */

typedef struct plan_job {
    const op_t *ops;
    i64 n_ops;
    const call_t *call;
} plan_job_t;

/* Trial by trial, every op: a trial's tensors stay in cache from one op to the next
 * (its act's read of the weights serves its learn's update). */
static void plan_range(const void *args, i64 b0, i64 b1)
{
    const plan_job_t *job = args;
    for (i64 b = b0; b < b1; b++)
        for (i64 i = 0; i < job->n_ops; i++)
            if (job->ops[i].enabled) job->ops[i].fn(job->ops[i].args, job->call, b, b + 1);
}

/* Every (enabled) op for replicas [0, B), in order; `work`: float updates in all. */
void run_plan(const op_t *ops, i64 n_ops, const call_t *call, i64 B, i64 work, int threads)
{
    const plan_job_t job = {ops, n_ops, call};
    parallel(B, work, threads, plan_range, &job);
}

/* Whether any of the bool flags [n] is set: the network's check, at every step,
 * that no replica was truncated, without a torch reduction on the hot path. */
int any_set(const uint8_t *flags, i64 n)
{
    uint8_t any = 0;
    for (i64 i = 0; i < n; i++) any |= flags[i];
    return any != 0;
}

/* ---------------------------------------------------------------- inputs */

/*
 * out = (float)src for int64 src [n]. An int64 within the int32 range
 * converts to the same float through int32, and that loop vectorises (AVX2
 * has no int64-to-float instruction, so the direct loop is scalar); actions
 * and indices always are that small, the direct loop takes any others.
 */
static void long_to_float(const i64 *restrict src, float *restrict out, i64 n)
{
    int small = 1;
    for (i64 j = 0; j < n; j++) small &= (src[j] >= INT32_MIN) & (src[j] <= INT32_MAX);
    if (small)
        for (i64 j = 0; j < n; j++) out[j] = (float)(int32_t)src[j];
    else
        for (i64 j = 0; j < n; j++) out[j] = (float)src[j];
}

void read_inputs(const inputs_t *in, float *x_prev, float *x_cur, i64 D, i64 b)
{
    memcpy(x_prev, x_cur, sizeof(float) * D);
    i64 start = 0;
    for (i64 i = 0; i < in->n; i++) {
        const i64 w = in->width[i];
        float *restrict out = x_cur + start;
        if (in->is_long[i]) {
            long_to_float((const i64 *)*in->src[i] + b * w, out, w);
        } else {
            const float *restrict src = (const float *)*in->src[i] + b * w;
            for (i64 j = 0; j < w; j++) out[j] = src[j];
        }
        start += w;
    }
}

/* ------------------------------------------------------------ uniform draws */

/*
 * out[i] = the (position + i)-th draw of a SplitMix64 stream keyed by `key`,
 * as a float in [0, 1) with 24 random bits (the resolution of torch.rand).
 * Counter-based: any stretch of the stream is computed directly from its
 * position, so a network's draws depend only on (seed, position), not on how
 * they are split into calls or threads; saving the position resumes it.
 */
#if defined(__AVX2__) && !defined(__AVX512DQ__)
/* a * b mod 2^64 in each 64-bit lane (AVX2 multiplies only 32-bit halves) */
static inline __m256i mul64(__m256i a, uint64_t b)
{
    const __m256i b_lo = _mm256_set1_epi64x((long long)(b & 0xffffffffULL));
    const __m256i b_hi = _mm256_set1_epi64x((long long)(b >> 32));
    const __m256i cross = _mm256_add_epi64(_mm256_mul_epu32(_mm256_srli_epi64(a, 32), b_lo),
                                           _mm256_mul_epu32(a, b_hi));
    return _mm256_add_epi64(_mm256_mul_epu32(a, b_lo), _mm256_slli_epi64(cross, 32));
}

/* the finaliser below, then z >> 40, in each 64-bit lane */
static inline __m256i splitmix_bits(__m256i z)
{
    z = mul64(_mm256_xor_si256(z, _mm256_srli_epi64(z, 30)), 0xbf58476d1ce4e5b9ULL);
    z = mul64(_mm256_xor_si256(z, _mm256_srli_epi64(z, 27)), 0x94d049bb133111ebULL);
    z = _mm256_xor_si256(z, _mm256_srli_epi64(z, 31));
    return _mm256_srli_epi64(z, 40);
}
#endif

void uniform_fill(uint64_t key, uint64_t position, i64 count, float *out)
{
    const uint64_t golden = 0x9e3779b97f4a7c15ULL;
    i64 i = 0;
#if defined(__AVX2__) && !defined(__AVX512DQ__)
    /* 8 draws at a time, the same integers and floats (where AVX-512DQ has
     * 64-bit vector multiplies, the loop below is left to the compiler, as
     * before) */
    if (count >= 8) {
        const uint64_t z0 = key + (position + 1) * golden;
        __m256i za = _mm256_setr_epi64x((long long)z0, (long long)(z0 + golden),
                                        (long long)(z0 + 2 * golden), (long long)(z0 + 3 * golden));
        __m256i zb = _mm256_add_epi64(za, _mm256_set1_epi64x((long long)(4 * golden)));
        const __m256i step = _mm256_set1_epi64x((long long)(8 * golden));
        const __m256i low_dwords = _mm256_setr_epi32(0, 2, 4, 6, 0, 2, 4, 6);
        const __m256 scale = _mm256_set1_ps(0x1.0p-24f);
        for (; i + 8 <= count; i += 8) {
            /* 24-bit values: the low dwords of both, in order, convert exactly */
            const __m256i a = _mm256_permutevar8x32_epi32(splitmix_bits(za), low_dwords);
            const __m256i b = _mm256_permutevar8x32_epi32(splitmix_bits(zb), low_dwords);
            const __m256i bits = _mm256_blend_epi32(a, b, 0xF0);
            _mm256_storeu_ps(out + i, _mm256_mul_ps(_mm256_cvtepi32_ps(bits), scale));
            za = _mm256_add_epi64(za, step);
            zb = _mm256_add_epi64(zb, step);
        }
    }
#endif
    for (; i < count; i++) {
        uint64_t z = key + (position + (uint64_t)i + 1) * golden;
        z = (z ^ (z >> 30)) * 0xbf58476d1ce4e5b9ULL;
        z = (z ^ (z >> 27)) * 0x94d049bb133111ebULL;
        z ^= z >> 31;
        out[i] = (float)(z >> 40) * 0x1.0p-24f;
    }
}

/*
 * The draws of a network's act (CoagentNetwork._draws, UniformNoise.draw):
 * node i's [B, per[i]] draws are the stretch of the stream that starts
 * base[i] draws after the call's position, replica-major, so each replica's
 * share is filled on the thread that handles it.
 */
typedef struct noise {
    i64 n;
    float *const *out; /* [n] */
    const i64 *per;    /* [n] draws per replica */
    const i64 *base;   /* [n] */
} noise_t;

void noise_act(const void *args, const call_t *call, i64 b0, i64 b1)
{
    const noise_t *g = args;
    for (i64 i = 0; i < g->n; i++) {
        const i64 per = g->per[i];
        uniform_fill(call->noise_key, call->noise_position + g->base[i] + b0 * per, (b1 - b0) * per,
                     g->out[i] + b0 * per);
    }
}

/* --------------------------------------------------------------- basis */

/* The identity basis, clipped: out = [1,] clamp((x - low) / span, 0, 1) (BasisNode). */
typedef struct basis {
    i64 d, constant;
    const void *const *src; /* float32 [B, d] */
    const float *low, *span; /* [d] */
    float *out;             /* [B, constant + d] */
} basis_t;

void basis_act(const void *args, const call_t *call, i64 b0, i64 b1)
{
    (void)call;
    const basis_t *g = args;
    const i64 d = g->d, m = d + g->constant;
    for (i64 b = b0; b < b1; b++) {
        const float *restrict x = (const float *)*g->src + b * d;
        float *restrict out = g->out + b * m;
        if (g->constant) *out++ = 1.0f;
        for (i64 j = 0; j < d; j++) {
            const float v = (x[j] - g->low[j]) / g->span[j];
            out[j] = v < 0.0f ? 0.0f : (v > 1.0f ? 1.0f : v); /* NaN stays NaN, as clamp_ */
        }
    }
}

/* ---------------------------------------------------------- multiplexer */

/*
 * out[b] = source sel[b]'s output of replica b (Multiplexer.act), for G
 * sources of `width` elements of `size` bytes: one grouped source [B, G,
 * width] (grouped) or G sources [B, width]; the selection is recorded
 * (selection_prev = selection_cur; selection_cur = sel) for the credit gates.
 */
typedef struct mux {
    i64 G, width, size, grouped;
    /* *src[0]: the selector [B] (int64); *src[1]: the grouped source, or
     * *src[1 + g]: source g (pointers to pointers, as inputs_t's) */
    const void *const *const *src;
    i64 *selection_prev, *selection_cur; /* [B] */
    char *out;                           /* [B, width] */
} mux_t;

void mux_act(const void *args, const call_t *call, i64 b0, i64 b1)
{
    (void)call;
    const mux_t *g = args;
    const i64 row = g->width * g->size;
    for (i64 b = b0; b < b1; b++) {
        const i64 s = ((const i64 *)*g->src[0])[b];
        g->selection_prev[b] = g->selection_cur[b];
        g->selection_cur[b] = s;
        const i64 k = s < 0 ? s + g->G : s; /* as torch indexing reads it (the eager code) */
        if ((uint64_t)k >= (uint64_t)g->G) { /* never read outside the sources (the plan */
            memset(g->out + b * row, 0, row); /* raises first for a selector no op made) */
            continue;
        }
        const char *src = g->grouped ? (const char *)*g->src[1] + (b * g->G + k) * row
                                     : (const char *)*g->src[1 + k] + b * row;
        memcpy(g->out + b * row, src, row);
    }
}

/*
 * The credit gates of one learning source of a multiplexer
 * (Multiplexer.source_masks): which of its units were selected at the
 * previous act. Grouped: unit u of replica b is on iff u / per_group ==
 * selection_prev[b]; one of G sources: all its units are on iff
 * selection_prev[b] == index.
 */
typedef struct gate {
    i64 n, grouped, per_group, index;
    const i64 *selection_prev; /* [B] */
    uint8_t *active;           /* [B, n] */
} gate_t;

void gate_learn(const void *args, const call_t *call, i64 b0, i64 b1)
{
    (void)call;
    const gate_t *g = args;
    for (i64 b = b0; b < b1; b++) {
        const i64 s = g->selection_prev[b];
        uint8_t *restrict on = g->active + b * g->n;
        if (g->grouped) /* group by group: units [k per_group, (k + 1) per_group) */
            for (i64 u0 = 0, k = 0; u0 < g->n; u0 += g->per_group, k++)
                memset(on + u0, k == s, g->per_group);
        else
            memset(on, g->index == s, g->n);
    }
}

/* ------------------------------------------------------------ copy-out */

/*
 * The copies a call hands back (fused.py, Plan.act_learn: the action and the
 * TD errors, in tensors of the caller's): array i's row of replica b, row[i]
 * bytes, from src[i] to dst[i] (NULL: not this call). The last op of a plan,
 * so each replica's rows are copied on the thread that has just computed
 * them, from its cache. Where the call has a table and array i a row of it
 * (float32 arrays only), replica b's mean absolute value goes to
 * means[means_row[i] * B + b], copied or not, in float64: the
 * trainer's per-step |TD error| statistic, read here while the row is in
 * cache instead of again by torch after the call (docs/native.md).
 */
typedef struct copy_out {
    i64 n;
    const char *const *src; /* [n] */
    char *const *dst;       /* [n], set per call */
    const i64 *row;         /* [n] bytes per replica */
    double *means;          /* set per call: the table, float64 [rows, B], or NULL */
    const i64 *means_row;   /* [n]: array i's row of the table, or -1 (none) */
    i64 B;
} copy_out_t;

/*
 * The mean |x| of n floats, summed in float64 in eight interleaved partial sums
 * (sum k holds x[k], x[k + 8], ..., then the tail from sum 0 on) combined
 * pairwise: an order the code fixes, so that every build and vector path
 * gives the same bits. (Vectorising the eight sums keeps each one's order.)
 */
static double mean_abs(const float *restrict x, i64 n)
{
    double acc[8] = {0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0};
    i64 j = 0;
    for (; j + 8 <= n; j += 8)
        for (int k = 0; k < 8; k++) acc[k] += fabs((double)x[j + k]);
    for (int k = 0; j < n; j++, k++) acc[k] += fabs((double)x[j]);
    const double s =
        ((acc[0] + acc[1]) + (acc[2] + acc[3])) + ((acc[4] + acc[5]) + (acc[6] + acc[7]));
    return s / (double)n;
}

void copy_out(const void *args, const call_t *call, i64 b0, i64 b1)
{
    (void)call;
    const copy_out_t *g = args;
    for (i64 i = 0; i < g->n; i++) {
        const i64 row = g->row[i];
        if (g->dst[i]) memcpy(g->dst[i] + b0 * row, g->src[i] + b0 * row, (b1 - b0) * row);
        if (!g->means || g->means_row[i] < 0) continue;
        double *const means = g->means + g->means_row[i] * g->B;
        const i64 count = row / (i64)sizeof(float);
        for (i64 b = b0; b < b1; b++)
            means[b] = mean_abs((const float *)(g->src[i] + b * row), count);
    }
}

/* ----------------------------------------------------------- reference */

/*
 * One pass over arrays as a learning step makes over its weights and traces:
 * every float of w and z read and written once (w += c z; z *= d, with c = 0
 * and d = 1, which leave them as they are), replicas split between threads
 * as a plan splits them. The benchmark's memory-traffic bound.
 */
typedef struct stream {
    i64 n_arrays;
    float *const *w, *const *z; /* [n_arrays], each [B, per[i]] */
    const i64 *per;
    float c, d;
} stream_t;

static void stream_range(const void *args, i64 b0, i64 b1)
{
    const stream_t *g = args;
    for (i64 i = 0; i < g->n_arrays; i++) {
        const i64 per = g->per[i];
        float *restrict w = g->w[i] + b0 * per, *restrict z = g->z[i] + b0 * per;
        const float c = g->c, d = g->d;
        for (i64 j = 0; j < (b1 - b0) * per; j++) {
            w[j] += c * z[j];
            z[j] *= d;
        }
    }
}

void stream_pass(const stream_t *args, i64 B, i64 work, int threads)
{
    parallel(B, work, threads, stream_range, args);
}

/* ------------------------------------------------------------- layouts */

typedef struct qlambda qlambda_t;
typedef struct critic critic_t;
typedef struct bernoulli bernoulli_t;
extern const i64 QLAMBDA_SIZE, CRITIC_SIZE, BERNOULLI_SIZE;

/* The vector paths this build of the kernels runs (qlambda.c, the noise), for the benchmark. */
const char *vector_paths(void)
{
#if defined(__AVX512F__)
    return "avx512";
#elif defined(__AVX2__)
    return "avx2";
#else
    return "plain";
#endif
}

/* sizeof of each argument struct, checked against the ctypes mirrors at load */
i64 struct_size(const char *name)
{
    if (!strcmp(name, "call")) return sizeof(call_t);
    if (!strcmp(name, "op")) return sizeof(op_t);
    if (!strcmp(name, "inputs")) return sizeof(inputs_t);
    if (!strcmp(name, "noise")) return sizeof(noise_t);
    if (!strcmp(name, "basis")) return sizeof(basis_t);
    if (!strcmp(name, "mux")) return sizeof(mux_t);
    if (!strcmp(name, "gate")) return sizeof(gate_t);
    if (!strcmp(name, "stream")) return sizeof(stream_t);
    if (!strcmp(name, "copy_out")) return sizeof(copy_out_t);
    if (!strcmp(name, "qlambda")) return QLAMBDA_SIZE;
    if (!strcmp(name, "critic")) return CRITIC_SIZE;
    if (!strcmp(name, "bernoulli")) return BERNOULLI_SIZE;
    return -1;
}
