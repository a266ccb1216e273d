/* The control law of one period: Kalman estimator, kw2 or RBF policy, command quantum.
 * Portable C99, no heap; the same arithmetic, in the same order, as controller/estimator.py,
 * controller/kernels.py and controller/runtime.py (docs/c-controller.md). Units SI. */
#ifndef VAWT_CTL_H
#define VAWT_CTL_H

#include <stdint.h>

enum vawt_kind { VAWT_KIND_KW2, VAWT_KIND_RBF, VAWT_KIND_RBF_RICH };

/* theta problems (controller.policies.theta_problem), 0 when the theta is valid */
enum vawt_theta_problem { VAWT_THETA_OK, VAWT_THETA_COUNT, VAWT_THETA_NOT_FINITE,
                          VAWT_THETA_SIGMA, VAWT_THETA_WEIGHT };

struct vawt_policy {
    enum vawt_kind kind;
    int policy_id;      /* CtrlStatus.PolicyId */
    uint16_t version;   /* CtrlStatus.ParamVersion */
    double sigma[6];    /* RBF widths sigma_j of the 6 inputs */
    double w[36];       /* weights: 6 (paper) or 6 nodes x 6 inputs, node-major (rich) */
    double m[6][5];     /* exp(-(2i - 1) D_j^2 / (2 sigma_j^2)), D_j the centre spacing */
};

struct vawt_estimator {
    double x[4][3];     /* per measured signal: value, rate, acceleration */
    double est[6];      /* U_w, dU_w/dt, I_L, V_L, omega_r, d omega_r/dt */
    uint32_t tick;      /* updates so far (0: the next one initialises) */
};

struct vawt_ctl {
    struct vawt_estimator estimator;
    struct vawt_policy policy;
    double last_i_ref;  /* A, quantised */
    int32_t last_raw;   /* the last command in bus units (1 mA) */
};

void vawt_policy_kw2(struct vawt_policy *p);
/* theta = sigma_1..6 then 6 (paper) or 36 (rich) weights; n = 12 or 42 */
enum vawt_theta_problem vawt_policy_rbf(struct vawt_policy *p, const double *theta, int n,
                                        int policy_id, uint16_t version);
void vawt_ctl_init(struct vawt_ctl *c, const struct vawt_policy *p);
/* swap the policy between steps; the estimator state is kept */
void vawt_ctl_set_policy(struct vawt_ctl *c, const struct vawt_policy *p);
/* z = U_w [m/s], omega_r [rad/s], I_L [A], V_L [V]; returns I_L_ref [A], quantised */
double vawt_ctl_step(struct vawt_ctl *c, const double z[4]);

#endif
