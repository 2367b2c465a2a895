// The Cartesian impedance law of systems/controller.py after Drake's kinematics, in C++:
//
//   τ = Jᵀ (K e + D (V_des − V) − Λ (M⁻¹Jᵀ)ᵀ τ₀) + τ₀ + τ_g      (arm rows)
//
// with V_des first scaled down where the least-norm joint velocity Jᵀ(JJᵀ + δI)⁻¹ V_des needs
// more than the joints' share of their limits, D and Λ from one eigendecomposition of
// B = S Λ⁻¹ S (S = K_d^{1/2}), or from Λ⁻¹'s floored eigenvalues near a singularity. The
// module docstring of controller.py derives every term; this file only computes them, with
// fixed sizes (6-D task, 7 arm joints) and no allocation. controller.py checks it against its
// numpy law on every build.
//
// Before the law, the inputs are checked and V_des is held to the Cartesian speed limits, as
// torque_command.py does in Python: a state or X_des that is not finite, or a component of
// V_des beyond ±fault_bound (NaN included), returns 4 with nothing computed (the caller then
// finds which port, in Python); V_des above cartesian_limit in some component is scaled down
// uniformly to it.
//
// Layout of `params` (doubles): k[6] (K's diagonal), s[6] (S), kd[6] (K_d), two_zeta,
// damping_ratio, floor, s2_min, s2_max, joint_damping (δ), share, joint_speed_scale[7],
// cartesian_limit[6], fault_bound[6].
// `dims` (ints): nq, nv, the arm's first velocity index. `driven` (nv): 1 on the arm's and
// the fingers' rows, 0 on others (another body's).
// Returns 0, or 1 (J Jᵀ + δI not positive definite), 2 (the arm's M not), 3 (an
// eigendecomposition did not converge), 4 (a bad input). `flags`: [scaled to the joints'
// limits, floored, scaled to the Cartesian limits].

#include <cmath>

namespace {

constexpr int T = 6;   // task dimensions: [ω; v]
constexpr int A = 7;   // arm joints

// L Lᵀ = the n × n SPD matrix in `a` (row-major), L in its lower triangle; false if not SPD.
bool cholesky(double* a, int n) {
  for (int j = 0; j < n; ++j) {
    double d = a[j * n + j];
    for (int k = 0; k < j; ++k) d -= a[j * n + k] * a[j * n + k];
    if (!(d > 0.0)) return false;
    d = std::sqrt(d);
    a[j * n + j] = d;
    for (int i = j + 1; i < n; ++i) {
      double s = a[i * n + j];
      for (int k = 0; k < j; ++k) s -= a[i * n + k] * a[j * n + k];
      a[i * n + j] = s / d;
    }
  }
  return true;
}

// b ← (L Lᵀ)⁻¹ b.
void cholesky_solve(const double* l, int n, double* b) {
  for (int i = 0; i < n; ++i) {
    double s = b[i];
    for (int k = 0; k < i; ++k) s -= l[i * n + k] * b[k];
    b[i] = s / l[i * n + i];
  }
  for (int i = n - 1; i >= 0; --i) {
    double s = b[i];
    for (int k = i + 1; k < n; ++k) s -= l[k * n + i] * b[k];
    b[i] = s / l[i * n + i];
  }
}

// Symmetric a = Q diag(w) Qᵀ by cyclic Jacobi rotations (a is overwritten); false if 60
// sweeps leave the off-diagonal above 1e-32 of the diagonal (in squares).
bool eigen(double a[T][T], double w[T], double q[T][T]) {
  for (int i = 0; i < T; ++i)
    for (int j = 0; j < T; ++j) q[i][j] = i == j ? 1.0 : 0.0;
  for (int sweep = 0; sweep < 60; ++sweep) {
    double off = 0.0, diagonal = 0.0;
    for (int i = 0; i < T; ++i) {
      diagonal += a[i][i] * a[i][i];
      for (int j = i + 1; j < T; ++j) off += a[i][j] * a[i][j];
    }
    if (off <= 1e-32 * diagonal || off == 0.0) {
      for (int i = 0; i < T; ++i) w[i] = a[i][i];
      return true;
    }
    for (int p = 0; p < T; ++p) {
      for (int r = p + 1; r < T; ++r) {
        if (a[p][r] == 0.0) continue;
        // The rotation G (G_pp = G_rr = c, G_pr = −G_rp = s) with (Gᵀ a G)_pr = 0: t = tan φ
        // is the smaller root of t² + 2θt − 1 = 0, θ = (a_rr − a_pp) / 2a_pr.
        const double theta = (a[r][r] - a[p][p]) / (2.0 * a[p][r]);
        const double t = (theta >= 0.0 ? 1.0 : -1.0) / (std::fabs(theta) + std::sqrt(theta * theta + 1.0));
        const double c = 1.0 / std::sqrt(t * t + 1.0), s = t * c;
        for (int k = 0; k < T; ++k) {            // a ← a G
          const double kp = a[k][p], kr = a[k][r];
          a[k][p] = c * kp - s * kr;
          a[k][r] = s * kp + c * kr;
        }
        for (int k = 0; k < T; ++k) {            // a ← Gᵀ a
          const double pk = a[p][k], rk = a[r][k];
          a[p][k] = c * pk - s * rk;
          a[r][k] = s * pk + c * rk;
        }
        a[p][r] = a[r][p] = 0.0;
        for (int k = 0; k < T; ++k) {            // Q ← Q G
          const double kp = q[k][p], kr = q[k][r];
          q[k][p] = c * kp - s * kr;
          q[k][r] = s * kp + c * kr;
        }
      }
    }
  }
  return false;
}

double smallest(const double w[T]) {
  double m = w[0];
  for (int i = 1; i < T; ++i) m = w[i] < m ? w[i] : m;
  return m;
}

double largest(const double w[T]) {
  double m = w[0];
  for (int i = 1; i < T; ++i) m = w[i] > m ? w[i] : m;
  return m;
}

// out = Q diag(d) Qᵀ.
void compose(const double q[T][T], const double d[T], double out[T][T]) {
  for (int i = 0; i < T; ++i)
    for (int j = 0; j < T; ++j) {
      double s = 0.0;
      for (int k = 0; k < T; ++k) s += q[i][k] * d[k] * q[j][k];
      out[i][j] = s;
    }
}

void multiply(const double a[T][T], const double b[T][T], double out[T][T]) {
  for (int i = 0; i < T; ++i)
    for (int j = 0; j < T; ++j) {
      double s = 0.0;
      for (int k = 0; k < T; ++k) s += a[i][k] * b[k][j];
      out[i][j] = s;
    }
}

// The rotation vector (angle in [0, π] times axis) of the row-major rotation matrix r, through
// its unit quaternion (the largest of 1 + trace and the diagonal picks the stable formula).
void rotation_vector(const double r[9], double out[3]) {
  const double trace = r[0] + r[4] + r[8];
  double w, x, y, z;
  if (trace >= r[0] && trace >= r[4] && trace >= r[8]) {
    w = 1.0 + trace; x = r[7] - r[5]; y = r[2] - r[6]; z = r[3] - r[1];
  } else if (r[0] >= r[4] && r[0] >= r[8]) {
    w = r[7] - r[5]; x = 1.0 + r[0] - r[4] - r[8]; y = r[1] + r[3]; z = r[2] + r[6];
  } else if (r[4] >= r[8]) {
    w = r[2] - r[6]; x = r[1] + r[3]; y = 1.0 + r[4] - r[0] - r[8]; z = r[5] + r[7];
  } else {
    w = r[3] - r[1]; x = r[2] + r[6]; y = r[5] + r[7]; z = 1.0 + r[8] - r[0] - r[4];
  }
  if (w < 0.0) { w = -w; x = -x; y = -y; z = -z; }     // the cover with w ≥ 0: angle ≤ π
  const double n = std::sqrt(x * x + y * y + z * z);    // the quaternion is (w, x, y, z) / norm
  const double scale = n > 0.0 ? 2.0 * std::atan2(n, w) / n : 0.0;
  out[0] = scale * x; out[1] = scale * y; out[2] = scale * z;
}

}  // namespace

extern "C" int ncds_impedance_tau(const double* params, const int* dims, const double* J, const double* M,
                                  const double* gravity, const double* x, const double* X_WE, const double* X_des,
                                  const double* V_des, const double* pd_gain, const double* pd_offset,
                                  const double* driven, double* tau, int* flags) {
  const double *k = params, *s = params + 6, *kd = params + 12;
  const double two_zeta = params[18], damping_ratio = params[19], floor = params[20];
  const double s2_min = params[21], s2_max = params[22], delta = params[23], share = params[24];
  const double *speed_scale = params + 25, *cartesian_limit = params + 32, *fault_bound = params + 38;
  const int nq = dims[0], nv = dims[1], a0 = dims[2], nx = nq + nv;
  flags[0] = flags[1] = flags[2] = 0;
  for (int i = 0; i < nx; ++i)
    if (!std::isfinite(x[i])) return 4;
  for (int i = 0; i < 12; ++i)
    if (!std::isfinite(X_des[i])) return 4;
  double cartesian = 0.0;      // the largest |V_des,r| / cartesian_limit_r
  for (int r = 0; r < T; ++r) {
    const double size = std::fabs(V_des[r]);
    if (!(size <= fault_bound[r])) return 4;
    cartesian = size / cartesian_limit[r] > cartesian ? size / cartesian_limit[r] : cartesian;
  }
  if (cartesian > 1.0) flags[2] = 1;
  double j[T][A];
  for (int r = 0; r < T; ++r)
    for (int c = 0; c < A; ++c) j[r][c] = J[r * nv + a0 + c];

  // The least-norm joint velocity of V_des and its largest share of a joint's limit.
  double jjt[T * T], y[T], v_des[T];
  for (int r = 0; r < T; ++r) {
    for (int c = 0; c < T; ++c) {
      double sum = 0.0;
      for (int i = 0; i < A; ++i) sum += j[r][i] * j[c][i];
      jjt[r * T + c] = sum + (r == c ? delta : 0.0);
    }
    y[r] = v_des[r] = flags[2] ? V_des[r] / cartesian : V_des[r];
  }
  if (!cholesky(jjt, T)) return 1;
  cholesky_solve(jjt, T, y);
  double ratio = 0.0;
  for (int i = 0; i < A; ++i) {
    double qdot = 0.0;
    for (int r = 0; r < T; ++r) qdot += j[r][i] * y[r];
    const double used = std::fabs(qdot) * speed_scale[i];
    ratio = used > ratio ? used : ratio;
  }
  ratio /= share;
  if (ratio > 1.0) {
    flags[0] = 1;
    for (int r = 0; r < T; ++r) v_des[r] /= ratio;
  }

  // M⁻¹Jᵀ (its columns) and Λ⁻¹ = J M⁻¹ Jᵀ.
  double m[A * A], minv_jt[T][A], lambda_inv[T][T];
  for (int r = 0; r < A; ++r)
    for (int c = 0; c < A; ++c) m[r * A + c] = M[(a0 + r) * nv + a0 + c];
  if (!cholesky(m, A)) return 2;
  for (int r = 0; r < T; ++r) {
    for (int i = 0; i < A; ++i) minv_jt[r][i] = j[r][i];
    cholesky_solve(m, A, minv_jt[r]);
  }
  for (int r = 0; r < T; ++r)
    for (int c = 0; c < T; ++c) {
      double sum = 0.0;
      for (int i = 0; i < A; ++i) sum += j[r][i] * minv_jt[c][i];
      lambda_inv[r][c] = sum;
    }

  // The joint PDs (τ₀ on the arm, the fingers' PD) and gravity: τ = G x + c − driven ⊙ gravity.
  for (int r = 0; r < nv; ++r) {
    double sum = pd_offset[r] - driven[r] * gravity[r];
    for (int c = 0; c < nx; ++c) sum += pd_gain[r * nx + c] * x[c];
    tau[r] = sum;
  }
  double v_err[T], null[T];
  for (int r = 0; r < T; ++r) {
    double velocity = 0.0, projected = 0.0;
    for (int i = 0; i < A; ++i) {
      velocity += j[r][i] * x[nq + a0 + i];
      projected += minv_jt[r][i] * (tau[a0 + i] + gravity[a0 + i]);   // (M⁻¹Jᵀ)ᵀ τ₀
    }
    v_err[r] = v_des[r] - velocity;
    null[r] = projected;
  }

  // D V_err − Λ (M⁻¹Jᵀ)ᵀ τ₀.
  double force[T], b[T][T], mu[T], q[T][T];
  for (int r = 0; r < T; ++r)
    for (int c = 0; c < T; ++c) b[r][c] = 0.5 * (lambda_inv[r][c] + lambda_inv[c][r]) * s[r] * s[c];
  if (!eigen(b, mu, q)) return 3;
  const double mu_max = largest(mu);
  if (smallest(mu) / s2_max >= floor * (mu_max / s2_min > 1e-12 ? mu_max / s2_min : 1e-12)) {
    // SQ (2ζ μ^{-1/2} ⊙ (SQ)ᵀ V_err − μ⁻¹ ⊙ (SQ)ᵀ null), SQ = diag(S) Q.
    double w[T];
    for (int c = 0; c < T; ++c) {
      double along_error = 0.0, along_null = 0.0;
      for (int r = 0; r < T; ++r) {
        along_error += s[r] * q[r][c] * v_err[r];
        along_null += s[r] * q[r][c] * null[r];
      }
      w[c] = two_zeta / std::sqrt(mu[c]) * along_error - along_null / mu[c];
    }
    for (int r = 0; r < T; ++r) {
      double sum = 0.0;
      for (int c = 0; c < T; ++c) sum += s[r] * q[r][c] * w[c];
      force[r] = sum;
    }
  } else {
    // Λ⁻¹'s eigenvalues floored at `floor` of the largest; Λ and D = 2ζ Λ^{1/2} K̃^{1/2} Λ^{1/2},
    // K̃ = Λ^{-1/2} K_d Λ^{-1/2}.
    flags[1] = 1;
    double l[T][T], lam[T], u[T][T];
    for (int r = 0; r < T; ++r)
      for (int c = 0; c < T; ++c) l[r][c] = 0.5 * (lambda_inv[r][c] + lambda_inv[c][r]);
    if (!eigen(l, lam, u)) return 3;
    const double top = largest(lam) > 1e-12 ? largest(lam) : 1e-12;
    double inverse[T], half[T], inverse_half[T];
    for (int i = 0; i < T; ++i) {
      lam[i] = lam[i] > floor * top ? lam[i] : floor * top;
      inverse[i] = 1.0 / lam[i];
      half[i] = 1.0 / std::sqrt(lam[i]);
      inverse_half[i] = std::sqrt(lam[i]);
    }
    double lambda[T][T], lambda_half[T][T], lambda_inv_half[T][T], k_tilde[T][T], kappa[T], p[T][T];
    compose(u, inverse, lambda);
    compose(u, half, lambda_half);
    compose(u, inverse_half, lambda_inv_half);
    for (int r = 0; r < T; ++r)
      for (int c = 0; c < T; ++c) {
        double sum = 0.0;
        for (int i = 0; i < T; ++i) sum += lambda_inv_half[r][i] * kd[i] * lambda_inv_half[i][c];
        k_tilde[r][c] = sum;
      }
    for (int r = 0; r < T; ++r)       // symmetrised: ½ (K̃ + K̃ᵀ)
      for (int c = r + 1; c < T; ++c) k_tilde[r][c] = k_tilde[c][r] = 0.5 * (k_tilde[r][c] + k_tilde[c][r]);
    if (!eigen(k_tilde, kappa, p)) return 3;
    for (int i = 0; i < T; ++i) kappa[i] = kappa[i] > 0.0 ? std::sqrt(kappa[i]) : 0.0;
    double k_half[T][T], left[T][T], d[T][T];
    compose(p, kappa, k_half);
    multiply(lambda_half, k_half, left);
    multiply(left, lambda_half, d);
    for (int r = 0; r < T; ++r) {
      double sum = 0.0;
      for (int c = 0; c < T; ++c) sum += 2.0 * damping_ratio * d[r][c] * v_err[c] - lambda[r][c] * null[c];
      force[r] = sum;
    }
  }

  // K e, e = [log(R_des R_WEᵀ); p_des − p_WE] (the transforms are 3 × 4 row-major [R | p]).
  double r_err[9], e[T];
  for (int r = 0; r < 3; ++r)
    for (int c = 0; c < 3; ++c) {
      double sum = 0.0;
      for (int i = 0; i < 3; ++i) sum += X_des[r * 4 + i] * X_WE[c * 4 + i];
      r_err[r * 3 + c] = sum;
    }
  rotation_vector(r_err, e);
  for (int r = 0; r < 3; ++r) e[3 + r] = X_des[r * 4 + 3] - X_WE[r * 4 + 3];
  for (int r = 0; r < T; ++r) force[r] += k[r] * e[r];

  for (int i = 0; i < A; ++i) {
    double sum = 0.0;
    for (int r = 0; r < T; ++r) sum += j[r][i] * force[r];
    tau[a0 + i] += sum;
  }
  return 0;
}
