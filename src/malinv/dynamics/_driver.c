/* malinv integration driver.
 *
 * Compiled after the header that malinv.dynamics._abi writes (sizes, the scheme's
 * tableau, the argument structs, the tables of generated functions) and linked with
 * the CasADi-generated model code into one shared library (see _compiled.py). It
 * loops one step of the 8th-order Dormand-Prince scheme over integration panels for
 * one or many parameter sets, splits each panel into equal substeps so that the body
 * turns at most `max_turn` rad a substep, and evaluates the 7th-order dense output at
 * the samples as it passes them. Nothing is padded and no per-step data is stored:
 * memory grows with the samples only.
 *
 * A step is either a monolithic generated function (the state, or the state and its
 * sensitivities along fixed directions: MALINV_STEPS) or this file's loop over the
 * scheme's stages, which calls the generated right-hand side with its derivative
 * along the directions asked (MALINV_LOOP) and propagates the exact derivative of the
 * discrete step, the same as CasADi's forward mode on the monolithic step.
 *
 * Every call is bounded: at most `max_steps` substeps in all, a body turning faster
 * than `max_rate` is a diverged motion, and a nonzero `*cancel` stops the call at the
 * next substep.
 *
 * The Python twin of this loop is `malinv.dynamics.integrator._run_python` (used
 * without a C compiler); the tests hold the two equal.
 */

#include <math.h>
#include <signal.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

/* ---- Interrupts ----
 *
 * While a long call runs, Python cannot run its own signal handlers. For the length of
 * a call from Python's main thread, malinv_watch puts a handler on SIGINT and SIGTERM
 * that sets the call's cancel flag and then does what the handler it replaced would
 * have done (Python's: note the signal, so that Python raises KeyboardInterrupt, or the
 * program's exception, as soon as the call returns). A signal that was ignored stays
 * ignored. malinv_unwatch puts the previous handlers back. */

static volatile int *malinv_cancel_flag;
static struct sigaction malinv_previous[2];
static const int malinv_signals[2] = {SIGINT, SIGTERM};

static void malinv_on_signal(int sig, siginfo_t *info, void *context) {
    struct sigaction *old = &malinv_previous[sig == SIGINT ? 0 : 1];
    if (!(old->sa_flags & SA_SIGINFO) && old->sa_handler == SIG_IGN) return;
    if (malinv_cancel_flag) *malinv_cancel_flag = 1;
    if (old->sa_flags & SA_SIGINFO) {
        if (old->sa_sigaction) old->sa_sigaction(sig, info, context);
    } else if (old->sa_handler == SIG_DFL) {
        sigaction(sig, old, NULL); /* the default action: end the process */
        raise(sig);
    } else {
        old->sa_handler(sig);
    }
}

/* Route SIGINT and SIGTERM to `flag` (then to their previous handlers) until
 * malinv_unwatch. Returns 0, or -1 if a handler could not be set. */
int malinv_watch(volatile int *flag) {
    struct sigaction act;
    memset(&act, 0, sizeof(act));
    act.sa_sigaction = malinv_on_signal;
    act.sa_flags = SA_SIGINFO | SA_ONSTACK;
    sigemptyset(&act.sa_mask);
    malinv_cancel_flag = flag;
    for (int i = 0; i < 2; i++) {
        if (sigaction(malinv_signals[i], &act, &malinv_previous[i])) {
            for (int j = 0; j < i; j++) sigaction(malinv_signals[j], &malinv_previous[j], NULL);
            malinv_cancel_flag = NULL;
            return -1;
        }
    }
    return 0;
}

/* Put back the handlers malinv_watch replaced. */
void malinv_unwatch(void) {
    for (int i = 0; i < 2; i++) sigaction(malinv_signals[i], &malinv_previous[i], NULL);
    malinv_cancel_flag = NULL;
}

/* Dense-output polynomial of one component at step fraction s: coefficients c[0..6]
 * with stride `stride`; returns the increment over the step, and its s-derivative. */
static void malinv_dense(const double *c, int stride, double s, double *value, double *slope) {
    double v = 0.0, d = 0.0;
    for (int k = 0; k < MALINV_NDENSE; k++) {
        double f = c[(MALINV_NDENSE - 1 - k) * stride];
        double factor = (k % 2 == 0) ? s : 1.0 - s;
        double dfactor = (k % 2 == 0) ? 1.0 : -1.0;
        v += f;
        d = d * factor + v * dfactor;
        v *= factor;
    }
    *value = v;
    *slope = d;
}

/* The state (and sensitivities) at fraction s of the step that starts at z with
 * dense coefficients F; writes the first n_rows components of x (7) and of S
 * (7 x n_dir, direction fastest): 4 (the quaternion) suffice for the nozzle. */
static void malinv_at(const double *z, const double *F, int n_dir, int n_rows, double s,
                      double dfrac, int ign_col, double *x, double *S) {
    double slope[MALINV_NX];
    for (int i = 0; i < n_rows; i++) {
        double v, d;
        malinv_dense(F + i, MALINV_NX, s, &v, &d);
        x[i] = z[i] + v;
        slope[i] = d;
    }
    for (int r = 0; r < n_dir; r++) {
        const double *dF = F + MALINV_NX * MALINV_NDENSE + r * MALINV_NX * MALINV_NDENSE;
        for (int i = 0; i < n_rows; i++) {
            double v, d;
            malinv_dense(dF + i, MALINV_NX, s, &v, &d);
            double extra = (r == ign_col) ? slope[i] * dfrac : 0.0;
            S[i * n_dir + r] = z[MALINV_NX + r * MALINV_NX + i] + v + extra;
        }
    }
}

/* Nozzle X, Y = L (2(xz + wy), 2(yz - wx)) of the state, and its sensitivities
 * (S: 4 x n_dir, direction fastest; NULL with n_dir = 0). */
void malinv_xy(const double *x, const double *S, int n_dir, double L, double *out) {
    double w = x[0], a = x[1], b = x[2], c = x[3];
    out[0] = 2.0 * L * (a * c + w * b);
    out[1] = 2.0 * L * (b * c - w * a);
    double jx[4] = {b, c, w, a}, jy[4] = {-a, -w, c, b};
    for (int r = 0; r < n_dir; r++) {
        double sx = 0.0, sy = 0.0;
        for (int i = 0; i < 4; i++) {
            sx += jx[i] * S[i * n_dir + r];
            sy += jy[i] * S[i * n_dir + r];
        }
        out[2 + r] = 2.0 * L * sx;
        out[2 + n_dir + r] = 2.0 * L * sy;
    }
}

static int malinv_finite(const double *v, int n) {
    for (int i = 0; i < n; i++) {
        if (!isfinite(v[i])) return 0;
    }
    return 1;
}

/* Work space of one step: the generated functions' argument, result and work arrays,
 * the state buffers of one set and, for the stage loop, the stages and seeds. */
typedef struct {
    malinv_eval_t eval;                       /* a monolithic step, or NULL: the loop */
    malinv_eval_t chunk_eval[MALINV_MAX_DIR]; /* the loop: tangent call per chunk */
    int chunk_r0[MALINV_MAX_DIR], n_chunk;
    int n_dir, nz, nF, ign;
    const casadi_real **arg;
    casadi_real **res;
    casadi_int *iw;
    casadi_real *w;
    double *buf, *zn, *zp, *F, *x, *S;
    double *K, *xi, *acc, *D, *dp, *dtau; /* the loop */
} malinv_ws;

/* Free what malinv_ws_init allocated; safe on a work space it failed to fill. */
static void malinv_ws_free(malinv_ws *ws) {
    free(ws->arg); free(ws->res); free(ws->iw); free(ws->w); free(ws->buf);
    ws->arg = NULL; ws->res = NULL; ws->iw = NULL; ws->w = NULL; ws->buf = NULL;
}

static void malinv_max_work(malinv_work_t work, casadi_int *sz) {
    casadi_int a, r, i, w;
    work(&a, &r, &i, &w);
    if (a > sz[0]) sz[0] = a;
    if (r > sz[1]) sz[1] = r;
    if (i > sz[2]) sz[2] = i;
    if (w > sz[3]) sz[3] = w;
}

/* Set up the work space of step `step` (an index of MALINV_STEPS), or of the stage
 * loop on `stand` along the n_dir directions seeding parameters dir_param (-1: none),
 * ign the direction of the ignition time (-1: none). On failure the work space holds
 * only what malinv_ws_free releases; the caller frees it, once. */
static int malinv_ws_init(malinv_ws *ws, int step, int stand, int n_dir, const int *dir_param,
                          int ign) {
    memset(ws, 0, sizeof(*ws));
    casadi_int sz[4] = {8, 2, 1, 1};
    if (step >= 0) {
        if (step >= MALINV_N_STEPS || MALINV_STEPS[step].n_dir != n_dir) {
            return MALINV_BAD_ARGUMENTS;
        }
        ws->eval = MALINV_STEPS[step].eval;
        malinv_max_work(MALINV_STEPS[step].work, sz);
    } else {
        if (stand < 0 || stand >= MALINV_N_LOOP || n_dir < 1 || n_dir > MALINV_MAX_DIR) {
            return MALINV_BAD_ARGUMENTS;
        }
        for (int r0 = 0; r0 < n_dir;) {
            int c = 0;
            while (MALINV_CHUNKS[c] > n_dir - r0) c++;
            ws->chunk_eval[ws->n_chunk] = MALINV_LOOP[stand].eval[c];
            ws->chunk_r0[ws->n_chunk++] = r0;
            malinv_max_work(MALINV_LOOP[stand].work[c], sz);
            r0 += MALINV_CHUNKS[c];
        }
    }
    if (ign >= n_dir) return MALINV_BAD_ARGUMENTS;
    ws->n_dir = n_dir;
    ws->ign = ign;
    ws->nz = MALINV_NX * (1 + n_dir);
    ws->nF = MALINV_NX * MALINV_NDENSE * (1 + n_dir);
    int nz = ws->nz;
    size_t loop = ws->eval ? 0
                           : (size_t)(MALINV_NSTAGE + 2 + MALINV_ND_ROWS) * nz +
                                 (size_t)(MALINV_NPARAM + 1) * n_dir;
    ws->arg = malloc(sizeof(casadi_real *) * sz[0]);
    ws->res = malloc(sizeof(casadi_real *) * sz[1]);
    ws->iw = malloc(sizeof(casadi_int) * sz[2]);
    ws->w = malloc(sizeof(casadi_real) * sz[3]);
    ws->buf = malloc(sizeof(double) * (2 * nz + ws->nF + 8 * nz + loop));
    if (!ws->arg || !ws->res || !ws->iw || !ws->w || !ws->buf) return MALINV_NO_MEMORY;
    ws->zn = ws->buf;
    ws->zp = ws->zn + nz;
    ws->F = ws->zp + nz;
    ws->x = ws->F + ws->nF;
    ws->S = ws->x + MALINV_NX;
    if (!ws->eval) {
        ws->K = ws->x + 8 * nz;
        ws->xi = ws->K + MALINV_NSTAGE * nz;
        ws->acc = ws->xi + nz;
        ws->D = ws->acc + nz;
        ws->dp = ws->D + MALINV_ND_ROWS * nz;
        ws->dtau = ws->dp + MALINV_NPARAM * n_dir;
        memset(ws->dp, 0, sizeof(double) * MALINV_NPARAM * n_dir);
        for (int r = 0; r < n_dir; r++) {
            int k = dir_param ? dir_param[r] : -1;
            if (k >= MALINV_NPARAM) return MALINV_BAD_ARGUMENTS;
            if (k >= 0) ws->dp[MALINV_NPARAM * r + k] = 1.0;
        }
    }
    return MALINV_OK;
}

/* acc = sum_b V[b] K[J[b]] over nz components (n >= 1 terms). */
static void malinv_combine(int n, const int *J, const double *V, const double *K, int nz,
                           double *acc) {
    const double *k0 = K + (size_t)J[0] * nz;
    for (int q = 0; q < nz; q++) acc[q] = V[0] * k0[q];
    for (int b = 1; b < n; b++) {
        const double *kb = K + (size_t)J[b] * nz;
        double v = V[b];
        for (int q = 0; q < nz; q++) acc[q] += v * kb[q];
    }
}

/* One step of the scheme by its stages, with the exact derivative of the discrete
 * step along the work space's directions: z = [x; S] (S column-major), zn likewise,
 * F = [vec(F); vec(dF)] as the monolithic sensitivity steps return them. */
static int malinv_rk(malinv_ws *ws, const double *z, const double *p, const double *c,
                     const double *d, double *zn, double *F) {
    int nz = ws->nz, k = ws->n_dir, g = ws->ign;
    double t_ign = p[2];
    double tau0 = d[0] + (d[1] - 1.0) * t_ign, h = d[2] + d[3] * t_ign;
    double dtau0 = g >= 0 ? d[1] - 1.0 : 0.0, dh = g >= 0 ? d[3] : 0.0;
    const double *seg = d + 4;
    double *K = ws->K, *xi = ws->xi, *acc = ws->acc, *dtau = ws->dtau;
    memset(dtau, 0, sizeof(double) * k);
    for (int i = 0; i < MALINV_NSTAGE; i++) {
        int a0 = MALINV_TA_START[i], n = MALINV_TA_START[i + 1] - a0;
        if (n == 0) {
            memcpy(xi, z, sizeof(double) * nz);
        } else {
            malinv_combine(n, MALINV_TA_J + a0, MALINV_TA_V + a0, K, nz, acc);
            for (int q = 0; q < nz; q++) xi[q] = z[q] + h * acc[q];
            if (g >= 0) {
                for (int q = 0; q < MALINV_NX; q++) xi[MALINV_NX * (1 + g) + q] += dh * acc[q];
            }
        }
        if (i == MALINV_NEXT_STAGE) memcpy(zn, xi, sizeof(double) * nz);
        double tau = tau0 + MALINV_TC[i] * h;
        if (g >= 0) dtau[g] = dtau0 + MALINV_TC[i] * dh;
        double *Ki = K + (size_t)i * nz;
        for (int j = 0; j < ws->n_chunk; j++) {
            int r0 = ws->chunk_r0[j];
            ws->arg[0] = xi; ws->arg[1] = &tau; ws->arg[2] = p; ws->arg[3] = c;
            ws->arg[4] = seg; ws->arg[5] = xi + MALINV_NX * (1 + r0); ws->arg[6] = dtau + r0;
            ws->arg[7] = ws->dp + MALINV_NPARAM * r0;
            ws->res[0] = Ki; ws->res[1] = Ki + MALINV_NX * (1 + r0);
            if (ws->chunk_eval[j](ws->arg, ws->res, ws->iw, ws->w, 0)) return MALINV_EVAL_FAILED;
        }
    }
    double *D = ws->D;
    for (int r = 0; r < MALINV_ND_ROWS; r++) {
        malinv_combine(MALINV_ND_TERMS, MALINV_TD_J + r * MALINV_ND_TERMS,
                       MALINV_TD_V + r * MALINV_ND_TERMS, K, nz, D + (size_t)r * nz);
    }
    const double *K0 = K, *K12 = K + (size_t)MALINV_NEXT_STAGE * nz;
    for (int b = 0; b <= k; b++) {
        double *Fb = F + MALINV_NX * MALINV_NDENSE * b;
        int o = MALINV_NX * b;
        for (int q = 0; q < MALINV_NX; q++) {
            double delta = zn[o + q] - z[o + q];
            Fb[q] = delta;
            Fb[MALINV_NX + q] = h * K0[o + q] - delta;
            Fb[2 * MALINV_NX + q] = 2.0 * delta - h * (K12[o + q] + K0[o + q]);
            for (int r = 0; r < MALINV_ND_ROWS; r++) {
                Fb[(3 + r) * MALINV_NX + q] = h * D[(size_t)r * nz + o + q];
            }
        }
    }
    if (g >= 0) { /* the step's length moves with the ignition time */
        double *Fb = F + MALINV_NX * MALINV_NDENSE * (1 + g);
        for (int q = 0; q < MALINV_NX; q++) {
            Fb[MALINV_NX + q] += dh * K0[q];
            Fb[2 * MALINV_NX + q] -= dh * (K12[q] + K0[q]);
            for (int r = 0; r < MALINV_ND_ROWS; r++) {
                Fb[(3 + r) * MALINV_NX + q] += dh * D[(size_t)r * nz + q];
            }
        }
    }
    return MALINV_OK;
}

static int malinv_one_step(malinv_ws *ws, const double *z, const double *p, const double *c,
                       const double *d, double *zn, double *F) {
    if (!ws->eval) return malinv_rk(ws, z, p, c, d, zn, F);
    ws->arg[0] = z; ws->arg[1] = p; ws->arg[2] = c; ws->arg[3] = d;
    ws->res[0] = zn; ws->res[1] = F;
    return ws->eval(ws->arg, ws->res, ws->iw, ws->w, 0) ? MALINV_EVAL_FAILED : MALINV_OK;
}

static double malinv_rate(const double *z) {
    return sqrt(z[4] * z[4] + z[5] * z[5] + z[6] * z[6]);
}

/* The bounds of one call: substeps in all, the body's rate, the cancel flag. */
typedef struct {
    double max_turn, max_rate;
    long long max_steps, total;
    const volatile int *cancel;
} malinv_bounds;

/* Advance the state zc (nz) of one set across one panel pk (N_STEP_DATA values), in
 * equal substeps so that the body turns at most max_turn rad in one (redone finer if
 * it sped up), writing the output rows of samples s_i..s_end (none for s_i ==
 * s_end). Returns a status. */
static int malinv_panel(malinv_ws *ws, double *zc, const double *pi, const double *ci,
                        const double *pk, long long s_i0, long long s_end,
                        const double *sample_f, const double *sample_df, int mode,
                        double nozzle_z, malinv_bounds *bd, double *out, int n_out) {
    int nz = ws->nz, n_dir = ws->n_dir;
    double d[MALINV_NDATA];
    double t_ign = pi[2];
    double h = pk[2] + pk[3] * t_ign;
    double rate = malinv_rate(zc);
    if (!(rate <= bd->max_rate)) return isfinite(rate) ? MALINV_TOO_FAST : MALINV_NOT_FINITE;
    long long m = (long long)ceil(fabs(h) * rate / bd->max_turn);
    if (m < 1) m = 1;
    memcpy(ws->zp, zc, sizeof(double) * nz);
    for (int attempt = 0; attempt < 8; attempt++) {
        if (bd->total + m > bd->max_steps) return MALINV_TOO_MANY_STEPS;
        memcpy(zc, ws->zp, sizeof(double) * nz);
        memcpy(d + 4, pk + 4, sizeof(double) * (MALINV_NDATA - 4));
        long long s_i = s_i0;
        double peak = rate;
        for (long long j = 0; j < m; j++) {
            if (bd->cancel && *bd->cancel) return MALINV_CANCELLED;
            d[0] = pk[0] + (double)j * pk[2] / (double)m;
            d[1] = pk[1] + (double)j * pk[3] / (double)m;
            d[2] = pk[2] / (double)m;
            d[3] = pk[3] / (double)m;
            int status = malinv_one_step(ws, zc, pi, ci, d, ws->zn, ws->F);
            if (status) return status;
            if (!malinv_finite(ws->zn, nz)) return MALINV_NOT_FINITE;
            for (; s_i < s_end; s_i++) {
                double f = sample_f[s_i] * (double)m;
                long long js = (long long)floor(f);
                if (js > m - 1) js = m - 1;
                if (js < 0) js = 0;
                if (js != j) break;
                double dfrac = sample_df[s_i] * (double)m;
                malinv_at(zc, ws->F, n_dir, mode == 0 ? 4 : MALINV_NX, f - (double)js, dfrac,
                          ws->ign, ws->x, ws->S);
                double *o = out + (long long)n_out * s_i;
                if (mode == 0) {
                    malinv_xy(ws->x, ws->S, n_dir, nozzle_z, o);
                } else {
                    memcpy(o, ws->x, sizeof(double) * MALINV_NX);
                    memcpy(o + MALINV_NX, ws->S, sizeof(double) * MALINV_NX * n_dir);
                }
            }
            memcpy(zc, ws->zn, sizeof(double) * nz);
            double r = malinv_rate(zc);
            if (!(r <= bd->max_rate)) return MALINV_TOO_FAST;
            if (r > peak) peak = r;
        }
        /* The body sped up within the panel: redo it with finer substeps. */
        long long need = (long long)ceil(fabs(h) * peak / bd->max_turn);
        if (need <= m || attempt == 7) {
            bd->total += m;
            return MALINV_OK;
        }
        bd->total += m; /* the discarded pass counts against the bound too */
        m = need;
    }
    return MALINV_OK;
}

/* Run the parameter sets of `a` over their panels (the fields: _abi.RUN_FIELDS).
 * Returns a status (MALINV_OK, or why not); a->n_steps counts the substeps. */
static int malinv_run_body(malinv_run_args *a);
static int malinv_ukf_body(malinv_ukf_args *a);

int malinv_run(malinv_run_args *a) {
    if (!a) return MALINV_BAD_ARGUMENTS;
    int watched = a->watch && a->cancel && malinv_watch(a->cancel) == 0;
    int status = malinv_run_body(a);
    if (watched) malinv_unwatch();
    return status;
}

int malinv_ukf(malinv_ukf_args *a) {
    if (!a) return MALINV_BAD_ARGUMENTS;
    int watched = a->watch && a->cancel && malinv_watch(a->cancel) == 0;
    int status = malinv_ukf_body(a);
    if (watched) malinv_unwatch();
    return status;
}

static int malinv_run_body(malinv_run_args *a) {
    if (a->n_sets < 0 || (a->mode != 0 && a->mode != 1) || a->n_const < 1) {
        return MALINV_BAD_ARGUMENTS;
    }
    malinv_ws ws;
    int status = malinv_ws_init(&ws, a->step, a->stand, a->n_dir, a->dir_param, a->ign_col);
    double *zc = NULL;
    malinv_bounds bd = {a->max_turn, a->max_rate, a->max_steps, 0, a->cancel};
    if (status == MALINV_OK) {
        zc = malloc(sizeof(double) * ws.nz);
        if (!zc) status = MALINV_NO_MEMORY;
    }
    int nz = ws.nz;
    int n_out = a->mode == 0 ? 2 + 2 * ws.n_dir : MALINV_NX * (1 + ws.n_dir);
    for (int i = 0; i < a->n_sets && status == MALINV_OK; i++) {
        const double *pi = a->p + (long long)MALINV_NPARAM * i;
        const double *ci = a->c + (long long)a->n_const * i;
        memcpy(zc, a->z0 + (long long)nz * i, sizeof(double) * nz);
        for (long long k = a->panel_offset[i]; k < a->panel_offset[i + 1] && status == 0; k++) {
            status = malinv_panel(&ws, zc, pi, ci, a->panels + MALINV_NDATA * k,
                                  a->sample_offset[k], a->sample_offset[k + 1], a->sample_f,
                                  a->sample_df, a->mode, a->nozzle_z, &bd, a->out, n_out);
        }
        if (status == MALINV_OK && a->z_end) {
            memcpy(a->z_end + (long long)nz * i, zc, sizeof(double) * nz);
        }
    }
    a->n_steps = bd.total;
    free(zc);
    malinv_ws_free(&ws);
    return status;
}

/* ---- The unscented Kalman filter's compiled loop (see malinv/estimation/ukf.py) ----
 *
 * The state is [e (3): attitude error, a rotation vector about the reference
 * quaternion (body frame); w (3): body rates, rad/s; a, b: alpha cos(phase),
 * alpha sin(phase); then the optional parameters], with the state indices of a, b
 * and of each optional parameter (_abi.UKF_EXTRAS) in `layout` (-1: not in the
 * state, the value is in `fixed`). Each step follows filterpy's
 * UnscentedKalmanFilter (predict, then update) with Merwe's scaled sigma points,
 * then folds the attitude error into the reference and zeroes it. */

/* Hamilton product r = a b, quaternions (w, x, y, z). */
void malinv_qmul(const double *a, const double *b, double *r) {
    double w = a[0] * b[0] - a[1] * b[1] - a[2] * b[2] - a[3] * b[3];
    double x = a[0] * b[1] + a[1] * b[0] + a[2] * b[3] - a[3] * b[2];
    double y = a[0] * b[2] - a[1] * b[3] + a[2] * b[0] + a[3] * b[1];
    double z = a[0] * b[3] + a[1] * b[2] - a[2] * b[1] + a[3] * b[0];
    r[0] = w; r[1] = x; r[2] = y; r[3] = z;
}

/* The quaternion of rotation vector e. */
void malinv_qexp(const double *e, double *q) {
    double th = sqrt(e[0] * e[0] + e[1] * e[1] + e[2] * e[2]);
    double k = th < 1e-8 ? 0.5 - th * th / 48.0 : sin(0.5 * th) / th;
    q[0] = cos(0.5 * th);
    q[1] = k * e[0]; q[2] = k * e[1]; q[3] = k * e[2];
}

/* The rotation vector of quaternion q (the shorter way round). */
void malinv_qlog(const double *q, double *e) {
    double sgn = q[0] < 0 ? -1.0 : 1.0;
    double w = sgn * q[0], s = sqrt(q[1] * q[1] + q[2] * q[2] + q[3] * q[3]);
    double k = s < 1e-8 ? 2.0 / w : 2.0 * atan2(s, w) / s;
    e[0] = sgn * k * q[1]; e[1] = sgn * k * q[2]; e[2] = sgn * k * q[3];
}

/* Lower Cholesky factor of the n x n row-major A into L; 0 if A is not positive
 * definite. */
static int malinv_chol(const double *A, int n, double *L) {
    for (int i = 0; i < n; i++) {
        for (int j = 0; j <= i; j++) {
            double s = A[i * n + j];
            for (int k = 0; k < j; k++) s -= L[i * n + k] * L[j * n + k];
            if (i == j) {
                if (!(s > 0.0)) return 0;
                L[i * n + i] = sqrt(s);
            } else {
                L[i * n + j] = s / L[j * n + j];
            }
        }
        for (int j = i + 1; j < n; j++) L[i * n + j] = 0.0;
    }
    return 1;
}

/* Merwe's sigma points of (x, P): row 0 is x, rows 1..n x + U[k], rows n+1..2n
 * x - U[k], U = chol((n + lambda) P) upper (filterpy's order). 0 if P is not
 * positive definite. */
static int malinv_sigmas(const double *x, const double *P, int n, double lambda, double *work,
                         double *sig) {
    double *M = work, *L = work + n * n;
    for (int i = 0; i < n * n; i++) M[i] = (n + lambda) * P[i];
    if (!malinv_chol(M, n, L)) return 0;
    for (int j = 0; j < n; j++) sig[j] = x[j];
    for (int k = 0; k < n; k++) {
        for (int j = 0; j < n; j++) {
            double u = L[j * n + k]; /* U[k][j] = L[j][k] */
            sig[(1 + k) * n + j] = x[j] + u;
            sig[(1 + n + k) * n + j] = x[j] - u;
        }
    }
    return 1;
}

/* Panels covering [t0, t1] at ignition time t_ign, as integrator.make_panels makes
 * them (split at every knot inside, at most h_max long); returns their number, or -1
 * if there would be more than max_panels. */
long long malinv_make_panels(double t0, double t1, double t_ign, const double *knots,
                             int n_knots, const double *coeffs, double h_max, double *out,
                             long long max_panels) {
    if (!(t1 > t0)) return 0;
    long long count = 0;
    double u_prev = t0, v_prev = 0.0;
    for (int k = 0; k <= n_knots; k++) {
        double u, v;
        if (k < n_knots) {
            double at = knots[k] + t_ign;
            if (!(at > t0 && at < t1)) continue;
            u = knots[k]; v = 1.0;
        } else {
            u = t1; v = 0.0;
        }
        double gap = (u + v * t_ign) - (u_prev + v_prev * t_ign);
        double parts = ceil(gap / h_max - 1e-9);
        if (!(parts <= (double)(max_panels - count))) return -1;
        long long n_sub = parts < 1.0 ? 1 : (long long)parts;
        if (n_sub > max_panels - count) return -1;
        double du = u - u_prev, dv = v - v_prev;
        for (long long j = 0; j < n_sub; j++) {
            double frac = (double)j / (double)n_sub;
            double *row = out + (long long)MALINV_NDATA * count;
            row[0] = u_prev + frac * du;
            row[1] = v_prev + frac * dv;
            row[2] = du / (double)n_sub;
            row[3] = dv / (double)n_sub;
            double start = row[0] + row[1] * t_ign, h = row[2] + row[3] * t_ign;
            double mid = start + 0.5 * h - t_ign;
            int seg = 0;
            while (seg < n_knots && knots[seg] <= mid) seg++;
            memcpy(row + 4, coeffs + (MALINV_NDATA - 4) * seg, sizeof(double) * (MALINV_NDATA - 4));
            count++;
        }
        u_prev = u; v_prev = v;
    }
    return count;
}

/* The value of optional parameter e (an index of _abi.UKF_EXTRAS) in state s. */
static double malinv_extra(const double *s, const int *layout, const double *fixed, int e) {
    return layout[2 + e] >= 0 ? s[layout[2 + e]] : fixed[e];
}

/* The step parameters (alpha, phase, t_ign, scale, unbalance) of state s. */
static void malinv_ukf_params(const double *s, const int *layout, const double *fixed,
                              double *p) {
    double a = s[layout[0]], b = s[layout[1]];
    p[0] = sqrt(a * a + b * b);
    p[1] = atan2(b, a);
    p[2] = malinv_extra(s, layout, fixed, 0);
    p[3] = malinv_extra(s, layout, fixed, 1);
    for (int j = 4; j < MALINV_NPARAM; j++) p[j] = malinv_extra(s, layout, fixed, j);
}

/* Nozzle X, Y (m) of state s about reference q_ref, plus the offsets. */
static void malinv_ukf_measure(const double *s, const double *q_ref, const int *layout,
                               const double *fixed, double nozzle_z, double *h) {
    double dq[4], q[4];
    malinv_qexp(s, dq);
    malinv_qmul(q_ref, dq, q);
    malinv_xy(q, NULL, 0, nozzle_z, h);
    h[0] += malinv_extra(s, layout, fixed, 2);
    h[1] += malinv_extra(s, layout, fixed, 3);
}

/* Run the filter of `a` over its samples (the fields: _abi.UKF_FIELDS).
 *
 * The prior x0, P0, q_ref0 is at t_start (the filter predicts from there to t[0]); the
 * attitude error of x0 must be zero. Process noise Q = q_rate dt + diag(q_floor) per
 * step. Outputs per sample: x_hist (N, n) and P_kept (N, n_kept) after the step (the
 * elements of P at the row-major indices `kept`: all n n of them, or only those the
 * caller reads, so that a long log's memory is not N n n doubles), innov
 * (N, 2) and S_hist (N, 3: Sxx, Sxy, Syy) of the update (NaN without one), nis (N);
 * x_end, P_end, q_end: the final state, covariance and reference; fail: the sample of
 * a failure. Returns a status. */
static int malinv_ukf_body(malinv_ukf_args *a) {
    int n = a->n, N = a->n_samples;
    if (n < 8 || n > MALINV_UKF_MAX || N < 1 || a->max_panels < 1) return MALINV_BAD_ARGUMENTS;
    if (a->n_kept < 0 || a->n_kept > n * n || (a->n_kept > 0 && !(a->kept && a->P_kept))) {
        return MALINV_BAD_ARGUMENTS;
    }
    for (int j = 0; j < a->n_kept; j++) {
        if (a->kept[j] < 0 || a->kept[j] >= n * n) return MALINV_BAD_ARGUMENTS;
    }
    if (a->step < 0 || a->step >= MALINV_N_STEPS) return MALINV_BAD_ARGUMENTS;
    malinv_ws ws;
    int status = malinv_ws_init(&ws, a->step, -1, 0, NULL, -1);
    double *mem = NULL;
    if (status == MALINV_OK) {
        size_t panel_doubles = (size_t)MALINV_NDATA * (size_t)a->max_panels;
        if ((double)a->max_panels * MALINV_NDATA * sizeof(double) > (double)SIZE_MAX / 2) {
            status = MALINV_NO_MEMORY;
        } else {
            int m = 2 * n + 1;
            mem = malloc(sizeof(double) * ((size_t)m * n * 2 + 4 * n * n + 4 * n + m * 2 +
                                           panel_doubles));
            if (!mem) status = MALINV_NO_MEMORY;
        }
    }
    if (status != MALINV_OK) {
        malinv_ws_free(&ws);
        return status;
    }
    const double *t = a->t, *meas = a->meas, *fixed = a->fixed, *ut = a->ut;
    const int *layout = a->layout;
    int m = 2 * n + 1;
    double lambda = ut[0] * ut[0] * (n + ut[2]) - n;
    double wm0 = lambda / (n + lambda), wc0 = wm0 + (1.0 - ut[0] * ut[0] + ut[1]);
    double wi = 0.5 / (n + lambda);
    double *sig = mem, *sig_f = sig + m * n, *P = sig_f + m * n, *work = P + n * n;
    double *Pn = work + 2 * n * n, *K = Pn + n * n, *x = K + 2 * n;
    double *xm = x + n, *hs = xm + n, *panels = hs + 2 * m;
    double q_ref[4], q_new[4], z[MALINV_NX], p[MALINV_NPARAM];
    memcpy(x, a->x0, sizeof(double) * n);
    memcpy(P, a->P0, sizeof(double) * n * n);
    memcpy(q_ref, a->q_ref0, sizeof(q_ref));
    malinv_bounds bd = {a->max_turn, a->max_rate, a->max_steps, 0, a->cancel};
    int shared = layout[2] < 0;
    double t_prev = a->t_start;
    a->fail = 0;
    for (int k = 0; k < N && status == 0; k++) {
        if (bd.cancel && *bd.cancel) { status = MALINV_CANCELLED; a->fail = k; break; }
        double dt = t[k] > t_prev ? t[k] - t_prev : 0.0;
        /* predict */
        if (!malinv_sigmas(x, P, n, lambda, work, sig)) {
            status = MALINV_NOT_POSITIVE_DEFINITE; a->fail = k; break;
        }
        long long n_pan = 0;
        if (shared) {
            n_pan = malinv_make_panels(t_prev, t[k], fixed[0], a->knots, a->n_knots, a->coeffs,
                                       a->h_max, panels, a->max_panels);
        }
        for (int i = 0; i < m && status == 0; i++) {
            double *s = sig + i * n, dq[4];
            malinv_qexp(s, dq);
            malinv_qmul(q_ref, dq, z);
            memcpy(z + 4, s + 3, sizeof(double) * 3);
            malinv_ukf_params(s, layout, fixed, p);
            if (!shared) {
                n_pan = malinv_make_panels(t_prev, t[k], p[2], a->knots, a->n_knots, a->coeffs,
                                           a->h_max, panels, a->max_panels);
            }
            if (n_pan < 0) { status = MALINV_TOO_MANY_PANELS; break; }
            for (long long j = 0; j < n_pan && status == 0; j++) {
                status = malinv_panel(&ws, z, p, a->c, panels + MALINV_NDATA * j, 0, 0, NULL,
                                      NULL, 1, a->nozzle_z, &bd, NULL, 0);
            }
            if (status) break;
            double nq = sqrt(z[0] * z[0] + z[1] * z[1] + z[2] * z[2] + z[3] * z[3]);
            for (int j = 0; j < 4; j++) z[j] /= nq;
            if (i == 0) memcpy(q_new, z, sizeof(q_new));
            double conj[4] = {q_new[0], -q_new[1], -q_new[2], -q_new[3]}, rel[4];
            malinv_qmul(conj, z, rel);
            double *f = sig_f + i * n;
            malinv_qlog(rel, f);
            memcpy(f + 3, z + 4, sizeof(double) * 3);
            for (int j = 6; j < n; j++) f[j] = s[j];
        }
        if (status) { a->fail = k; break; }
        for (int j = 0; j < n; j++) {
            double v = wm0 * sig_f[j];
            for (int i = 1; i < m; i++) v += wi * sig_f[i * n + j];
            xm[j] = v;
        }
        for (int r = 0; r < n; r++) {
            for (int c = 0; c < n; c++) {
                double v = 0.0;
                for (int i = 0; i < m; i++) {
                    double w = i == 0 ? wc0 : wi;
                    v += w * (sig_f[i * n + r] - xm[r]) * (sig_f[i * n + c] - xm[c]);
                }
                Pn[r * n + c] = v + a->q_rate[r * n + c] * dt + (r == c ? a->q_floor[r] : 0.0);
            }
        }
        memcpy(x, xm, sizeof(double) * n);
        memcpy(P, Pn, sizeof(double) * n * n);
        memcpy(q_ref, q_new, sizeof(q_ref));
        /* update */
        double zx = meas[2 * k], zy = meas[2 * k + 1];
        a->innov[2 * k] = a->innov[2 * k + 1] = NAN;
        a->S_hist[3 * k] = a->S_hist[3 * k + 1] = a->S_hist[3 * k + 2] = NAN;
        a->nis[k] = NAN;
        if (!isnan(zx) && !isnan(zy)) {
            if (!malinv_sigmas(x, P, n, lambda, work, sig)) {
                status = MALINV_NOT_POSITIVE_DEFINITE; a->fail = k; break;
            }
            double zp[2] = {0.0, 0.0};
            for (int i = 0; i < m; i++) {
                malinv_ukf_measure(sig + i * n, q_ref, layout, fixed, a->nozzle_z, hs + 2 * i);
            }
            for (int r = 0; r < 2; r++) {
                double v = wm0 * hs[r];
                for (int i = 1; i < m; i++) v += wi * hs[2 * i + r];
                zp[r] = v;
            }
            double S[4] = {a->R[0], a->R[1], a->R[2], a->R[3]};
            for (int i = 0; i < m; i++) {
                double w = i == 0 ? wc0 : wi;
                double d0 = hs[2 * i] - zp[0], d1 = hs[2 * i + 1] - zp[1];
                S[0] += w * d0 * d0; S[1] += w * d0 * d1;
                S[2] += w * d1 * d0; S[3] += w * d1 * d1;
            }
            double det = S[0] * S[3] - S[1] * S[2];
            if (!(det > 0.0) || !isfinite(det)) {
                status = MALINV_SINGULAR_INNOVATION; a->fail = k; break;
            }
            double SI[4] = {S[3] / det, -S[1] / det, -S[2] / det, S[0] / det};
            for (int r = 0; r < n; r++) {
                double c0 = 0.0, c1 = 0.0;
                for (int i = 0; i < m; i++) {
                    double w = i == 0 ? wc0 : wi;
                    double dx = sig[i * n + r] - x[r];
                    c0 += w * dx * (hs[2 * i] - zp[0]);
                    c1 += w * dx * (hs[2 * i + 1] - zp[1]);
                }
                K[2 * r] = c0 * SI[0] + c1 * SI[2];
                K[2 * r + 1] = c0 * SI[1] + c1 * SI[3];
            }
            double y0 = zx - zp[0], y1 = zy - zp[1];
            for (int r = 0; r < n; r++) x[r] += K[2 * r] * y0 + K[2 * r + 1] * y1;
            for (int r = 0; r < n; r++) {
                double ks0 = K[2 * r] * S[0] + K[2 * r + 1] * S[2];
                double ks1 = K[2 * r] * S[1] + K[2 * r + 1] * S[3];
                for (int c = 0; c < n; c++) P[r * n + c] -= ks0 * K[2 * c] + ks1 * K[2 * c + 1];
            }
            a->innov[2 * k] = y0; a->innov[2 * k + 1] = y1;
            a->S_hist[3 * k] = S[0]; a->S_hist[3 * k + 1] = S[1]; a->S_hist[3 * k + 2] = S[3];
            a->nis[k] = y0 * (SI[0] * y0 + SI[1] * y1) + y1 * (SI[2] * y0 + SI[3] * y1);
        }
        /* keep P symmetric; fold the attitude error into the reference */
        for (int r = 0; r < n; r++) {
            for (int c = r + 1; c < n; c++) {
                double v = 0.5 * (P[r * n + c] + P[c * n + r]);
                P[r * n + c] = P[c * n + r] = v;
            }
        }
        double dq[4];
        malinv_qexp(x, dq);
        malinv_qmul(q_ref, dq, q_new);
        double nq = sqrt(q_new[0] * q_new[0] + q_new[1] * q_new[1] + q_new[2] * q_new[2] +
                         q_new[3] * q_new[3]);
        for (int j = 0; j < 4; j++) q_ref[j] = q_new[j] / nq;
        x[0] = x[1] = x[2] = 0.0;
        if (!malinv_finite(x, n) || !malinv_finite(P, n * n)) {
            status = MALINV_NOT_FINITE; a->fail = k; break;
        }
        memcpy(a->x_hist + (long long)n * k, x, sizeof(double) * n);
        for (int j = 0; j < a->n_kept; j++) {
            a->P_kept[(long long)a->n_kept * k + j] = P[a->kept[j]];
        }
        if (t[k] > t_prev) t_prev = t[k];
    }
    memcpy(a->x_end, x, sizeof(double) * n);
    memcpy(a->P_end, P, sizeof(double) * n * n);
    memcpy(a->q_end, q_ref, sizeof(q_ref));
    a->n_steps = bd.total;
    free(mem);
    malinv_ws_free(&ws);
    return status;
}
