// Differentiable 2D Gaussian surfel (2DGS) rasterizer, CPU kernel: projection, compositing and
// their analytic backward. Portable C++17 + OpenMP; vectorised by the compiler (GCC/Clang vector
// extension, eight lanes), no intrinsics. Loaded by octosplat_surfel2d.rasterizer.cpu.
//
// Projection (one surfel per iteration): ray transform T = diag(fx, fy, 1) [s_u t_u, s_v t_v, p]
// (camera frame), projected centre, camera-facing normal and a screen box from the dual conic of
// the cutoff disk. The kernel's T maps to pixel coordinates relative to the principal point
// (x - cx, y - cy): the same planes as the reference's K' [...], without float32 cancellation of
// the cx z and cy z terms.
// Compositing: visible surfels radix-sorted once by centre depth, binned into bands of image rows;
// one thread owns a band at a time and splats its surfels in depth order over their boxes, eight
// pixels at a time: per pixel the ray-splat hit (cross product of the pixel's two homogeneous
// planes), the 2DGS low-pass filter, alpha, and the channel sums (normal, features, z, z^2).
// The backward replays the same traversal front to back (the same code evaluates each pair, so
// the skip decisions are identical), gets the colour behind each pair from the final image and
// writes each (surfel, band) gradient to its own slot: no atomics, deterministic for any thread count.
#include <omp.h>
#include <torch/extension.h>

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <numeric>
#include <vector>

namespace octosplat_surfel {

namespace {

// Image-formation constants, passed from Python (octosplat_surfel2d.rasterizer.constants).
struct Constants {
  float alpha_threshold, max_alpha, transmittance_min, filter_inv_square, box_pad;
};

Constants unpack_constants(const std::vector<double>& c) {
  TORCH_CHECK(c.size() == 5, "surfel kernel: expected 5 constants, got ", c.size());
  return {static_cast<float>(c[0]), static_cast<float>(c[1]), static_cast<float>(c[2]),
          static_cast<float>(c[3]), static_cast<float>(c[4])};
}

// Loops over surfels run in parallel only from this many iterations on.
constexpr int64_t kParallelMin = 32768;

constexpr int32_t kLanes = 8;
#if defined(__GNUC__) && !defined(__clang__)
#pragma GCC diagnostic ignored "-Wpsabi"  // internal functions only: no ABI crosses a 32-byte vector
#endif
typedef float v8f __attribute__((vector_size(32)));
typedef int32_t v8i __attribute__((vector_size(32)));

inline v8f load8(const float* p) {
  v8f v;
  std::memcpy(&v, p, sizeof(v));
  return v;
}
inline v8i load8(const int32_t* p) {
  v8i v;
  std::memcpy(&v, p, sizeof(v));
  return v;
}
inline void store8(float* p, v8f v) { std::memcpy(p, &v, sizeof(v)); }
inline void store8(int32_t* p, v8i v) { std::memcpy(p, &v, sizeof(v)); }
inline v8f splat8(float x) { return v8f{x, x, x, x, x, x, x, x}; }
inline v8i splat8i(int32_t x) { return v8i{x, x, x, x, x, x, x, x}; }
inline float hsum8(v8f v) { return ((v[0] + v[1]) + (v[2] + v[3])) + ((v[4] + v[5]) + (v[6] + v[7])); }
inline int32_t hsum8(v8i v) { return v[0] + v[1] + v[2] + v[3] + v[4] + v[5] + v[6] + v[7]; }
inline bool any8(v8i v) {
  uint64_t a[4];
  std::memcpy(a, &v, sizeof(a));
  return (a[0] | a[1] | a[2] | a[3]) != 0;
}

// exp(x) per lane for x <= 0: range reduction x = n ln2 + r, a degree-5 polynomial for e^r on
// |r| <= ln2 / 2 and 2^n through the exponent bits (relative error about 2e-7, branch-free).
inline v8f exp8(v8f x) {
  const v8f lo = splat8(-87.0f);
  x = x < lo ? lo : x;
  const v8f round = splat8(12582912.0f);  // 1.5 * 2^23: adding and subtracting rounds to an integer
  const v8f n = (x * 1.44269504088896341f + round) - round;
  const v8f r = (x - n * 0.693359375f) + n * 2.12194440e-4f;  // ln2 split in two for accuracy
  v8f p = splat8(1.9875691500e-4f);
  p = p * r + 1.3981999507e-3f;
  p = p * r + 8.3334519073e-3f;
  p = p * r + 4.1665795894e-2f;
  p = p * r + 1.6666665459e-1f;
  p = p * r + 5.0000001201e-1f;
  const v8f e = p * r * r + r + 1.0f;
  const v8i bits = (__builtin_convertvector(n, v8i) + 127) << 23;
  v8f scale;
  std::memcpy(&scale, &bits, sizeof(scale));
  return e * scale;
}

// ---------------------------------------------------------------------------------------------
// Projection
// ---------------------------------------------------------------------------------------------

// Row-major 3x3 rotation of a unit wxyz quaternion.
inline void quat_to_rot(float w, float x, float y, float z, float* R) {
  R[0] = 1.f - 2.f * (y * y + z * z), R[1] = 2.f * (x * y - w * z), R[2] = 2.f * (x * z + w * y);
  R[3] = 2.f * (x * y + w * z), R[4] = 1.f - 2.f * (x * x + z * z), R[5] = 2.f * (y * z - w * x);
  R[6] = 2.f * (x * z - w * y), R[7] = 2.f * (y * z + w * x), R[8] = 1.f - 2.f * (x * x + y * y);
}

// Camera-frame quantities of one surfel: Rc = R_cw R (columns t_u, t_v, n), centre pc, ray
// transform T (rows T_u, T_v, T_w) and the facing sign of the normal.
struct SurfelCam {
  float q[4], qnorm, Rc[9], pc[3], T[9], sign;
};

inline SurfelCam surfel_in_camera(const float* m, const float* q, const float* s, const float* V,
                                  float fx, float fy) {
  SurfelCam c;
  c.qnorm = std::sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]);
  const float inv = c.qnorm > 0.f ? 1.f / c.qnorm : 0.f;
  for (int i = 0; i < 4; ++i) c.q[i] = q[i] * inv;
  float R[9];
  quat_to_rot(c.q[0], c.q[1], c.q[2], c.q[3], R);
  for (int i = 0; i < 3; ++i) {
    for (int j = 0; j < 3; ++j) c.Rc[3 * i + j] = V[4 * i] * R[j] + V[4 * i + 1] * R[3 + j] + V[4 * i + 2] * R[6 + j];
    c.pc[i] = V[4 * i] * m[0] + V[4 * i + 1] * m[1] + V[4 * i + 2] * m[2] + V[4 * i + 3];
  }
  float M[9];  // rows i: (s_u t_u[i], s_v t_v[i], pc[i])
  for (int i = 0; i < 3; ++i) M[3 * i] = s[0] * c.Rc[3 * i], M[3 * i + 1] = s[1] * c.Rc[3 * i + 1], M[3 * i + 2] = c.pc[i];
  for (int j = 0; j < 3; ++j) {
    c.T[j] = fx * M[j];  // relative to the principal point (see the top of the file)
    c.T[3 + j] = fy * M[3 + j];
    c.T[6 + j] = M[6 + j];
  }
  const float facing = c.Rc[2] * c.pc[0] + c.Rc[5] * c.pc[1] + c.Rc[8] * c.pc[2];
  c.sign = facing > 0.f ? -1.f : 1.f;
  return c;
}

// Inclusive pixel box of a surfel (see reference.screen_boxes: the same rule, in double).
inline void screen_box(const float* Tf, double cx, double cy, double mx, double my, double o, int64_t W,
                       int64_t H, double near, const Constants& k, int32_t* box) {
  double T[9];  // K' [s_u t_u, s_v t_v, p]: absolute pixel coordinates
  for (int j = 0; j < 3; ++j) {
    T[j] = double(Tf[j]) + cx * Tf[6 + j];
    T[3 + j] = double(Tf[3 + j]) + cy * Tf[6 + j];
    T[6 + j] = Tf[6 + j];
  }
  const double r2 = 2.0 * std::log(std::max(o, static_cast<double>(k.alpha_threshold)) / k.alpha_threshold);
  const double ww = T[6] * T[6] + T[7] * T[7];
  double xlo = -1e9, xhi = 1e9, ylo = -1e9, yhi = 1e9;
  if (T[8] - std::sqrt(r2 * ww) >= near) {
    const double c22 = r2 * ww - T[8] * T[8];
    const double c02 = r2 * (T[0] * T[6] + T[1] * T[7]) - T[2] * T[8];
    const double c12 = r2 * (T[3] * T[6] + T[4] * T[7]) - T[5] * T[8];
    const double c00 = r2 * (T[0] * T[0] + T[1] * T[1]) - T[2] * T[2];
    const double c11 = r2 * (T[3] * T[3] + T[4] * T[4]) - T[5] * T[5];
    const double xc = c02 / c22, yc = c12 / c22;
    const double hx = std::sqrt(std::max(0.0, c02 * c02 - c00 * c22)) / -c22;
    const double hy = std::sqrt(std::max(0.0, c12 * c12 - c11 * c22)) / -c22;
    const double hf = std::sqrt(r2 / k.filter_inv_square), pad = k.box_pad;
    xlo = std::min(xc - hx, mx - hf) - pad, xhi = std::max(xc + hx, mx + hf) + pad;
    ylo = std::min(yc - hy, my - hf) - pad, yhi = std::max(yc + hy, my + hf) + pad;
  }
  auto lo = [](double v, int64_t size) { return static_cast<int32_t>(std::min(std::max(std::ceil(v - 0.5), 0.0), double(size))); };
  auto hi = [](double v, int64_t size) { return static_cast<int32_t>(std::max(std::min(std::floor(v - 0.5), double(size - 1)), -1.0)); };
  box[0] = lo(xlo, W), box[1] = hi(xhi, W), box[2] = lo(ylo, H), box[3] = hi(yhi, H);
  if (!(std::isfinite(xlo) && std::isfinite(xhi) && std::isfinite(ylo) && std::isfinite(yhi))) box[0] = 0, box[1] = -1;
}

}  // namespace

std::vector<at::Tensor> project_forward(const at::Tensor& means, const at::Tensor& quats, const at::Tensor& scales,
                                        const at::Tensor& opacities, const at::Tensor& viewmat, const at::Tensor& K,
                                        int64_t width, int64_t height, double near, double far,
                                        const std::vector<double>& constants) {
  const Constants k = unpack_constants(constants);
  const int64_t n = means.size(0);
  auto fopts = means.options();
  auto transmats = at::zeros({n, 9}, fopts);
  auto means2d = at::zeros({n, 2}, fopts);
  auto normals = at::zeros({n, 3}, fopts);
  auto depths = at::zeros({n}, fopts);
  auto boxes = at::empty({n, 4}, fopts.dtype(at::kInt));
  const float* pm = means.data_ptr<float>();
  const float* pq = quats.data_ptr<float>();
  const float* ps = scales.data_ptr<float>();
  const float* po = opacities.data_ptr<float>();
  const float* V = viewmat.data_ptr<float>();
  const float* pk = K.data_ptr<float>();
  const float fx = pk[0], cx = pk[2], fy = pk[4], cy = pk[5];
  float* pT = transmats.data_ptr<float>();
  float* p2 = means2d.data_ptr<float>();
  float* pn = normals.data_ptr<float>();
  float* pd = depths.data_ptr<float>();
  int32_t* pb = boxes.data_ptr<int32_t>();
#pragma omp parallel for schedule(static) if (n >= kParallelMin)
  for (int64_t i = 0; i < n; ++i) {
    int32_t* box = pb + 4 * i;
    box[0] = 0, box[1] = -1, box[2] = 0, box[3] = -1;
    const SurfelCam c = surfel_in_camera(pm + 3 * i, pq + 4 * i, ps + 2 * i, V, fx, fy);
    const float z = c.pc[2];
    pd[i] = z;
    if (!(c.qnorm > 0.f) || !(z >= near && z <= far) || !(po[i] >= k.alpha_threshold)) continue;
    bool finite = true;
    for (int j = 0; j < 9; ++j) finite = finite && std::isfinite(c.T[j]);
    if (!finite) continue;
    for (int j = 0; j < 9; ++j) pT[9 * i + j] = c.T[j];
    const float mx = c.T[2] / c.T[8] + cx, my = c.T[5] / c.T[8] + cy;
    p2[2 * i] = mx, p2[2 * i + 1] = my;
    for (int j = 0; j < 3; ++j) pn[3 * i + j] = c.sign * c.Rc[3 * j + 2];
    screen_box(c.T, cx, cy, mx, my, po[i], width, height, near, k, box);
    if (box[0] > box[1] || box[2] > box[3]) box[0] = 0, box[1] = -1, box[2] = 0, box[3] = -1;
  }
  return {transmats, means2d, normals, depths, boxes};
}

std::vector<at::Tensor> project_backward(const at::Tensor& means, const at::Tensor& quats, const at::Tensor& scales,
                                         const at::Tensor& viewmat, const at::Tensor& K, const at::Tensor& boxes,
                                         const at::Tensor& v_transmats, const at::Tensor& v_means2d,
                                         const at::Tensor& v_normals) {
  const int64_t n = means.size(0);
  auto v_means = at::zeros_like(means);
  auto v_quats = at::zeros_like(quats);
  auto v_scales = at::zeros_like(scales);
  const float* pm = means.data_ptr<float>();
  const float* pq = quats.data_ptr<float>();
  const float* ps = scales.data_ptr<float>();
  const float* V = viewmat.data_ptr<float>();
  const float* pk = K.data_ptr<float>();
  const float fx = pk[0], fy = pk[4];
  const int32_t* pb = boxes.data_ptr<int32_t>();
  const float* gT = v_transmats.data_ptr<float>();
  const float* g2 = v_means2d.data_ptr<float>();
  const float* gn = v_normals.data_ptr<float>();
  float* om = v_means.data_ptr<float>();
  float* oq = v_quats.data_ptr<float>();
  float* os = v_scales.data_ptr<float>();
#pragma omp parallel for schedule(static) if (n >= kParallelMin)
  for (int64_t i = 0; i < n; ++i) {
    if (pb[4 * i] > pb[4 * i + 1]) continue;  // culled: no gradient
    const float* s = ps + 2 * i;
    const SurfelCam c = surfel_in_camera(pm + 3 * i, pq + 4 * i, s, V, fx, fy);
    const float* vT = gT + 9 * i;
    // T = diag(fx, fy, 1) M: rows T_u = fx M_0, T_v = fy M_1, T_w = M_2.
    float vM[9];
    for (int j = 0; j < 3; ++j) {
      vM[j] = fx * vT[j];
      vM[3 + j] = fy * vT[3 + j];
      vM[6 + j] = vT[6 + j];
    }
    // M columns: s_u t_u, s_v t_v, pc; means2d = (fx x / z + cx, fy y / z + cy).
    const float z = c.pc[2], iz = 1.f / z;
    float vpc[3] = {vM[2], vM[5], vM[8]};
    const float gx = g2[2 * i], gy = g2[2 * i + 1];
    vpc[0] += fx * iz * gx;
    vpc[1] += fy * iz * gy;
    vpc[2] -= (fx * c.pc[0] * gx + fy * c.pc[1] * gy) * iz * iz;
    for (int j = 0; j < 3; ++j) om[3 * i + j] = V[j] * vpc[0] + V[4 + j] * vpc[1] + V[8 + j] * vpc[2];
    float vRc[9];  // gradient of Rc (row-major)
    float vsu = 0.f, vsv = 0.f;
    for (int r = 0; r < 3; ++r) {
      vsu += vM[3 * r] * c.Rc[3 * r];
      vsv += vM[3 * r + 1] * c.Rc[3 * r + 1];
      vRc[3 * r] = s[0] * vM[3 * r];
      vRc[3 * r + 1] = s[1] * vM[3 * r + 1];
      vRc[3 * r + 2] = c.sign * gn[3 * i + r];
    }
    os[2 * i] = vsu, os[2 * i + 1] = vsv;
    float G[9];  // gradient of R = R_cw^T Rc
    for (int a = 0; a < 3; ++a)
      for (int b = 0; b < 3; ++b) G[3 * a + b] = V[a] * vRc[b] + V[4 + a] * vRc[3 + b] + V[8 + a] * vRc[6 + b];
    const float w = c.q[0], x = c.q[1], y = c.q[2], zq = c.q[3];
    const float vw = 2.f * (-zq * G[1] + y * G[2] + zq * G[3] - x * G[5] - y * G[6] + x * G[7]);
    const float vx = 2.f * (y * G[1] + zq * G[2] + y * G[3] - 2.f * x * G[4] - w * G[5] + zq * G[6] + w * G[7] - 2.f * x * G[8]);
    const float vy = 2.f * (-2.f * y * G[0] + x * G[1] + w * G[2] + x * G[3] + zq * G[5] - w * G[6] + zq * G[7] - 2.f * y * G[8]);
    const float vz = 2.f * (-2.f * zq * G[0] - w * G[1] + x * G[2] + w * G[3] - 2.f * zq * G[4] + y * G[5] + x * G[6] + y * G[7]);
    const float dot = vw * w + vx * x + vy * y + vz * zq, iq = 1.f / c.qnorm;
    oq[4 * i] = (vw - dot * w) * iq, oq[4 * i + 1] = (vx - dot * x) * iq;
    oq[4 * i + 2] = (vy - dot * y) * iq, oq[4 * i + 3] = (vz - dot * zq) * iq;
  }
  return {v_means, v_quats, v_scales};
}

// ---------------------------------------------------------------------------------------------
// Compositing
// ---------------------------------------------------------------------------------------------

namespace {

// A visible surfel in depth order (rank), packed for the band loops.
struct Surfel {
  float T[9], cx, cy, o;
  int32_t x0, x1, y0, y1;  // inclusive pixel box, clipped to the image
};
constexpr int64_t kSurfelWords = 16;  // a Surfel as int32 words, kept in a tensor for the backward
static_assert(sizeof(Surfel) == kSurfelWords * sizeof(int32_t), "Surfel must pack into 16 words");

// Sorts idx by keys[idx] ascending (positive floats: their bits sort as integers). Stable.
void radix_sort_by_key(const float* keys, std::vector<int32_t>& idx) {
  const size_t n = idx.size();
  std::vector<uint32_t> kk(n), k2(n);
  std::vector<int32_t> idx2(n);
  for (size_t i = 0; i < n; ++i) std::memcpy(&kk[i], &keys[idx[i]], sizeof(uint32_t));
  for (int shift = 0; shift < 32; shift += 8) {
    size_t count[257] = {0};
    for (size_t i = 0; i < n; ++i) ++count[((kk[i] >> shift) & 0xFF) + 1];
    bool trivial = false;
    for (int d = 1; d <= 256; ++d) trivial = trivial || count[d] == n;
    if (trivial) continue;
    for (int d = 0; d < 256; ++d) count[d + 1] += count[d];
    for (size_t i = 0; i < n; ++i) {
      const size_t dst = count[(kk[i] >> shift) & 0xFF]++;
      k2[dst] = kk[i];
      idx2[dst] = idx[i];
    }
    kk.swap(k2);
    idx.swap(idx2);
  }
}

inline void surfel_bands(const Surfel& g, int64_t BH, int32_t& b0, int32_t& b1) {
  b0 = g.y0 / BH;
  b1 = (g.x0 > g.x1 || g.y0 > g.y1) ? b0 - 1 : g.y1 / BH;
}

// Per-thread state of one band; rows have stride W + kLanes so a chunk never leaves the buffer.
struct BandState {
  std::vector<float> T, acc, total, gaT, g;
  std::vector<v8f> vf;
  std::vector<int32_t> last;
  void resize(int64_t np, int64_t npix) {
    if (static_cast<int64_t>(T.size()) < npix) T.resize(npix), total.resize(npix), gaT.resize(npix), last.resize(npix);
    if (static_cast<int64_t>(acc.size()) < np * npix) acc.resize(np * npix), g.resize(np * npix);
    if (static_cast<int64_t>(vf.size()) < np) vf.resize(np);
  }
};

const v8f kLaneOffsets = {0.f, 1.f, 2.f, 3.f, 4.f, 5.f, 6.f, 7.f};
const v8i kLaneIds = {0, 1, 2, 3, 4, 5, 6, 7};

// One box row of a surfel: the pixel's y-plane l = py T_w - T_v and the hit's coefficients
// h(px) = px (T_w x l) - (T_u x l), the cross product of the x-plane px T_w - T_u with l.
// py is relative to the principal point (the frame of the kernel's T); dy is in pixels.
struct Row {
  float py, dy, l[3], A[3], B[3];
};
inline Row make_row(const Surfel& g, int32_t y, float cy) {
  Row r;
  r.py = (static_cast<float>(y) + 0.5f) - cy;
  r.dy = g.cy - (static_cast<float>(y) + 0.5f);
  const float* Tu = g.T;
  const float* Tv = g.T + 3;
  const float* Tw = g.T + 6;
  for (int j = 0; j < 3; ++j) r.l[j] = r.py * Tw[j] - Tv[j];
  r.A[0] = Tw[1] * r.l[2] - Tw[2] * r.l[1], r.A[1] = Tw[2] * r.l[0] - Tw[0] * r.l[2], r.A[2] = Tw[0] * r.l[1] - Tw[1] * r.l[0];
  r.B[0] = Tu[1] * r.l[2] - Tu[2] * r.l[1], r.B[1] = Tu[2] * r.l[0] - Tu[0] * r.l[2], r.B[2] = Tu[0] * r.l[1] - Tu[1] * r.l[0];
  return r;
}

// Eight pixels of a row: the hit (u, v), the filter, depth, G and alpha. Forward and backward
// both call this, so the replay sees bit-identical values and takes the same decisions.
struct Chunk {
  v8f px, dx, inv, u, v, z, G, oG, alpha;
  v8i disk, ok;  // ok: in the box, in front of the near plane and above the alpha threshold
};
inline Chunk eval_chunk(const Surfel& g, const Row& r, int32_t x, float cx, float near, const Constants& k) {
  Chunk c;
  const v8f pix = (static_cast<float>(x) + 0.5f) + kLaneOffsets;
  c.px = pix - cx;  // relative to the principal point
  const v8f h0 = c.px * r.A[0] - r.B[0], h1 = c.px * r.A[1] - r.B[1], h2 = c.px * r.A[2] - r.B[2];
  c.inv = 1.0f / h2;  // inf where the ray is parallel to the disk: rho3d is then inf or NaN
  c.u = h0 * c.inv;
  c.v = h1 * c.inv;
  const v8f rho3 = c.u * c.u + c.v * c.v;
  c.dx = g.cx - pix;
  const v8f rho2 = k.filter_inv_square * (c.dx * c.dx + r.dy * r.dy);
  c.disk = rho3 <= rho2;
  const v8f rho = c.disk ? rho3 : rho2;
  c.z = c.disk ? c.u * g.T[6] + c.v * g.T[7] + g.T[8] : splat8(g.T[8]);
  c.G = exp8(-0.5f * rho);
  c.oG = g.o * c.G;
  const v8f amax = splat8(k.max_alpha);
  c.alpha = c.oG < amax ? c.oG : amax;
  c.ok = (kLaneIds <= splat8i(g.x1 - x)) & (c.z >= splat8(near)) & (c.alpha >= splat8(k.alpha_threshold));
  return c;
}

// Composites the band's surfels (depth order) into st.T (negated once a pixel is done), st.acc
// (np planes: normal, features, z, z^2) and st.last (rank of the last contributing surfel).
void forward_band(const Surfel* sp, const float* ch, int64_t nk, const int32_t* band_start, const int32_t* band_items,
                  int64_t band, int64_t W, int64_t H, int64_t BH, float cx, float cy, float near, const Constants& k,
                  BandState& st) {
  const int32_t by0 = static_cast<int32_t>(band * BH);
  const int32_t by1 = static_cast<int32_t>(std::min(H, (band + 1) * BH)) - 1;
  const int64_t Wp = W + kLanes, npix = (by1 - by0 + 1) * Wp, np = nk + 2;
  const int64_t npix_live = (by1 - by0 + 1) * W;
  st.resize(np, npix);
  std::fill(st.T.begin(), st.T.begin() + npix, 1.0f);
  std::fill(st.acc.begin(), st.acc.begin() + np * npix, 0.0f);
  std::fill(st.last.begin(), st.last.begin() + npix, -1);
  const v8f zero = splat8(0.0f), tmin = splat8(k.transmittance_min);
  int64_t done = 0;
  for (int32_t e = band_start[band]; e < band_start[band + 1] && done < npix_live; ++e) {
    const int32_t s = band_items[e];
    const Surfel g = sp[s];
    const float* f = ch + s * nk;
    const int32_t ylo = std::max(g.y0, by0), yhi = std::min(g.y1, by1);
    const v8i rank = splat8i(s);
    v8i ndone = splat8i(0);
    for (int32_t y = ylo; y <= yhi; ++y) {
      const Row r = make_row(g, y, cy);
      for (int32_t x = g.x0; x <= g.x1; x += kLanes) {
        const int64_t off = (y - by0) * Wp + x;
        float* Tr = st.T.data() + off;
        int32_t* lr = st.last.data() + off;
        const Chunk c = eval_chunk(g, r, x, cx, near, k);
        const v8f Tp = load8(Tr);
        const v8i ok = c.ok & (Tp > zero);
        if (!any8(ok)) continue;  // no pair here: nothing changes
        const v8f nT = Tp * (1.0f - c.alpha);
        const v8i term = ok & (nT <= tmin);
        const v8i con = ok & ~term;
        const v8f w = con ? c.alpha * Tp : zero;
        store8(Tr, term ? -Tp : (con ? nT : Tp));
        store8(lr, con ? rank : load8(lr));
        ndone -= term;  // true lanes are -1
        for (int64_t ci = 0; ci < nk; ++ci) {
          float* ar = st.acc.data() + ci * npix + off;
          store8(ar, load8(ar) + w * f[ci]);
        }
        float* az = st.acc.data() + nk * npix + off;
        float* az2 = az + npix;
        const v8f wz = w * c.z;
        store8(az, load8(az) + wz);
        store8(az2, load8(az2) + wz * c.z);
      }
    }
    done += hsum8(ndone);
  }
}

// Slot layout of a (surfel, band) gradient: T (9), centre (2), opacity, channels (normal, features).
constexpr int64_t kSlotHead = 12;

// Replays forward_band front to back and writes each surfel's gradient for this band to its slot.
void backward_band(const Surfel* sp, const float* ch, int64_t nk, const int32_t* band_start,
                   const int32_t* band_items, const int32_t* slot_start, int64_t band, int64_t W, int64_t BH,
                   int32_t rows, int32_t max_last, float cx, float cy, float near, const Constants& k, BandState& st,
                   float* slots) {
  const int32_t by0 = static_cast<int32_t>(band * BH), by1 = by0 + rows - 1;
  const int64_t Wp = W + kLanes, npix = rows * Wp, ng = kSlotHead + nk;
  const v8f zero = splat8(0.0f), one = splat8(1.0f), amax = splat8(k.max_alpha);
  const float twoF = 2.0f * k.filter_inv_square;
  v8f* vf = st.vf.data();
  for (int32_t e = band_start[band]; e < band_start[band + 1]; ++e) {
    const int32_t s = band_items[e];
    const Surfel g = sp[s];
    float* out = slots + (slot_start[s] + (band - g.y0 / BH)) * ng;
    if (s > max_last) {  // behind every pixel's last contributor: no gradient from this band
      std::fill(out, out + ng, 0.0f);
      continue;
    }
    const float* f = ch + s * nk;
    const int32_t ylo = std::max(g.y0, by0), yhi = std::min(g.y1, by1);
    const v8i rank = splat8i(s);
    v8f vT[9], vcx = zero, vcy = zero, vo = zero;
    for (int j = 0; j < 9; ++j) vT[j] = zero;
    std::fill(vf, vf + nk, zero);
    for (int32_t y = ylo; y <= yhi; ++y) {
      const Row r = make_row(g, y, cy);
      for (int32_t x = g.x0; x <= g.x1; x += kLanes) {
        const int64_t off = (y - by0) * Wp + x;
        float* Tr = st.T.data() + off;
        float* ar = st.acc.data() + off;
        const Chunk c = eval_chunk(g, r, x, cx, near, k);
        const v8i ok = c.ok & (rank <= load8(st.last.data() + off));
        if (!any8(ok)) continue;  // no pair here: no gradient, no change of state
        const v8f Tp = load8(Tr);
        const v8f alpha = ok ? c.alpha : zero;
        const v8f w = alpha * Tp;
        v8f gf = zero;  // sum_c g_c f_c at each pixel
        for (int64_t ci = 0; ci < nk; ++ci) {
          const v8f gr = load8(st.g.data() + ci * npix + off);
          gf += gr * f[ci];
          vf[ci] += w * gr;
        }
        const v8f gz = load8(st.g.data() + nk * npix + off), gz2 = load8(st.g.data() + (nk + 1) * npix + off);
        gf += (gz + gz2 * c.z) * c.z;
        const v8f accn = load8(ar) + w * gf;
        const v8f ra = one / (one - alpha);
        // d(sum_c g_c C_c)/d alpha: own colour minus what lies behind, plus the silhouette term
        const v8f v_alpha = Tp * gf - (load8(st.total.data() + off) - accn) * ra + load8(st.gaT.data() + off) * ra;
        const v8i live = ok & (c.oG <= amax);  // a clamped alpha has no gradient
        vo += live ? v_alpha * c.G : zero;
        const v8f v_rho = live ? -0.5f * v_alpha * alpha : zero;
        const v8f v_z = ok ? w * (gz + 2.0f * c.z * gz2) : zero;
        vT[8] += v_z;  // z = u T_w.x + v T_w.y + T_w.z on the disk, T_w.z under the filter
        // On the disk: rho = u^2 + v^2, (u, v) = (h0, h1) / h2, h = k x l.
        const v8i m3 = ok & c.disk;
        const v8f vu = 2.0f * c.u * v_rho + g.T[6] * v_z, vv = 2.0f * c.v * v_rho + g.T[7] * v_z;
        vT[6] += m3 ? v_z * c.u : zero;
        vT[7] += m3 ? v_z * c.v : zero;
        const v8f vh0 = m3 ? vu * c.inv : zero, vh1 = m3 ? vv * c.inv : zero;
        const v8f vh2 = m3 ? -(vu * c.u + vv * c.v) * c.inv : zero;
        const v8f k0 = c.px * g.T[6] - g.T[0], k1 = c.px * g.T[7] - g.T[1], k2 = c.px * g.T[8] - g.T[2];
        const v8f dk0 = r.l[1] * vh2 - r.l[2] * vh1, dk1 = r.l[2] * vh0 - r.l[0] * vh2, dk2 = r.l[0] * vh1 - r.l[1] * vh0;
        const v8f dl0 = vh1 * k2 - vh2 * k1, dl1 = vh2 * k0 - vh0 * k2, dl2 = vh0 * k1 - vh1 * k0;
        vT[0] -= dk0, vT[1] -= dk1, vT[2] -= dk2;
        vT[3] -= dl0, vT[4] -= dl1, vT[5] -= dl2;
        vT[6] += c.px * dk0 + r.py * dl0, vT[7] += c.px * dk1 + r.py * dl1, vT[8] += c.px * dk2 + r.py * dl2;
        // Under the filter: rho = F ((cx - px)^2 + (cy - py)^2).
        const v8i m2 = ok & ~c.disk;
        vcx += m2 ? twoF * v_rho * c.dx : zero;
        vcy += m2 ? (twoF * r.dy) * v_rho : zero;
        store8(Tr, Tp * (one - alpha));
        store8(ar, accn);
      }
    }
    for (int j = 0; j < 9; ++j) out[j] = hsum8(vT[j]);
    out[9] = hsum8(vcx), out[10] = hsum8(vcy), out[11] = hsum8(vo);
    for (int64_t ci = 0; ci < nk; ++ci) out[kSlotHead + ci] = hsum8(vf[ci]);
  }
}

// Bands in decreasing number of surfels, so that dynamic scheduling hands out the longest first.
std::vector<int32_t> bands_longest_first(const int32_t* band_start, int64_t nb) {
  std::vector<int32_t> order(nb);
  std::iota(order.begin(), order.end(), 0);
  std::stable_sort(order.begin(), order.end(), [band_start](int32_t x, int32_t y) {
    return band_start[x + 1] - band_start[x] > band_start[y + 1] - band_start[y];
  });
  return order;
}

// Buffers kept per thread between calls (grow only): no page faults on repeated renders.
struct Scratch {
  std::vector<float> slots;
  std::vector<int32_t> idx;
};
Scratch& scratch() {
  static thread_local Scratch s;
  return s;
}

}  // namespace

std::vector<at::Tensor> composite_forward(const at::Tensor& transmats, const at::Tensor& means2d,
                                          const at::Tensor& normals, const at::Tensor& depths,
                                          const at::Tensor& opacities, const at::Tensor& features,
                                          const at::Tensor& boxes, int64_t width, int64_t height, int64_t band_height,
                                          double cx, double cy, double near, const std::vector<double>& constants) {
  const Constants k = unpack_constants(constants);
  const int64_t n = means2d.size(0), d = features.size(1), W = width, H = height, BH = band_height;
  const int64_t nb = (H + BH - 1) / BH, nk = d + 3;
  const float* dep = depths.data_ptr<float>();
  const int32_t* pbx = boxes.data_ptr<int32_t>();

  Scratch& scr = scratch();
  std::vector<int32_t>& idx = scr.idx;
  idx.clear();
  idx.reserve(n);
  for (int64_t i = 0; i < n; ++i)
    if (pbx[4 * i] <= pbx[4 * i + 1]) idx.push_back(static_cast<int32_t>(i));
  radix_sort_by_key(dep, idx);
  const int64_t v = static_cast<int64_t>(idx.size());
  auto iopts = means2d.options().dtype(at::kInt);
  auto fopts = means2d.options().dtype(at::kFloat);
  auto order = at::empty({v}, iopts);
  auto band_start = at::zeros({nb + 1}, iopts);
  auto slot_start = at::zeros({v + 1}, iopts);
  int32_t* po = order.data_ptr<int32_t>();
  int32_t* pbs = band_start.data_ptr<int32_t>();
  int32_t* pss = slot_start.data_ptr<int32_t>();
  if (v > 0) std::memcpy(po, idx.data(), v * sizeof(int32_t));
  auto splats = at::empty({v, kSurfelWords}, iopts);
  auto channels = at::empty({v, nk}, fopts);
  Surfel* sp = reinterpret_cast<Surfel*>(splats.data_ptr<int32_t>());
  float* ch = channels.data_ptr<float>();
  const float* pT = transmats.data_ptr<float>();
  const float* pm2 = means2d.data_ptr<float>();
  const float* pn = normals.data_ptr<float>();
  const float* pop = opacities.data_ptr<float>();
  const float* pf = features.data_ptr<float>();
#pragma omp parallel for schedule(static) if (v >= kParallelMin)
  for (int64_t s = 0; s < v; ++s) {
    const int64_t i = po[s];
    Surfel& g = sp[s];
    for (int j = 0; j < 9; ++j) g.T[j] = pT[9 * i + j];
    g.cx = pm2[2 * i], g.cy = pm2[2 * i + 1], g.o = pop[i];
    g.x0 = pbx[4 * i], g.x1 = pbx[4 * i + 1], g.y0 = pbx[4 * i + 2], g.y1 = pbx[4 * i + 3];
    float* c = ch + s * nk;
    for (int j = 0; j < 3; ++j) c[j] = pn[3 * i + j];
    for (int64_t j = 0; j < d; ++j) c[3 + j] = pf[i * d + j];
  }
  for (int64_t s = 0; s < v; ++s) {
    int32_t b0, b1;
    surfel_bands(sp[s], BH, b0, b1);
    for (int32_t b = b0; b <= b1; ++b) ++pbs[b + 1];
    pss[s + 1] = pss[s] + std::max(0, b1 - b0 + 1);
  }
  for (int64_t b = 0; b < nb; ++b) pbs[b + 1] += pbs[b];
  auto band_items = at::empty({static_cast<int64_t>(pbs[nb])}, iopts);
  int32_t* pbi = band_items.data_ptr<int32_t>();
  {
    std::vector<int32_t> fill(pbs, pbs + nb);
    for (int64_t s = 0; s < v; ++s) {
      int32_t b0, b1;
      surfel_bands(sp[s], BH, b0, b1);
      for (int32_t b = b0; b <= b1; ++b) pbi[fill[b]++] = static_cast<int32_t>(s);
    }
  }

  auto out_features = at::empty({H, W, d}, fopts);
  auto out_normals = at::empty({H, W, 3}, fopts);
  auto out_depth = at::empty({H, W}, fopts);
  auto out_depth2 = at::empty({H, W}, fopts);
  auto out_alpha = at::empty({H, W}, fopts);
  auto final_T = at::empty({H, W}, fopts);
  auto last_rank = at::empty({H, W}, iopts);
  float* of = out_features.data_ptr<float>();
  float* on = out_normals.data_ptr<float>();
  float* od = out_depth.data_ptr<float>();
  float* od2 = out_depth2.data_ptr<float>();
  float* oa = out_alpha.data_ptr<float>();
  float* ot = final_T.data_ptr<float>();
  int32_t* ol = last_rank.data_ptr<int32_t>();
  const float nearf = static_cast<float>(near), cxf = static_cast<float>(cx), cyf = static_cast<float>(cy);
  const std::vector<int32_t> band_order = bands_longest_first(pbs, nb);
#pragma omp parallel if (pbs[nb] >= kParallelMin / 4)
  {
    BandState st;
#pragma omp for schedule(dynamic, 1)
    for (int64_t bi = 0; bi < nb; ++bi) {
      const int64_t band = band_order[bi];
      forward_band(sp, ch, nk, pbs, pbi, band, W, H, BH, cxf, cyf, nearf, k, st);
      const int32_t by0 = static_cast<int32_t>(band * BH);
      const int32_t rows = static_cast<int32_t>(std::min(H, (band + 1) * BH)) - by0;
      const int64_t Wp = W + kLanes, npix = rows * Wp;
      for (int32_t r = 0; r < rows; ++r) {
        for (int64_t x = 0; x < W; ++x) {
          const int64_t p = r * Wp + x, q = (by0 + r) * W + x;
          const float Tf = std::fabs(st.T[p]);
          ot[q] = Tf;
          oa[q] = 1.0f - Tf;
          ol[q] = st.last[p];
          for (int j = 0; j < 3; ++j) on[3 * q + j] = st.acc[j * npix + p];
          for (int64_t j = 0; j < d; ++j) of[q * d + j] = st.acc[(3 + j) * npix + p];
          od[q] = st.acc[nk * npix + p];
          od2[q] = st.acc[(nk + 1) * npix + p];
        }
      }
    }
  }
  return {out_features, out_normals, out_depth, out_depth2, out_alpha, final_T, last_rank,
          order,        band_start,  band_items, slot_start, splats,    channels};
}

std::vector<at::Tensor> composite_backward(
    const at::Tensor& order, const at::Tensor& band_start, const at::Tensor& band_items, const at::Tensor& slot_start,
    const at::Tensor& splats, const at::Tensor& channels, const at::Tensor& out_features,
    const at::Tensor& out_normals, const at::Tensor& out_depth, const at::Tensor& out_depth2,
    const at::Tensor& final_T, const at::Tensor& last_rank, const at::Tensor& v_features,
    const at::Tensor& v_normals, const at::Tensor& v_depth, const at::Tensor& v_depth2, const at::Tensor& v_alpha,
    int64_t num_surfels, int64_t width, int64_t height, int64_t band_height, double cx, double cy, double near,
    const std::vector<double>& constants) {
  const Constants k = unpack_constants(constants);
  const int64_t n = num_surfels, nk = channels.size(1), d = nk - 3, W = width, H = height, np = nk + 2;
  const int64_t BH = band_height, nb = (H + BH - 1) / BH, v = order.size(0), ng = kSlotHead + nk;
  const int32_t* po = order.data_ptr<int32_t>();
  const int32_t* pbs = band_start.data_ptr<int32_t>();
  const int32_t* pbi = band_items.data_ptr<int32_t>();
  const int32_t* pss = slot_start.data_ptr<int32_t>();
  const Surfel* sp = reinterpret_cast<const Surfel*>(splats.data_ptr<int32_t>());
  const float* ch = channels.data_ptr<float>();
  Scratch& scr = scratch();
  const int64_t nslots = v > 0 ? pss[v] : 0;
  std::vector<float>& slots = scr.slots;  // every slot is written by its band
  if (static_cast<int64_t>(slots.size()) < nslots * ng) slots.resize(nslots * ng);
  const float* pof = out_features.data_ptr<float>();
  const float* pon = out_normals.data_ptr<float>();
  const float* pod = out_depth.data_ptr<float>();
  const float* pod2 = out_depth2.data_ptr<float>();
  const float* pt = final_T.data_ptr<float>();
  const int32_t* pl = last_rank.data_ptr<int32_t>();
  const float* gvf = v_features.data_ptr<float>();
  const float* gvn = v_normals.data_ptr<float>();
  const float* gvd = v_depth.data_ptr<float>();
  const float* gvd2 = v_depth2.data_ptr<float>();
  const float* gva = v_alpha.data_ptr<float>();
  const float nearf = static_cast<float>(near), cxf = static_cast<float>(cx), cyf = static_cast<float>(cy);

  const std::vector<int32_t> band_order = bands_longest_first(pbs, nb);
#pragma omp parallel if (pbs[nb] >= kParallelMin / 4)
  {
    BandState st;
#pragma omp for schedule(dynamic, 1)
    for (int64_t bi = 0; bi < nb; ++bi) {
      const int64_t band = band_order[bi];
      const int32_t by0 = static_cast<int32_t>(band * BH);
      const int32_t rows = static_cast<int32_t>(std::min(H, (band + 1) * BH)) - by0;
      const int64_t Wp = W + kLanes, npix = rows * Wp;
      st.resize(np, npix);
      // The padding columns hold zeros (finite) and last rank -1 (no pair).
      std::fill(st.g.begin(), st.g.begin() + np * npix, 0.0f);
      std::fill(st.total.begin(), st.total.begin() + npix, 0.0f);
      std::fill(st.gaT.begin(), st.gaT.begin() + npix, 0.0f);
      std::fill(st.acc.begin(), st.acc.begin() + npix, 0.0f);
      std::fill(st.T.begin(), st.T.begin() + npix, 1.0f);
      std::fill(st.last.begin(), st.last.begin() + npix, -1);
      int32_t max_last = -1;
      for (int32_t r = 0; r < rows; ++r) {
        for (int64_t x = 0; x < W; ++x) {
          const int64_t p = r * Wp + x, q = (by0 + r) * W + x;
          float tot = gvd[q] * pod[q] + gvd2[q] * pod2[q];
          for (int j = 0; j < 3; ++j) {
            st.g[j * npix + p] = gvn[3 * q + j];
            tot += gvn[3 * q + j] * pon[3 * q + j];
          }
          for (int64_t j = 0; j < d; ++j) {
            st.g[(3 + j) * npix + p] = gvf[q * d + j];
            tot += gvf[q * d + j] * pof[q * d + j];
          }
          st.g[nk * npix + p] = gvd[q];
          st.g[(nk + 1) * npix + p] = gvd2[q];
          st.total[p] = tot;
          st.gaT[p] = gva[q] * pt[q];
          st.last[p] = pl[q];
          max_last = std::max(max_last, pl[q]);
        }
      }
      backward_band(sp, ch, nk, pbs, pbi, pss, band, W, BH, rows, max_last, cxf, cyf, nearf, k, st, slots.data());
    }
  }

  auto fopts = channels.options();
  auto v_transmats = at::zeros({n, 9}, fopts);
  auto v_means2d = at::zeros({n, 2}, fopts);
  auto v_opac = at::zeros({n}, fopts);
  auto v_norm = at::zeros({n, 3}, fopts);
  auto v_feat = at::zeros({n, d}, fopts);
  float* gT = v_transmats.data_ptr<float>();
  float* gm = v_means2d.data_ptr<float>();
  float* go = v_opac.data_ptr<float>();
  float* gn = v_norm.data_ptr<float>();
  float* gf = v_feat.data_ptr<float>();
  const float* psl = slots.data();
#pragma omp parallel for schedule(static) if (v >= kParallelMin)
  for (int64_t s = 0; s < v; ++s) {
    const int64_t i = po[s];
    for (int32_t slot = pss[s]; slot < pss[s + 1]; ++slot) {
      const float* src = psl + slot * ng;
      for (int j = 0; j < 9; ++j) gT[9 * i + j] += src[j];
      gm[2 * i] += src[9], gm[2 * i + 1] += src[10];
      go[i] += src[11];
      for (int j = 0; j < 3; ++j) gn[3 * i + j] += src[kSlotHead + j];
      for (int64_t j = 0; j < d; ++j) gf[i * d + j] += src[kSlotHead + 3 + j];
    }
  }
  return {v_transmats, v_means2d, v_norm, v_opac, v_feat};
}

}  // namespace octosplat_surfel

PYBIND11_MODULE(TORCH_EXTENSION_NAME, m) {
  m.doc() = "OctoSplat CPU 2D Gaussian surfel rasterizer: projection and compositing, with backward";
  m.def("project_forward", &octosplat_surfel::project_forward, "Ray transforms, centres, normals, boxes");
  m.def("project_backward", &octosplat_surfel::project_backward, "Backward of project_forward");
  m.def("composite_forward", &octosplat_surfel::composite_forward, "Depth-sorted surfel compositing");
  m.def("composite_backward", &octosplat_surfel::composite_backward, "Backward of composite_forward");
  m.def("num_threads", []() { return omp_get_max_threads(); }, "OpenMP threads the kernel uses");
}
