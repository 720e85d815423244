/*
 * Fused CPU kernels for the per-step work of unit populations (float32).
 *
 * Each function does, in one pass over a population's weights and traces,
 * what the eager torch code of the matching unit does in many small tensor
 * operations (see the modules of coagents/units for the rules and their docs). They
 * follow the eager code's arithmetic operation by operation; only the order
 * of the sums in dot products differs, so results agree to float rounding.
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
    for (i64 c = 0; c < C; c++) out[c] = 0.0f;
    for (i64 r = 0; r < m; r++) {
        const float xd = x[rows[r]];
        const float *restrict row = w + rows[r] * C;
        for (i64 c = 0; c < C; c++) out[c] += xd * row[c];
    }
}

struct qlambda_act_args {
    i64 D, n, A, k;
    const float *x_prev, *x_cur, *weight, *noise, *epsilon;
    int tie_random, prev_known;
    const i64 *a_prev;
    i64 *action;
    float *q_cur, *q_max, *q_sa_prev;
    uint8_t *greedy_cur;
};

static void qlambda_act_range(const void *args, i64 b0, i64 b1)
{
    const struct qlambda_act_args *g = args;
    const i64 D = g->D, n = g->n, A = g->A, C = n * A;
    float *qp = g->prev_known ? NULL : malloc(sizeof(float) * C);
    i64 *rows = malloc(sizeof(i64) * D);
    for (i64 b = b0; b < b1; b++) {
        const float *w = g->weight + b * D * C;
        const float *xc = g->x_cur + b * D;
        float *qc = g->q_cur + b * C;
        input_major_product(xc, rows, nonzero_rows(xc, D, rows), w, C, qc);
        if (qp) {
            const float *xp = g->x_prev + b * D;
            input_major_product(xp, rows, nonzero_rows(xp, D, rows), w, C, qp);
        }
        const float *restrict eps = g->epsilon + b * n;
        const float *restrict noise = g->noise + b * n * g->k;
        const i64 *restrict a_prev = g->a_prev + b * n;
        i64 *restrict action = g->action + b * n;
        float *restrict q_max = g->q_max + b * n, *restrict q_sa_prev = g->q_sa_prev + b * n;
        uint8_t *restrict greedy_cur = g->greedy_cur + b * n;
        const i64 k = g->k;
        for (i64 u = 0; u < n; u++) {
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
            if (qp) q_sa_prev[u] = qp[u * A + a_prev[u]];
        }
    }
    free(rows);
    free(qp);
}

/*
 * Action values of x_cur under the current weights and epsilon-greedy
 * selection (coagents.units.q_lambda.QLambda.act): q_cur, q_max, action,
 * greedy_cur = Q(x_cur, action) >= q_max; and, unless prev_known (the last
 * learn step computed it), q_sa_prev[u] = Q(x_prev, a_prev[u]).
 * noise [B, n, k]: draw 0 explores; draws 1..A rank tied actions (tie_random).
 */
void qlambda_act(int threads, i64 B, i64 D, i64 n, i64 A, const float *x_prev,
                 const float *x_cur, const float *weight, const float *noise, i64 k,
                 const float *epsilon, int tie_random, int prev_known, const i64 *a_prev,
                 i64 *action, float *q_cur, float *q_max, float *q_sa_prev, uint8_t *greedy_cur)
{
    const struct qlambda_act_args args = {D,       n,      A,          k,          x_prev,
                                          x_cur,   weight, noise,      epsilon,    tie_random,
                                          prev_known, a_prev, action,  q_cur,      q_max,
                                          q_sa_prev, greedy_cur};
    parallel(B, B * D * n * A, threads, qlambda_act_range, &args);
}

struct qlambda_learn_args {
    i64 D, n, A;
    const float *x, *x_cur;
    float *weight, *trace;
    const float *reward;
    const uint8_t *done;
    const float *q_cur, *q_max_cur, *q_sa_prev;
    const i64 *a_prev, *a_cur;
    const uint8_t *active;
    const float *alpha, *gamma, *lam;
    int normalize, sarsa, replacing;
    const uint8_t *mask, *greedy_cur;
    float *delta, *q_sa_next;
};

static void qlambda_learn_range(const void *args, i64 b0, i64 b1)
{
    const struct qlambda_learn_args *g = args;
    const i64 D = g->D, n = g->n, A = g->A, C = n * A;
    float *scratch = malloc(sizeof(float) * 4 * C);
    float *restrict taken = scratch, *restrict step = scratch + C, *restrict decay = scratch + 2 * C;
    float *restrict next = scratch + 3 * C;
    i64 *rows = malloc(sizeof(i64) * D);
    for (i64 b = b0; b < b1; b++) {
        const float *xb = g->x + b * D, *xn = g->x_cur + b * D;
        const float not_done = g->done[b] ? 0.0f : 1.0f;
        float norm = 1.0f;
        if (g->normalize) {
            float ss = 0.0f;
            for (i64 d = 0; d < D; d++) ss += xb[d] * xb[d];
            norm = ss < 1e-12f ? 1e-12f : ss;
        }
        for (i64 u = 0; u < n; u++) {
            const i64 i = b * n + u;
            const float target = g->sarsa ? g->q_cur[i * A + g->a_cur[i]] : g->q_max_cur[i];
            const float dl = (g->reward[b] + g->gamma[i] * not_done * target) - g->q_sa_prev[i];
            g->delta[i] = dl;
            float s = g->normalize ? g->alpha[i] / norm : g->alpha[i];
            if (g->mask) s *= (float)g->mask[b];
            s *= dl;
            float dc = g->gamma[i] * g->lam[i] * not_done;
            if (g->greedy_cur) dc *= (float)g->greedy_cur[i];
            const float on = g->active ? (float)g->active[i] : 1.0f;
            for (i64 a = 0; a < A; a++) {
                taken[u * A + a] = (a == g->a_prev[i]) ? on : 0.0f;
                step[u * A + a] = s;
                decay[u * A + a] = dc;
            }
        }
        float *w = g->weight + b * D * C, *z = g->trace + b * D * C;
        if (n == 1) {
            /* one unit (an agent): the trace increment touches one column and
             * the step and decay are scalars, so the update is one flat loop */
            const i64 a = g->a_prev[b];
            for (i64 d = 0; d < D; d++) {
                float *zd = z + d * C;
                if (!g->replacing)
                    zd[a] += xb[d] * taken[a];
                else if (xb[d] != 0.0f && taken[a] != 0.0f)
                    for (i64 c = 0; c < C; c++) zd[c] = taken[c] * xb[d];
            }
            const float s = step[0], dc = decay[0];
            float *restrict wf = w, *restrict zf = z;
            for (i64 j = 0; j < D * C; j++) {
                wf[j] += zf[j] * s;
                zf[j] *= dc;
            }
            const i64 m = nonzero_rows(xn, D, rows), an = g->a_cur[b];
            float q = 0.0f;
            for (i64 r = 0; r < m; r++) q += xn[rows[r]] * w[rows[r] * C + an];
            g->q_sa_next[b] = q;
            continue;
        }
        for (i64 c = 0; c < C; c++) next[c] = 0.0f;
        for (i64 d = 0; d < D; d++) {
            const float xd = xb[d], xnd = xn[d];
            float *restrict wr = w + d * C;
            float *restrict zr = z + d * C;
            if (!g->replacing) {
                for (i64 c = 0; c < C; c++) zr[c] += xd * taken[c];
            } else if (xd != 0.0f) {
                for (i64 u = 0; u < n; u++) {
                    if (g->active && !g->active[b * n + u]) continue;
                    for (i64 a = 0; a < A; a++) zr[u * A + a] = taken[u * A + a] * xd;
                }
            }
            for (i64 c = 0; c < C; c++) {
                wr[c] += zr[c] * step[c];
                zr[c] *= decay[c];
                next[c] += xnd * wr[c];
            }
        }
        for (i64 u = 0; u < n; u++) g->q_sa_next[b * n + u] = next[u * A + g->a_cur[b * n + u]];
    }
    free(rows);
    free(scratch);
}

/*
 * One Q(lambda) / Sarsa(lambda) update (coagents.units.q_lambda.QLambda.learn):
 *   delta = r + gamma (1 - done) target - q_sa_prev,
 *       target = q_max_cur (Watkins) or q_cur[a_cur] (Sarsa);
 *   traces of the taken action += x (accumulating) or = x where x != 0 (replacing);
 *   weight += alpha [/ |x|^2] [* mask] * delta * trace;
 *   trace *= gamma lambda (1 - done) [* greedy_cur (Watkins: cut after exploring)].
 * In the same pass, q_sa_next[u] = Q(x_cur, a_cur[u]) under the new weights:
 * the next act's q_sa_prev, which it then need not compute.
 */
void qlambda_learn(int threads, i64 B, i64 D, i64 n, i64 A, const float *x, const float *x_cur,
                   float *weight, float *trace, const float *reward, const uint8_t *done,
                   const float *q_cur, const float *q_max_cur, const float *q_sa_prev,
                   const i64 *a_prev, const i64 *a_cur, const uint8_t *active,
                   const float *alpha, const float *gamma, const float *lam, int normalize,
                   int sarsa, int replacing, const uint8_t *mask, const uint8_t *greedy_cur,
                   float *delta, float *q_sa_next)
{
    const struct qlambda_learn_args args = {
        D,     n,      A,         x,         x_cur,     weight, trace,      reward,
        done,  q_cur,  q_max_cur, q_sa_prev, a_prev,    a_cur,  active,     alpha,
        gamma, lam,    normalize, sarsa,     replacing, mask,   greedy_cur, delta,
        q_sa_next};
    parallel(B, B * D * n * A, threads, qlambda_learn_range, &args);
}

/* ---------------------------------------------------------------- TD critic */

/* v = x . w per replica: values [B] for inputs [B, D] (TDCritic.act). */
void linear_value(i64 B, i64 D, const float *x, const float *weight, float *value)
{
    const fp_mode saved = flush_subnormals();
    for (i64 b = 0; b < B; b++) {
        const float *xb = x + b * D, *w = weight + b * D;
        float v = 0.0f;
        for (i64 d = 0; d < D; d++) v += xb[d] * w[d];
        value[b] = v;
    }
    restore_fp_mode(saved);
}

/*
 * One TD(lambda) update (coagents.units.critic.TDCritic.learn):
 *   delta = r + gamma (1 - done) w.x_cur - w.x;
 *   trace += x (or = x where x != 0); weight += alpha [/ |x|^2] [* mask] delta trace;
 *   trace *= gamma (1 - done) lambda.
 * Small (one unit per replica): always on the calling thread.
 */
void td_critic_learn(i64 B, i64 D, const float *x, const float *x_cur, float *weight,
                     float *trace, const float *reward, const uint8_t *done, const float *alpha,
                     const float *gamma, const float *lam, int normalize, const uint8_t *mask,
                     int replacing, float *delta)
{
    const fp_mode saved = flush_subnormals();
    for (i64 b = 0; b < B; b++) {
        const float *xb = x + b * D, *xn = x_cur + b * D;
        float *restrict w = weight + b * D, *restrict z = trace + b * D;
        float v = 0.0f, v_next = 0.0f, ss = 0.0f;
        for (i64 d = 0; d < D; d++) {
            v += xb[d] * w[d];
            v_next += xn[d] * w[d];
            ss += xb[d] * xb[d];
        }
        const float discount = gamma[b] * (done[b] ? 0.0f : 1.0f);
        const float dl = (reward[b] + discount * v_next) - v;
        delta[b] = dl;
        float s = alpha[b];
        if (normalize) s /= ss < 1e-12f ? 1e-12f : ss;
        if (mask) s *= (float)mask[b];
        s *= dl;
        const float dc = discount * lam[b];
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
                   float *p, i64 *action)
{
    const fp_mode saved = flush_subnormals();
    for (i64 b = 0; b < B; b++) {
        const float *xb = x + b * D;
        for (i64 u = 0; u < n; u++) {
            const i64 i = b * n + u;
            const float *w = weight + i * D;
            float logit = 0.0f;
            for (i64 d = 0; d < D; d++) logit += w[d] * xb[d];
            const float pi = 1.0f / (1.0f + expf(-logit));
            p[i] = pi;
            action[i] = noise[i] < pi;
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
    for (i64 b = 0; b < B; b++) {
        const float *xb = x + b * D;
        const float not_done = done[b] ? 0.0f : 1.0f;
        for (i64 u = 0; u < n; u++) {
            const i64 i = b * n + u;
            float centred = (float)a_prev[i] - p_prev[i];
            if (active) centred *= (float)active[i];
            float s = alpha[i];
            if (mask) s *= (float)mask[b];
            s *= td_error[b];
            const float dc = gamma[i] * lam[i] * not_done;
            float *restrict w = weight + i * D, *restrict z = trace + i * D;
            for (i64 d = 0; d < D; d++) {
                const float e = z[d] + centred * xb[d];
                w[d] += e * s;
                z[d] = e * dc;
            }
        }
    }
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
