/*
 * Bernoulli-logistic actor units: coagents.units.actor.BernoulliActor.
 *
 * act:   p = sigmoid(w_u . x), action = noise < p (a state-independent unit
 *        has D = 1 and x = [1], its bias);
 * learn: from the critic's TD error:
 *        trace += (a_prev - p_prev) x [* active];
 *        weight += alpha [* mask] td_error trace;
 *        trace *= gamma lambda (1 - terminated) (1 - truncated).
 * The sigmoid uses exp_approx (kernels.h), about 2 float ulps from expf.
 */
#include "kernels.h"

typedef struct bernoulli {
    i64 D, n;
    inputs_t in;
    float *x_prev, *x_cur;            /* [B, D] */
    float *weight, *trace;            /* [B, n, D] */
    const float *alpha, *gamma, *lam; /* [B, n] */
    float *p_prev, *p_cur;            /* [B, n] */
    i64 *a_prev, *a_cur;              /* [B, n] */
    const float *noise;               /* [B, n] */
    const uint8_t *active;            /* [B, n] credit gates, or NULL */
    const float *td_error;            /* [B] the critic's */
} bernoulli_t;

void bernoulli_act(const void *args, const call_t *call, i64 b0, i64 b1)
{
    (void)call;
    const bernoulli_t *g = args;
    const i64 D = g->D, n = g->n;
    for (i64 b = b0; b < b1; b++) {
        read_inputs(&g->in, g->x_prev + b * D, g->x_cur + b * D, D, b);
        const float *x = g->x_cur + b * D;
        const float *restrict w = g->weight + b * n * D, *restrict z = g->noise + b * n;
        float *restrict pp = g->p_prev + b * n, *restrict pc = g->p_cur + b * n;
        i64 *restrict ap = g->a_prev + b * n, *restrict ac = g->a_cur + b * n;
        for (i64 u = 0; u < n; u++) {
            pp[u] = pc[u];
            ap[u] = ac[u];
        }
        if (D == 1) { /* state-independent units: flat loops over them, vectorised (two:
                         mixing float and int64 elements in one defeats the vectoriser) */
            const float x0 = x[0];
            for (i64 u = 0; u < n; u++) pc[u] = sigmoid(w[u] * x0);
            for (i64 u = 0; u < n; u++) ac[u] = z[u] < pc[u];
        } else {
            for (i64 u = 0; u < n; u++) {
                pc[u] = sigmoid(dot(w + u * D, x, D));
                ac[u] = z[u] < pc[u];
            }
        }
    }
}

void bernoulli_learn(const void *args, const call_t *call, i64 b0, i64 b1)
{
    const bernoulli_t *g = args;
    const i64 D = g->D, n = g->n;
    float *restrict on = D == 1 && g->active ? malloc(sizeof(float) * n) : NULL;
    for (i64 b = b0; b < b1; b++) {
        const float *xb = g->x_prev + b * D;
        const int done = call->terminated[b] || (call->truncated && call->truncated[b]);
        const float not_done = done ? 0.0f : 1.0f;
        const float learn = call->mask ? (float)call->mask[b] : 1.0f, td = g->td_error[b];
        const i64 o = b * n;
        if (D == 1) { /* state-independent units: one flat loop, vectorised */
            const float x0 = xb[0];
            float *restrict w = g->weight + o, *restrict z = g->trace + o;
            const i64 *restrict a = g->a_prev + o;
            const float *restrict pp = g->p_prev + o, *restrict al = g->alpha + o;
            const float *restrict ga = g->gamma + o, *restrict la = g->lam + o;
            /* (two loops, so that neither has a branch and both vectorise; the
             * gates are converted to floats first, as mixing byte, float and
             * int64 elements in one loop defeats the vectoriser; the actions,
             * 0 or 1, through int32, as AVX2 converts no int64 to float) */
            if (g->active) {
                for (i64 u = 0; u < n; u++) on[u] = (float)g->active[o + u];
                for (i64 u = 0; u < n; u++) {
                    const float e = z[u] + ((float)(int32_t)a[u] - pp[u]) * on[u] * x0;
                    w[u] += e * (al[u] * learn * td);
                    z[u] = e * (ga[u] * la[u] * not_done);
                }
            } else {
                for (i64 u = 0; u < n; u++) {
                    const float e = z[u] + ((float)(int32_t)a[u] - pp[u]) * x0;
                    w[u] += e * (al[u] * learn * td);
                    z[u] = e * (ga[u] * la[u] * not_done);
                }
            }
            continue;
        }
        for (i64 u = 0; u < n; u++) {
            const i64 i = o + u;
            float centred = (float)g->a_prev[i] - g->p_prev[i];
            if (g->active) centred *= (float)g->active[i];
            const float s = g->alpha[i] * learn * td;
            const float dc = g->gamma[i] * g->lam[i] * not_done;
            float *restrict w = g->weight + i * D, *restrict z = g->trace + i * D;
            for (i64 d = 0; d < D; d++) {
                const float e = z[d] + centred * xb[d];
                w[d] += e * s;
                z[d] = e * dc;
            }
        }
    }
    free(on);
}

const i64 BERNOULLI_SIZE = sizeof(bernoulli_t); /* checked against the ctypes mirror */
