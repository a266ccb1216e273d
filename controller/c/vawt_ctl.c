/* See vawt_ctl.h. The constants come from vawt_calib.h, written from the Python controller at
 * build time (controller/c/calib.py). */
#include "vawt_ctl.h"

#include <math.h>
#include <string.h>

#include "vawt_calib.h"

static double clip(double x, double hi)
{
    double lo = x > 0.0 ? x : 0.0; /* max(x, 0.0) */
    return lo < hi ? lo : hi;      /* min(., hi) */
}

void vawt_policy_kw2(struct vawt_policy *p)
{
    memset(p, 0, sizeof *p);
    p->kind = VAWT_KIND_KW2;
    p->policy_id = VAWT_CAL_POLICY_KW2;
}

enum vawt_theta_problem vawt_policy_rbf(struct vawt_policy *p, const double *theta, int n,
                                        int policy_id, uint16_t version)
{
    int j, i;
    if (n != VAWT_CAL_N_PAPER && n != VAWT_CAL_N_RICH)
        return VAWT_THETA_COUNT;
    for (j = 0; j < n; j++)
        if (!isfinite(theta[j]))
            return VAWT_THETA_NOT_FINITE;
    for (j = 0; j < 6; j++)
        if (!(theta[j] >= VAWT_CAL_SIGMA_MIN && theta[j] <= VAWT_CAL_SIGMA_MAX))
            return VAWT_THETA_SIGMA;
    for (j = 6; j < n; j++)
        if (fabs(theta[j]) > VAWT_CAL_WEIGHT_MAX)
            return VAWT_THETA_WEIGHT;
    memset(p, 0, sizeof *p);
    p->kind = n == VAWT_CAL_N_PAPER ? VAWT_KIND_RBF : VAWT_KIND_RBF_RICH;
    p->policy_id = policy_id;
    p->version = version;
    for (j = 0; j < 6; j++) {
        double d = vawt_cal_rbf_spacing[j];
        double v = d * d / (2.0 * (theta[j] * theta[j]));
        p->sigma[j] = theta[j];
        for (i = 1; i < 6; i++)
            p->m[j][i - 1] = exp(-(2.0 * i - 1.0) * v);
    }
    for (j = 6; j < n; j++)
        p->w[j - 6] = theta[j];
    return VAWT_THETA_OK;
}

/* controller.estimator.estimator_step */
static void estimate(struct vawt_estimator *e, const double z[4])
{
    int s;
    for (s = 0; s < 4; s++) {
        double *x = e->x[s];
        if (e->tick == 0) {
            x[0] = z[s];
            x[1] = 0.0;
            x[2] = 0.0;
        } else {
            const double (*f)[3] = vawt_cal_f;
            double x0 = f[0][0] * x[0] + f[0][1] * x[1] + f[0][2] * x[2];
            double x1 = f[1][1] * x[1] + f[1][2] * x[2];
            double x2 = x[2];
            uint32_t n = (uint32_t)vawt_cal_n_gain[s];
            const double *k = vawt_cal_gains[s][(e->tick < n ? e->tick : n) - 1];
            double innov = z[s] - x0;
            x[0] = x0 + k[0] * innov;
            x[1] = x1 + k[1] * innov;
            x[2] = x2 + k[2] * innov;
        }
    }
    e->est[0] = e->x[0][0];
    e->est[1] = e->x[0][1];
    e->est[2] = e->x[2][0];
    e->est[3] = e->x[3][0];
    e->est[4] = e->x[1][0];
    e->est[5] = e->x[1][1];
    e->tick++;
}

/* controller.kernels.rbf_output */
static double rbf_output(const struct vawt_policy *p, const double x[6])
{
    int rich = p->kind == VAWT_KIND_RBF_RICH;
    double f = VAWT_CAL_RBF_BIAS_A;
    int i, j;
    for (j = 0; j < 6; j++) {
        double s = 0.5 / (p->sigma[j] * p->sigma[j]);
        double c0 = vawt_cal_rbf_c[0][j];
        double a = x[j] - c0;
        double lead = a * a * s;
        double grow = 2.0 * a * (vawt_cal_rbf_c[1][j] - c0) * s;
        if (lead < 600.0 && fabs(grow) < 100.0) {
            double e = exp(-lead);
            double r = exp(grow);
            for (i = 0; i < 6; i++) {
                if (i > 0)
                    e = e * r * p->m[j][i - 1];
                f += p->w[rich ? 6 * i + j : i] * e;
            }
        } else {
            for (i = 0; i < 6; i++) {
                double d = x[j] - vawt_cal_rbf_c[i][j];
                f += p->w[rich ? 6 * i + j : i] * exp(-d * d * s);
            }
        }
    }
    return f;
}

void vawt_ctl_init(struct vawt_ctl *c, const struct vawt_policy *p)
{
    memset(c, 0, sizeof *c);
    c->policy = *p;
}

void vawt_ctl_set_policy(struct vawt_ctl *c, const struct vawt_policy *p)
{
    c->policy = *p;
}

double vawt_ctl_step(struct vawt_ctl *c, const double z[4])
{
    double out;
    estimate(&c->estimator, z);
    if (c->policy.kind == VAWT_KIND_KW2) {
        double w = z[1];
        out = (VAWT_CAL_KW2_K * w * w - VAWT_CAL_KW2_B_FR * w) / VAWT_CAL_KW2_K_T;
    } else {
        out = rbf_output(&c->policy, c->estimator.est);
    }
    out = clip(out, VAWT_CAL_I_MAX_A);
    /* round half to even, as Python's round (the default rounding mode of nearbyint) */
    c->last_raw = (int32_t)nearbyint(out / VAWT_CAL_I_QUANT_A);
    c->last_i_ref = c->last_raw * VAWT_CAL_I_QUANT_A;
    return c->last_i_ref;
}
