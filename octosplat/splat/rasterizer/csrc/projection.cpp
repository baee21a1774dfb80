// EWA projection of 3D Gaussians to screen space and its analytic backward (CPU, OpenMP).
// Same model and culling as gsplat's fully fused projection (pinhole, classic mode); the
// arithmetic runs in double per Gaussian, results are stored as float.
#include <omp.h>

#include <algorithm>

#include "rasterizer.h"

namespace octosplat_raster {

Constants unpack_constants(const std::vector<double>& c) {
  TORCH_CHECK(c.size() == 6, "expected 6 rasterizer constants, got ", c.size());
  return Constants{static_cast<float>(c[0]), static_cast<float>(c[1]), static_cast<float>(c[2]),
                   static_cast<float>(c[3]), static_cast<float>(c[4]), static_cast<float>(c[5])};
}

namespace {

struct Camera {
  double W[9];  // world-to-camera rotation, row major
  double t[3];
  double fx, fy, cx, cy;
  double lim_xp, lim_xn, lim_yp, lim_yn;  // clamp of x/z, y/z for the Jacobian
  double norm_x, norm_y, norm_z;          // Euclidean norms of the rows of W
};

Camera make_camera(const at::Tensor& viewmat, const at::Tensor& K, int64_t width, int64_t height,
                   double fov_margin) {
  auto v = viewmat.to(at::kDouble).contiguous();
  auto k = K.to(at::kDouble).contiguous();
  const double* pv = v.data_ptr<double>();
  const double* pk = k.data_ptr<double>();
  Camera cam{};
  for (int r = 0; r < 3; ++r) {
    for (int c = 0; c < 3; ++c) cam.W[3 * r + c] = pv[4 * r + c];
    cam.t[r] = pv[4 * r + 3];
  }
  cam.fx = pk[0];
  cam.fy = pk[4];
  cam.cx = pk[2];
  cam.cy = pk[5];
  const double tan_x = 0.5 * width / cam.fx, tan_y = 0.5 * height / cam.fy;
  cam.lim_xp = (width - cam.cx) / cam.fx + fov_margin * tan_x;
  cam.lim_xn = cam.cx / cam.fx + fov_margin * tan_x;
  cam.lim_yp = (height - cam.cy) / cam.fy + fov_margin * tan_y;
  cam.lim_yn = cam.cy / cam.fy + fov_margin * tan_y;
  auto row_norm = [&cam](int r) {
    return std::sqrt(cam.W[3 * r] * cam.W[3 * r] + cam.W[3 * r + 1] * cam.W[3 * r + 1] +
                     cam.W[3 * r + 2] * cam.W[3 * r + 2]);
  };
  cam.norm_x = row_norm(0), cam.norm_y = row_norm(1), cam.norm_z = row_norm(2);
  return cam;
}

// Everything the forward computes for one Gaussian and the backward needs again. With
// T = J W R (2x3), the projected covariance is cov2d = T diag(s^2) T^T.
struct Geometry {
  double mc[3];     // camera-space centre
  double qn[4];     // normalised quaternion (wxyz)
  double qnorm;     // norm of the given quaternion
  double R[9];      // rotation of the Gaussian (identity without quaternions), row major
  double WR[9];     // W R: the Gaussian's axes in camera coordinates, row major
  double s2[3];     // squared scales
  double j00, j02, j11, j12;  // the non-zero entries of the 2x3 projection Jacobian
  double T[6];      // J W R, row major
  double cov2d[3];  // (xx, xy, yy) of T diag(s^2) T^T, before the dilation
  double tx, ty;    // the clamped ray used for the Jacobian, times z
  bool clamp_x, clamp_y;
};

void quat_to_rotation(const float* q, Geometry& g) {
  const double w0 = q[0], x0 = q[1], y0 = q[2], z0 = q[3];
  g.qnorm = std::sqrt(w0 * w0 + x0 * x0 + y0 * y0 + z0 * z0);
  const double inv = 1.0 / g.qnorm;
  const double w = w0 * inv, x = x0 * inv, y = y0 * inv, z = z0 * inv;
  g.qn[0] = w, g.qn[1] = x, g.qn[2] = y, g.qn[3] = z;
  double* R = g.R;
  R[0] = 1 - 2 * (y * y + z * z), R[1] = 2 * (x * y - w * z), R[2] = 2 * (x * z + w * y);
  R[3] = 2 * (x * y + w * z), R[4] = 1 - 2 * (x * x + z * z), R[5] = 2 * (y * z - w * x);
  R[6] = 2 * (x * z - w * y), R[7] = 2 * (y * z + w * x), R[8] = 1 - 2 * (x * x + y * y);
}

// Fills g from one Gaussian's parameters; camera z must already be known to be in range.
inline void compute_geometry(const float* m, const float* s, const float* q, const Camera& cam, Geometry& g) {
  for (int r = 0; r < 3; ++r)
    g.mc[r] = cam.W[3 * r] * m[0] + cam.W[3 * r + 1] * m[1] + cam.W[3 * r + 2] * m[2] + cam.t[r];
  if (q != nullptr) {
    quat_to_rotation(q, g);
    for (int r = 0; r < 3; ++r)
      for (int c = 0; c < 3; ++c)
        g.WR[3 * r + c] = cam.W[3 * r] * g.R[c] + cam.W[3 * r + 1] * g.R[3 + c] + cam.W[3 * r + 2] * g.R[6 + c];
  } else {
    for (int e = 0; e < 9; ++e) g.R[e] = (e % 4 == 0) ? 1.0 : 0.0, g.WR[e] = cam.W[e];
  }
  for (int j = 0; j < 3; ++j) g.s2[j] = double(s[j]) * s[j];
  const double x = g.mc[0], y = g.mc[1], z = g.mc[2];
  const double rz = 1.0 / z, rz2 = rz * rz;
  const double ux = x * rz, uy = y * rz;
  g.clamp_x = !(ux <= cam.lim_xp && ux >= -cam.lim_xn);
  g.clamp_y = !(uy <= cam.lim_yp && uy >= -cam.lim_yn);
  g.tx = z * std::min(cam.lim_xp, std::max(-cam.lim_xn, ux));
  g.ty = z * std::min(cam.lim_yp, std::max(-cam.lim_yn, uy));
  g.j00 = cam.fx * rz, g.j02 = -cam.fx * g.tx * rz2;
  g.j11 = cam.fy * rz, g.j12 = -cam.fy * g.ty * rz2;
  for (int c = 0; c < 3; ++c) {
    g.T[c] = g.j00 * g.WR[c] + g.j02 * g.WR[6 + c];
    g.T[3 + c] = g.j11 * g.WR[3 + c] + g.j12 * g.WR[6 + c];
  }
  g.cov2d[0] = g.cov2d[1] = g.cov2d[2] = 0.0;
  for (int c = 0; c < 3; ++c) {
    g.cov2d[0] += g.T[c] * g.T[c] * g.s2[c];
    g.cov2d[1] += g.T[c] * g.T[3 + c] * g.s2[c];
    g.cov2d[2] += g.T[3 + c] * g.T[3 + c] * g.s2[c];
  }
}

// Whether the screen box of a Gaussian certainly misses the image, decided from its centre and
// largest scale before its geometry is computed. With T = J W R, row 0 of T is
// j00 (W R)_0 + j02 (W R)_2, so |T_0| <= |j00| |W_0| + |j02| |W_2| (R is a rotation) and
// cov2d_xx <= s_max^2 |T_0|^2; likewise for y. The box half width ceil(extent sqrt(cov2d_xx +
// eps)) is then at most B = cap sqrt(s_max^2 |T_0|^2 + eps) + 1, and the box misses the image
// when the centre lies more than B outside it on some side (compared squared: no sqrt). The
// margins are far above double rounding, so a "yes" implies the exact test's: only time changes.
inline bool box_misses_image(const float* m, const float* s, double z, const Camera& cam, int64_t width,
                             int64_t height, const Constants& k) {
  const double x = cam.W[0] * m[0] + cam.W[1] * m[1] + cam.W[2] * m[2] + cam.t[0];
  const double y = cam.W[3] * m[0] + cam.W[4] * m[1] + cam.W[5] * m[2] + cam.t[1];
  const double rz = 1.0 / z, ux = x * rz, uy = y * rz;
  const double mx = cam.fx * ux + cam.cx, my = cam.fy * uy + cam.cy;
  const double smax = std::max(std::max(double(s[0]), double(s[1])), double(s[2]));
  const double cux = std::fabs(std::min(cam.lim_xp, std::max(-cam.lim_xn, ux)));
  const double cuy = std::fabs(std::min(cam.lim_yp, std::max(-cam.lim_yn, uy)));
  const double tx = smax * cam.fx * rz * (cam.norm_x + cux * cam.norm_z);
  const double ty = smax * cam.fy * rz * (cam.norm_y + cuy * cam.norm_z);
  const double cap2 = double(k.extent_cap) * k.extent_cap * (1.0 + 1e-6);
  // Distance of the centre beyond the image on its farthest side, less the box's "+ 1" and a
  // margin for rounding, px; the box misses the image when cap sqrt(t^2 + eps) is below it.
  const double out_x = std::max(-mx, mx - width) - 1.0 - 1e-6 * (1.0 + std::fabs(mx));
  const double out_y = std::max(-my, my - height) - 1.0 - 1e-6 * (1.0 + std::fabs(my));
  const bool miss_x = out_x > 0.0 && cap2 * (tx * tx + k.eps2d) < out_x * out_x;
  const bool miss_y = out_y > 0.0 && cap2 * (ty * ty + k.eps2d) < out_y * out_y;
  return miss_x || miss_y;
}

// The three axis scales of Gaussian i from [N, ns] scales: its own (ns = 3), or one shared by
// the three axes (ns = 1, isotropic).
inline void scales_of(const float* ps, int64_t ns, int64_t i, float* s) {
  if (ns == 3) {
    s[0] = ps[3 * i], s[1] = ps[3 * i + 1], s[2] = ps[3 * i + 2];
  } else {
    s[0] = s[1] = s[2] = ps[i];
  }
}

bool finite_params(const float* m, const float* s, const float* q, float o) {
  bool ok = std::isfinite(m[0]) && std::isfinite(m[1]) && std::isfinite(m[2]) && std::isfinite(s[0]) &&
            std::isfinite(s[1]) && std::isfinite(s[2]) && std::isfinite(o);
  if (q != nullptr) {
    ok = ok && std::isfinite(q[0]) && std::isfinite(q[1]) && std::isfinite(q[2]) && std::isfinite(q[3]);
    const double n2 = double(q[0]) * q[0] + double(q[1]) * q[1] + double(q[2]) * q[2] + double(q[3]) * q[3];
    ok = ok && n2 > 1e-24;
  }
  return ok;
}

}  // namespace

std::vector<at::Tensor> project_forward(const at::Tensor& means, const at::Tensor& scales,
                                           const at::Tensor& quats, const at::Tensor& opacities,
                                           const at::Tensor& viewmat, const at::Tensor& K,
                                           int64_t width, int64_t height, double near, double far,
                                           const std::vector<double>& constants, bool pre_cull) {
  const Constants k = unpack_constants(constants);
  const int64_t n = means.size(0), ns = scales.size(1);  // ns: 3, or 1 for isotropic Gaussians
  const bool has_q = quats.dim() == 2;  // a 1-D empty tensor stands for "no quaternions"
  const Camera cam = make_camera(viewmat, K, width, height, k.fov_margin);
  auto fopts = means.options().dtype(at::kFloat);
  // Every element is written by the loop below (zero where a Gaussian is culled), so the
  // outputs need no separate zero fill.
  auto means2d = at::empty({n, 2}, fopts);
  auto conics = at::empty({n, 3}, fopts);
  auto depths = at::empty({n}, fopts);
  auto radii = at::empty({n, 2}, fopts.dtype(at::kInt));
  auto invalid = at::empty({n}, fopts.dtype(at::kBool));
  const float* pm = means.data_ptr<float>();
  const float* ps = scales.data_ptr<float>();
  const float* pq = has_q ? quats.data_ptr<float>() : nullptr;
  const float* po = opacities.data_ptr<float>();
  float* p2 = means2d.data_ptr<float>();
  float* pc = conics.data_ptr<float>();
  float* pd = depths.data_ptr<float>();
  int32_t* pr = radii.data_ptr<int32_t>();
  bool* pinv = invalid.data_ptr<bool>();
  const double thr = k.alpha_threshold;

#pragma omp parallel for schedule(static) if (n >= kParallelMin)
  for (int64_t i = 0; i < n; ++i) {
    const float* m = pm + 3 * i;
    float s[3];
    scales_of(ps, ns, i, s);
    const float* q = has_q ? pq + 4 * i : nullptr;
    const double o = po[i];
    p2[2 * i] = p2[2 * i + 1] = 0.0f;
    pc[3 * i] = pc[3 * i + 1] = pc[3 * i + 2] = 0.0f;
    pd[i] = 0.0f;
    pr[2 * i] = pr[2 * i + 1] = 0;
    pinv[i] = false;
    if (!finite_params(m, s, q, po[i])) {
      pinv[i] = true;
      continue;
    }
    double z = cam.W[6] * m[0] + cam.W[7] * m[1] + cam.W[8] * m[2] + cam.t[2];
    pd[i] = static_cast<float>(z);
    if (!(z >= near && z <= far)) continue;
    if (pre_cull && box_misses_image(m, s, z, cam, width, height, k)) continue;
    Geometry g;
    compute_geometry(m, s, q, cam, g);
    const double a = g.cov2d[0] + k.eps2d, b = g.cov2d[1], c = g.cov2d[2] + k.eps2d;
    const double det = a * c - b * b;
    if (!(det > 0.0)) continue;
    const double mx = cam.fx * g.mc[0] / z + cam.cx, my = cam.fy * g.mc[1] / z + cam.cy;
    p2[2 * i] = static_cast<float>(mx);
    p2[2 * i + 1] = static_cast<float>(my);
    pc[3 * i] = static_cast<float>(c / det);
    pc[3 * i + 1] = static_cast<float>(-b / det);
    pc[3 * i + 2] = static_cast<float>(a / det);
    if (!(o >= thr)) continue;
    const double extent = std::min(double(k.extent_cap), std::sqrt(2.0 * std::log(o / thr)));
    const double rx = std::ceil(extent * std::sqrt(a)), ry = std::ceil(extent * std::sqrt(c));
    if (rx <= 0 && ry <= 0) continue;
    if (mx + rx <= 0 || mx - rx >= width || my + ry <= 0 || my - ry >= height) continue;
    pr[2 * i] = static_cast<int32_t>(std::min(rx, 1073741824.0));  // 2^30: fits int32, > any image
    pr[2 * i + 1] = static_cast<int32_t>(std::min(ry, 1073741824.0));
  }
  return {means2d, conics, depths, radii, invalid};
}

std::vector<at::Tensor> project_backward(const at::Tensor& means, const at::Tensor& scales,
                                            const at::Tensor& quats, const at::Tensor& viewmat,
                                            const at::Tensor& K, int64_t width, int64_t height,
                                            const at::Tensor& radii, const at::Tensor& conics,
                                            const at::Tensor& v_means2d, const at::Tensor& v_conics,
                                            const at::Tensor& v_depths,
                                            const std::vector<double>& constants) {
  const Constants k = unpack_constants(constants);
  const int64_t n = means.size(0), ns = scales.size(1);
  const bool has_q = quats.dim() == 2;  // a 1-D empty tensor stands for "no quaternions"
  const Camera cam = make_camera(viewmat, K, width, height, k.fov_margin);
  // Every row is written by the loop below (zeros for a culled Gaussian): no zero fill.
  auto v_means = at::empty({n, 3}, means.options());
  auto v_scales = at::empty({n, ns}, means.options());
  auto v_quats = has_q ? at::empty({n, 4}, means.options()) : at::Tensor();
  const float* pm = means.data_ptr<float>();
  const float* ps = scales.data_ptr<float>();
  const float* pq = has_q ? quats.data_ptr<float>() : nullptr;
  const int32_t* pr = radii.data_ptr<int32_t>();
  const float* pvm = v_means2d.data_ptr<float>();
  const float* pvc = v_conics.data_ptr<float>();
  const float* pvd = v_depths.data_ptr<float>();
  float* gm = v_means.data_ptr<float>();
  float* gs = v_scales.data_ptr<float>();
  float* gq = has_q ? v_quats.data_ptr<float>() : nullptr;

#pragma omp parallel for schedule(static) if (n >= kParallelMin)
  for (int64_t i = 0; i < n; ++i) {
    if (pr[2 * i] <= 0) {
      gm[3 * i] = gm[3 * i + 1] = gm[3 * i + 2] = 0.0f;
      for (int64_t cc = 0; cc < ns; ++cc) gs[ns * i + cc] = 0.0f;
      if (has_q) gq[4 * i] = gq[4 * i + 1] = gq[4 * i + 2] = gq[4 * i + 3] = 0.0f;
      continue;
    }
    const float* q = has_q ? pq + 4 * i : nullptr;
    float s[3];
    scales_of(ps, ns, i, s);
    Geometry g;
    compute_geometry(pm + 3 * i, s, q, cam, g);
    const double x = g.mc[0], y = g.mc[1], z = g.mc[2];
    const double rz = 1.0 / z, rz2 = rz * rz, rz3 = rz2 * rz;
    // conic = inverse(cov2d + eps I); v_cov2d = -C G C with G the symmetric matrix gradient.
    const double a = g.cov2d[0] + k.eps2d, b = g.cov2d[1], c = g.cov2d[2] + k.eps2d;
    const double det = a * c - b * b;
    const double C00 = c / det, C01 = -b / det, C11 = a / det;
    const double G00 = pvc[3 * i], G01 = 0.5 * pvc[3 * i + 1], G11 = pvc[3 * i + 2];
    const double CG00 = C00 * G00 + C01 * G01, CG01 = C00 * G01 + C01 * G11;
    const double CG10 = C01 * G00 + C11 * G01, CG11 = C01 * G01 + C11 * G11;
    const double V00 = -(CG00 * C00 + CG01 * C01), V01 = -(CG00 * C01 + CG01 * C11);
    const double V11 = -(CG10 * C01 + CG11 * C11);
    // mean2d = (fx x / z + cx, fy y / z + cy) and depth = z
    const double vmx = pvm[2 * i], vmy = pvm[2 * i + 1];
    double vmc[3] = {cam.fx * rz * vmx, cam.fy * rz * vmy, -(cam.fx * x * vmx + cam.fy * y * vmy) * rz2};
    vmc[2] += pvd[i];
    // cov2d = T S^2 T^T: v_T = 2 V T S^2, v_s = 2 s diag(T^T V T)
    double vT[6];
    float vs[3];
    for (int cc = 0; cc < 3; ++cc) {
      const double t0 = g.T[cc], t1 = g.T[3 + cc];
      vT[cc] = 2.0 * g.s2[cc] * (V00 * t0 + V01 * t1);
      vT[3 + cc] = 2.0 * g.s2[cc] * (V01 * t0 + V11 * t1);
      vs[cc] = static_cast<float>(2.0 * s[cc] * (V00 * t0 * t0 + 2.0 * V01 * t0 * t1 + V11 * t1 * t1));
    }
    if (ns == 3) {
      for (int cc = 0; cc < 3; ++cc) gs[3 * i + cc] = vs[cc];
    } else {
      // The three axes share the scale: their gradients sum in float, from 0 and in axis order,
      // as torch sums the gradient of an expanded [N, 1] scale.
      float sum = 0.0f;
      for (int cc = 0; cc < 3; ++cc) sum += vs[cc];
      gs[i] = sum;
    }
    // T = J WR: rows T0 = j00 WR0 + j02 WR2, T1 = j11 WR1 + j12 WR2
    const double* WR = g.WR;
    const double vj00 = vT[0] * WR[0] + vT[1] * WR[1] + vT[2] * WR[2];
    const double vj02 = vT[0] * WR[6] + vT[1] * WR[7] + vT[2] * WR[8];
    const double vj11 = vT[3] * WR[3] + vT[4] * WR[4] + vT[5] * WR[5];
    const double vj12 = vT[3] * WR[6] + vT[4] * WR[7] + vT[5] * WR[8];
    // J depends on the camera-space centre (with the field-of-view clamp, as gsplat).
    if (!g.clamp_x) {
      vmc[0] += -cam.fx * rz2 * vj02;
      vmc[2] += 2.0 * cam.fx * g.tx * rz3 * vj02;
    } else {
      vmc[2] += cam.fx * g.tx * rz3 * vj02;
    }
    if (!g.clamp_y) {
      vmc[1] += -cam.fy * rz2 * vj12;
      vmc[2] += 2.0 * cam.fy * g.ty * rz3 * vj12;
    } else {
      vmc[2] += cam.fy * g.ty * rz3 * vj12;
    }
    vmc[2] += -cam.fx * rz2 * vj00 - cam.fy * rz2 * vj11;
    for (int cc = 0; cc < 3; ++cc)
      gm[3 * i + cc] = static_cast<float>(cam.W[cc] * vmc[0] + cam.W[3 + cc] * vmc[1] + cam.W[6 + cc] * vmc[2]);
    if (!has_q) continue;
    // v_WR rows: j00 vT0, j11 vT1, j02 vT0 + j12 vT1; WR = W R: v_R = W^T v_WR
    double vWR[9];
    for (int cc = 0; cc < 3; ++cc) {
      vWR[cc] = g.j00 * vT[cc];
      vWR[3 + cc] = g.j11 * vT[3 + cc];
      vWR[6 + cc] = g.j02 * vT[cc] + g.j12 * vT[3 + cc];
    }
    double vR[9];
    for (int r = 0; r < 3; ++r)
      for (int cc = 0; cc < 3; ++cc)
        vR[3 * r + cc] = cam.W[r] * vWR[cc] + cam.W[3 + r] * vWR[3 + cc] + cam.W[6 + r] * vWR[6 + cc];
    const double w = g.qn[0], qx = g.qn[1], qy = g.qn[2], qz = g.qn[3];
    double vq[4];
    vq[0] = 2 * (-qz * vR[1] + qy * vR[2] + qz * vR[3] - qx * vR[5] - qy * vR[6] + qx * vR[7]);
    vq[1] = 2 * (qy * vR[1] + qz * vR[2] + qy * vR[3] - 2 * qx * vR[4] - w * vR[5] + qz * vR[6] + w * vR[7] -
                 2 * qx * vR[8]);
    vq[2] = 2 * (-2 * qy * vR[0] + qx * vR[1] + w * vR[2] + qx * vR[3] + qz * vR[5] - w * vR[6] + qz * vR[7] -
                 2 * qy * vR[8]);
    vq[3] = 2 * (-2 * qz * vR[0] - w * vR[1] + qx * vR[2] + w * vR[3] - 2 * qz * vR[4] + qy * vR[5] +
                 qx * vR[6] + qy * vR[7]);
    const double dot = vq[0] * w + vq[1] * qx + vq[2] * qy + vq[3] * qz;
    for (int cc = 0; cc < 4; ++cc) gq[4 * i + cc] = static_cast<float>((vq[cc] - dot * g.qn[cc]) / g.qnorm);
  }
  return {v_means, v_scales, v_quats};
}

}  // namespace octosplat_raster
