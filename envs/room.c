/*
 * The step of N LIDAR rooms in C: envs.batched_room.BatchedLidarRoom's torch
 * step (the reference, envs/batched_room.py, after the rules of
 * envs/dynamics.py), operation for operation, so that both give the same
 * floats: positions, LIDAR readings, rewards, ends and speeds are
 * bit-identical (tests/test_envs_native.py). Where torch's operations round
 * in a particular way, the same rounding is spelled out here:
 *
 *   - the products of the 0/1 actuator pattern with the [50, 2] displacement
 *     and velocity tables are torch matrix products; their terms are exact
 *     (0 or t_j), and they are summed in index order from 0, as torch's CPU
 *     matrix products (MKL) sum them on the AVX2 and AVX-512 CPUs seen
 *     (written fmaf(a_j, t_j, acc): with exact products, a fused and a
 *     separate multiply-add give the same sum);
 *   - with per-actuator noise, the terms (a_j s_j) t_j are not exact, and
 *     matrix products sum them differently on different CPUs, so the torch
 *     step sums them in a fixed pairwise order (pairwise_sum in
 *     batched_room.py), which pairwise_sum below repeats;
 *   - torch.sub(a, b, alpha=gamma) is fmaf(b, -gamma, a);
 *   - the speeds' vector norms are sqrtf(fmaf(y, y, x * x)).
 *
 * Everything else is one rounding per operation, in the torch code's order
 * (-ffp-contract=off keeps the compiler from fusing the rest). The random
 * draws (velocity noise, start positions) stay with the torch generator in
 * Python, so the random stream is also the torch step's.
 */
#include <math.h>
#include <stdint.h>
#include <string.h>

typedef int64_t i64;

#define N_ACT 50
#define N_RAYS 20

/* The constants of a batch of rooms (from the torch env's tensors). */
typedef struct room {
    i64 n;                   /* rooms */
    i64 modified;            /* the modified task: an actuator acts iff both neighbours are off */
    i64 per_actuator;        /* noise_mode "actuator": [N, 50] factors, else [N, 1] */
    i64 zero_terminal;       /* terminal_potential "zero" */
    i64 max_steps;           /* truncate at this many steps (0: never) */
    float gamma, scale;      /* shaping: r = c (|p - q|^2 - gamma |p' - q|^2) + terminal */
    float goal[2], q[2], goal_r2, room, dt;
    float disp[N_ACT][2];    /* DT * speed * u_j (float32, as the torch table) */
    float vel[N_ACT][2];     /* speed * u_j */
    float walls[2][N_RAYS], inv[2][N_RAYS];
} room_t;

/* action dtypes (the torch dtypes the step reads directly) */
enum { BOOL_ = 0, UINT8_ = 1, INT8_ = 2, INT64_ = 3, FLOAT32_ = 4, FLOAT64_ = 5 };

/* The 0/1 (or, unvalidated, any) values of action row i as floats, as .to(float32);
 * returns 0 if validate and some value is not exactly 0 or 1. */
static int action_row(const void *actions, int dtype, i64 i, int validate, float *out)
{
    int ok = 1;
    switch (dtype) {
    case BOOL_:
    case UINT8_: {
        const uint8_t *a = (const uint8_t *)actions + i * N_ACT;
        for (int j = 0; j < N_ACT; j++) {
            ok &= a[j] <= 1 || dtype == BOOL_;
            out[j] = dtype == BOOL_ ? (a[j] != 0) : (float)a[j];
        }
        break;
    }
    case INT8_: {
        const int8_t *a = (const int8_t *)actions + i * N_ACT;
        for (int j = 0; j < N_ACT; j++) {
            ok &= a[j] == 0 || a[j] == 1;
            out[j] = (float)a[j];
        }
        break;
    }
    case INT64_: {
        const i64 *a = (const i64 *)actions + i * N_ACT;
        for (int j = 0; j < N_ACT; j++) {
            ok &= a[j] == 0 || a[j] == 1;
            out[j] = (float)a[j];
        }
        break;
    }
    case FLOAT32_: {
        const float *a = (const float *)actions + i * N_ACT;
        for (int j = 0; j < N_ACT; j++) {
            ok &= a[j] == 0.0f || a[j] == 1.0f;
            out[j] = a[j];
        }
        break;
    }
    default: {
        const double *a = (const double *)actions + i * N_ACT;
        for (int j = 0; j < N_ACT; j++) {
            ok &= a[j] == 0.0 || a[j] == 1.0;
            out[j] = (float)a[j];
        }
    }
    }
    return ok || !validate;
}

static void lidar(const room_t *r, float x, float y, float *obs)
{
    for (int k = 0; k < N_RAYS; k++) {
        const float dx = (r->walls[0][k] - x) * r->inv[0][k];
        const float dy = (r->walls[1][k] - y) * r->inv[1][k];
        obs[k] = dy < dx ? dy : dx; /* amin over the two axes */
    }
}

/* pairwise_sum of batched_room.py: terms [TREE] (zero beyond the actuators) added as
 * t[j] + t[j + 32], then halves again, down to one; overwrites terms */
#define TREE 64
static float pairwise_sum(float *terms)
{
    for (int width = TREE / 2; width; width /= 2)
        for (int j = 0; j < width; j++) terms[j] = terms[j] + terms[j + width];
    return terms[0];
}

static float squared(float dx, float dy) { return dx * dx + dy * dy; }

/*
 * One step of every room (BatchedLidarRoom.step between the noise draw and
 * the autoreset): reads the actions, moves the agents, and writes the
 * observations, rewards, ends and speeds; updates pos [N, 2], d2s [N]
 * (|pos - q|^2) and steps [N]. `scale` holds the velocity noise factors
 * (NULL: none); `frozen` [N] the rooms restarting this step in NEXT_STEP mode
 * (NULL: none): they do not move and report reward 0, speed 0, 0 steps.
 * Returns the number of rooms whose episode ended (done = terminated |
 * truncated, written to `done`), or -1 - i if row i of the actions holds a
 * value other than 0 or 1 (validate), before anything is written.
 */
i64 room_step(const room_t *r, const void *actions, i64 dtype, i64 validate, const float *scale,
              const uint8_t *frozen, float *pos, float *d2s, i64 *steps, float *obs,
              float *reward, uint8_t *terminated, uint8_t *truncated, float *speed,
              float *moved, uint8_t *done)
{
    float a[N_ACT];
    for (i64 i = 0; i < r->n && validate; i++)
        if (!action_row(actions, (int)dtype, i, 1, a)) return -1 - i;
    i64 ended = 0;
    for (i64 i = 0; i < r->n; i++) {
        action_row(actions, (int)dtype, i, 0, a);
        float acting[N_ACT];
        for (int j = 0; j < N_ACT; j++) {
            if (r->modified) { /* (a @ (I - ring adjacency)).clamp(min=0) */
                const float v = (a[j] - a[(j + N_ACT - 1) % N_ACT]) - a[(j + 1) % N_ACT];
                acting[j] = v > 0.0f ? v : 0.0f;
            } else {
                acting[j] = a[j];
            }
        }
        /* the commanded speed |acting @ vel|, before any noise */
        float vx = 0.0f, vy = 0.0f;
        for (int j = 0; j < N_ACT; j++) {
            vx = fmaf(acting[j], r->vel[j][0], vx);
            vy = fmaf(acting[j], r->vel[j][1], vy);
        }
        float commanded = sqrtf(fmaf(vy, vy, vx * vx));
        float dx = 0.0f, dy = 0.0f;
        if (scale && r->per_actuator) {
            const float *s = scale + i * N_ACT;
            float tx[TREE] = {0.0f}, ty[TREE] = {0.0f};
            for (int j = 0; j < N_ACT; j++) {
                const float e = acting[j] * s[j];
                tx[j] = e * r->disp[j][0];
                ty[j] = e * r->disp[j][1];
            }
            dx = pairwise_sum(tx);
            dy = pairwise_sum(ty);
        } else {
            for (int j = 0; j < N_ACT; j++) {
                dx = fmaf(acting[j], r->disp[j][0], dx);
                dy = fmaf(acting[j], r->disp[j][1], dy);
            }
            if (scale) {
                dx *= scale[i];
                dy *= scale[i];
            }
        }
        const int still = frozen && frozen[i];
        if (still) dx = dy = 0.0f;
        float *p = pos + 2 * i;
        const float x0 = p[0], y0 = p[1];
        float x = x0 + dx, y = y0 + dy;
        x = x < 0.0f ? 0.0f : (x > r->room ? r->room : x);
        y = y < 0.0f ? 0.0f : (y > r->room ? r->room : y);
        p[0] = x;
        p[1] = y;
        const float d2_goal = squared(x - r->goal[0], y - r->goal[1]);
        const float d2_q = squared(x - r->q[0], y - r->q[1]);
        const int term = d2_goal <= r->goal_r2;
        const float next = (term && r->zero_terminal) ? 0.0f : d2_q;
        float rw = fmaf(next, -r->gamma, d2s[i]) * r->scale + (float)term;
        d2s[i] = d2_q;
        lidar(r, x, y, obs + i * N_RAYS);
        const float mx = x - x0, my = y - y0;
        moved[i] = sqrtf(fmaf(my, my, mx * mx)) / r->dt;
        i64 n_steps = steps[i] + 1;
        if (still) {
            rw = 0.0f;
            n_steps = 0;
            commanded = 0.0f;
        }
        steps[i] = n_steps;
        reward[i] = rw;
        speed[i] = commanded;
        terminated[i] = (uint8_t)term;
        const int cut = r->max_steps > 0 && n_steps >= r->max_steps;
        truncated[i] = (uint8_t)cut;
        done[i] = (uint8_t)(term || cut);
        ended += term || cut;
    }
    return ended;
}

/*
 * Restart rooms (BatchedLidarRoom._reset_rooms / _sample_starts): the rooms
 * in mask [N], in index order from the skip-th on, take the candidate start
 * positions cand [m, 2] (uniform in the room, drawn by torch) that lie
 * outside the goal, in order. Sets their position, d2s, steps = 0 and, if obs
 * is not NULL, their observation. Returns how many rooms it restarted.
 */
i64 room_restart(const room_t *r, const uint8_t *mask, i64 skip, const float *cand, i64 m,
                 float *pos, float *d2s, i64 *steps, float *obs)
{
    i64 c = 0, placed = 0, seen = 0;
    for (i64 i = 0; i < r->n && c < m; i++) {
        if (!mask[i] || seen++ < skip) continue;
        while (c < m && !(squared(cand[2 * c] - r->goal[0], cand[2 * c + 1] - r->goal[1]) >
                          r->goal_r2))
            c++;
        if (c == m) break;
        const float x = cand[2 * c], y = cand[2 * c + 1];
        c++;
        pos[2 * i] = x;
        pos[2 * i + 1] = y;
        d2s[i] = squared(x - r->q[0], y - r->q[1]);
        steps[i] = 0;
        if (obs) lidar(r, x, y, obs + i * N_RAYS);
        placed++;
    }
    return placed;
}

i64 room_struct_size(void) { return sizeof(room_t); }
