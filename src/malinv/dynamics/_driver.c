/* malinv integration driver.
 *
 * Appended to the CasADi-generated model code and compiled with it into one shared
 * library (see _compiled.py). It loops the generated 8th-order Dormand-Prince step
 * over integration panels for one or many parameter sets, splits each panel into
 * equal substeps so that the body turns at most `max_turn` rad a substep, and
 * evaluates the 7th-order dense output at the samples as it passes them. Nothing is
 * padded and no per-step data is stored: memory grows with the samples only.
 *
 * The Python twin of this loop is `malinv.dynamics.integrator._run_python` (used without a C
 * compiler); the tests hold the two equal.
 */

#include <math.h>
#include <stdlib.h>
#include <string.h>

#define MALINV_NX 7
#define MALINV_NDATA 15
#define MALINV_NDENSE 7

typedef int (*malinv_eval_t)(const casadi_real **, casadi_real **, casadi_int *, casadi_real *,
                             int);
typedef int (*malinv_work_t)(casadi_int *, casadi_int *, casadi_int *, casadi_int *);

/* Table of the generated step functions, in the order of `STEP_FUNCTIONS` in
 * _compiled.py: (evaluate, work size, number of sensitivity directions). */
static const struct {
    malinv_eval_t eval;
    malinv_work_t work;
    int n_dir;
} MALINV_STEPS[] = {
    {malinv_step, malinv_step_work, 0},
    {malinv_step_ideal, malinv_step_ideal_work, 0},
    {malinv_sens5, malinv_sens5_work, 5},
    {malinv_sens5_ideal, malinv_sens5_ideal_work, 5},
    {malinv_sens2_ideal, malinv_sens2_ideal_work, 2},
};
#define MALINV_N_STEPS ((int)(sizeof(MALINV_STEPS) / sizeof(MALINV_STEPS[0])))

int malinv_n_step_functions(void) { return MALINV_N_STEPS; }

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

/* Nozzle X, Y = L (2(xz + wy), 2(yz - wx)) of the state, and its sensitivities. */
static void malinv_xy(const double *x, const double *S, int n_dir, double L, double *out) {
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

/* Work space of one step function: its argument, result and work arrays, and the
 * state buffers of one set. */
typedef struct {
    malinv_eval_t eval;
    int n_dir, nz, nF;
    const casadi_real **arg;
    casadi_real **res;
    casadi_int *iw;
    casadi_real *w;
    double *buf, *zn, *zp, *F, *x, *S;
} malinv_ws;

static void malinv_ws_free(malinv_ws *ws) {
    free(ws->arg); free(ws->res); free(ws->iw); free(ws->w); free(ws->buf);
}

static int malinv_ws_init(malinv_ws *ws, int fn) {
    memset(ws, 0, sizeof(*ws));
    if (fn < 0 || fn >= MALINV_N_STEPS) return 4;
    ws->eval = MALINV_STEPS[fn].eval;
    ws->n_dir = MALINV_STEPS[fn].n_dir;
    ws->nz = MALINV_NX * (1 + ws->n_dir);
    ws->nF = MALINV_NX * MALINV_NDENSE * (1 + ws->n_dir);
    casadi_int sz_arg, sz_res, sz_iw, sz_w;
    MALINV_STEPS[fn].work(&sz_arg, &sz_res, &sz_iw, &sz_w);
    ws->arg = malloc(sizeof(casadi_real *) * (sz_arg > 4 ? sz_arg : 4));
    ws->res = malloc(sizeof(casadi_real *) * (sz_res > 2 ? sz_res : 2));
    ws->iw = malloc(sizeof(casadi_int) * (sz_iw > 1 ? sz_iw : 1));
    ws->w = malloc(sizeof(casadi_real) * (sz_w > 1 ? sz_w : 1));
    ws->buf = malloc(sizeof(double) * (2 * ws->nz + ws->nF + 8 * MALINV_NX * (1 + ws->n_dir)));
    if (!ws->arg || !ws->res || !ws->iw || !ws->w || !ws->buf) {
        malinv_ws_free(ws);
        return 4;
    }
    ws->zn = ws->buf;
    ws->zp = ws->buf + ws->nz;
    ws->F = ws->buf + 2 * ws->nz;
    ws->x = ws->F + ws->nF;
    ws->S = ws->x + MALINV_NX;
    return 0;
}

/* Advance the state zc (nz) of one set across one panel pk (15 values), in equal
 * substeps so that the body turns at most max_turn rad in one (redone finer if it
 * sped up), writing the output rows of samples s_i..s_end (none for s_i == s_end).
 * *total counts substeps against max_steps. Returns a malinv_run status. */
static int malinv_panel(malinv_ws *ws, double *zc, const double *pi, const double *ci,
                        const double *pk, long long s_i0, long long s_end,
                        const double *sample_f, const double *sample_df, int mode,
                        int ign_col, double nozzle_z, double max_turn, long long max_steps,
                        long long *total, double *out, int n_out) {
    int nz = ws->nz, n_dir = ws->n_dir;
    double d[MALINV_NDATA];
    double t_ign = pi[2];
    double h = pk[2] + pk[3] * t_ign;
    double rate = sqrt(zc[4] * zc[4] + zc[5] * zc[5] + zc[6] * zc[6]);
    long long m = (long long)ceil(fabs(h) * rate / max_turn);
    if (m < 1) m = 1;
    memcpy(ws->zp, zc, sizeof(double) * nz);
    for (int attempt = 0; attempt < 8; attempt++) {
        if (*total + m > max_steps) return 2;
        memcpy(zc, ws->zp, sizeof(double) * nz);
        memcpy(d + 4, pk + 4, sizeof(double) * (MALINV_NDATA - 4));
        long long s_i = s_i0;
        double peak = rate;
        for (long long j = 0; j < m; j++) {
            d[0] = pk[0] + (double)j * pk[2] / (double)m;
            d[1] = pk[1] + (double)j * pk[3] / (double)m;
            d[2] = pk[2] / (double)m;
            d[3] = pk[3] / (double)m;
            ws->arg[0] = zc; ws->arg[1] = pi; ws->arg[2] = ci; ws->arg[3] = d;
            ws->res[0] = ws->zn; ws->res[1] = ws->F;
            if (ws->eval(ws->arg, ws->res, ws->iw, ws->w, 0)) return 3;
            if (!malinv_finite(ws->zn, nz)) return 1;
            for (; s_i < s_end; s_i++) {
                double f = sample_f[s_i] * (double)m;
                long long js = (long long)floor(f);
                if (js > m - 1) js = m - 1;
                if (js < 0) js = 0;
                if (js != j) break;
                double dfrac = sample_df[s_i] * (double)m;
                malinv_at(zc, ws->F, n_dir, mode == 0 ? 4 : MALINV_NX, f - (double)js, dfrac,
                          ign_col, ws->x, ws->S);
                double *o = out + (long long)n_out * s_i;
                if (mode == 0) {
                    malinv_xy(ws->x, ws->S, n_dir, nozzle_z, o);
                } else {
                    memcpy(o, ws->x, sizeof(double) * MALINV_NX);
                    memcpy(o + MALINV_NX, ws->S, sizeof(double) * MALINV_NX * n_dir);
                }
            }
            memcpy(zc, ws->zn, sizeof(double) * nz);
            double r = sqrt(zc[4] * zc[4] + zc[5] * zc[5] + zc[6] * zc[6]);
            if (r > peak) peak = r;
        }
        /* The body sped up within the panel: redo it with finer substeps. */
        long long need = (long long)ceil(fabs(h) * peak / max_turn);
        if (need <= m || attempt == 7) { *total += m; return 0; }
        m = need;
    }
    return 0;
}

/* Run `n_sets` parameter sets over their panels.
 *
 * z0       (n_sets, nz)    initial state, then the sensitivity matrix (column-major)
 * p, c     (n_sets, 4), (n_sets, n_const)
 * panel_offset (n_sets + 1) panels of set i: [panel_offset[i], panel_offset[i + 1])
 * panels   (n_panels, 15)  step data of each panel (see model.py)
 * sample_offset (n_panels + 1) samples in panel k, in time order
 * sample_f, sample_df      the sample's fraction of its panel, and d(fraction)/d(t_ign)
 * mode     0: nozzle X, Y (+ sensitivities); 1: the state (+ sensitivities)
 * out      per sample: 2 + 2 n_dir (mode 0) or 7 + 7 n_dir (mode 1) values
 * z_end    (n_sets, nz) state after the last panel, or NULL
 *
 * Returns 0, or 1 (a state is not finite), 2 (more than max_steps substeps),
 * 3 (a step failed to evaluate), 4 (bad arguments or no memory). */
int malinv_run(int fn, int n_sets, const double *z0, const double *p, const double *c,
               int n_const, const long long *panel_offset, const double *panels,
               const long long *sample_offset, const double *sample_f,
               const double *sample_df, int mode, int ign_col, double nozzle_z,
               double max_turn, long long max_steps, double *out, double *z_end,
               long long *n_steps) {
    malinv_ws ws;
    if (malinv_ws_init(&ws, fn)) return 4;
    int nz = ws.nz;
    int n_out = mode == 0 ? 2 + 2 * ws.n_dir : MALINV_NX * (1 + ws.n_dir);
    double *zc = malloc(sizeof(double) * nz);
    if (!zc) { malinv_ws_free(&ws); return 4; }
    long long total = 0;
    int status = 0;
    for (int i = 0; i < n_sets && status == 0; i++) {
        const double *pi = p + 4 * i, *ci = c + (long long)n_const * i;
        memcpy(zc, z0 + (long long)nz * i, sizeof(double) * nz);
        for (long long k = panel_offset[i]; k < panel_offset[i + 1] && status == 0; k++) {
            status = malinv_panel(&ws, zc, pi, ci, panels + MALINV_NDATA * k,
                                  sample_offset[k], sample_offset[k + 1], sample_f, sample_df,
                                  mode, ign_col, nozzle_z, max_turn, max_steps, &total, out,
                                  n_out);
        }
        if (status == 0 && z_end) memcpy(z_end + (long long)nz * i, zc, sizeof(double) * nz);
    }
    if (n_steps) *n_steps = total;
    free(zc);
    malinv_ws_free(&ws);
    return status;
}

/* ---- The unscented Kalman filter's compiled loop (see malinv/ukf.py) ----
 *
 * The state is [e (3): attitude error, a rotation vector about the reference
 * quaternion (body frame); w (3): body rates, rad/s; a, b: alpha cos(phase),
 * alpha sin(phase); then the optional parameters], with the state indices of a, b,
 * the ignition time, the thrust scale and the offsets in `layout` (-1: not in the
 * state, the value is in `fixed`). Each step follows filterpy's
 * UnscentedKalmanFilter (predict, then update) with Merwe's scaled sigma points,
 * then folds the attitude error into the reference and zeroes it. */

#define MALINV_UKF_MAX 16

/* Hamilton product r = a b, quaternions (w, x, y, z). */
static void malinv_qmul(const double *a, const double *b, double *r) {
    double w = a[0] * b[0] - a[1] * b[1] - a[2] * b[2] - a[3] * b[3];
    double x = a[0] * b[1] + a[1] * b[0] + a[2] * b[3] - a[3] * b[2];
    double y = a[0] * b[2] - a[1] * b[3] + a[2] * b[0] + a[3] * b[1];
    double z = a[0] * b[3] + a[1] * b[2] - a[2] * b[1] + a[3] * b[0];
    r[0] = w; r[1] = x; r[2] = y; r[3] = z;
}

/* The quaternion of rotation vector e. */
static void malinv_qexp(const double *e, double *q) {
    double th = sqrt(e[0] * e[0] + e[1] * e[1] + e[2] * e[2]);
    double k = th < 1e-8 ? 0.5 - th * th / 48.0 : sin(0.5 * th) / th;
    q[0] = cos(0.5 * th);
    q[1] = k * e[0]; q[2] = k * e[1]; q[3] = k * e[2];
}

/* The rotation vector of quaternion q (the shorter way round). */
static void malinv_qlog(const double *q, double *e) {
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
 * them (split at every knot inside, at most h_max long); returns their number. */
static int malinv_make_panels(double t0, double t1, double t_ign, const double *knots,
                              int n_knots, const double *coeffs, double h_max, double *out,
                              int max_panels) {
    if (!(t1 > t0)) return 0;
    int count = 0;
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
        long long n_sub = (long long)ceil(gap / h_max - 1e-9);
        if (n_sub < 1) n_sub = 1;
        double du = u - u_prev, dv = v - v_prev;
        for (long long j = 0; j < n_sub; j++) {
            if (count >= max_panels) return -1;
            double frac = (double)j / (double)n_sub;
            double *row = out + MALINV_NDATA * count;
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

/* The step parameters (alpha, phase, t_ign, scale) of state s. */
static void malinv_ukf_params(const double *s, const int *layout, const double *fixed,
                              double *p) {
    double a = s[layout[0]], b = s[layout[1]];
    p[0] = sqrt(a * a + b * b);
    p[1] = atan2(b, a);
    p[2] = layout[2] >= 0 ? s[layout[2]] : fixed[0];
    p[3] = layout[3] >= 0 ? s[layout[3]] : fixed[1];
}

/* Nozzle X, Y (m) of state s about reference q_ref, plus the offsets. */
static void malinv_ukf_measure(const double *s, const double *q_ref, const int *layout,
                               const double *fixed, double nozzle_z, double *h) {
    double dq[4], q[4];
    malinv_qexp(s, dq);
    malinv_qmul(q_ref, dq, q);
    malinv_xy(q, NULL, 0, nozzle_z, h);
    h[0] += layout[4] >= 0 ? s[layout[4]] : fixed[2];
    h[1] += layout[5] >= 0 ? s[layout[5]] : fixed[3];
}

/* Run the filter over n_samples samples.
 *
 * t (N), meas (N, 2): sample times (s) and nozzle X, Y (m; NaN: a dropout, predict only)
 * t_start: the time of x0, P0, q_ref0 (the filter predicts from there to t[0])
 * x0, P0 (n, n), q_ref0 (4): the prior; the attitude error of x0 must be zero
 * q_rate (n, n), q_floor (n): process noise Q = q_rate dt + diag(q_floor) per step
 * R (2, 2): the camera's noise covariance, m^2
 * layout (6), fixed (4): see above; c (n_const): the model's constants
 * knots (n_knots), coeffs (n_knots + 1, 11): the missile's tables (Missile.segments)
 * h_max, nozzle_z, max_turn, max_steps: as malinv_run (max_steps per step)
 * ut (3): Merwe's alpha, beta, kappa
 * outputs per sample: x_hist (N, n) and P_hist (N, n, n) after the step, innov (N, 2)
 * and S_hist (N, 3: Sxx, Sxy, Syy) of the update (NaN without one), nis (N);
 * x_end, P_end, q_end: the final state, covariance and reference; fail: the sample of
 * a failure.
 *
 * Returns 0, a malinv_run status (1-4), or 5 (the covariance lost positive
 * definiteness), 6 (the innovation covariance is singular). */
int malinv_ukf(int fn, int n, int n_samples, const double *t, const double *meas,
               double t_start, const double *x0, const double *P0, const double *q_ref0,
               const double *q_rate, const double *q_floor, const double *R,
               const int *layout, const double *fixed, const double *c, int n_knots,
               const double *knots, const double *coeffs, double h_max, double nozzle_z,
               double max_turn, long long max_steps, const double *ut, double *x_hist,
               double *P_hist, double *innov, double *S_hist, double *nis, double *x_end,
               double *P_end, double *q_end, int *fail, long long *n_steps) {
    if (n < 8 || n > MALINV_UKF_MAX || n_samples < 1) return 4;
    malinv_ws ws;
    if (malinv_ws_init(&ws, fn) || ws.n_dir != 0) { malinv_ws_free(&ws); return 4; }
    int m = 2 * n + 1;
    double lambda = ut[0] * ut[0] * (n + ut[2]) - n;
    double wm0 = lambda / (n + lambda), wc0 = wm0 + (1.0 - ut[0] * ut[0] + ut[1]);
    double wi = 0.5 / (n + lambda);
    double max_dt = t[n_samples - 1] - (t_start < t[0] ? t_start : t[0]);
    for (int k = 1; k < n_samples; k++) {
        if (t[k] - t[k - 1] > max_dt) max_dt = t[k] - t[k - 1];
    }
    int max_panels = (int)ceil(max_dt / h_max) + 2 * n_knots + 4;
    double *mem = malloc(sizeof(double) * ((size_t)m * n * 2 + 4 * n * n + 4 * n + m * 2 +
                                           (size_t)MALINV_NDATA * max_panels));
    if (!mem) { malinv_ws_free(&ws); return 4; }
    double *sig = mem, *sig_f = sig + m * n, *P = sig_f + m * n, *work = P + n * n;
    double *Pn = work + 2 * n * n, *K = Pn + n * n, *x = K + 2 * n;
    double *xm = x + n, *hs = xm + n, *panels = hs + 2 * m;
    double q_ref[4], q_new[4], z[MALINV_NX], p[4];
    memcpy(x, x0, sizeof(double) * n);
    memcpy(P, P0, sizeof(double) * n * n);
    memcpy(q_ref, q_ref0, sizeof(q_ref));
    long long total = 0;
    int status = 0, shared = layout[2] < 0;
    double t_prev = t_start;
    for (int k = 0; k < n_samples && status == 0; k++) {
        double dt = t[k] > t_prev ? t[k] - t_prev : 0.0;
        /* predict */
        if (!malinv_sigmas(x, P, n, lambda, work, sig)) { status = 5; *fail = k; break; }
        int n_pan = 0;
        if (shared) {
            n_pan = malinv_make_panels(t_prev, t[k], fixed[0], knots, n_knots, coeffs, h_max,
                                       panels, max_panels);
        }
        for (int i = 0; i < m && status == 0; i++) {
            double *s = sig + i * n, dq[4];
            malinv_qexp(s, dq);
            malinv_qmul(q_ref, dq, z);
            memcpy(z + 4, s + 3, sizeof(double) * 3);
            malinv_ukf_params(s, layout, fixed, p);
            if (!shared) {
                n_pan = malinv_make_panels(t_prev, t[k], p[2], knots, n_knots, coeffs, h_max,
                                           panels, max_panels);
            }
            if (n_pan < 0) { status = 4; break; }
            long long budget = 0;
            for (int j = 0; j < n_pan && status == 0; j++) {
                status = malinv_panel(&ws, z, p, c, panels + MALINV_NDATA * j, 0, 0, NULL, NULL,
                                      1, -1, nozzle_z, max_turn, max_steps, &budget, NULL, 0);
            }
            total += budget;
            if (status) { *fail = k; break; }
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
        if (status) break;
        for (int j = 0; j < n; j++) {
            double v = wm0 * sig_f[j];
            for (int i = 1; i < m; i++) v += wi * sig_f[i * n + j];
            xm[j] = v;
        }
        for (int a = 0; a < n; a++) {
            for (int b = 0; b < n; b++) {
                double v = 0.0;
                for (int i = 0; i < m; i++) {
                    double w = i == 0 ? wc0 : wi;
                    v += w * (sig_f[i * n + a] - xm[a]) * (sig_f[i * n + b] - xm[b]);
                }
                Pn[a * n + b] = v + q_rate[a * n + b] * dt + (a == b ? q_floor[a] : 0.0);
            }
        }
        memcpy(x, xm, sizeof(double) * n);
        memcpy(P, Pn, sizeof(double) * n * n);
        memcpy(q_ref, q_new, sizeof(q_ref));
        /* update */
        double zx = meas[2 * k], zy = meas[2 * k + 1];
        innov[2 * k] = innov[2 * k + 1] = NAN;
        S_hist[3 * k] = S_hist[3 * k + 1] = S_hist[3 * k + 2] = NAN;
        nis[k] = NAN;
        if (!isnan(zx) && !isnan(zy)) {
            if (!malinv_sigmas(x, P, n, lambda, work, sig)) { status = 5; *fail = k; break; }
            double zp[2] = {0.0, 0.0};
            for (int i = 0; i < m; i++) {
                malinv_ukf_measure(sig + i * n, q_ref, layout, fixed, nozzle_z, hs + 2 * i);
            }
            for (int r = 0; r < 2; r++) {
                double v = wm0 * hs[r];
                for (int i = 1; i < m; i++) v += wi * hs[2 * i + r];
                zp[r] = v;
            }
            double S[4] = {R[0], R[1], R[2], R[3]};
            for (int i = 0; i < m; i++) {
                double w = i == 0 ? wc0 : wi;
                double d0 = hs[2 * i] - zp[0], d1 = hs[2 * i + 1] - zp[1];
                S[0] += w * d0 * d0; S[1] += w * d0 * d1;
                S[2] += w * d1 * d0; S[3] += w * d1 * d1;
            }
            double det = S[0] * S[3] - S[1] * S[2];
            if (!(det > 0.0) || !isfinite(det)) { status = 6; *fail = k; break; }
            double SI[4] = {S[3] / det, -S[1] / det, -S[2] / det, S[0] / det};
            for (int a = 0; a < n; a++) {
                double c0 = 0.0, c1 = 0.0;
                for (int i = 0; i < m; i++) {
                    double w = i == 0 ? wc0 : wi;
                    double dx = sig[i * n + a] - x[a];
                    c0 += w * dx * (hs[2 * i] - zp[0]);
                    c1 += w * dx * (hs[2 * i + 1] - zp[1]);
                }
                K[2 * a] = c0 * SI[0] + c1 * SI[2];
                K[2 * a + 1] = c0 * SI[1] + c1 * SI[3];
            }
            double y0 = zx - zp[0], y1 = zy - zp[1];
            for (int a = 0; a < n; a++) x[a] += K[2 * a] * y0 + K[2 * a + 1] * y1;
            for (int a = 0; a < n; a++) {
                double ks0 = K[2 * a] * S[0] + K[2 * a + 1] * S[2];
                double ks1 = K[2 * a] * S[1] + K[2 * a + 1] * S[3];
                for (int b = 0; b < n; b++) P[a * n + b] -= ks0 * K[2 * b] + ks1 * K[2 * b + 1];
            }
            innov[2 * k] = y0; innov[2 * k + 1] = y1;
            S_hist[3 * k] = S[0]; S_hist[3 * k + 1] = S[1]; S_hist[3 * k + 2] = S[3];
            nis[k] = y0 * (SI[0] * y0 + SI[1] * y1) + y1 * (SI[2] * y0 + SI[3] * y1);
        }
        /* keep P symmetric; fold the attitude error into the reference */
        for (int a = 0; a < n; a++) {
            for (int b = a + 1; b < n; b++) {
                double v = 0.5 * (P[a * n + b] + P[b * n + a]);
                P[a * n + b] = P[b * n + a] = v;
            }
        }
        double dq[4];
        malinv_qexp(x, dq);
        malinv_qmul(q_ref, dq, q_new);
        double nq = sqrt(q_new[0] * q_new[0] + q_new[1] * q_new[1] + q_new[2] * q_new[2] +
                         q_new[3] * q_new[3]);
        for (int j = 0; j < 4; j++) q_ref[j] = q_new[j] / nq;
        x[0] = x[1] = x[2] = 0.0;
        if (!malinv_finite(x, n) || !malinv_finite(P, n * n)) { status = 1; *fail = k; break; }
        memcpy(x_hist + (long long)n * k, x, sizeof(double) * n);
        memcpy(P_hist + (long long)n * n * k, P, sizeof(double) * n * n);
        if (t[k] > t_prev) t_prev = t[k];
    }
    memcpy(x_end, x, sizeof(double) * n);
    memcpy(P_end, P, sizeof(double) * n * n);
    memcpy(q_end, q_ref, sizeof(q_ref));
    if (n_steps) *n_steps = total;
    free(mem);
    malinv_ws_free(&ws);
    return status;
}
