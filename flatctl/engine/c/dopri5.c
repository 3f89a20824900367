/* flatctl: a Dormand-Prince 5(4) driver for the closed loop, appended to the generated C of the
 * loop's functions (flatctl/engine/dopri5.py). It integrates cl_ode, the guarded vector field in
 * CasADi's integrator form, over a whole output grid in one call: the embedded pair with FSAL,
 * the step controller of Hairer, Norsett and Wanner (Solving ODEs I, section II.4: safety 0.9,
 * step ratio in [0.2, 10], Lund's PI stabilisation beta = 0.04) and the fourth-order dense output
 * at every output time. A stage that is not finite (the guarded field is NaN outside a strict
 * set, or the state blew up) rejects the step and shortens it by 5x, as CVODES retries a
 * shorter step; so does an output sample inside the step (the dense output, between the step's
 * ends) at which the strict guards' margin cl_margin is not strictly negative, so that no
 * returned sample leaves a strict set the stages kept. A step below 16 eps |t| is a failure. */
#include <math.h>
#include <stdlib.h>
#include <string.h>

/* The functions it calls: the loop's own library's, or (the shared library, whose numbers are
 * an input) their lifted versions, named by the Python side before this source. */
#ifndef FC_DP_ODE
#define FC_DP_ODE cl_ode
#define FC_DP_ODE_WORK cl_ode_work
#define FC_DP_MARGIN cl_margin
#define FC_DP_MARGIN_WORK cl_margin_work
#define FC_DP_OUTPUTS cl_outputs
#define FC_DP_OUTPUTS_WORK cl_outputs_work
#endif

#define FC_DP_OK 0
#define FC_DP_UNDERFLOW 1
#define FC_DP_TOO_MANY_STEPS 2
#define FC_DP_NONFINITE_START 3
#define FC_DP_MEMORY 4

typedef struct {
  const casadi_real** arg;
  casadi_real** res;
  casadi_int* iw;
  casadi_real* w;
  casadi_real* p;              /* (t0, 1, the ode's lifted numbers...) */
  const casadi_real* margin_c; /* the margin's lifted numbers (unused by the own library's) */
  casadi_real tau;
  casadi_int n;
  long long nfev;
  long long nguard;
} fc_dp_field;

/* xdot = f(x, t0 + tau); returns 1 if every entry is finite */
static int fc_dp_eval(fc_dp_field* f, casadi_real tau, const casadi_real* x, casadi_real* xdot) {
  casadi_int i;
  f->tau = tau;
  f->arg[0] = &f->tau;
  f->arg[1] = x;
  f->arg[2] = 0;
  f->arg[3] = f->p;
  f->arg[4] = 0;
  f->res[0] = xdot;
  f->res[1] = 0;
  f->res[2] = 0;
  f->res[3] = 0;
  f->nfev++;
  if (FC_DP_ODE(f->arg, f->res, f->iw, f->w, 0)) return 0;
  for (i = 0; i < f->n; ++i)
    if (!isfinite(xdot[i])) return 0;
  return 1;
}

/* 1 if the strict guards' largest value at (x, t) is strictly negative (NaN is outside, as in
 * the guarded field's test) */
static int fc_dp_inside(fc_dp_field* f, double t, const double* x) {
  casadi_real margin = 0.0;
  f->arg[0] = x;
  f->arg[1] = &t;
  f->arg[2] = f->margin_c;
  f->res[0] = &margin;
  f->nguard++;
  if (FC_DP_MARGIN(f->arg, f->res, f->iw, f->w, 0)) return 0;
  return margin < 0;
}

/* Integrate from x0 at t0 to t0 + n_out dt; out (n_out x n, C order) gets the states at
 * t0 + dt, ..., t0 + n_out dt. guard_dense: check every output sample strictly inside a step
 * with the margin (0 only to show what the unguarded dense output does). consts: the lifted
 * numbers of the shared library's ode (n_ode_c of them, appended to its p) and margin, NULL and
 * 0 for the own library. info: [0] time reached (s), [1] last step (s), [2] accepted steps,
 * [3] field evaluations, [4] rejected steps, [5] samples written, [6] guard evaluations at
 * output samples, [7] steps rejected for one. */
CASADI_SYMBOL_EXPORT int flatctl_dopri5(const double* x0, double t0, double dt, int n_out,
                                        int n, double rtol, double atol, long long max_steps,
                                        int guard_dense, const double* ode_c, int n_ode_c,
                                        const double* margin_c, double* out, double* info) {
  static const double c2 = 1.0 / 5, c3 = 3.0 / 10, c4 = 4.0 / 5, c5 = 8.0 / 9;
  static const double a21 = 1.0 / 5;
  static const double a31 = 3.0 / 40, a32 = 9.0 / 40;
  static const double a41 = 44.0 / 45, a42 = -56.0 / 15, a43 = 32.0 / 9;
  static const double a51 = 19372.0 / 6561, a52 = -25360.0 / 2187, a53 = 64448.0 / 6561,
                      a54 = -212.0 / 729;
  static const double a61 = 9017.0 / 3168, a62 = -355.0 / 33, a63 = 46732.0 / 5247,
                      a64 = 49.0 / 176, a65 = -5103.0 / 18656;
  static const double a71 = 35.0 / 384, a73 = 500.0 / 1113, a74 = 125.0 / 192,
                      a75 = -2187.0 / 6784, a76 = 11.0 / 84;
  static const double e1 = 71.0 / 57600, e3 = -71.0 / 16695, e4 = 71.0 / 1920,
                      e5 = -17253.0 / 339200, e6 = 22.0 / 525, e7 = -1.0 / 40;
  static const double d1 = -12715105075.0 / 11282082432.0, d3 = 87487479700.0 / 32700410799.0,
                      d4 = -10690763975.0 / 1880347072.0, d5 = 701980252875.0 / 199316789632.0,
                      d6 = -1453857185.0 / 822651844.0, d7 = 69997945.0 / 29380423.0;
  const double safe = 0.9, facc1 = 5.0, facc2 = 0.1, beta = 0.04, expo1 = 0.2 - 0.04 * 0.75;
  const double t_end = dt * n_out; /* on the clock tau = t - t0 */
  casadi_int sz_arg, sz_res, sz_iw, sz_w, g_arg, g_res, g_iw, g_w;
  fc_dp_field f;
  double *y, *y1, *k1, *k2, *k3, *k4, *k5, *k6, *k7, *ys, *mem;
  double t = 0.0, h, hnew, err, facold = 1e-4, fac, fac11, d0, dd1, dd2, sk, hmin;
  long long steps = 0, rejected = 0, since_output = 0, dense_rejected = 0;
  int k = 0, i, reject = 0, finite, status = FC_DP_OK, last = 0;

  info[0] = t0;
  info[1] = 0.0;
  info[2] = info[3] = info[4] = info[5] = info[6] = info[7] = 0.0;
  FC_DP_ODE_WORK(&sz_arg, &sz_res, &sz_iw, &sz_w);
  FC_DP_MARGIN_WORK(&g_arg, &g_res, &g_iw, &g_w); /* one work space for both functions */
  if (g_arg > sz_arg) sz_arg = g_arg;
  if (g_res > sz_res) sz_res = g_res;
  if (g_iw > sz_iw) sz_iw = g_iw;
  if (g_w > sz_w) sz_w = g_w;
  mem = (double*)malloc(sizeof(double) * (10 * (size_t)n + (size_t)sz_w + 3 + (size_t)n_ode_c));
  f.arg = (const casadi_real**)malloc(sizeof(casadi_real*) * (size_t)(sz_arg > 5 ? sz_arg : 5));
  f.res = (casadi_real**)malloc(sizeof(casadi_real*) * (size_t)(sz_res > 4 ? sz_res : 4));
  f.iw = (casadi_int*)malloc(sizeof(casadi_int) * (size_t)(sz_iw + 1));
  if (!mem || !f.arg || !f.res || !f.iw) {
    free(mem);
    free(f.arg);
    free(f.res);
    free(f.iw);
    return FC_DP_MEMORY;
  }
  y = mem;
  y1 = y + n;
  k1 = y1 + n;
  k2 = k1 + n;
  k3 = k2 + n;
  k4 = k3 + n;
  k5 = k4 + n;
  k6 = k5 + n;
  k7 = k6 + n;
  ys = k7 + n;
  f.p = ys + n;
  f.w = f.p + 2 + n_ode_c;
  f.p[0] = t0;
  f.p[1] = 1.0;
  if (n_ode_c > 0) memcpy(f.p + 2, ode_c, sizeof(double) * (size_t)n_ode_c);
  f.margin_c = margin_c;
  f.n = n;
  f.nfev = 0;
  f.nguard = 0;
  memcpy(y, x0, sizeof(double) * (size_t)n);

  /* the initial step (Hairer's hinit) */
  if (!fc_dp_eval(&f, 0.0, y, k1)) {
    status = FC_DP_NONFINITE_START;
    goto done;
  }
  d0 = dd1 = 0.0;
  for (i = 0; i < n; ++i) {
    sk = atol + rtol * fabs(y[i]);
    d0 += (y[i] / sk) * (y[i] / sk);
    dd1 += (k1[i] / sk) * (k1[i] / sk);
  }
  d0 = sqrt(d0 / n);
  dd1 = sqrt(dd1 / n);
  h = (d0 <= 1e-10 || dd1 <= 1e-10) ? 1e-6 : 0.01 * d0 / dd1;
  if (h > t_end) h = t_end;
  for (i = 0; i < n; ++i) y1[i] = y[i] + h * k1[i];
  dd2 = 0.0;
  if (fc_dp_eval(&f, h, y1, k2)) {
    for (i = 0; i < n; ++i) {
      sk = atol + rtol * fabs(y[i]);
      dd2 += ((k2[i] - k1[i]) / sk) * ((k2[i] - k1[i]) / sk);
    }
    dd2 = sqrt(dd2 / n) / h;
    d0 = dd1 > dd2 ? dd1 : dd2;
    hnew = d0 <= 1e-15 ? (h * 1e-3 > 1e-6 ? h * 1e-3 : 1e-6) : pow(0.01 / d0, 0.2);
    h = hnew < 100 * h ? hnew : 100 * h;
  } else {
    h *= 0.1;
  }

  for (;;) {
    hmin = 16 * 2.220446049250313e-16 * (fabs(t0 + t) > 1.0 ? fabs(t0 + t) : 1.0);
    if (since_output > max_steps) {
      status = FC_DP_TOO_MANY_STEPS;
      break;
    }
    if (h < hmin) {
      status = FC_DP_UNDERFLOW;
      break;
    }
    last = 0;
    if ((t + 1.01 * h - t_end) > 0) {
      h = t_end - t;
      last = 1;
    }
    /* the stages; a non-finite one rejects the step */
    for (i = 0; i < n; ++i) ys[i] = y[i] + h * a21 * k1[i];
    finite = fc_dp_eval(&f, t + c2 * h, ys, k2);
    if (finite) {
      for (i = 0; i < n; ++i) ys[i] = y[i] + h * (a31 * k1[i] + a32 * k2[i]);
      finite = fc_dp_eval(&f, t + c3 * h, ys, k3);
    }
    if (finite) {
      for (i = 0; i < n; ++i) ys[i] = y[i] + h * (a41 * k1[i] + a42 * k2[i] + a43 * k3[i]);
      finite = fc_dp_eval(&f, t + c4 * h, ys, k4);
    }
    if (finite) {
      for (i = 0; i < n; ++i)
        ys[i] = y[i] + h * (a51 * k1[i] + a52 * k2[i] + a53 * k3[i] + a54 * k4[i]);
      finite = fc_dp_eval(&f, t + c5 * h, ys, k5);
    }
    if (finite) {
      for (i = 0; i < n; ++i)
        ys[i] = y[i] + h * (a61 * k1[i] + a62 * k2[i] + a63 * k3[i] + a64 * k4[i] + a65 * k5[i]);
      finite = fc_dp_eval(&f, t + h, ys, k6);
    }
    if (finite) {
      for (i = 0; i < n; ++i)
        y1[i] = y[i] + h * (a71 * k1[i] + a73 * k3[i] + a74 * k4[i] + a75 * k5[i] + a76 * k6[i]);
      finite = fc_dp_eval(&f, t + h, y1, k7);
    }
    err = 0.0;
    if (finite) {
      for (i = 0; i < n; ++i) {
        double e = h * (e1 * k1[i] + e3 * k3[i] + e4 * k4[i] + e5 * k5[i] + e6 * k6[i] +
                        e7 * k7[i]);
        double big = fabs(y[i]) > fabs(y1[i]) ? fabs(y[i]) : fabs(y1[i]);
        sk = atol + rtol * big;
        err += (e / sk) * (e / sk);
      }
      err = sqrt(err / n);
      if (!isfinite(err)) finite = 0;
    }
    if (!finite) { /* outside the field's domain: a much shorter step */
      rejected++;
      since_output++;
      reject = 1;
      h /= facc1;
      continue;
    }
    fac11 = pow(err, expo1);
    fac = fac11 / pow(facold, beta);
    fac = fac / safe;
    if (fac > facc1) fac = facc1;
    if (fac < facc2) fac = facc2;
    hnew = h / fac;
    if (err > 1.0) {
      fac = fac11 / safe;
      hnew = h / (fac < facc1 ? fac : facc1);
      rejected++;
      since_output++;
      reject = 1;
      h = hnew;
      continue;
    }
    /* the dense output over [t, t + h], each sample strictly inside a step guarded: a sample
     * outside a strict set rejects the step as a non-finite stage does (the rows written are
     * rewritten by the shorter step) */
    {
      const double t_new = last ? t_end : t + h;
      int j = k, inside = 1;
      while (j < n_out && (last || dt * (j + 1) <= t_new)) {
        double theta = (dt * (j + 1) - t) / h, theta1;
        double* row = out + (size_t)j * (size_t)n;
        if (theta > 1.0) theta = 1.0;
        theta1 = 1.0 - theta;
        for (i = 0; i < n; ++i) {
          double ydiff = y1[i] - y[i];
          double bspl = h * k1[i] - ydiff;
          double r4 = ydiff - h * k7[i] - bspl;
          double r5 = h * (d1 * k1[i] + d3 * k3[i] + d4 * k4[i] + d5 * k5[i] + d6 * k6[i] +
                           d7 * k7[i]);
          row[i] = theta == 1.0 ? y1[i]
                                : y[i] + theta * (ydiff + theta1 * (bspl + theta * (r4 + theta1 * r5)));
        }
        /* the step's end is y1, where the guarded field (k7) was finite: checked already */
        if (guard_dense && theta < 1.0 && !fc_dp_inside(&f, t0 + dt * (j + 1), row)) {
          inside = 0;
          break;
        }
        j++;
      }
      if (!inside) {
        dense_rejected++;
        rejected++;
        since_output++;
        reject = 1;
        h /= facc1;
        continue;
      }
      /* accepted: advance */
      facold = err > 1e-4 ? err : 1e-4;
      steps++;
      since_output = j > k ? 0 : since_output + 1;
      k = j;
      t = t_new;
    }
    memcpy(y, y1, sizeof(double) * (size_t)n);
    memcpy(k1, k7, sizeof(double) * (size_t)n);
    if (k >= n_out) break;
    if (reject && hnew > h) hnew = h;
    reject = 0;
    h = hnew;
  }
done:
  info[0] = t0 + t;
  info[1] = h;
  info[2] = (double)steps;
  info[3] = (double)f.nfev;
  info[4] = (double)rejected;
  info[5] = (double)k;
  info[6] = (double)f.nguard;
  info[7] = (double)dense_rejected;
  free(mem);
  free(f.arg);
  free(f.res);
  free(f.iw);
  return status;
}

/* One update of the sampled-data controller in one call: the state from (x0, t0) over dt (one
 * output interval, guarded as above), its first n_plant entries replaced by the measurement
 * x_meas (if not NULL), and the outputs there, at t0 + dt: X (n), u, guards and regular
 * (written by the outputs function) and ok[0] = 1 when X is finite, every regularity value > 0
 * and the largest strict guard < 0 (else 0: the caller names what failed). outputs_c: the
 * outputs' lifted numbers (shared library). Returns the driver's status (on a failure nothing
 * after the integration is written). */
CASADI_SYMBOL_EXPORT int flatctl_dopri5_update(const double* x0, double t0, double dt, int n,
                                               double rtol, double atol, long long max_steps,
                                               const double* ode_c, int n_ode_c,
                                               const double* margin_c, const double* outputs_c,
                                               const double* x_meas, int n_plant, double* X,
                                               double* u, double* guards, double* regular,
                                               int n_regular, double* ok, double* info) {
  casadi_int sz_arg, sz_res, sz_iw, sz_w, g_arg, g_res, g_iw, g_w;
  const casadi_real** arg;
  casadi_real** res;
  casadi_int* iw;
  casadi_real *w, margin = 0.0, t = t0 + dt;
  int i, status, good;
  status = flatctl_dopri5(x0, t0, dt, 1, n, rtol, atol, max_steps, 1, ode_c, n_ode_c, margin_c,
                          X, info);
  ok[0] = 0.0;
  if (status) return status;
  if (x_meas) memcpy(X, x_meas, sizeof(double) * (size_t)n_plant);
  FC_DP_OUTPUTS_WORK(&sz_arg, &sz_res, &sz_iw, &sz_w);
  FC_DP_MARGIN_WORK(&g_arg, &g_res, &g_iw, &g_w);
  if (g_arg > sz_arg) sz_arg = g_arg;
  if (g_res > sz_res) sz_res = g_res;
  if (g_iw > sz_iw) sz_iw = g_iw;
  if (g_w > sz_w) sz_w = g_w;
  arg = (const casadi_real**)malloc(sizeof(casadi_real*) * (size_t)(sz_arg > 3 ? sz_arg : 3));
  res = (casadi_real**)malloc(sizeof(casadi_real*) * (size_t)(sz_res > 3 ? sz_res : 3));
  iw = (casadi_int*)malloc(sizeof(casadi_int) * (size_t)(sz_iw + 1));
  w = (casadi_real*)malloc(sizeof(casadi_real) * (size_t)(sz_w + 1));
  if (!arg || !res || !iw || !w) {
    free(arg);
    free(res);
    free(iw);
    free(w);
    return FC_DP_MEMORY;
  }
  arg[0] = X;
  arg[1] = &t;
  arg[2] = outputs_c;
  res[0] = u;
  res[1] = guards;
  res[2] = regular;
  good = FC_DP_OUTPUTS(arg, res, iw, w, 0) == 0;
  arg[2] = margin_c;
  res[0] = &margin;
  good = good && FC_DP_MARGIN(arg, res, iw, w, 0) == 0 && margin < 0;
  for (i = 0; good && i < n; ++i) good = isfinite(X[i]);
  for (i = 0; good && i < n_regular; ++i) good = regular[i] > 0;
  ok[0] = good ? 1.0 : 0.0;
  free(arg);
  free(res);
  free(iw);
  free(w);
  return FC_DP_OK;
}
