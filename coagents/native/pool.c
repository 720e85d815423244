/*
 * The kernels' threads: a small pool that never waits for a thread the OS
 * does not run.
 *
 * A call hands the pool a job: a function over replicas [0, n). The calling
 * thread and up to `threads - 1` workers claim replicas one at a time from a
 * shared counter until none is left, so the job ends as soon as the
 * replicas are done, whoever did them. A worker that is not scheduled (other
 * processes hold the cores) simply takes no replicas; the caller never waits
 * for it to arrive, as an OpenMP barrier would, and loses at most the one
 * replica such a worker has claimed. That is what makes the default number
 * of threads safe on a busy machine (docs/native.md, "Threads").
 *
 * A worker preempted in the middle of a replica still makes the caller wait
 * for that replica, which on an oversubscribed machine can cost more than
 * the workers save. So the pool keeps score: after each job it compares the
 * replicas the workers did (at the caller's own pace per replica) with the
 * time the caller then waited for them, and after two losses in a row it runs
 * the next jobs on the calling thread alone, for a back-off that doubles
 * while the losses go on (16 jobs to 4096: at most a few seconds), and then
 * tries the workers again.
 *
 * Idle workers spin for a while (COAGENTS_SPIN_US microseconds, default
 * 1000: longer than the rest of a training step, the environment's step and
 * the trainer's bookkeeping between two calls, 0.1-0.3 ms for the paper
 * network at 32 trials) and then sleep on a condition variable; with
 * OMP_WAIT_POLICY=passive they sleep at once. A sleeping worker takes tens of
 * microseconds to wake (more on a virtual machine), and a call that starts
 * without it does its trials on fewer threads.
 * Each replica is handled whole by one thread, so the number of threads
 * never changes a result, nor does the order in which they are claimed.
 *
 * The order (a call's trials touch megabytes, more than a core's L2 cache):
 * the calling thread claims from one end of a circle of the replicas and the
 * workers from the other, and each call starts where the last one ended,
 * with both directions reversed, so that every thread begins with the
 * replicas it finished the last call with, whose data its cache still holds
 * (an idle worker only spins in between). One thread alone goes forward and
 * back. See claim_order.
 */
#define _GNU_SOURCE
#include <pthread.h>
#include <sched.h>
#include <stdatomic.h>
#include <string.h>
#include <time.h>

#include "kernels.h"

#if defined(__SSE__) || defined(__x86_64__)
#include <xmmintrin.h>
#define CPU_RELAX() _mm_pause()
#else
#define CPU_RELAX() ((void)0)
#endif

/*
 * Subnormal floats: traces decay geometrically (by gamma * lambda each step,
 * lambda as small as 0) and soon reach the subnormal range below 1.2e-38,
 * where x86 arithmetic is ~100x slower. The kernels flush subnormals to zero
 * (the MXCSR FTZ and DAZ bits: set for good on the pool's workers, and on the
 * calling thread for the duration of a call); the values lost are below 1.2e-38.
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

/* below this many float updates in all, a call runs on the calling thread alone,
 * and each further thread needs as many again (waking one costs microseconds) */
#define PARALLEL_MIN_WORK 131072
#define MAX_WORKERS 63

/* A job, in one of two slots (by the parity of its number), so that a worker
 * late for one job never reads the fields of the next (see pool_run). */
typedef struct job {
    _Atomic(range_fn) fn;
    _Atomic(const void *) args;
    _Atomic i64 n;
    _Atomic i64 start, dir; /* the claim order (claim_order) */
    _Atomic int helpers;   /* workers with a lower index take part */
    _Atomic i64 finished;  /* replicas done */
} job_t;

static struct pool {
    pthread_mutex_t lock;
    pthread_cond_t wake;
    int workers;           /* started */
    _Atomic int sleeping;  /* workers waiting on `wake` */
    /* (job number << 32) | (replicas the caller claimed << 16) | replicas the
     * workers claimed: claimed by compare-and-swap, so that a worker holding an
     * old job number can never claim from a newer job */
    _Atomic uint64_t state;
    job_t jobs[2];
    long spin_ns;
} pool = {PTHREAD_MUTEX_INITIALIZER, PTHREAD_COND_INITIALIZER, 0, 0, 0, {{0}}, -1};

/* every job call is made by one thread at a time */
static pthread_mutex_t caller = PTHREAD_MUTEX_INITIALIZER;

static long now_ns(void)
{
    struct timespec t;
    clock_gettime(CLOCK_MONOTONIC, &t);
    return t.tv_sec * 1000000000L + t.tv_nsec;
}

static long spin_ns(void)
{
    const char *policy = getenv("OMP_WAIT_POLICY");
    if (policy && (!strcmp(policy, "passive") || !strcmp(policy, "PASSIVE"))) return 0;
    const char *us = getenv("COAGENTS_SPIN_US");
    return us ? atol(us) * 1000L : 1000000L;
}

/*
 * The claim order. The replicas [0, n) lie on a circle; a call has a start s
 * and a direction d (+1 or -1): the calling thread's k-th claim is replica
 * s + d k, the workers' k-th claim s - d (k + 1) (mod n), until the two meet.
 * The next call starts at the caller's last replica and the workers' last
 * (its neighbour), with d reversed, so each side first revisits, latest
 * first, the replicas it has just done. The order is kept from call to call
 * in one word, (n << 33) | (s << 1) | (d < 0), written whole and checked
 * against n when read, so calls from other threads or of other sizes only
 * ever restart it at (0, +1).
 */
#define TWO_ENDED_MAX 0xffffLL /* the claim counts are 16 bits each */
static _Atomic uint64_t order_state;

static void claim_order(i64 n, i64 *start, i64 *dir)
{
    const uint64_t o = atomic_load_explicit(&order_state, memory_order_relaxed);
    const i64 s = (i64)((o >> 1) & 0xffffffffu);
    const int same = (i64)(o >> 33) == n && s < n;
    *start = same ? s : 0;
    *dir = same && (o & 1) ? -1 : 1;
}

/* After a call of n replicas whose caller claimed `mine` of them. */
static void next_order(i64 n, i64 start, i64 dir, i64 mine)
{
    if (n > TWO_ENDED_MAX) return; /* (one shared counter: claimed in index order) */
    /* the caller's last replica (mine = 0: the one before the start, the workers' first) */
    const i64 last = ((start + dir * (mine - 1)) % n + n) % n;
    const uint64_t o = ((uint64_t)n << 33) | ((uint64_t)last << 1) | (uint64_t)(dir > 0);
    atomic_store_explicit(&order_state, o, memory_order_relaxed);
}

static i64 replica_at(i64 n, i64 start, i64 dir, i64 k)
{
    return ((start + dir * k) % n + n) % n;
}

/*
 * Claim and run replicas of job `number` until none is left, from the
 * caller's end (caller = 1) or the workers' (claim_order). A worker late
 * for a job may read the fields of a newer one in the same slot, but it runs
 * nothing with them: its compare-and-swap succeeds only while the state still
 * holds its job's number, and a slot is rewritten only two jobs later.
 */
static i64 work_on(uint32_t number, int caller)
{
    job_t *job = &pool.jobs[number & 1];
    const range_fn fn = atomic_load(&job->fn);
    const void *args = atomic_load(&job->args);
    const i64 n = atomic_load(&job->n);
    const i64 start = atomic_load(&job->start), dir = atomic_load(&job->dir);
    const int two_ended = n <= TWO_ENDED_MAX;
    i64 done = 0;
    uint64_t s = atomic_load(&pool.state);
    while ((uint32_t)(s >> 32) == number) {
        const i64 mine = two_ended ? (i64)((s >> 16) & 0xffffu) : 0;
        const i64 theirs = two_ended ? (i64)(s & 0xffffu) : (i64)(s & 0xffffffffu);
        if (mine + theirs >= n) break;
        const uint64_t claimed = s + (two_ended && caller ? (uint64_t)1 << 16 : 1);
        if (!atomic_compare_exchange_weak(&pool.state, &s, claimed)) continue; /* s reloaded */
        const i64 b = !two_ended ? theirs
                      : caller   ? replica_at(n, start, dir, mine)
                                 : replica_at(n, start, -dir, theirs + 1);
        fn(args, b, b + 1);
        atomic_fetch_add(&job->finished, 1);
        done++;
        s = atomic_load(&pool.state);
    }
    return done;
}

/* The score of the workers (pool_run): jobs to run alone, and the back-off. */
#define BACKOFF_MIN 16
#define BACKOFF_MAX 4096
static struct {
    long alone;   /* jobs left to run on the calling thread alone */
    long backoff; /* the next back-off */
    int losses;   /* jobs in a row where waiting for the workers cost more than they saved */
} score = {0, BACKOFF_MIN, 0};

static void *worker(void *arg)
{
    const int index = (int)(intptr_t)arg;
    flush_subnormals(); /* this thread runs only kernels */
    uint32_t seen = (uint32_t)(atomic_load(&pool.state) >> 32);
    for (;;) {
        uint32_t number = (uint32_t)(atomic_load(&pool.state) >> 32);
        if (number == seen && pool.spin_ns > 0) {
            const long until = now_ns() + pool.spin_ns;
            for (int i = 0; number == seen; i++) {
                CPU_RELAX();
                number = (uint32_t)(atomic_load(&pool.state) >> 32);
                if ((i & 63) == 63 && now_ns() > until) break;
            }
        }
        if (number == seen) {
            pthread_mutex_lock(&pool.lock);
            atomic_fetch_add(&pool.sleeping, 1);
            while ((number = (uint32_t)(atomic_load(&pool.state) >> 32)) == seen)
                pthread_cond_wait(&pool.wake, &pool.lock);
            atomic_fetch_sub(&pool.sleeping, 1);
            pthread_mutex_unlock(&pool.lock);
        }
        seen = number;
        if (index < atomic_load(&pool.jobs[number & 1].helpers))
            work_on(number, 0); /* claims nothing if the job is already over or replaced */
    }
    return NULL;
}

static void start_workers(int wanted)
{
    if (pool.spin_ns < 0) pool.spin_ns = spin_ns();
    while (pool.workers < wanted) {
        pthread_t thread;
        pthread_attr_t attr;
        pthread_attr_init(&attr);
        pthread_attr_setdetachstate(&attr, PTHREAD_CREATE_DETACHED);
        const int failed =
            pthread_create(&thread, &attr, worker, (void *)(intptr_t)pool.workers);
        pthread_attr_destroy(&attr);
        if (failed) break;
        pool.workers++;
    }
}

/* after fork() only the forking thread exists in the child: start afresh there */
static void forget_workers(void)
{
    pthread_mutex_init(&pool.lock, NULL);
    pthread_cond_init(&pool.wake, NULL);
    pthread_mutex_init(&caller, NULL);
    pool.workers = 0;
    atomic_store(&pool.sleeping, 0);
}

static pthread_once_t registered = PTHREAD_ONCE_INIT;
static void register_fork_handler(void) { pthread_atfork(NULL, NULL, forget_workers); }

static void pool_run(i64 n, int helpers, range_fn fn, const void *args)
{
    pthread_mutex_lock(&caller);
    pthread_once(&registered, register_fork_handler);
    start_workers(helpers);
    if (helpers > pool.workers) helpers = pool.workers;
    const uint32_t number = (uint32_t)(atomic_load(&pool.state) >> 32) + 1;
    job_t *job = &pool.jobs[number & 1];
    atomic_store(&job->fn, fn);
    atomic_store(&job->args, args);
    atomic_store(&job->n, n);
    i64 first, dir;
    claim_order(n, &first, &dir);
    atomic_store(&job->start, first);
    atomic_store(&job->dir, dir);
    atomic_store(&job->helpers, helpers);
    atomic_store(&job->finished, 0);
    atomic_store(&pool.state, (uint64_t)number << 32);
    if (atomic_load(&pool.sleeping) > 0) {
        pthread_mutex_lock(&pool.lock);
        pthread_cond_broadcast(&pool.wake);
        pthread_mutex_unlock(&pool.lock);
    }
    const fp_mode saved = flush_subnormals();
    const long start = now_ns();
    const i64 mine = work_on(number, 1);
    restore_fp_mode(saved);
    next_order(n, first, dir, mine);
    const long mine_done = now_ns();
    /* replicas claimed by workers may still be running: spin briefly, then
     * yield (a worker that holds a replica may be waiting for this core) */
    if (atomic_load(&job->finished) < n) {
        const long until = mine_done + 20000L;
        for (int i = 0; atomic_load(&job->finished) < n; i++) {
            if ((i & 15) == 15 && now_ns() > until)
                sched_yield();
            else
                CPU_RELAX();
        }
    }
    /* keep score: the workers' replicas at this thread's pace, against the wait */
    const long waited = now_ns() - mine_done;
    const double saved_ns = mine > 0 ? (double)(n - mine) * (double)(mine_done - start) / mine : 0;
    if (mine > 0 && (double)waited > saved_ns) {
        if (++score.losses >= 2) {
            score.alone = score.backoff;
            score.backoff = score.backoff * 2 > BACKOFF_MAX ? BACKOFF_MAX : score.backoff * 2;
            score.losses = 0;
        }
    } else if (mine > 0) {
        score.losses = 0;
        score.backoff = score.backoff / 2 < BACKOFF_MIN ? BACKOFF_MIN : score.backoff / 2;
    }
    pthread_mutex_unlock(&caller);
}

void parallel(i64 n, i64 work, int threads, range_fn fn, const void *args)
{
    i64 helpers = threads - 1;
    if (helpers > n - 1) helpers = n - 1;
    if (helpers > work / PARALLEL_MIN_WORK - 1) helpers = work / PARALLEL_MIN_WORK - 1;
    if (helpers > MAX_WORKERS) helpers = MAX_WORKERS;
    if (helpers > 0 && score.alone > 0) { /* backing off: see pool_run */
        pthread_mutex_lock(&caller);
        const int alone = score.alone > 0;
        if (alone) score.alone--;
        pthread_mutex_unlock(&caller);
        if (alone) helpers = 0;
    }
    if (helpers <= 0 || n > 0xffffffffLL) {
        const fp_mode saved = flush_subnormals();
        if (n == 1 || n > TWO_ENDED_MAX) {
            fn(args, 0, n);
        } else { /* forward, then back: each call begins where the last one ended */
            i64 start, dir;
            claim_order(n, &start, &dir);
            for (i64 k = 0; k < n; k++) {
                const i64 b = replica_at(n, start, dir, k);
                fn(args, b, b + 1);
            }
            next_order(n, start, dir, n);
        }
        restore_fp_mode(saved);
        return;
    }
    pool_run(n, (int)helpers, fn, args);
}

/* The number of workers started so far (for tests and the benchmark). */
i64 pool_workers(void) { return pool.workers; }

/* Jobs left to run alone, and the next back-off (for tests and the benchmark). */
i64 pool_backoff(i64 *next)
{
    if (next) *next = score.backoff;
    return score.alone;
}
