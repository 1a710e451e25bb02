/* The arms' per-step control laws in C: keyframe_lfd.sim.control's JointServo.step and
 * ImpedanceController.step, one physics step at a time (MuJoCo's split step), without Python
 * between the steps.
 *
 * Built and loaded by keyframe_lfd/sim/_kernel.py against the installed MuJoCo's headers and
 * library. The arithmetic is the Python controllers' (the same formulas in the same order where
 * it matters); the last bits differ (C loops instead of BLAS/LAPACK), so the trajectories do
 * too, within the physics' own sensitivity: docs/decisions/speed.md, "The controllers in C".
 *
 * Shared layout of the reference state (`ref`, doubles, n = number of arm joints):
 *   [0] joint_mode (1: the sampled joint trajectory, 0: a held target)
 *   [1] clock, [2] period (seconds; the clock is advanced by dt before each step)
 *   [3] has_last (1: last_q, last_u, last_alpha hold the previous sample)
 *   [4 ..] q0 (n), v0 (n), a (n): q(tau) = q0 + v0 tau + a tau^2 / 2, 0 < tau <= period;
 *          last_q (n), last_u (n), last_alpha (n): the sampled history (set_reference)
 */
#include <math.h>
#include <stdlib.h>
#include <string.h>

#include <mujoco/mujoco.h>

#define KL_MAXN 16

int kl_version(void) { return mjVERSION_HEADER; }

/* The joint reference at the clock (advanced by dt first): q, qdot, qddot; returns moving. */
static int joint_reference(double* ref, int n, double dt, double* q, double* qd, double* qa) {
  double clock = ref[1] + dt, period = ref[2];
  const double *q0 = ref + 4, *v0 = ref + 4 + n, *a = ref + 4 + 2 * n;
  ref[1] = clock;
  double tau = clock < period ? clock : period;
  int moving = clock <= period * (1.0 + 1e-9);
  for (int i = 0; i < n; i++) {
    q[i] = q0[i] + v0[i] * tau + 0.5 * a[i] * tau * tau;
    qd[i] = moving ? v0[i] + a[i] * tau : 0.0;
    qa[i] = moving ? a[i] : 0.0;
  }
  return moving;
}

/* _SampledReference.set_reference: the next control sample q (its backward-difference rate u)
 * starts a quadratic segment, its acceleration extrapolated from the chained history. */
static void set_reference(double* ref, int n, const double* q, const double* u, double period) {
  double *q0 = ref + 4, *v0 = ref + 4 + n, *a = ref + 4 + 2 * n;
  double *last_q = ref + 4 + 3 * n, *last_u = ref + 4 + 4 * n, *last_alpha = ref + 4 + 5 * n;
  int chained = ref[3] != 0.0;
  for (int i = 0; i < n && chained; i++) chained = fabs(q[i] - u[i] * period - last_q[i]) <= 1e-9;
  for (int i = 0; i < n; i++) {
    double alpha = chained ? (u[i] - last_u[i]) / period : 0.0;
    double acc = chained ? alpha + 1.5 * (alpha - last_alpha[i]) : 0.0;
    last_q[i] = q[i];
    last_u[i] = u[i];
    last_alpha[i] = alpha;
    q0[i] = q[i];
    v0[i] = u[i] + acc * (period / 2);
    a[i] = acc;
  }
  ref[0] = 1.0;
  ref[1] = 0.0;
  ref[2] = period;
  ref[3] = 1.0;
}

/* The stiff arm's servos (JointServo.step):
 *   ctrl = q_ref + (kv qdot_ref + [M qddot_ref + B qdot_ref + c]) / kp
 * idx: [n, dof[n], act[n]]; par: [feedforward, kp[n], kv[n], damping[n]];
 * hold: q_des, qdot_des, qacc_des (3n) used when not in joint mode, and written with the last
 * step's reference; ctrl_log: NULL or nstep x nu, the controls of each step. */
static void servo_steps(const mjModel* m, mjData* d, const int* idx, const double* par,
                        double* ref, double* hold, int nstep, mjtNum* ctrl_log, mjtNum* full) {
  int n = idx[0], nv = m->nv;
  const int *dof = idx + 1, *act = idx + 1 + n;
  int feedforward = par[0] != 0.0;
  const double *kp = par + 1, *kv = par + 1 + n, *damp = par + 1 + 2 * n;
  double dt = m->opt.timestep;
  double q[KL_MAXN], qd[KL_MAXN], qa[KL_MAXN];
  mjtNum* mq = full + nv;
  for (int k = 0; k < nstep; k++) {
    int moving;
    if (ref[0] != 0.0) {
      moving = joint_reference(ref, n, dt, q, qd, qa);
    } else {
      moving = 0;
      for (int i = 0; i < n; i++) {
        q[i] = hold[i];
        qd[i] = hold[n + i];
        qa[i] = hold[2 * n + i];
        moving |= qa[i] != 0.0;
      }
    }
    mj_step1(m, d);
    if (feedforward && moving) {
      for (int i = 0; i < n; i++) full[dof[i]] = qa[i];
      mj_mulM(m, d, mq, full);
    }
    for (int i = 0; i < n; i++) {
      double ff = kv[i] * qd[i];
      if (feedforward) {
        if (moving) ff += mq[dof[i]];
        ff += damp[i] * qd[i];
        ff += d->qfrc_bias[dof[i]] - d->qfrc_gravcomp[dof[i]];
      }
      d->ctrl[act[i]] = q[i] + ff / kp[i];
    }
    if (ctrl_log) memcpy(ctrl_log + (size_t)k * m->nu, d->ctrl, sizeof(mjtNum) * m->nu);
    mj_step2(m, d);
  }
  for (int i = 0; i < n && nstep > 0; i++) {
    hold[i] = q[i];
    hold[n + i] = qd[i];
    hold[2 * n + i] = qa[i];
  }
}

int kl_servo_step(const mjModel* m, mjData* d, const int* idx, const double* par, double* ref,
                  double* hold, int nstep, mjtNum* ctrl_log) {
  if (idx[0] > KL_MAXN) return -1;
  mjtNum* scratch = (mjtNum*)calloc(8 * (size_t)m->nv, sizeof(mjtNum));
  if (!scratch) return -2;
  servo_steps(m, d, idx, par, ref, hold, nstep, ctrl_log, scratch);
  free(scratch);
  return 0;
}

/* The arm Jacobian of a site (6 x n, row-major, linear rows first) from MuJoCo's 3 x nv ones. */
static void site_jacobian(const mjModel* m, const mjData* d, int site, int n, const int* dof,
                          mjtNum* jacp, mjtNum* jacr, double* jac) {
  int nv = m->nv;
  mj_jacSite(m, d, jacp, jacr, site);
  for (int r = 0; r < 3; r++) {
    for (int i = 0; i < n; i++) {
      jac[r * n + i] = jacp[r * nv + dof[i]];
      jac[(3 + r) * n + i] = jacr[r * nv + dof[i]];
    }
  }
}

/* J y (6) and J J^T + lam I (6 x 6, row-major) of a 6 x n Jacobian: the damped least-squares
 * system that the impedance law's null-space projector and the IK step solve. */
static void damped_normal(const double* jac, int n, const double* y, double lam, double* jy,
                          double* jjt) {
  for (int r = 0; r < 6; r++) {
    double v = 0.0;
    for (int i = 0; i < n; i++) v += jac[r * n + i] * y[i];
    jy[r] = v;
    for (int c = 0; c < 6; c++) {
      double s = 0.0;
      for (int i = 0; i < n; i++) s += jac[r * n + i] * jac[c * n + i];
      jjt[r * 6 + c] = s + (r == c ? lam : 0.0);
    }
  }
}

/* The impedance law (ImpedanceController.compute) for the state in d and the target `des`:
 * des = [pos_des (3), quat_des (4), q_posture (n), qdot_des (n), qacc_des (n), twist_des (6)]. */
static void impedance_torque(const mjModel* m, const mjData* d, const int* idx, const double* par,
                             const double* des, mjtNum* scratch, double* tau) {
  int n = idx[0], site = idx[1], nv = m->nv;
  const int *qadr = idx + 2, *dof = idx + 2 + n;
  const double *k = par + 1, *dmp = par + 7, *limit = par + 15, *damp = par + 15 + n;
  double kn = par[13], dn = par[14];
  const double *pos_des = des, *quat_des = des + 3, *q_post = des + 7, *qdot_des = des + 7 + n,
               *qacc_des = des + 7 + 2 * n, *twist_des = des + 7 + 3 * n;
  mjtNum *jacp = scratch, *jacr = scratch + 3 * nv, *full = scratch + 6 * nv,
         *mq = scratch + 7 * nv;
  double jac[6 * KL_MAXN], qd[KL_MAXN], e[6], w[6], quat[4], local[3];
  site_jacobian(m, d, site, n, dof, jacp, jacr, jac);
  for (int i = 0; i < n; i++) qd[i] = d->qvel[dof[i]];
  /* e = [p_des - p, R (R^T R_des as a rotation vector)] (ik.pose_error) */
  const mjtNum *pos = d->site_xpos + 3 * site, *mat = d->site_xmat + 9 * site;
  mju_mat2Quat(quat, mat);
  mju_subQuat(local, quat_des, quat);
  for (int r = 0; r < 3; r++) {
    e[r] = pos_des[r] - pos[r];
    e[3 + r] = mat[3 * r] * local[0] + mat[3 * r + 1] * local[1] + mat[3 * r + 2] * local[2];
  }
  for (int r = 0; r < 6; r++) {
    double v = 0.0;
    for (int i = 0; i < n; i++) v += jac[r * n + i] * qd[i];
    w[r] = k[r] * e[r] - dmp[r] * (v - twist_des[r]);
  }
  for (int i = 0; i < n; i++) {
    double t = 0.0;
    for (int r = 0; r < 6; r++) t += jac[r * n + i] * w[r];
    tau[i] = t;
  }
  if (kn > 0 || dn > 0) {
    /* N y = y - J^T (J J^T + 1e-6 I)^-1 J y, y = k_n (q_n - q) - d_n qdot */
    double y[KL_MAXN], jy[6], z[6], jjt[36];
    for (int i = 0; i < n; i++) y[i] = kn * (q_post[i] - d->qpos[qadr[i]]) - dn * qd[i];
    damped_normal(jac, n, y, 1e-6, jy, jjt);
    mju_cholFactor(jjt, 6, 0.0);
    mju_cholSolve(z, jjt, jy, 6);
    for (int i = 0; i < n; i++) {
      double t = 0.0;
      for (int r = 0; r < 6; r++) t += jac[r * n + i] * z[r];
      tau[i] += y[i] - t;
    }
  }
  for (int i = 0; i < n; i++) tau[i] += d->qfrc_bias[dof[i]] - d->qfrc_gravcomp[dof[i]];
  if (par[0] != 0.0) {
    int any = 0;
    for (int i = 0; i < n; i++) any |= qacc_des[i] != 0.0;
    if (any) {
      for (int i = 0; i < n; i++) full[dof[i]] = qacc_des[i];
      mj_mulM(m, d, mq, full);
    }
    for (int i = 0; i < n; i++) tau[i] += (any ? mq[dof[i]] : 0.0) + damp[i] * qdot_des[i];
  }
  for (int i = 0; i < n; i++) tau[i] = fmin(fmax(tau[i], -limit[i]), limit[i]);
}

/* The reference of the sampled joint trajectory at the clock, as ImpedanceController._evaluate
 * sets it: the site pose of q(tau) (forward kinematics in the scratch data `rd`), the posture,
 * and, while moving, the joint rates and the site twist J(q(tau)) qdot(tau). */
static void impedance_reference(const mjModel* m, mjData* rd, const int* idx, const double* par,
                                double* ref, double dt, mjtNum* scratch, double* des) {
  int n = idx[0], site = idx[1], nv = m->nv;
  const int *qadr = idx + 2, *dof = idx + 2 + n;
  double *q_post = des + 7, *qd = des + 7 + n, *qa = des + 7 + 2 * n, *twist = des + 7 + 3 * n;
  int moving = joint_reference(ref, n, dt, q_post, qd, qa);
  for (int i = 0; i < n; i++) rd->qpos[qadr[i]] = q_post[i];
  mj_kinematics(m, rd);
  for (int r = 0; r < 3; r++) des[r] = rd->site_xpos[3 * site + r];
  mju_mat2Quat(des + 3, rd->site_xmat + 9 * site);
  if (par[0] == 0.0) memset(qa, 0, sizeof(double) * n);
  memset(twist, 0, sizeof(double) * 6);
  if (moving) {
    double jac[6 * KL_MAXN];
    mj_comPos(m, rd);
    site_jacobian(m, rd, site, n, dof, scratch, scratch + 3 * nv, jac);
    for (int r = 0; r < 6; r++) {
      double v = 0.0;
      for (int i = 0; i < n; i++) v += jac[r * n + i] * qd[i];
      twist[r] = v;
    }
  }
}

/* The compliant arm's steps (ImpedanceController.step). idx: [n, site, qadr[n], dof[n], act[n]];
 * par: [feedforward, K (6), D (6), k_n, d_n, limit (n), damping (n)]; des: the target (see
 * impedance_torque), evaluated from `ref` at each step in joint mode and written back; tau: the
 * last torques (n); rd: scratch data for the reference's kinematics. */
static void impedance_steps(const mjModel* m, mjData* d, mjData* rd, const int* idx,
                            const double* par, double* ref, double* des, double* tau, int nstep,
                            mjtNum* ctrl_log, mjtNum* scratch) {
  int n = idx[0];
  const int* act = idx + 2 + 2 * n;
  for (int k = 0; k < nstep; k++) {
    if (ref[0] != 0.0) impedance_reference(m, rd, idx, par, ref, m->opt.timestep, scratch, des);
    mj_step1(m, d);
    impedance_torque(m, d, idx, par, des, scratch, tau);
    for (int i = 0; i < n; i++) d->ctrl[act[i]] = tau[i];
    if (ctrl_log) memcpy(ctrl_log + (size_t)k * m->nu, d->ctrl, sizeof(mjtNum) * m->nu);
    mj_step2(m, d);
  }
}

int kl_impedance_step(const mjModel* m, mjData* d, mjData* rd, const int* idx, const double* par,
                      double* ref, double* des, double* tau, int nstep, mjtNum* ctrl_log) {
  if (idx[0] > KL_MAXN) return -1;
  mjtNum* scratch = (mjtNum*)calloc(8 * (size_t)m->nv, sizeof(mjtNum));
  if (!scratch) return -2;
  impedance_steps(m, d, rd, idx, par, ref, des, tau, nstep, ctrl_log, scratch);
  free(scratch);
  return 0;
}

/* ------------------------------------------------------------------ control ticks
 * SimEnv._control_tick, tick after tick, without Python between them: the fingers' command,
 * the arm's next control sample (set_reference), nsub physics steps, the fault checks. */

typedef struct {
  int kind;  /* 0: the stiff arm's servos, 1: the compliant arm's impedance law */
  int nsub;  /* physics steps per control tick */
  int nfinger;
  int narm;
  const int* idx;  /* the controller's indices and gains (kl_servo_step / kl_impedance_step) */
  const double* par;
  double* ref;
  double* target; /* the servo's hold (3n) or the impedance target (7 + 3n + 6) */
  double* tau;    /* the impedance law's last torques (n) */
  mjData* rd;     /* the impedance reference's scratch data */
  const int* finger_act;
  const int* arm_dof;
  const int* warn0; /* the warning counts already reported (mjNWARNING) */
  double period;    /* nsub * timestep, as Python computes it */
  double finger_ctrl;
  double max_speed;
  double tol; /* settle_tolerance; < 0: none */
  mjtNum* ctrl_log;
  mjtNum* scratch;
} kl_ticks_t;

/* SimEnv._fault's conditions (1: a fault, which Python then describes), in its order. */
static int fault(const mjModel* m, const mjData* d, const kl_ticks_t* c) {
  for (int i = 0; i < m->nq; i++)
    if (!isfinite(d->qpos[i])) return 1;
  for (int i = 0; i < m->nv; i++)
    if (!isfinite(d->qvel[i])) return 1;
  for (int i = 0; i < mjNWARNING; i++)
    if (d->warning[i].number > c->warn0[i]) return 1;
  for (int i = 0; i < c->narm; i++)
    if (fabs(d->qvel[c->arm_dof[i]]) > c->max_speed) return 1;
  for (int b = 1; b < m->nbody; b++)
    for (int r = 3; r < 6; r++)
      if (fabs(d->cvel[6 * b + r]) > c->max_speed) return 1;
  return 0;
}

/* SimEnv._at_rest: every joint speed below the tolerance. */
static int at_rest(const mjModel* m, const mjData* d, double tol) {
  double top = 0.0;
  for (int i = 0; i < m->nv; i++) top = fmax(top, fabs(d->qvel[i]));
  return top < tol;
}

static int one_tick(const mjModel* m, mjData* d, kl_ticks_t* c, const double* q,
                    const double* qdot, int k) {
  int n = c->idx[0];
  mjtNum* log = c->ctrl_log ? c->ctrl_log + (size_t)k * c->nsub * m->nu : NULL;
  for (int f = 0; f < c->nfinger; f++) d->ctrl[c->finger_act[f]] = c->finger_ctrl;
  set_reference(c->ref, n, q, qdot, c->period);
  if (c->kind == 0)
    servo_steps(m, d, c->idx, c->par, c->ref, c->target, c->nsub, log, c->scratch);
  else
    impedance_steps(m, d, c->rd, c->idx, c->par, c->ref, c->target, c->tau, c->nsub, log,
                    c->scratch);
  return fault(m, d, c);
}

/* The moving ticks towards `nrows` control samples (rows and their rates, nrows x n), then up
 * to `settle` ticks holding `hold` (zero rate), ended early at rest when c->tol >= 0.
 * out: [ticks run, settled (1 if a settle ended at rest)]. Returns 1 at a fault (the tick that
 * faulted is counted), 0 else, < 0 for a bad call. */
int kl_ticks(const mjModel* m, mjData* d, kl_ticks_t* c, const double* rows, const double* rates,
             int nrows, const double* hold, int settle, int* out) {
  int n = c->idx[0], k = 0, rc = 0;
  double still[KL_MAXN] = {0};
  out[0] = out[1] = 0;
  if (n > KL_MAXN || c->narm > KL_MAXN) return -1;
  c->scratch = (mjtNum*)calloc(8 * (size_t)m->nv, sizeof(mjtNum));
  if (!c->scratch) return -2;
  for (int r = 0; r < nrows && !rc; r++) rc = one_tick(m, d, c, rows + r * n, rates + r * n, k++);
  for (int s = 0; s < settle && !rc; s++) {
    rc = one_tick(m, d, c, hold, still, k++);
    if (!rc && c->tol >= 0 && at_rest(m, d, c->tol)) {
      out[1] = 1;
      break;
    }
  }
  out[0] = k;
  free(c->scratch);
  c->scratch = NULL;
  return rc;
}

/* ------------------------------------------------------------------ IK along a path
 * IKSolver.solve for each pose of a path, warm-started from the previous solution: damped
 * least squares with a null-space pull to the rest posture, steps capped at 0.3 rad, the joints
 * clipped to their limits.
 * idx: [n, site, qadr[n], dof[n]]; par: [damping, position_tolerance, rotation_tolerance,
 * max_iterations, nullspace_gain, lower[n], upper[n], q_rest[n]]; poses: npose x 7
 * ([x, y, z, qw, qx, qy, qz]); q_out: npose x n; err: the last solve's position and rotation
 * errors. Returns how many poses were solved within the tolerances before the first that was
 * not (npose if all were), < 0 for a bad call. */

static void ik_error(const mjModel* m, mjData* d, const int* idx, const double* q,
                     const double* pose, double* e) {
  int n = idx[0], site = idx[1];
  const int* qadr = idx + 2;
  double quat[4], local[3];
  for (int i = 0; i < n; i++) d->qpos[qadr[i]] = q[i];
  mj_kinematics(m, d);
  const mjtNum *pos = d->site_xpos + 3 * site, *mat = d->site_xmat + 9 * site;
  mju_mat2Quat(quat, mat);
  mju_subQuat(local, pose + 3, quat);
  for (int r = 0; r < 3; r++) {
    e[r] = pose[r] - pos[r];
    e[3 + r] = mat[3 * r] * local[0] + mat[3 * r + 1] * local[1] + mat[3 * r + 2] * local[2];
  }
}

static double norm3(const double* v) { return sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2]); }

static int ik_solve(const mjModel* m, mjData* d, const int* idx, const double* par,
                    const double* pose, double* q, double* err, mjtNum* scratch) {
  int n = idx[0], site = idx[1], max_it = (int)par[3];
  const int* dof = idx + 2 + n;
  const double *lower = par + 5, *upper = par + 5 + n, *q_rest = par + 5 + 2 * n;
  double lam2 = par[0] * par[0], tol_p = 0.1 * par[1], tol_r = 0.1 * par[2], gain = par[4];
  double jac[6 * KL_MAXN], jjt[36], x[6], jy[6], z[6], y[KL_MAXN], dq[KL_MAXN];
  int converged = 0;
  for (int i = 0; i < n; i++) q[i] = fmin(fmax(q[i], lower[i]), upper[i]);
  for (int it = 0; it < max_it; it++) {
    ik_error(m, d, idx, q, pose, err);
    if (norm3(err) < tol_p && norm3(err + 3) < tol_r) {
      converged = 1;
      break;
    }
    mj_comPos(m, d);
    site_jacobian(m, d, site, n, dof, scratch, scratch + 3 * m->nv, jac);
    for (int i = 0; i < n; i++) y[i] = gain * (q_rest[i] - q[i]);
    damped_normal(jac, n, y, lam2, jy, jjt);
    mju_cholFactor(jjt, 6, 0.0);
    mju_cholSolve(x, jjt, err, 6);
    mju_cholSolve(z, jjt, jy, 6);
    double step = 0.0;
    for (int i = 0; i < n; i++) {
      double a = 0.0, b = 0.0;
      for (int r = 0; r < 6; r++) {
        a += jac[r * n + i] * x[r];
        b += jac[r * n + i] * z[r];
      }
      dq[i] = a + (y[i] - b);
      step = fmax(step, fabs(dq[i]));
    }
    double scale = step > 0.3 ? 0.3 / step : 1.0;
    for (int i = 0; i < n; i++) q[i] = fmin(fmax(q[i] + dq[i] * scale, lower[i]), upper[i]);
  }
  if (!converged) ik_error(m, d, idx, q, pose, err);
  double pe = norm3(err), re = norm3(err + 3);
  err[0] = pe;
  err[1] = re;
  return pe < par[1] && re < par[2];
}

int kl_ik_path(const mjModel* m, mjData* d, const int* idx, const double* par,
               const double* poses, int npose, const double* q_init, double* q_out, double* err) {
  int n = idx[0];
  double q[KL_MAXN], e[6];
  if (n > KL_MAXN) return -1;
  mjtNum* scratch = (mjtNum*)calloc(6 * (size_t)m->nv, sizeof(mjtNum));
  if (!scratch) return -2;
  memcpy(q, q_init, sizeof(double) * n);
  int k = 0;
  err[0] = err[1] = 0.0;
  for (; k < npose; k++) {
    int ok = ik_solve(m, d, idx, par, poses + 7 * k, q, e, scratch);
    memcpy(q_out + (size_t)k * n, q, sizeof(double) * n);
    err[0] = e[0];
    err[1] = e[1];
    if (!ok) break;
  }
  free(scratch);
  return k;
}
