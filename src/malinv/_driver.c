/* malinv integration driver.
 *
 * Appended to the CasADi-generated model code and compiled with it into one shared
 * library (see _compiled.py). It loops the generated 8th-order Dormand-Prince step
 * over integration panels for one or many parameter sets, splits each panel into
 * equal substeps so that the body turns at most `max_turn` rad a substep, and
 * evaluates the 7th-order dense output at the samples as it passes them. Nothing is
 * padded and no per-step data is stored: memory grows with the samples only.
 *
 * The Python twin of this loop is `malinv.integrator._run_python` (used without a C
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
    if (fn < 0 || fn >= MALINV_N_STEPS) return 4;
    malinv_eval_t eval = MALINV_STEPS[fn].eval;
    int n_dir = MALINV_STEPS[fn].n_dir;
    int nz = MALINV_NX * (1 + n_dir);
    int nF = MALINV_NX * MALINV_NDENSE * (1 + n_dir);
    int n_out = mode == 0 ? 2 + 2 * n_dir : MALINV_NX * (1 + n_dir);
    casadi_int sz_arg, sz_res, sz_iw, sz_w;
    MALINV_STEPS[fn].work(&sz_arg, &sz_res, &sz_iw, &sz_w);
    const casadi_real **arg = malloc(sizeof(casadi_real *) * (sz_arg > 4 ? sz_arg : 4));
    casadi_real **res = malloc(sizeof(casadi_real *) * (sz_res > 2 ? sz_res : 2));
    casadi_int *iw = malloc(sizeof(casadi_int) * (sz_iw > 1 ? sz_iw : 1));
    casadi_real *w = malloc(sizeof(casadi_real) * (sz_w > 1 ? sz_w : 1));
    double *buf = malloc(sizeof(double) * (3 * nz + nF + 8 * MALINV_NX * (1 + n_dir)));
    if (!arg || !res || !iw || !w || !buf) {
        free(arg); free(res); free(iw); free(w); free(buf);
        return 4;
    }
    double *zc = buf, *zn = buf + nz, *zp = buf + 2 * nz, *F = buf + 3 * nz;
    double *x = F + nF, *S = x + MALINV_NX;
    double d[MALINV_NDATA];
    long long total = 0;
    int status = 0;

    for (int i = 0; i < n_sets && status == 0; i++) {
        const double *pi = p + 4 * i, *ci = c + (long long)n_const * i;
        double t_ign = pi[2];
        memcpy(zc, z0 + (long long)nz * i, sizeof(double) * nz);
        for (long long k = panel_offset[i]; k < panel_offset[i + 1] && status == 0; k++) {
            const double *pk = panels + MALINV_NDATA * k;
            double h = pk[2] + pk[3] * t_ign;
            double rate = sqrt(zc[4] * zc[4] + zc[5] * zc[5] + zc[6] * zc[6]);
            long long m = (long long)ceil(fabs(h) * rate / max_turn);
            if (m < 1) m = 1;
            memcpy(zp, zc, sizeof(double) * nz);
            for (int attempt = 0; attempt < 8; attempt++) {
                if (total + m > max_steps) { status = 2; break; }
                memcpy(zc, zp, sizeof(double) * nz);
                memcpy(d + 4, pk + 4, sizeof(double) * (MALINV_NDATA - 4));
                long long s_i = sample_offset[k], s_end = sample_offset[k + 1];
                double peak = rate;
                for (long long j = 0; j < m && status == 0; j++) {
                    d[0] = pk[0] + (double)j * pk[2] / (double)m;
                    d[1] = pk[1] + (double)j * pk[3] / (double)m;
                    d[2] = pk[2] / (double)m;
                    d[3] = pk[3] / (double)m;
                    arg[0] = zc; arg[1] = pi; arg[2] = ci; arg[3] = d;
                    res[0] = zn; res[1] = F;
                    if (eval(arg, res, iw, w, 0)) { status = 3; break; }
                    if (!malinv_finite(zn, nz)) { status = 1; break; }
                    for (; s_i < s_end; s_i++) {
                        double f = sample_f[s_i] * (double)m;
                        long long js = (long long)floor(f);
                        if (js > m - 1) js = m - 1;
                        if (js < 0) js = 0;
                        if (js != j) break;
                        double dfrac = sample_df[s_i] * (double)m;
                        malinv_at(zc, F, n_dir, mode == 0 ? 4 : MALINV_NX, f - (double)js,
                                  dfrac, ign_col, x, S);
                        double *o = out + (long long)n_out * s_i;
                        if (mode == 0) {
                            malinv_xy(x, S, n_dir, nozzle_z, o);
                        } else {
                            memcpy(o, x, sizeof(double) * MALINV_NX);
                            memcpy(o + MALINV_NX, S, sizeof(double) * MALINV_NX * n_dir);
                        }
                    }
                    memcpy(zc, zn, sizeof(double) * nz);
                    double r = sqrt(zc[4] * zc[4] + zc[5] * zc[5] + zc[6] * zc[6]);
                    if (r > peak) peak = r;
                }
                if (status) break;
                /* The body sped up within the panel: redo it with finer substeps. */
                long long need = (long long)ceil(fabs(h) * peak / max_turn);
                if (need <= m || attempt == 7) { total += m; break; }
                m = need;
            }
        }
        if (status == 0 && z_end) memcpy(z_end + (long long)nz * i, zc, sizeof(double) * nz);
    }
    if (n_steps) *n_steps = total;
    free(arg); free(res); free(iw); free(w); free(buf);
    return status;
}
