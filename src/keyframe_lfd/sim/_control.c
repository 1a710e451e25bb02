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
 *   [3 ..] q0 (n), v0 (n), a (n): q(tau) = q0 + v0 tau + a tau^2 / 2, 0 < tau <= period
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
  const double *q0 = ref + 3, *v0 = ref + 3 + n, *a = ref + 3 + 2 * n;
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

/* The stiff arm's servos (JointServo.step):
 *   ctrl = q_ref + (kv qdot_ref + [M qddot_ref + B qdot_ref + c]) / kp
 * idx: [n, dof[n], act[n]]; par: [feedforward, kp[n], kv[n], damping[n]];
 * hold: q_des, qdot_des, qacc_des (3n) used when not in joint mode, and written with the last
 * step's reference; ctrl_log: NULL or nstep x nu, the controls of each step. */
int kl_servo_step(const mjModel* m, mjData* d, const int* idx, const double* par, double* ref,
                  double* hold, int nstep, mjtNum* ctrl_log) {
  int n = idx[0], nv = m->nv;
  const int *dof = idx + 1, *act = idx + 1 + n;
  int feedforward = par[0] != 0.0;
  const double *kp = par + 1, *kv = par + 1 + n, *damp = par + 1 + 2 * n;
  double dt = m->opt.timestep;
  double q[KL_MAXN], qd[KL_MAXN], qa[KL_MAXN];
  if (n > KL_MAXN) return -1;
  mjtNum* full = (mjtNum*)calloc(2 * (size_t)nv, sizeof(mjtNum));
  if (!full) return -2;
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
  free(full);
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
    for (int r = 0; r < 6; r++) {
      double v = 0.0;
      for (int i = 0; i < n; i++) v += jac[r * n + i] * y[i];
      jy[r] = v;
      for (int c = 0; c < 6; c++) {
        double s = 0.0;
        for (int i = 0; i < n; i++) s += jac[r * n + i] * jac[c * n + i];
        jjt[r * 6 + c] = s + (r == c ? 1e-6 : 0.0);
      }
    }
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
int kl_impedance_step(const mjModel* m, mjData* d, mjData* rd, const int* idx, const double* par,
                      double* ref, double* des, double* tau, int nstep, mjtNum* ctrl_log) {
  int n = idx[0], nv = m->nv;
  const int* act = idx + 2 + 2 * n;
  if (n > KL_MAXN) return -1;
  mjtNum* scratch = (mjtNum*)calloc(8 * (size_t)nv, sizeof(mjtNum));
  if (!scratch) return -2;
  for (int k = 0; k < nstep; k++) {
    if (ref[0] != 0.0) impedance_reference(m, rd, idx, par, ref, m->opt.timestep, scratch, des);
    mj_step1(m, d);
    impedance_torque(m, d, idx, par, des, scratch, tau);
    for (int i = 0; i < n; i++) d->ctrl[act[i]] = tau[i];
    if (ctrl_log) memcpy(ctrl_log + (size_t)k * m->nu, d->ctrl, sizeof(mjtNum) * m->nu);
    mj_step2(m, d);
  }
  free(scratch);
  return 0;
}
