/*
 * Fused CPU kernels for the per-step work of unit populations (float32).
 *
 * Each function does, in one pass over a population's weights and traces,
 * what the eager torch code of the matching unit does in many small tensor
 * operations (the rules and their docs are in the modules of coagents/units;
 * docs/native.md says how the two paths differ). The elementwise updates
 * follow the eager code operation by operation; dot products are summed in
 * another order and the sigmoid uses exp_approx, so results agree to float
 * rounding, not bit for bit.
 *
 * Layouts (all arrays contiguous, replica-major):
 *   Q(lambda):   weight, trace [B, D, n * A] (input-major), per-unit [B, n]
 *   TD critic:   weight, trace [B, D], per-replica [B]
 *   Bernoulli:   weight, trace [B, n, D], per-unit [B, n]
 * Flags and masks are uint8 (torch.bool); actions int64 (torch.long).
 * Optional arrays are NULL when absent.
 *
 * Threading: the large kernels take the number of threads to use and split
 * the replicas between them (see parallel() below). Replicas never share
 * memory and each is handled whole by one thread, so the split does not
 * change any result.
 */
#include <math.h>
#include <stdint.h>
#include <stdlib.h>
#ifdef _OPENMP
#include <omp.h>
#endif
#if defined(__SSE__) || defined(__x86_64__)
#include <xmmintrin.h>
#endif
#ifdef __AVX512F__
#include <immintrin.h>
#endif

/*
 * Subnormal floats: traces decay geometrically (by gamma * lambda each step,
 * lambda as small as 0) and soon reach the subnormal range below 1e-38, where
 * x86 arithmetic is ~100x slower. The kernels flush subnormals to zero (the
 * MXCSR FTZ and DAZ bits, set per thread for the duration of a kernel); the
 * values lost are below 1.2e-38.
 */
typedef unsigned int fp_mode;

static fp_mode flush_subnormals(void)
{
#if defined(__SSE__) || defined(__x86_64__)
    const unsigned int saved = _mm_getcsr();
    _mm_setcsr(saved | 0x8040); /* FTZ (bit 15) | DAZ (bit 6) */
    return saved;
#else
    return 0;
#endif
}

static void restore_fp_mode(fp_mode saved)
{
#if defined(__SSE__) || defined(__x86_64__)
    _mm_setcsr(saved);
#else
    (void)saved;
#endif
}

typedef int64_t i64;

/* ----------------------------------------------------------------- helpers */

/*
 * Sums of products in LANES interleaved partial sums, added up at the end: a
 * float sum in one running total is a chain of dependent additions that the
 * compiler may not reorder (it would change the rounding), so it cannot use
 * vector instructions. The order is fixed, so results are deterministic.
 */
#define LANES 16

static float dot(const float *restrict a, const float *restrict b, i64 n)
{
    float part[LANES] = {0.0f};
    i64 i = 0;
    for (; i + LANES <= n; i += LANES)
        for (int l = 0; l < LANES; l++) part[l] += a[i + l] * b[i + l];
    for (int l = 0; i < n; i++, l++) part[l] += a[i] * b[i];
    float sum = 0.0f;
    for (int l = 0; l < LANES; l++) sum += part[l];
    return sum;
}

/*
 * exp(x) for float, written so that loops over it vectorise (libm's expf is
 * a scalar call): x = n ln2 + r with |r| <= ln2 / 2, e^r by its degree-6
 * Taylor polynomial (Horner), times 2^n through the exponent bits.
 * Relative error below 3e-7 (about 2 float ulps) for |x| <= 87; inputs are
 * clamped to [-87, 87], where float e^x is finite and normal.
 */
static inline float exp_approx(float x)
{
    x = x < -87.0f ? -87.0f : (x > 87.0f ? 87.0f : x);
    /* n = round(x / ln2): adding and subtracting 1.5 * 2^23 rounds to an integer */
    const float n = (x * 1.44269504088896341f + 12582912.0f) - 12582912.0f;
    const float r = (x - n * 0.693145751953125f) - n * 1.428606765330187045e-06f;
    float p = 1.0f / 720.0f;
    p = p * r + 1.0f / 120.0f;
    p = p * r + 1.0f / 24.0f;
    p = p * r + 1.0f / 6.0f;
    p = p * r + 0.5f;
    p = p * r + 1.0f;
    p = p * r + 1.0f;
    union {
        float f;
        int32_t i;
    } scale = {.i = ((int32_t)n + 127) << 23};
    return p * scale.f;
}

static inline float sigmoid(float logit) { return 1.0f / (1.0f + exp_approx(-logit)); }

/* ---------------------------------------------------------------- threads */

/* below this many float updates a call runs on the calling thread alone */
#define PARALLEL_MIN_WORK 65536

typedef void (*range_fn)(const void *args, i64 b0, i64 b1);

/*
 * Run fn over replicas [0, n) on up to `threads` OpenMP threads. The library
 * is linked with -fopenmp; loaded after torch, it binds to the libgomp that
 * torch already loaded (same soname), so both share one thread team instead
 * of competing for the cores. Built without OpenMP it runs serially.
 */
static void parallel(i64 n, i64 work, int threads, range_fn fn, const void *args)
{
    if (threads > n) threads = (int)n;
    if (threads <= 1 || work < PARALLEL_MIN_WORK) {
        const fp_mode saved = flush_subnormals();
        fn(args, 0, n);
        restore_fp_mode(saved);
        return;
    }
#ifdef _OPENMP
#pragma omp parallel num_threads(threads)
    {
        const i64 t = omp_get_thread_num(), T = omp_get_num_threads();
        const fp_mode saved = flush_subnormals();
        fn(args, n * t / T, n * (t + 1) / T);
        restore_fp_mode(saved);
    }
#else
    const fp_mode saved = flush_subnormals();
    fn(args, 0, n);
    restore_fp_mode(saved);
#endif
}

/* ---------------------------------------------------------------- Q(lambda) */

/*
 * A Q(lambda) step is split in two so that the weights and traces are
 * streamed through memory once per step instead of twice:
 *
 *   qlambda_learn  computes the TD errors and each unit's step size and trace
 *                  decay (no pass over the weights): the *pending* update;
 *   qlambda_step   applies a pending update to one replica's weights and
 *                  traces and, while they are still in cache, evaluates the
 *                  action values for the next act and selects the actions.
 *
 * The Python side (QLambda) applies a pending update before anything else
 * reads the weights or traces, so the split is invisible to users.
 */

/* The indices of the nonzero entries of x [D] (binary feature inputs are half zero). */
static i64 nonzero_rows(const float *x, i64 D, i64 *rows)
{
    i64 m = 0;
    for (i64 d = 0; d < D; d++) {
        rows[m] = d;
        m += x[d] != 0.0f; /* branch-free: the pattern of zeros is random */
    }
    return m;
}

/*
 * out[c] = sum_d x[d] w[d, c] over the m rows listed, for w [D, C] input-major:
 * row by row, so the weights stream through once in memory order.
 */
static void input_major_product(const float *x, const i64 *rows, i64 m, const float *w, i64 C,
                                float *restrict out)
{
#ifdef __AVX512F__
    if (C <= 16) { /* a short row (an agent's actions) is one masked vector: the same
                      sums in the same order, without a loop over the columns */
        const __mmask16 lanes = (__mmask16)((1u << C) - 1u);
        __m512 acc = _mm512_setzero_ps();
        for (i64 r = 0; r < m; r++) {
            const __m512 row = _mm512_maskz_loadu_ps(lanes, w + rows[r] * C);
            acc = _mm512_add_ps(acc, _mm512_mul_ps(_mm512_set1_ps(x[rows[r]]), row));
        }
        _mm512_mask_storeu_ps(out, lanes, acc);
        return;
    }
#endif
    for (i64 c = 0; c < C; c++) out[c] = 0.0f;
    for (i64 r = 0; r < m; r++) {
        const float xd = x[rows[r]];
        const float *restrict row = w + rows[r] * C;
        for (i64 c = 0; c < C; c++) out[c] += xd * row[c];
    }
}

/*
 * The update of one replica (coagents.units.q_lambda.QLambda.learn), for
 * per-unit step sizes `step` (alpha [/ |x|^2] [* mask] * delta) and trace
 * decays `decay` (gamma lambda (1 - done) [* greedy]) [n]:
 *   traces of the taken action += x (accumulating) or = x where x != 0 (replacing);
 *   weight += step * trace;   trace *= decay.
 * x [D] is the input the actions a [n] were taken at; active [n] or NULL.
 * If q_cur != NULL (and n > 1), also q_cur = x_cur . w and q_prev = x_prev . w
 * [n * A] under the new weights, accumulated while each row is in registers.
 * scratch: 3 * n * A floats.
 */
static void qlambda_update(i64 D, i64 n, i64 A, const float *x, const i64 *a,
                           const uint8_t *active, const float *step_u, const float *decay_u,
                           int replacing, float *w, float *z, const float *x_cur,
                           const float *x_prev, float *restrict q_cur, float *restrict q_prev,
                           float *scratch)
{
    const i64 C = n * A;
    if (n == 1) {
        /* one unit (an agent): the trace increment touches one column and
         * the step and decay are scalars, so the update is one flat loop;
         * the products follow (a replica's weights fit in the cache) */
        const float on = active ? (float)active[0] : 1.0f;
        for (i64 d = 0; d < D; d++) {
            float *zd = z + d * C;
            if (!replacing)
                zd[a[0]] += x[d] * on;
            else if (x[d] != 0.0f && on != 0.0f)
                for (i64 c = 0; c < C; c++) zd[c] = (c == a[0] ? on : 0.0f) * x[d];
        }
        const float s = step_u[0], dc = decay_u[0];
        float *restrict wf = w, *restrict zf = z;
        for (i64 j = 0; j < D * C; j++) {
            wf[j] += zf[j] * s;
            zf[j] *= dc;
        }
        return;
    }
    float *restrict taken = scratch, *restrict step = scratch + C, *restrict decay = scratch + 2 * C;
    for (i64 u = 0; u < n; u++) {
        const float on = active ? (float)active[u] : 1.0f;
        for (i64 k = 0; k < A; k++) {
            taken[u * A + k] = (k == a[u]) ? on : 0.0f;
            step[u * A + k] = step_u[u];
            decay[u * A + k] = decay_u[u];
        }
    }
    if (q_cur)
        for (i64 c = 0; c < C; c++) q_cur[c] = q_prev[c] = 0.0f;
    for (i64 d = 0; d < D; d++) {
        const float xd = x[d];
        float *restrict wr = w + d * C;
        float *restrict zr = z + d * C;
        if (!replacing) {
            for (i64 c = 0; c < C; c++) zr[c] += xd * taken[c];
        } else if (xd != 0.0f) {
            for (i64 u = 0; u < n; u++) {
                if (active && !active[u]) continue;
                for (i64 k = 0; k < A; k++) zr[u * A + k] = taken[u * A + k] * xd;
            }
        }
        if (q_cur) {
            const float xc = x_cur[d], xp = x_prev[d];
            for (i64 c = 0; c < C; c++) {
                wr[c] += zr[c] * step[c];
                zr[c] *= decay[c];
                q_cur[c] += xc * wr[c];
                q_prev[c] += xp * wr[c];
            }
        } else {
            for (i64 c = 0; c < C; c++) {
                wr[c] += zr[c] * step[c];
                zr[c] *= decay[c];
            }
        }
    }
}

/* q_cur = x_cur . w and q_prev = x_prev . w [C] in one pass over w [D, C]. */
static void two_products(const float *x_cur, const float *x_prev, const float *w, i64 D, i64 C,
                         float *restrict q_cur, float *restrict q_prev)
{
    for (i64 c = 0; c < C; c++) q_cur[c] = q_prev[c] = 0.0f;
    for (i64 d = 0; d < D; d++) {
        const float xc = x_cur[d], xp = x_prev[d];
        const float *restrict row = w + d * C;
        for (i64 c = 0; c < C; c++) {
            q_cur[c] += xc * row[c];
            q_prev[c] += xp * row[c];
        }
    }
}

struct qlambda_step_args {
    i64 D, n, A;
    float *weight, *trace;
    /* the pending update (x_old == NULL: none) */
    const float *x_old;
    const i64 *a_old;
    const uint8_t *active;
    const float *step, *decay;
    int replacing;
    /* the act (x_cur == NULL: update only) */
    const float *x_prev, *x_cur, *noise, *epsilon;
    i64 k;
    int tie_random;
    const i64 *a_prev;
    i64 *action;
    float *q_cur, *q_max, *q_sa_prev;
    uint8_t *greedy_cur;
};

static void qlambda_step_range(const void *args, i64 b0, i64 b1)
{
    const struct qlambda_step_args *g = args;
    const i64 D = g->D, n = g->n, A = g->A, C = n * A;
    float *scratch = malloc(sizeof(float) * 4 * C);
    i64 *rows = malloc(sizeof(i64) * D);
    for (i64 b = b0; b < b1; b++) {
        float *w = g->weight + b * D * C;
        const float *xc = g->x_cur ? g->x_cur + b * D : NULL;
        const float *xp = g->x_cur ? g->x_prev + b * D : NULL;
        float *qc = g->x_cur ? g->q_cur + b * C : NULL, *qp = scratch + 3 * C;
        /* many units: the products are accumulated during the update; one
         * unit over many (binary) inputs: after it, over the nonzero rows */
        const int fused = g->x_old && n > 1;
        if (g->x_old)
            qlambda_update(D, n, A, g->x_old + b * D, g->a_old + b * n,
                           g->active ? g->active + b * n : NULL, g->step + b * n,
                           g->decay + b * n, g->replacing, w, g->trace + b * D * C,
                           fused ? xc : NULL, xp, fused ? qc : NULL, qp, scratch);
        if (!xc) continue;
        if (!fused) {
            if (n > 1) {
                two_products(xc, xp, w, D, C, qc, qp);
            } else {
                input_major_product(xc, rows, nonzero_rows(xc, D, rows), w, C, qc);
                input_major_product(xp, rows, nonzero_rows(xp, D, rows), w, C, qp);
            }
        }
        const float *restrict eps = g->epsilon + b * n;
        const float *restrict noise = g->noise + b * n * g->k;
        const i64 *restrict a_prev = g->a_prev + b * n;
        i64 *restrict action = g->action + b * n;
        float *restrict q_max = g->q_max + b * n, *restrict q_sa_prev = g->q_sa_prev + b * n;
        uint8_t *restrict greedy_cur = g->greedy_cur + b * n;
        for (i64 u = 0; u < n; u++) {
            const float *q = qc + u * A;
            const float *z = noise + u * g->k;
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
    free(scratch);
}

/*
 * Apply the pending update (x_old != NULL) and then, if x_cur != NULL, act
 * (coagents.units.q_lambda.QLambda.act): q_cur = Q(x_cur, .), q_max,
 * epsilon-greedy action, greedy_cur = Q(x_cur, action) >= q_max, and
 * q_sa_prev[u] = Q(x_prev, a_prev[u]), all under the updated weights.
 * noise [B, n, k]: draw 0 explores; draws 1..A rank tied actions (tie_random).
 */
void qlambda_step(int threads, i64 B, i64 D, i64 n, i64 A, float *weight, float *trace,
                  const float *x_old, const i64 *a_old, const uint8_t *active, const float *step,
                  const float *decay, int replacing, const float *x_prev, const float *x_cur,
                  const float *noise, const float *epsilon, i64 k, int tie_random,
                  const i64 *a_prev, i64 *action, float *q_cur, float *q_max, float *q_sa_prev,
                  uint8_t *greedy_cur)
{
    const struct qlambda_step_args args = {
        D,     n,      A,      weight,  trace,   x_old,      a_old,  active,
        step,  decay,  replacing, x_prev, x_cur, noise,      epsilon, k,
        tie_random, a_prev, action, q_cur, q_max, q_sa_prev, greedy_cur};
    parallel(B, B * D * n * A, threads, qlambda_step_range, &args);
}

/* The per-unit part of qlambda_learn for one replica. (A separate function:
 * GCC trusts `restrict` on parameters, so this loop vectorises.) */
static void qlambda_unit_factors(i64 n, float r, float not_done, float keep, float norm,
                                 float learns, const float *restrict alpha,
                                 const float *restrict gamma, const float *restrict lam,
                                 const float *restrict q_sa_prev, const float *restrict target,
                                 const float *restrict cut, float *restrict delta,
                                 float *restrict step, float *restrict decay)
{
    for (i64 u = 0; u < n; u++) {
        const float d = (r + gamma[u] * not_done * target[u]) - q_sa_prev[u];
        delta[u] = d;
        step[u] = alpha[u] / norm * learns * d;
        decay[u] = gamma[u] * lam[u] * keep * cut[u];
    }
}

/*
 * The TD errors and the pending update of one Q(lambda) / Sarsa(lambda) step
 * (coagents.units.q_lambda.QLambda.learn), for inputs x [B, D]:
 *   delta = r + gamma (1 - terminated) target - q_sa_prev,
 *       target = q_max_cur (Watkins) or q_cur[a_cur] (Sarsa), or, for a
 *       truncated replica, final_target [B, n] (the same target at the final
 *       observation of its episode, computed by QLambda.act_final);
 *   step = alpha [/ |x|^2] [* mask] * delta;
 *   decay = gamma lambda (1 - terminated) (1 - truncated)
 *           [* greedy_cur (Watkins: cut after exploring)].
 * truncated and final_target are NULL on steps where no replica was truncated
 * (the common case: then this is the rule without truncation, exactly).
 */
void qlambda_learn(i64 B, i64 D, i64 n, i64 A, const float *x, const float *reward,
                   const uint8_t *done, const float *q_cur, const float *q_max_cur,
                   const float *q_sa_prev, const i64 *a_cur, const float *alpha,
                   const float *gamma, const float *lam, int normalize, int sarsa,
                   const uint8_t *mask, const uint8_t *greedy_cur, const uint8_t *truncated,
                   const float *final_target, float *delta, float *step, float *decay)
{
    /* the per-unit loop is branch-free so that it vectorises: an absent mask
     * or cut multiplies by 1 and no normalisation divides by 1, both exact */
    float *scratch = malloc(sizeof(float) * 2 * n);
    float *restrict target = scratch, *restrict cut = scratch + n;
    for (i64 b = 0; b < B; b++) {
        const i64 o = b * n;
        const float not_done = done[b] ? 0.0f : 1.0f, r = reward[b];
        const int cut_here = truncated && truncated[b]; /* bootstrap at s_final, clear traces */
        const float keep = cut_here ? 0.0f : not_done;
        const float learns = mask ? (float)mask[b] : 1.0f;
        float norm = 1.0f;
        if (normalize) {
            const float ss = dot(x + b * D, x + b * D, D);
            norm = ss < 1e-12f ? 1e-12f : ss;
        }
        for (i64 u = 0; u < n; u++) {
            target[u] = sarsa ? q_cur[(o + u) * A + a_cur[o + u]] : q_max_cur[o + u];
            cut[u] = greedy_cur ? (float)greedy_cur[o + u] : 1.0f;
        }
        if (cut_here)
            for (i64 u = 0; u < n; u++) target[u] = final_target[o + u];
        qlambda_unit_factors(n, r, not_done, keep, norm, learns, alpha + o, gamma + o, lam + o,
                             q_sa_prev + o, target, cut, delta + o, step + o, decay + o);
    }
    free(scratch);
}

/* ---------------------------------------------------------------- TD critic */

/* v = x . w per replica: values [B] for inputs [B, D] (TDCritic.act). */
void linear_value(i64 B, i64 D, const float *x, const float *weight, float *value)
{
    const fp_mode saved = flush_subnormals();
    for (i64 b = 0; b < B; b++) {
        value[b] = dot(x + b * D, weight + b * D, D);
    }
    restore_fp_mode(saved);
}

/*
 * One TD(lambda) update (coagents.units.critic.TDCritic.learn):
 *   delta = r + gamma (1 - terminated) v' - w.x,  v' = w.x_cur, or v_final[b]
 *       for a truncated replica (its value at the final observation);
 *   trace += x (or = x where x != 0); weight += alpha [/ |x|^2] [* mask] delta trace;
 *   trace *= gamma (1 - terminated) (1 - truncated) lambda.
 * truncated and v_final are NULL on steps where no replica was truncated.
 * Small (one unit per replica): always on the calling thread.
 */
void td_critic_learn(i64 B, i64 D, const float *x, const float *x_cur, float *weight,
                     float *trace, const float *reward, const uint8_t *done, const float *alpha,
                     const float *gamma, const float *lam, int normalize, const uint8_t *mask,
                     int replacing, const uint8_t *truncated, const float *v_final,
                     float *delta)
{
    const fp_mode saved = flush_subnormals();
    for (i64 b = 0; b < B; b++) {
        const float *xb = x + b * D, *xn = x_cur + b * D;
        float *restrict w = weight + b * D, *restrict z = trace + b * D;
        const int cut = truncated && truncated[b];
        const float v = dot(xb, w, D), ss = dot(xb, xb, D);
        const float v_next = cut ? v_final[b] : dot(xn, w, D);
        const float discount = gamma[b] * (done[b] ? 0.0f : 1.0f);
        const float dl = (reward[b] + discount * v_next) - v;
        delta[b] = dl;
        float s = alpha[b];
        if (normalize) s /= ss < 1e-12f ? 1e-12f : ss;
        if (mask) s *= (float)mask[b];
        s *= dl;
        const float dc = cut ? 0.0f : discount * lam[b];
        for (i64 d = 0; d < D; d++) {
            const float e = replacing ? (xb[d] != 0.0f ? xb[d] : z[d]) : z[d] + xb[d];
            w[d] += e * s;
            z[d] = e * dc;
        }
    }
    restore_fp_mode(saved);
}

/* ---------------------------------------------------------- Bernoulli actor */

/*
 * p = sigmoid(w_u . x), action = noise < p (coagents.units.actor.BernoulliActor.act).
 * A state-independent unit has D = 1 and x = [1] (its bias).
 */
void bernoulli_act(i64 B, i64 D, i64 n, const float *x, const float *weight, const float *noise,
                   float *restrict p, i64 *restrict action)
{
    const fp_mode saved = flush_subnormals();
    if (D == 1) { /* state-independent units: one flat loop over them, vectorised */
        for (i64 b = 0; b < B; b++) {
            const float x0 = x[b];
            const float *restrict w = weight + b * n, *restrict z = noise + b * n;
            float *restrict pb = p + b * n;
            i64 *restrict ab = action + b * n;
            for (i64 u = 0; u < n; u++) {
                const float pu = sigmoid(w[u] * x0);
                pb[u] = pu;
                ab[u] = z[u] < pu;
            }
        }
    } else {
        for (i64 b = 0; b < B; b++) {
            for (i64 u = 0; u < n; u++) {
                const i64 i = b * n + u;
                p[i] = sigmoid(dot(weight + i * D, x + b * D, D));
                action[i] = noise[i] < p[i];
            }
        }
    }
    restore_fp_mode(saved);
}

/*
 * One actor update from the broadcast TD error (coagents.units.actor._Actor.learn):
 *   trace += (a_prev - p_prev) x [* active]; weight += alpha [* mask] td_error trace;
 *   trace *= gamma lambda (1 - done).
 */
void bernoulli_learn(i64 B, i64 D, i64 n, const float *x, float *weight, float *trace,
                     const float *p_prev, const i64 *a_prev, const uint8_t *active,
                     const float *td_error, const uint8_t *done, const float *alpha,
                     const float *gamma, const float *lam, const uint8_t *mask)
{
    const fp_mode saved = flush_subnormals();
    float *restrict on = D == 1 && active ? malloc(sizeof(float) * n) : NULL;
    for (i64 b = 0; b < B; b++) {
        const float *xb = x + b * D;
        const float not_done = done[b] ? 0.0f : 1.0f;
        const float learn = mask ? (float)mask[b] : 1.0f, td = td_error[b];
        const i64 o = b * n;
        if (D == 1) { /* state-independent units: one flat loop, vectorised */
            const float x0 = xb[0];
            float *restrict w = weight + o, *restrict z = trace + o;
            const i64 *restrict a = a_prev + o;
            const float *restrict pp = p_prev + o, *restrict al = alpha + o;
            const float *restrict ga = gamma + o, *restrict la = lam + o;
            /* (two loops, so that neither has a branch and both vectorise; the
             * gates are converted to floats first, as mixing byte, float and
             * int64 elements in one loop defeats the vectoriser) */
            if (active) {
                for (i64 u = 0; u < n; u++) on[u] = (float)active[o + u];
                for (i64 u = 0; u < n; u++) {
                    const float e = z[u] + ((float)a[u] - pp[u]) * on[u] * x0;
                    w[u] += e * (al[u] * learn * td);
                    z[u] = e * (ga[u] * la[u] * not_done);
                }
            } else {
                for (i64 u = 0; u < n; u++) {
                    const float e = z[u] + ((float)a[u] - pp[u]) * x0;
                    w[u] += e * (al[u] * learn * td);
                    z[u] = e * (ga[u] * la[u] * not_done);
                }
            }
            continue;
        }
        for (i64 u = 0; u < n; u++) {
            const i64 i = o + u;
            float centred = (float)a_prev[i] - p_prev[i];
            if (active) centred *= (float)active[i];
            const float s = alpha[i] * learn * td;
            const float dc = gamma[i] * lam[i] * not_done;
            float *restrict w = weight + i * D, *restrict z = trace + i * D;
            for (i64 d = 0; d < D; d++) {
                const float e = z[d] + centred * xb[d];
                w[d] += e * s;
                z[d] = e * dc;
            }
        }
    }
    free(on);
    restore_fp_mode(saved);
}

/* ------------------------------------------------------------ uniform draws */

/*
 * out[i] = the (position + i)-th draw of a SplitMix64 stream keyed by `key`,
 * as a float in [0, 1) with 24 random bits (the resolution of torch.rand).
 * Counter-based: any stretch of the stream is computed directly from its
 * position, so a network's draws depend only on (seed, position), not on how
 * they are split into calls or threads; saving the position resumes it.
 */
void uniform_fill(uint64_t key, uint64_t position, i64 count, float *out)
{
    const uint64_t golden = 0x9e3779b97f4a7c15ULL;
    for (i64 i = 0; i < count; i++) {
        uint64_t z = key + (position + (uint64_t)i + 1) * golden;
        z = (z ^ (z >> 30)) * 0xbf58476d1ce4e5b9ULL;
        z = (z ^ (z >> 27)) * 0x94d049bb133111ebULL;
        z ^= z >> 31;
        out[i] = (float)(z >> 40) * 0x1.0p-24f;
    }
}

/* ------------------------------------------------------------------ inputs */

/*
 * dst[b, 0:n] = src[b, 0:n] as floats, for src [B, n] int64 (a discrete
 * node's output) or float32, and dst rows `stride` floats apart: one input of
 * a population copied into its input vector (Population._read_inputs).
 */
void copy_input(i64 B, i64 n, const void *src, int src_is_int64, float *dst, i64 stride)
{
    for (i64 b = 0; b < B; b++) {
        float *restrict out = dst + b * stride;
        if (src_is_int64) {
            const i64 *restrict in = (const i64 *)src + b * n;
            for (i64 i = 0; i < n; i++) out[i] = (float)in[i];
        } else {
            const float *restrict in = (const float *)src + b * n;
            for (i64 i = 0; i < n; i++) out[i] = in[i];
        }
    }
}
