/*
 * The linear TD(lambda) critic: coagents.units.critic.TDCritic.
 *
 * act:   v = w . x_cur (the node's output).
 * learn: delta = r + gamma (1 - terminated) v' - w . x_prev,  v' = w . x_cur,
 *            or v_final[b] for a truncated replica (its value at the final
 *            observation, computed by TDCritic.act_final);
 *        trace += x (or = x where x != 0); weight += alpha [/ |x|^2] [* mask] delta trace;
 *        trace *= gamma (1 - terminated) (1 - truncated) lambda.
 * Dot products in LANES partial sums (kernels.h).
 */
#include "kernels.h"

typedef struct critic {
    i64 D;
    inputs_t in;
    float *x_prev, *x_cur;                /* [B, D] */
    float *weight, *trace;                /* [B, D] */
    const float *alpha, *gamma, *lam;     /* [B] */
    i64 replacing, normalize;
    float *value;                         /* [B] out (act) */
    const float *final;                   /* [B] values at final observations (set per call) */
    float *delta;                         /* [B] out (learn): the TD errors */
} critic_t;

void critic_act(const void *args, const call_t *call, i64 b0, i64 b1)
{
    (void)call;
    const critic_t *g = args;
    const i64 D = g->D;
    for (i64 b = b0; b < b1; b++) {
        read_inputs(&g->in, g->x_prev + b * D, g->x_cur + b * D, D, b);
        g->value[b] = dot(g->x_cur + b * D, g->weight + b * D, D);
    }
}

void critic_learn(const void *args, const call_t *call, i64 b0, i64 b1)
{
    const critic_t *g = args;
    const i64 D = g->D;
    for (i64 b = b0; b < b1; b++) {
        const float *xb = g->x_prev + b * D, *xn = g->x_cur + b * D;
        float *restrict w = g->weight + b * D, *restrict z = g->trace + b * D;
        const int cut = call->truncated && call->truncated[b];
        const float v = dot(xb, w, D), ss = dot(xb, xb, D);
        const float v_next = cut ? g->final[b] : dot(xn, w, D);
        const float discount = g->gamma[b] * (call->terminated[b] ? 0.0f : 1.0f);
        const float dl = (call->reward[b] + discount * v_next) - v;
        g->delta[b] = dl;
        float s = g->alpha[b];
        if (g->normalize) /* an all-zero input: no step (Population._step_size) */
            s = ss > 0.0f ? s / (ss < 1e-12f ? 1e-12f : ss) : 0.0f;
        if (call->mask) s *= (float)call->mask[b];
        s *= dl;
        const float dc = cut ? 0.0f : discount * g->lam[b];
        const int replacing = (int)g->replacing;
        for (i64 d = 0; d < D; d++) {
            const float e = replacing ? (xb[d] != 0.0f ? xb[d] : z[d]) : z[d] + xb[d];
            w[d] += e * s;
            z[d] = e * dc;
        }
    }
}

const i64 CRITIC_SIZE = sizeof(critic_t); /* checked against the ctypes mirror */
