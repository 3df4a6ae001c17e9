/*
 * Native kernel of the planar quadrotor simulator: N drones, one control step.
 *
 * This is the only implementation of the simulator's step: the single
 * environment runs it with N = 1, the vector environments with N > 1.
 * Physics (paper, eq. "simulation model"), per physics step h = dt / substeps,
 * classical RK4 with the applied throttle held over the step:
 *
 *   T    = (m1 + m2) dF/m + 2 F_min/m       (m_i: throttle reaching the rotor)
 *   vx'  = -T sin(theta) - beta vx
 *   vz'  =  T cos(theta) - g - beta vz
 *   q'   =  L dF / I_xx (m2 - m1)
 *   m_i' = (a_i - m_i) / tau_motor         (only with motor lag; else m_i = a_i)
 *
 * a_i is the command issued `delay` physics steps earlier (a ring buffer per
 * drone). The motor lag is linear and a_i is constant over a physics step, so
 * it is not part of the RK4: m_i(t) = a_i + (m_i(0) - a_i) exp(-t / tau_motor)
 * exactly, and the rigid-body RK4 reads that closed form (see rk4). RK4 on the
 * lag itself diverged once h > 2.79 tau_motor; the closed form is stable and
 * exact for any tau_motor > 0. Arrays are structure-of-arrays so the loop
 * over drones vectorises. Python owns every array; this file only reads and
 * writes them.
 *
 * The kernel also owns the episode bookkeeping, so that every view of the
 * task (single env, vector envs, batch rollouts) reads the same outcome:
 * per drone a step counter, the step of first arrival and the number of
 * consecutive steps inside the arrival region (the hold clock), and from them
 * the flags HELD (inside for hold_steps periods after entering), TERMINATED
 * (failed, or held when arrival ends the episode) and TRUNCATED (the step
 * limit reached, also in a step that terminated: gymnasium's TimeLimit, which
 * limits the single environment made by gymnasium.make, sets it so, and every
 * view must read the same flags). It unpacks that outcome per drone into the
 * bool/float64 arrays the Python views return (copied there), and chooses the
 * thread count per call: the calling thread alone below PAR_MIN drones, else
 * the workers of a small pool of its own (see "Thread pool"), by default only
 * while the pool measures faster than one thread (PROBE).
 */
#define _GNU_SOURCE /* sched_getaffinity */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <math.h>
#include <pthread.h>
#include <sched.h>
#include <unistd.h>
#include <signal.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#define BLOCK 256
/* Threads pay off only when a step has enough work to hide waking the workers; below this many
 * drones the step runs on the calling thread alone. */
#define PAR_MIN 2048
/* Most workers the pool starts (threads per step: MAX_WORKERS + 1, the caller included). */
#define MAX_WORKERS 63
/* With max_threads 0, every PROBE-th large step runs in the mode that measured slower, so the
 * choice follows the machine's load (other jobs on a shared machine can make threads a loss). */
#define PROBE 16
/* Polls of the caller for the blocks other threads still step before it sleeps (about 20 us on
 * an AMD EPYC, 25 ns a pause): only while a step is running, never between steps. */
#define JOIN_SPIN 800
#if defined(__x86_64__) || defined(__i386__)
#define CPU_RELAX() __builtin_ia32_pause()
#elif defined(__aarch64__)
#define CPU_RELAX() __asm__ __volatile__("yield")
#else
#define CPU_RELAX() ((void)0)
#endif

enum { S_X, S_Z, S_VX, S_VZ, S_TH, S_Q, S_M1, S_M2, NS };   /* state rows */
enum { C_THR, C_BASE, C_ROT, C_DRAG, C_G, NC };             /* coefficient rows */
enum { F_ARRIVED = 1, F_FAILED = 2, F_HELD = 4, F_TERMINATED = 8, F_TRUNCATED = 16 };

/* Motor lag over one physics step: RK4 stage weights of the decaying part and its decay (see rk4). */
typedef struct {
    double w0, wh, w1, e1;
} LagWeights;

typedef struct {
    double dt, h;
    int nsub, delay, lag;
    LagWeights lagw; /* motor lag: the stage weights and the decay over a physics step (see rk4) */
    double umin, umax;
    double w_time, w_power, fail_penalty, shaping, shaping_speed, shaping_near, shaping_discount, arrive_r;
    double obs_bias[6];  /* sensor bias: added to what the policy sees, never to the state */
    double arrive_r2, arrive_v2, box_x, box_z, max_pitch;
    int32_t max_steps, hold_steps;
    int term_arrival;
} Task;

typedef struct {
    PyObject_HEAD
    Task task;
    Py_ssize_t n, head;
    Py_buffer views[19];
    double *state, *coef, *ring, *target, *reward;
    float *obs;
    uint8_t *flags;
    int32_t *steps, *arrival, *inside; /* episode clocks, see the header */
    /* The outcome of the last step, unpacked per drone for the Python views (numpy bool and float64). */
    uint8_t *o_term, *o_trunc, *o_arrived, *o_failed, *o_held, *o_done; /* o_done: optional */
    double *o_t, *o_arrival_t, *o_hold;
    double *cmd; /* scratch: clipped commands, 2 x n */
    Py_ssize_t ndone; /* drones terminated or truncated by the last step */
    int max_threads; /* 0: every core this process may run on (see cpu_count), when they pay */
    double cost[2];  /* max_threads 0: recent seconds per step on one thread [0] and on the pool [1] */
    unsigned calls;  /* steps of at least PAR_MIN drones, for re-measuring the mode not in use */
    int nviews;
} Kernel;

static inline void accel(double th, double vx, double vz, double m1, double m2,
                         double thr, double base, double rot, double drag, double g,
                         double *ax, double *az, double *qd)
{
    double T = (m1 + m2) * thr + base;
    *ax = -T * sin(th) - drag * vx;
    *az = T * cos(th) - g - drag * vz;
    *qd = rot * (m2 - m1);
}

/* One RK4 step of one drone, in place; `lag` is a compile-time constant at each call site.
 * Without lag every stage reads the command a. With lag the motor state is m(t) = a + (m(0) - a) e(t),
 * e(t) = exp(-t / tau), exactly (see the header); the stages read a + (m(0) - a) w with weights
 * L->w0, L->wh (both middle stages), L->w1 (Task, set by Python) that make the step integrate
 * e(t) and (h - t) e(t) over [0, h] exactly, and the step ends at the exact m(h) (L->e1 = e(h)).
 * The pitch rate is linear in the motors, so q and theta come out exact (to rounding), and so does
 * the thrust's impulse at frozen attitude. Plain stage values e(0), e(h/2), e(h) would be off by
 * up to h/6 of a command change when tau << h (stage 1 would read the old motor state). */
static inline void rk4(double *px, double *pz, double *pvx, double *pvz, double *pth, double *pq,
                       double *pm1, double *pm2, double a1, double a2, double thr, double base, double rot,
                       double drag, double g, double h, LagWeights L, int lag)
{
    const double x = *px, z = *pz, vx = *pvx, vz = *pvz, th = *pth, q = *pq;
    const double m1 = lag ? *pm1 : a1, m2 = lag ? *pm2 : a2;
    const double hh = 0.5 * h;
    double ax1, az1, qd1, ax2, az2, qd2, ax3, az3, qd3, ax4, az4, qd4;

    /* stage 1 (t = 0) */
    double m11 = lag ? a1 + (m1 - a1) * L.w0 : m1, m21 = lag ? a2 + (m2 - a2) * L.w0 : m2;
    accel(th, vx, vz, m11, m21, thr, base, rot, drag, g, &ax1, &az1, &qd1);
    /* stage 2 (t = h/2) */
    double vx2 = vx + hh * ax1, vz2 = vz + hh * az1, th2 = th + hh * q, q2 = q + hh * qd1;
    double m12 = lag ? a1 + (m1 - a1) * L.wh : m1, m22 = lag ? a2 + (m2 - a2) * L.wh : m2;
    accel(th2, vx2, vz2, m12, m22, thr, base, rot, drag, g, &ax2, &az2, &qd2);
    /* stage 3 (t = h/2) */
    double vx3 = vx + hh * ax2, vz3 = vz + hh * az2, th3 = th + hh * q2, q3 = q + hh * qd2;
    accel(th3, vx3, vz3, m12, m22, thr, base, rot, drag, g, &ax3, &az3, &qd3);
    /* stage 4 (t = h) */
    double vx4 = vx + h * ax3, vz4 = vz + h * az3, th4 = th + h * q3, q4 = q + h * qd3;
    double m14 = lag ? a1 + (m1 - a1) * L.w1 : m1, m24 = lag ? a2 + (m2 - a2) * L.w1 : m2;
    accel(th4, vx4, vz4, m14, m24, thr, base, rot, drag, g, &ax4, &az4, &qd4);

    const double h6 = h / 6.0;
    *px = x + h6 * (vx + 2.0 * vx2 + 2.0 * vx3 + vx4);
    *pz = z + h6 * (vz + 2.0 * vz2 + 2.0 * vz3 + vz4);
    *pvx = vx + h6 * (ax1 + 2.0 * ax2 + 2.0 * ax3 + ax4);
    *pvz = vz + h6 * (az1 + 2.0 * az2 + 2.0 * az3 + az4);
    *pth = th + h6 * (q + 2.0 * q2 + 2.0 * q3 + q4);
    *pq = q + h6 * (qd1 + 2.0 * qd2 + 2.0 * qd3 + qd4);
    *pm1 = lag ? a1 + (m1 - a1) * L.e1 : a1;
    *pm2 = lag ? a2 + (m2 - a2) * L.e1 : a2;
}

/* RK4 over drones [i0, i0 + m) of the structure-of-arrays state S (rows of length n). */
static inline void rk4_rows(double *restrict S, const double *restrict C, Py_ssize_t n, Py_ssize_t i0, int m,
                            const double *restrict a1, const double *restrict a2, double h, LagWeights L, int lag)
{
    /* Row pointers keep every access unit-stride so the loop vectorises (glibc libmvec sin/cos). */
    double *restrict x = S + S_X * n + i0, *restrict z = S + S_Z * n + i0;
    double *restrict vx = S + S_VX * n + i0, *restrict vz = S + S_VZ * n + i0;
    double *restrict th = S + S_TH * n + i0, *restrict q = S + S_Q * n + i0;
    double *restrict m1 = S + S_M1 * n + i0, *restrict m2 = S + S_M2 * n + i0;
    const double *restrict thr = C + C_THR * n + i0, *restrict base = C + C_BASE * n + i0;
    const double *restrict rot = C + C_ROT * n + i0, *restrict drag = C + C_DRAG * n + i0;
    const double *restrict g = C + C_G * n + i0;
#pragma omp simd
    for (int j = 0; j < m; ++j) {
        double sx = x[j], sz = z[j], svx = vx[j], svz = vz[j], sth = th[j], sq = q[j], sm1 = m1[j], sm2 = m2[j];
        rk4(&sx, &sz, &svx, &svz, &sth, &sq, &sm1, &sm2, a1[j], a2[j], thr[j], base[j], rot[j], drag[j], g[j],
            h, L, lag);
        x[j] = sx; z[j] = sz; vx[j] = svx; vz[j] = svz; th[j] = sth; q[j] = sq; m1[j] = sm1; m2[j] = sm2;
    }
}

static inline int is_finite_bits(double v)
{
    /* Immune to -ffast-math, which may fold isfinite() to 1. */
    uint64_t b;
    memcpy(&b, &v, sizeof b);
    return ((b >> 52) & 0x7ff) != 0x7ff;
}

/* Observation relative to the target, written for drones [i0, i1). */
/* Shaping potential (its negative): distance, speed, and a log term that steepens near the target. */
static inline double potential(const Task *T, double d, double v)
{
    return d + T->shaping_speed * v + (T->shaping_near > 0.0 ? T->shaping_near * log1p(d / T->arrive_r) : 0.0);
}

static void observe_range(Kernel *k, Py_ssize_t i0, Py_ssize_t i1)
{
    const Py_ssize_t n = k->n;
    const double *S = k->state, *tg = k->target, *b = k->task.obs_bias;
    for (Py_ssize_t i = i0; i < i1; ++i) {
        float *o = k->obs + 6 * i;
        o[0] = (float)(S[S_X * n + i] - tg[i] + b[0]);
        o[1] = (float)(S[S_Z * n + i] - tg[n + i] + b[1]);
        o[2] = (float)(S[S_VX * n + i] + b[2]);
        o[3] = (float)(S[S_VZ * n + i] + b[3]);
        o[4] = (float)(S[S_TH * n + i] + b[4]);
        o[5] = (float)(S[S_Q * n + i] + b[5]);
    }
}

static Py_ssize_t step_block(Kernel *k, Py_ssize_t i0, Py_ssize_t i1)
{
    const Task *T = &k->task;
    const Py_ssize_t n = k->n, m = i1 - i0;
    double *restrict S = k->state;
    const double *restrict C = k->coef;
    const double *tg = k->target;
    const double h = T->h;
    const LagWeights lagw = T->lagw, none = {0.0, 0.0, 0.0, 0.0};
    const int lag = T->lag;
    double a1[BLOCK], a2[BLOCK], energy[BLOCK], dist0[BLOCK];
    Py_ssize_t ndone = 0;
    uint64_t nan_bits = 0x7ff8000000000000ULL;
    double nan_v;
    memcpy(&nan_v, &nan_bits, sizeof nan_v);

    for (Py_ssize_t j = 0; j < m; ++j) {
        const Py_ssize_t i = i0 + j;
        const double ex = S[S_X * n + i] - tg[i], ez = S[S_Z * n + i] - tg[n + i];
        const double vx = S[S_VX * n + i], vz = S[S_VZ * n + i];
        dist0[j] = T->shaping != 0.0 ? potential(T, sqrt(ex * ex + ez * ez), sqrt(vx * vx + vz * vz)) : 0.0;
        energy[j] = 0.0;
    }
    for (int s = 0; s < T->nsub; ++s) {
        /* The delay line: take the command issued `delay` physics steps ago, store today's. */
        if (T->delay > 0) {
            double *slot = k->ring + (size_t)((k->head + s) % T->delay) * 2 * n;
            for (Py_ssize_t j = 0; j < m; ++j) {
                const Py_ssize_t i = i0 + j;
                a1[j] = slot[i];
                a2[j] = slot[n + i];
                slot[i] = k->cmd[i];
                slot[n + i] = k->cmd[n + i];
            }
        } else {
            memcpy(a1, k->cmd + i0, m * sizeof(double));
            memcpy(a2, k->cmd + n + i0, m * sizeof(double));
        }
        if (lag)
            rk4_rows(S, C, n, i0, (int)m, a1, a2, h, lagw, 1);
        else
            rk4_rows(S, C, n, i0, (int)m, a1, a2, h, none, 0);
        for (Py_ssize_t j = 0; j < m; ++j)
            energy[j] += (a1[j] * a1[j] + a2[j] * a2[j]) * h;
    }
    for (Py_ssize_t j = 0; j < m; ++j) {
        const Py_ssize_t i = i0 + j;
        const double ex = S[S_X * n + i] - tg[i], ez = S[S_Z * n + i] - tg[n + i];
        const double vx = S[S_VX * n + i], vz = S[S_VZ * n + i], th = S[S_TH * n + i];
        const double d2 = ex * ex + ez * ez, v2 = vx * vx + vz * vz;
        const int arrived = d2 <= T->arrive_r2 && v2 <= T->arrive_v2;
        int failed = fabs(ex) > T->box_x || fabs(ez) > T->box_z || fabs(th) > T->max_pitch;
        for (int r = 0; r < NS; ++r)
            failed |= !is_finite_bits(S[r * n + i]);
        k->reward[i] = -T->w_time * T->dt * (arrived ? 0.0 : 1.0) - T->w_power * energy[j]
                       - (failed ? T->fail_penalty : 0.0) + (T->shaping != 0.0 ? T->shaping * (dist0[j] - T->shaping_discount * potential(T, sqrt(d2), sqrt(v2))) : 0.0);
        const int32_t step = ++k->steps[i];
        if (arrived) {
            k->inside[i] += 1;
            if (k->arrival[i] < 0)
                k->arrival[i] = step;
        } else {
            k->inside[i] = 0;
        }
        const int held = k->inside[i] > T->hold_steps;
        const int terminated = failed || (T->term_arrival && held);
        const int truncated = step >= T->max_steps;
        k->flags[i] = (uint8_t)((arrived ? F_ARRIVED : 0) | (failed ? F_FAILED : 0) | (held ? F_HELD : 0) |
                                (terminated ? F_TERMINATED : 0) | (truncated ? F_TRUNCATED : 0));
        k->o_term[i] = (uint8_t)terminated;
        k->o_trunc[i] = (uint8_t)truncated;
        k->o_arrived[i] = (uint8_t)arrived;
        k->o_failed[i] = (uint8_t)failed;
        k->o_held[i] = (uint8_t)held;
        if (k->o_done)
            k->o_done[i] = (uint8_t)(terminated || truncated);
        k->o_t[i] = (double)step * T->dt;
        k->o_arrival_t[i] = k->arrival[i] >= 0 ? (double)k->arrival[i] * T->dt : nan_v;
        k->o_hold[i] = (double)(k->inside[i] > 0 ? k->inside[i] - 1 : 0) * T->dt;
        ndone += terminated || truncated;
    }
    observe_range(k, i0, i1);
    return ndone;
}

/* ---- Thread pool ---------------------------------------------------------
 *
 * Workers sleep on a condition variable between steps (passive: they take no
 * core while the learner runs), so no process-wide OpenMP setting is needed
 * and torch's own OpenMP team is left alone. A step wakes the workers and every
 * thread, the caller included, claims blocks one at a time until none is left;
 * the caller waits only for blocks already claimed. A worker that the
 * scheduler runs late (a shared machine) finds nothing to claim, so a step is
 * never held up waiting for a thread to start. Every block is the same BLOCK
 * drones whoever steps it, so results do not depend on the threads. One step
 * uses the pool at a time; a step that finds it busy (another Python thread
 * stepping another Kernel) runs on its own thread.
 */
typedef struct {
    pthread_mutex_t mu, busy;
    pthread_cond_t wake, done;
    int nworkers;          /* started */
    int nthreads;          /* threads the current job may use, the caller included */
    uint32_t gen;          /* incremented per job */
    Kernel *k;
    uint32_t nblocks;
    uint64_t claim;        /* (gen << 32) | next block: a claim is valid only for its own job */
    uint32_t finished;     /* blocks of the current job stepped */
    Py_ssize_t ndone;      /* drones done in those blocks */
} Pool;

static Pool pool = {PTHREAD_MUTEX_INITIALIZER, PTHREAD_MUTEX_INITIALIZER, PTHREAD_COND_INITIALIZER,
                    PTHREAD_COND_INITIALIZER, 0, 0, 0, NULL, 0, 0, 0, 0};

static Py_ssize_t step_blocks(Kernel *k, Py_ssize_t b0, Py_ssize_t b1)
{
    Py_ssize_t ndone = 0;
    for (Py_ssize_t blk = b0; blk < b1; ++blk) {
        const Py_ssize_t i0 = blk * BLOCK, i1 = i0 + BLOCK < k->n ? i0 + BLOCK : k->n;
        ndone += step_block(k, i0, i1);
    }
    return ndone;
}

/* Claim and step blocks of job `gen` until none is left. The thread that finishes the last block
 * wakes the caller if it sleeps. */
static void pool_claim(Kernel *k, uint32_t gen, uint32_t nblocks)
{
    uint64_t v = __atomic_load_n(&pool.claim, __ATOMIC_ACQUIRE);
    for (;;) {
        if ((uint32_t)(v >> 32) != gen || (uint32_t)v >= nblocks)
            return;
        if (!__atomic_compare_exchange_n(&pool.claim, &v, v + 1, 1, __ATOMIC_ACQ_REL, __ATOMIC_ACQUIRE))
            continue;  /* v now holds the current value */
        const uint32_t blk = (uint32_t)v;
        __atomic_add_fetch(&pool.ndone, step_blocks(k, blk, blk + 1), __ATOMIC_RELAXED);
        if (__atomic_add_fetch(&pool.finished, 1, __ATOMIC_RELEASE) == nblocks) {
            pthread_mutex_lock(&pool.mu);
            pthread_cond_signal(&pool.done);
            pthread_mutex_unlock(&pool.mu);
        }
        v = __atomic_load_n(&pool.claim, __ATOMIC_ACQUIRE);
    }
}

static void *pool_worker(void *arg)
{
    const int id = (int)(intptr_t)arg;
    uint32_t seen = 0;
    pthread_mutex_lock(&pool.mu);
    for (;;) {
        while (pool.gen == seen)
            pthread_cond_wait(&pool.wake, &pool.mu);
        seen = pool.gen;
        if (id >= pool.nthreads)
            continue;
        Kernel *k = pool.k;
        const uint32_t nblocks = pool.nblocks;
        pthread_mutex_unlock(&pool.mu);
        pool_claim(k, seen, nblocks);
        pthread_mutex_lock(&pool.mu);
    }
    return NULL;
}

/* Start workers until there are `want` (called with pool.mu held); returns how many there are. */
static int pool_grow(int want)
{
    sigset_t all, old;
    sigfillset(&all);
    /* Workers block every signal, so Ctrl-C still reaches Python's main thread. */
    pthread_sigmask(SIG_SETMASK, &all, &old);
    while (pool.nworkers < want) {
        pthread_t th;
        pthread_attr_t attr;
        pthread_attr_init(&attr);
        pthread_attr_setdetachstate(&attr, PTHREAD_CREATE_DETACHED);
        const int rc = pthread_create(&th, &attr, pool_worker, (void *)(intptr_t)(pool.nworkers + 1));
        pthread_attr_destroy(&attr);
        if (rc != 0)
            break;
        pool.nworkers++;
    }
    pthread_sigmask(SIG_SETMASK, &old, NULL);
    return pool.nworkers;
}

/* In a forked child the workers do not exist: start afresh. */
static void pool_atfork_child(void)
{
    pthread_mutex_init(&pool.mu, NULL);
    pthread_mutex_init(&pool.busy, NULL);
    pthread_cond_init(&pool.wake, NULL);
    pthread_cond_init(&pool.done, NULL);
    pool.nworkers = 0;
}

/* One step over nblocks blocks on up to nt threads (nt >= 2); alone if the pool is busy or has no worker. */
static Py_ssize_t pool_step(Kernel *k, Py_ssize_t nblocks, int nt)
{
    if (pthread_mutex_trylock(&pool.busy) != 0)
        return step_blocks(k, 0, nblocks);
    pthread_mutex_lock(&pool.mu);
    if (pool.nworkers < nt - 1)
        nt = pool_grow(nt - 1) + 1;
    if (nt < 2) {
        pthread_mutex_unlock(&pool.mu);
        pthread_mutex_unlock(&pool.busy);
        return step_blocks(k, 0, nblocks);
    }
    const uint32_t gen = ++pool.gen;
    pool.k = k;
    pool.nblocks = (uint32_t)nblocks;
    pool.nthreads = nt;
    __atomic_store_n(&pool.finished, 0, __ATOMIC_RELAXED);
    __atomic_store_n(&pool.ndone, 0, __ATOMIC_RELAXED);
    __atomic_store_n(&pool.claim, (uint64_t)gen << 32, __ATOMIC_RELEASE);
    pthread_cond_broadcast(&pool.wake);
    pthread_mutex_unlock(&pool.mu);

    pool_claim(k, gen, (uint32_t)nblocks);
    for (int spin = 0; spin < JOIN_SPIN && __atomic_load_n(&pool.finished, __ATOMIC_ACQUIRE) < (uint32_t)nblocks; ++spin)
        CPU_RELAX();
    pthread_mutex_lock(&pool.mu);
    while (__atomic_load_n(&pool.finished, __ATOMIC_ACQUIRE) < (uint32_t)nblocks)
        pthread_cond_wait(&pool.done, &pool.mu);
    const Py_ssize_t ndone = __atomic_load_n(&pool.ndone, __ATOMIC_ACQUIRE);
    pthread_mutex_unlock(&pool.mu);
    pthread_mutex_unlock(&pool.busy);
    return ndone;
}

/* Cores this process may run on (its affinity mask), at least 1. */
static int cpu_count(void)
{
#ifdef __linux__
    cpu_set_t set;
    if (sched_getaffinity(0, sizeof set, &set) == 0) {
        const int c = CPU_COUNT(&set);
        if (c > 0)
            return c;
    }
#endif
    const long c = sysconf(_SC_NPROCESSORS_ONLN);
    return c > 0 ? (int)c : 1;
}

/* ---- Python glue ------------------------------------------------------- */

static void Kernel_dealloc(Kernel *self)
{
    for (int v = 0; v < self->nviews; ++v)
        PyBuffer_Release(&self->views[v]);
    free(self->cmd);
    Py_TYPE(self)->tp_free((PyObject *)self);
}

static int take_view(Kernel *self, PyObject *obj, const char *name, char fmt, Py_ssize_t count, void **out)
{
    Py_buffer *b = &self->views[self->nviews];
    if (PyObject_GetBuffer(obj, b, PyBUF_C_CONTIGUOUS | PyBUF_FORMAT | PyBUF_WRITABLE) < 0)
        return -1;
    self->nviews++;
    const char *f = b->format ? b->format : "B";
    if (*f == '<' || *f == '=' || *f == '@') f++;
    const int same = f[0] == fmt || (fmt == 'B' && f[0] == '?');
    if (!same || f[1] != '\0' || b->len != count * b->itemsize) {
        PyErr_Format(PyExc_ValueError, "Kernel: array '%s' must be C-contiguous '%c' with %zd items", name, fmt, count);
        return -1;
    }
    *out = b->buf;
    return 0;
}

static int Kernel_init(Kernel *self, PyObject *args, PyObject *kwds)
{
    static char *kwlist[] = {"task", "state", "coef", "ring", "target", "obs", "reward", "flags",
                             "steps", "arrival", "inside", "terminated", "truncated", "arrived", "failed",
                             "held", "t", "arrival_time", "hold", "done", NULL};
    PyObject *task, *st, *co, *ri, *tg, *ob, *rw, *fl, *sp, *ar, *in;
    PyObject *oterm, *otrunc, *oarr, *ofail, *oheld, *ot, *oat, *ohold, *odone = NULL;
    if (self->nviews) {
        PyErr_SetString(PyExc_RuntimeError, "Kernel is already initialised");
        return -1;
    }
    if (!PyArg_ParseTupleAndKeywords(args, kwds, "O!OOOOOOOOOOOOOOOOOO|O", kwlist, &PyDict_Type, &task,
                                     &st, &co, &ri, &tg, &ob, &rw, &fl, &sp, &ar, &in, &oterm, &otrunc,
                                     &oarr, &ofail, &oheld, &ot, &oat, &ohold, &odone))
        return -1;
    Task *T = &self->task;
#define GETF(key, dst)                                                                      \
    do {                                                                                    \
        PyObject *v_ = PyDict_GetItemString(task, key);                                     \
        if (!v_) { PyErr_Format(PyExc_KeyError, "Kernel task is missing '%s'", key); return -1; } \
        dst = PyFloat_AsDouble(v_);                                                         \
        if (PyErr_Occurred()) return -1;                                                    \
    } while (0)
    double n_d, nsub_d, delay_d, lag_d;
    GETF("n", n_d); GETF("substeps", nsub_d); GETF("delay_steps", delay_d); GETF("lag", lag_d);
    GETF("dt", T->dt); GETF("lag_w0", T->lagw.w0); GETF("lag_wh", T->lagw.wh); GETF("lag_w1", T->lagw.w1);
    GETF("lag_e1", T->lagw.e1); GETF("umin", T->umin); GETF("umax", T->umax);
    GETF("w_time", T->w_time); GETF("w_power", T->w_power); GETF("fail_penalty", T->fail_penalty);
    GETF("shaping", T->shaping); GETF("arrive_r2", T->arrive_r2); GETF("arrive_v2", T->arrive_v2);
    GETF("box_x", T->box_x); GETF("box_z", T->box_z); GETF("max_pitch", T->max_pitch);
    GETF("shaping_speed", T->shaping_speed); GETF("shaping_near", T->shaping_near);
    GETF("shaping_discount", T->shaping_discount);
    double max_steps_d, hold_steps_d, term_d;
    GETF("max_steps", max_steps_d); GETF("hold_steps", hold_steps_d); GETF("terminate_on_arrival", term_d);
    /* The clocks are int32: a limit beyond them would wrap (and the cast of such a double is undefined). */
    if (!(max_steps_d >= 1.0 && max_steps_d <= (double)INT32_MAX) ||
        !(hold_steps_d >= 0.0 && hold_steps_d < (double)INT32_MAX)) {
        char msg[200]; /* PyErr_Format has no %g */
        snprintf(msg, sizeof msg, "Kernel: max_steps must lie in [1, %d] and hold_steps in [0, %d] (int32 step "
                 "clocks), got max_steps=%.17g, hold_steps=%.17g", (int)INT32_MAX, (int)INT32_MAX - 1,
                 max_steps_d, hold_steps_d);
        PyErr_SetString(PyExc_ValueError, msg);
        return -1;
    }
    T->max_steps = (int32_t)max_steps_d;
    T->hold_steps = (int32_t)hold_steps_d;
    T->term_arrival = term_d != 0.0;
    GETF("bias_x", T->obs_bias[0]); GETF("bias_z", T->obs_bias[1]); GETF("bias_vx", T->obs_bias[2]);
    GETF("bias_vz", T->obs_bias[3]); GETF("bias_theta", T->obs_bias[4]); GETF("bias_q", T->obs_bias[5]);
#undef GETF
    self->n = (Py_ssize_t)n_d;
    T->arrive_r = sqrt(T->arrive_r2);
    T->nsub = (int)nsub_d;
    T->delay = (int)delay_d;
    T->lag = lag_d != 0.0;
    T->h = T->dt / T->nsub;
    if (self->n < 1 || T->nsub < 1 || T->delay < 0 || T->max_steps < 1 || T->hold_steps < 0) {
        PyErr_SetString(PyExc_ValueError, "Kernel: need n >= 1, substeps >= 1, delay_steps >= 0, max_steps >= 1, "
                        "hold_steps >= 0");
        return -1;
    }
    const Py_ssize_t n = self->n, d = T->delay > 0 ? T->delay : 1;
    if (take_view(self, st, "state", 'd', NS * n, (void **)&self->state) < 0 ||
        take_view(self, co, "coef", 'd', NC * n, (void **)&self->coef) < 0 ||
        take_view(self, ri, "ring", 'd', d * 2 * n, (void **)&self->ring) < 0 ||
        take_view(self, tg, "target", 'd', 2 * n, (void **)&self->target) < 0 ||
        take_view(self, ob, "obs", 'f', 6 * n, (void **)&self->obs) < 0 ||
        take_view(self, rw, "reward", 'd', n, (void **)&self->reward) < 0 ||
        take_view(self, fl, "flags", 'B', n, (void **)&self->flags) < 0 ||
        take_view(self, sp, "steps", 'i', n, (void **)&self->steps) < 0 ||
        take_view(self, ar, "arrival", 'i', n, (void **)&self->arrival) < 0 ||
        take_view(self, in, "inside", 'i', n, (void **)&self->inside) < 0 ||
        take_view(self, oterm, "terminated", 'B', n, (void **)&self->o_term) < 0 ||
        take_view(self, otrunc, "truncated", 'B', n, (void **)&self->o_trunc) < 0 ||
        take_view(self, oarr, "arrived", 'B', n, (void **)&self->o_arrived) < 0 ||
        take_view(self, ofail, "failed", 'B', n, (void **)&self->o_failed) < 0 ||
        take_view(self, oheld, "held", 'B', n, (void **)&self->o_held) < 0 ||
        take_view(self, ot, "t", 'd', n, (void **)&self->o_t) < 0 ||
        take_view(self, oat, "arrival_time", 'd', n, (void **)&self->o_arrival_t) < 0 ||
        take_view(self, ohold, "hold", 'd', n, (void **)&self->o_hold) < 0 ||
        (odone && odone != Py_None && take_view(self, odone, "done", 'B', n, (void **)&self->o_done) < 0))
        return -1;
    self->cmd = malloc(2 * n * sizeof(double));
    if (!self->cmd) {
        PyErr_NoMemory();
        return -1;
    }
    return 0;
}

/* Reads, checks and clips the action, then steps every drone. strict: the action must also have
 * shape (n, 2), or (2,) when n = 1. Returns -1 with an exception set on failure: TypeError for
 * anything but such a C-contiguous float32/float64 array (the caller converts and retries),
 * ValueError for a non-finite value (nothing stepped). */
static int kernel_advance(Kernel *self, PyObject *action, int strict)
{
    const Py_ssize_t n = self->n;
    const Task *T = &self->task;
    Py_buffer b;
    if (!self->cmd) {
        PyErr_SetString(PyExc_RuntimeError, "Kernel is not initialised");
        return -1;
    }
    if (PyObject_GetBuffer(action, &b, PyBUF_C_CONTIGUOUS | PyBUF_FORMAT) < 0) {
        PyErr_Clear();
        PyErr_SetString(PyExc_TypeError, "action must be a C-contiguous float32/float64 buffer");
        return -1;
    }
    const char *f = b.format ? b.format : "B";
    if (*f == '<' || *f == '=' || *f == '@') f++;
    const int is32 = f[0] == 'f' && f[1] == '\0', is64 = f[0] == 'd' && f[1] == '\0';
    const int shaped = !strict || (b.ndim == 2 && b.shape[0] == n && b.shape[1] == 2) ||
                       (n == 1 && b.ndim == 1 && b.shape[0] == 2);
    if (!(is32 || is64) || b.len != 2 * n * b.itemsize || !shaped) {
        PyBuffer_Release(&b);
        PyErr_Format(PyExc_TypeError, "action must be a float32/float64 array of shape (%zd, 2)", n);
        return -1;
    }
    const float *a32 = (const float *)b.buf;
    const double *a64 = (const double *)b.buf;
    for (Py_ssize_t i = 0; i < n; ++i) {
        for (int c = 0; c < 2; ++c) {
            double v = is32 ? (double)a32[2 * i + c] : a64[2 * i + c];
            if (!is_finite_bits(v)) {
                char msg[160];
                PyBuffer_Release(&b);
                snprintf(msg, sizeof msg, "action contains a non-finite value (u%d = %g) for drone %zd; "
                         "the state was left unchanged", c + 1, v, i);
                PyErr_SetString(PyExc_ValueError, msg);
                return -1;
            }
            self->cmd[c * n + i] = v < T->umin ? T->umin : (v > T->umax ? T->umax : v);
        }
    }
    PyBuffer_Release(&b);

    const Py_ssize_t nblocks = (n + BLOCK - 1) / BLOCK;
    Py_ssize_t ndone = 0;
    int nt = 1, timed = 0, mode = 0;
    if (n >= PAR_MIN) {
        nt = self->max_threads > 0 ? self->max_threads : cpu_count();
        if (nt > nblocks) nt = (int)nblocks;
        if (nt > MAX_WORKERS + 1) nt = MAX_WORKERS + 1;
        if (self->max_threads == 0 && nt > 1) {
            /* Auto: the faster of one thread and the pool, as measured on recent steps. */
            timed = 1;
            if (self->cost[0] == 0.0 || self->cost[1] == 0.0)
                mode = self->cost[0] != 0.0;
            else
                mode = (self->cost[1] < self->cost[0]) ^ (++self->calls % PROBE == 0);
            if (mode == 0)
                nt = 1;
        }
    }
    struct timespec t0, t1;
    if (timed)
        clock_gettime(CLOCK_MONOTONIC, &t0);
    if (nt <= 1) {
        ndone = step_blocks(self, 0, nblocks);
    } else {
        Py_BEGIN_ALLOW_THREADS
        ndone = pool_step(self, nblocks, nt);
        Py_END_ALLOW_THREADS
    }
    if (timed) {
        clock_gettime(CLOCK_MONOTONIC, &t1);
        const double dt = (double)(t1.tv_sec - t0.tv_sec) + 1e-9 * (double)(t1.tv_nsec - t0.tv_nsec);
        self->cost[mode] = self->cost[mode] == 0.0 ? dt : 0.75 * self->cost[mode] + 0.25 * dt;
    }
    self->ndone = ndone;
    if (T->delay > 0)
        self->head = (self->head + T->nsub) % T->delay;
    return 0;
}

static PyObject *Kernel_step(Kernel *self, PyObject *action)
{
    if (kernel_advance(self, action, 0) < 0)
        return NULL;
    /* Drone 0's outcome, so the single environment needs no array indexing. */
    return Py_BuildValue("(di)", self->reward[0], (int)self->flags[0]);
}

/* advance: the batch environments' step (strict shape); returns ndone. */
static PyObject *Kernel_advance(Kernel *self, PyObject *action)
{
    if (kernel_advance(self, action, 1) < 0)
        return NULL;
    return PyLong_FromSsize_t(self->ndone);
}

/* step_env: the single environment's step (strict shape); drone 0's outcome as the single env reports it. */
static PyObject *Kernel_step_env(Kernel *self, PyObject *action)
{
    if (kernel_advance(self, action, 1) < 0)
        return NULL;
    const double dt = self->task.dt;
    const uint8_t fl = self->flags[0];
    const int32_t arrival = self->arrival[0], inside = self->inside[0];
    PyObject *at = arrival >= 0 ? PyFloat_FromDouble(arrival * dt) : (Py_INCREF(Py_None), Py_None);
    if (!at)
        return NULL;
    return Py_BuildValue("(dNNNNNdNd)", self->reward[0], PyBool_FromLong(fl & F_TERMINATED),
                         PyBool_FromLong(fl & F_TRUNCATED), PyBool_FromLong(fl & F_ARRIVED),
                         PyBool_FromLong(fl & F_FAILED), PyBool_FromLong(fl & F_HELD), self->steps[0] * dt, at,
                         inside > 0 ? (inside - 1) * dt : 0.0);
}

static PyObject *Kernel_observe(Kernel *self, PyObject *Py_UNUSED(ignored))
{
    if (!self->cmd) {
        PyErr_SetString(PyExc_RuntimeError, "Kernel is not initialised");
        return NULL;
    }
    observe_range(self, 0, self->n);
    Py_RETURN_NONE;
}

/* A C-contiguous int64 buffer of drone numbers, or -1 (TypeError naming `who`). */
static int get_index(PyObject *obj, Py_buffer *b, const char *who)
{
    if (PyObject_GetBuffer(obj, b, PyBUF_C_CONTIGUOUS | PyBUF_FORMAT) < 0)
        return -1;
    const char *f = b->format ? b->format : "B";
    if (*f == '<' || *f == '=' || *f == '@') f++;
    if (!((f[0] == 'q' || f[0] == 'l') && f[1] == '\0' && b->itemsize == 8)) {
        PyBuffer_Release(b);
        PyErr_Format(PyExc_TypeError, "%s: index must be a C-contiguous int64 array", who);
        return -1;
    }
    return 0;
}

/* restart(idx): new episodes for drones idx (int64 buffer): clocks, flags and outcome cleared,
 * obs recomputed from the state Python has just written. */
static PyObject *Kernel_restart(Kernel *self, PyObject *index)
{
    Py_buffer b;
    if (!self->cmd) {
        PyErr_SetString(PyExc_RuntimeError, "Kernel is not initialised");
        return NULL;
    }
    if (get_index(index, &b, "restart") < 0)
        return NULL;
    const int64_t *idx = (const int64_t *)b.buf;
    const Py_ssize_t k = b.len / 8;
    uint64_t nan_bits = 0x7ff8000000000000ULL;
    double nan_v;
    memcpy(&nan_v, &nan_bits, sizeof nan_v);
    for (Py_ssize_t j = 0; j < k; ++j)  /* negative indices count from the end, as in numpy */
        if (idx[j] < -self->n || idx[j] >= self->n) {
            PyBuffer_Release(&b);
            PyErr_Format(PyExc_IndexError, "restart: drone %lld out of range [0, %zd)", (long long)idx[j], self->n);
            return NULL;
        }
    for (Py_ssize_t j = 0; j < k; ++j) {
        const Py_ssize_t i = (Py_ssize_t)(idx[j] < 0 ? idx[j] + self->n : idx[j]);
        self->steps[i] = 0;
        self->arrival[i] = -1;
        self->inside[i] = 0;
        self->flags[i] = 0;
        self->o_term[i] = self->o_trunc[i] = self->o_arrived[i] = self->o_failed[i] = self->o_held[i] = 0;
        if (self->o_done)
            self->o_done[i] = 0;
        self->o_t[i] = 0.0;
        self->o_hold[i] = 0.0;
        self->o_arrival_t[i] = nan_v;
        observe_range(self, i, i + 1);
    }
    PyBuffer_Release(&b);
    Py_RETURN_NONE;
}

/* A C-contiguous buffer of `count` float64 values (`what` names it in the error), or -1 (TypeError). */
static int get_f64(PyObject *obj, Py_buffer *b, Py_ssize_t count, const char *what)
{
    if (PyObject_GetBuffer(obj, b, PyBUF_C_CONTIGUOUS | PyBUF_FORMAT) < 0)
        return -1;
    const char *f = b->format ? b->format : "B";
    if (*f == '<' || *f == '=' || *f == '@') f++;
    if (!(f[0] == 'd' && f[1] == '\0') || b->len != count * 8) {
        PyBuffer_Release(b);
        PyErr_Format(PyExc_TypeError, "place: %s must be a C-contiguous float64 array of %zd values", what, count);
        return -1;
    }
    return 0;
}

/* place(idx, states, targets, throttle): new episodes for drones idx (int64) at absolute states
 * (k x 6 float64) with targets (k x 2): motors and every delay slot at `throttle`, then restart(idx).
 * Non-finite states or targets raise ValueError before anything changes. */
static PyObject *Kernel_place(Kernel *self, PyObject *args)
{
    PyObject *index, *st, *tg;
    double thr;
    if (!self->cmd) {
        PyErr_SetString(PyExc_RuntimeError, "Kernel is not initialised");
        return NULL;
    }
    if (!PyArg_ParseTuple(args, "OOOd", &index, &st, &tg, &thr))
        return NULL;
    Py_buffer bi, bs, bt;
    if (get_index(index, &bi, "place") < 0)
        return NULL;
    const Py_ssize_t k = bi.len / 8, n = self->n;
    if (get_f64(st, &bs, 6 * k, "states") < 0) {
        PyBuffer_Release(&bi);
        return NULL;
    }
    if (get_f64(tg, &bt, 2 * k, "targets") < 0) {
        PyBuffer_Release(&bi);
        PyBuffer_Release(&bs);
        return NULL;
    }
    const int64_t *idx = (const int64_t *)bi.buf;
    const double *S = (const double *)bs.buf, *G = (const double *)bt.buf;
    const char *err = NULL;
    for (Py_ssize_t j = 0; j < k && !err; ++j) {
        if (idx[j] < -n || idx[j] >= n)
            err = "index";
        for (int c = 0; c < 6; ++c)
            if (!is_finite_bits(S[6 * j + c])) err = "finite";
        for (int c = 0; c < 2; ++c)
            if (!is_finite_bits(G[2 * j + c])) err = "finite";
    }
    if (err) {
        if (err[0] == 'i')
            PyErr_Format(PyExc_IndexError, "place: a drone index is out of range [0, %zd)", n);
        else
            PyErr_SetString(PyExc_ValueError, "reset states and targets must be finite");
    } else {
        const Py_ssize_t nslots = self->task.delay > 0 ? self->task.delay : 1;
        for (Py_ssize_t j = 0; j < k; ++j) {
            const Py_ssize_t i = (Py_ssize_t)(idx[j] < 0 ? idx[j] + n : idx[j]);
            for (int c = 0; c < 6; ++c)
                self->state[c * n + i] = S[6 * j + c];
            self->state[S_M1 * n + i] = self->state[S_M2 * n + i] = thr;
            self->target[i] = G[2 * j];
            self->target[n + i] = G[2 * j + 1];
            for (Py_ssize_t d = 0; d < nslots; ++d)
                self->ring[d * 2 * n + i] = self->ring[d * 2 * n + n + i] = thr;
        }
    }
    PyBuffer_Release(&bs);
    PyBuffer_Release(&bt);
    PyBuffer_Release(&bi);
    if (err)
        return NULL;
    return Kernel_restart(self, index);
}

static PyObject *Kernel_get_head(Kernel *self, void *Py_UNUSED(closure))
{
    return PyLong_FromSsize_t(self->head);
}

static PyObject *Kernel_get_ndone(Kernel *self, void *Py_UNUSED(closure))
{
    return PyLong_FromSsize_t(self->ndone);
}

static PyObject *Kernel_get_max_threads(Kernel *self, void *Py_UNUSED(closure))
{
    return PyLong_FromLong(self->max_threads);
}

static int Kernel_set_max_threads(Kernel *self, PyObject *value, void *Py_UNUSED(closure))
{
    long v = value ? PyLong_AsLong(value) : -1;
    if (v == -1 && PyErr_Occurred()) return -1;
    if (v < 0) {
        PyErr_SetString(PyExc_ValueError, "max_threads must be >= 0 (0: every core this process may use)");
        return -1;
    }
    self->max_threads = (int)v;
    return 0;
}

static PyMethodDef Kernel_methods[] = {
    {"step", (PyCFunction)Kernel_step, METH_O,
     "step(action): advance every drone by one control period.\n\n"
     "action: C-contiguous float32/float64 array of shape (n, 2). Non-finite values raise\n"
     "ValueError before anything changes; finite values are clipped to the throttle limits.\n"
     "Returns (reward, flags) of drone 0."},
    {"advance", (PyCFunction)Kernel_advance, METH_O,
     "advance(action): step() for the batch environments: action must have shape (n, 2) ((2,) also\n"
     "when n = 1), else TypeError (convert and retry). Returns ndone."},
    {"step_env", (PyCFunction)Kernel_step_env, METH_O,
     "step_env(action): step() for the environments: action must have shape (n, 2) ((2,) also when n = 1),\n"
     "else TypeError (convert and retry). Returns drone 0's (reward, terminated, truncated, arrived,\n"
     "failed, held, t, arrival_time or None, hold)."},
    {"observe", (PyCFunction)Kernel_observe, METH_NOARGS, "Recompute obs from state (after a reset)."},
    {"restart", (PyCFunction)Kernel_restart, METH_O,
     "restart(idx): clear the clocks, flags and outcome of drones idx (int64 array) and recompute their obs."},
    {"place", (PyCFunction)Kernel_place, METH_VARARGS,
     "place(idx, states, targets, throttle): drones idx (int64) at absolute states ((k, 6) float64) with\n"
     "targets ((k, 2) float64), motors and delay line at throttle, then restart(idx). Non-finite\n"
     "values raise ValueError and change nothing."},
    {NULL, NULL, 0, NULL}};

static PyGetSetDef Kernel_getset[] = {
    {"head", (getter)Kernel_get_head, NULL, "Read position of the delay ring buffer.", NULL},
    {"ndone", (getter)Kernel_get_ndone, NULL, "Drones terminated or truncated by the last step.", NULL},
    {"max_threads", (getter)Kernel_get_max_threads, (setter)Kernel_set_max_threads,
     "Threads for a step of at least PAR_MIN drones, the caller included (0, the default: every core "
     "this process may use, or the calling thread alone while that measures faster); smaller steps "
     "always run on the calling thread.", NULL},
    {NULL, NULL, NULL, NULL, NULL}};

static PyTypeObject KernelType = {
    PyVarObject_HEAD_INIT(NULL, 0)
    .tp_name = "quad2d_env._sim.Kernel",
    .tp_doc = "Steps N planar quadrotors over arrays owned by quad2d_env.simulator.Simulator.",
    .tp_basicsize = sizeof(Kernel),
    .tp_flags = Py_TPFLAGS_DEFAULT,
    .tp_new = PyType_GenericNew,
    .tp_init = (initproc)Kernel_init,
    .tp_dealloc = (destructor)Kernel_dealloc,
    .tp_methods = Kernel_methods,
    .tp_getset = Kernel_getset,
};

static struct PyModuleDef simmodule = {PyModuleDef_HEAD_INIT, "_sim", "Native planar-quadrotor kernel.", -1, NULL, NULL, NULL, NULL, NULL};

PyMODINIT_FUNC PyInit__sim(void)
{
    if (PyType_Ready(&KernelType) < 0)
        return NULL;
    static int atfork_done = 0;
    if (!atfork_done && pthread_atfork(NULL, NULL, pool_atfork_child) == 0)
        atfork_done = 1;
    PyObject *m = PyModule_Create(&simmodule);
    if (!m)
        return NULL;
    Py_INCREF(&KernelType);
    if (PyModule_AddObject(m, "Kernel", (PyObject *)&KernelType) < 0) {
        Py_DECREF(&KernelType);
        Py_DECREF(m);
        return NULL;
    }
    PyModule_AddIntConstant(m, "BLOCK", BLOCK);
    PyModule_AddIntConstant(m, "PAR_MIN", PAR_MIN);
    PyModule_AddIntConstant(m, "CPU_COUNT", cpu_count());
    return m;
}
