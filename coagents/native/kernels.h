/*
 * The fused CPU kernels: shared declarations (see docs/native.md).
 *
 * The kernels do, per replica (trial), what the eager torch code of a node
 * does for the whole batch; the eager code in coagents/units and
 * coagents/nodes is the specification, and tests/test_native.py holds every
 * kernel to it. A network's step runs as a *plan*: a list of ops, one per
 * fused node (plan.c), each a function that handles a range of replicas
 *
 *     void op(const void *args, const call_t *call, i64 b0, i64 b1);
 *
 * where `args` is the node's own argument struct (pointers to its tensors,
 * checked once by coagents/native/fused.py when the plan is bound) and
 * `call` what changes from call to call (the rewards, the episode ends, the
 * noise stream's position). Replicas never share memory, so the replicas of
 * a plan are split between threads (pool.c) and every replica is handled
 * whole by one thread: the number of threads never changes a result.
 *
 * Layouts (all arrays contiguous, replica-major; flags and masks uint8,
 * i.e. torch.bool; actions int64, i.e. torch.long):
 *   Q(lambda):  weight, trace [B, D, n * A] (input-major), per unit [B, n]
 *   TD critic:  weight, trace [B, D], per replica [B]
 *   Bernoulli:  weight, trace [B, n, D], per unit [B, n]
 */
#ifndef COAGENTS_KERNELS_H
#define COAGENTS_KERNELS_H

#include <stdint.h>
#include <stdlib.h>

typedef int64_t i64;

/* ------------------------------------------------------------ one call */

/* What changes between calls of a plan (the rest is bound in each op's args). */
typedef struct call {
    /* learn */
    const float *reward;        /* [B] */
    const uint8_t *terminated;  /* [B] */
    const uint8_t *truncated;   /* [B], or NULL when no replica was truncated */
    const uint8_t *mask;        /* [B] replicas that learn, or NULL: all */
    /* act */
    uint64_t noise_key;         /* the network's uniform stream (noise.c) ... */
    uint64_t noise_position;    /* ... and its position at this call's first draw */
} call_t;

typedef void (*op_fn)(const void *args, const call_t *call, i64 b0, i64 b1);

/* One op of a plan: its function, its bound arguments, whether it runs. */
typedef struct op {
    op_fn fn;
    const void *args;
    i64 enabled; /* 0: skipped this call (APCA pauses the node) */
} op_t;

/* ---------------------------------------------------------------- inputs */

/*
 * Where a population reads its input vector from: `n` sources, source i a
 * [B, width[i]] tensor (int64 if is_long[i], else float32) whose data
 * pointer is *src[i] (a pointer to the pointer, so that an input that changes
 * every call, the network's observation, is updated in one place).
 */
typedef struct inputs {
    i64 n;
    const void *const *const *src;
    const i64 *width;
    const i64 *is_long;
} inputs_t;

/* x_prev = x_cur; x_cur[0 : sum width] = the sources (the bias entry is kept). */
void read_inputs(const inputs_t *in, float *x_prev, float *x_cur, i64 D, i64 b);

/* ------------------------------------------------------ shared arithmetic */

/*
 * Sums of products in LANES interleaved partial sums, added up at the end: a
 * float sum in one running total is a chain of dependent additions that the
 * compiler may not reorder (it would change the rounding), so it cannot use
 * vector instructions. The order is fixed, so results are deterministic.
 */
#define LANES 16

static inline float dot(const float *restrict a, const float *restrict b, i64 n)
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

/* ------------------------------------------------------------ threads */

typedef void (*range_fn)(const void *args, i64 b0, i64 b1);

/*
 * fn(args, b0, b1) over replicas [0, n), split between up to `threads`
 * threads (pool.c): the calling thread and the pool's workers claim replicas
 * one at a time, so a worker that the OS does not schedule (a busy machine)
 * costs nothing but its share. Calls with less than PARALLEL_MIN_WORK float
 * updates in all run on the calling thread alone. Subnormal floats are
 * flushed to zero while the kernels run (see pool.c).
 */
void parallel(i64 n, i64 work, int threads, range_fn fn, const void *args);

/* Run a plan's ops for replicas [0, B) (plan.c). */
void run_plan(const op_t *ops, i64 n_ops, const call_t *call, i64 B, i64 work, int threads);
/* Whether any of flags [n] is nonzero (network.c). */
int any_set(const uint8_t *flags, i64 n);

#endif
