// Visibility pass of the simulator's camera by z-buffer rasterisation: for every pixel-centre ray,
// the nearest triangle in front of the camera and the hit's z-depth, barycentrics and unit face
// normal, the outputs of Open3D's RaycastingScene.cast_rays, which stays the reference backend
// (octosplat/sim/render.py; tests compare the two). It shades nothing.
//
// Blocks of consecutive triangles whose bounding box lies outside the view frustum are skipped.
// The others are set up in camera axes in double precision as homogeneous edge functions: a ray
// passes through a triangle at t > 0 exactly where its three edge functions, times the sign of the
// triangle's volume with the camera, are >= 0, so triangles crossing the camera plane need no
// clipping. Surfaces are two-sided (leaves): nothing is culled for facing away. Triangles are
// binned into bands of image rows and rasterised band by band (OpenMP), eight pixels at a time; a
// band's winners then get depth and barycentrics from double-precision plane equations, as exact as
// a ray-triangle intersection.
#include <torch/extension.h>

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <limits>
#include <vector>

#ifdef _OPENMP
#include <omp.h>
#endif

namespace {

constexpr int kBandRows = 8;     // image rows per band (a band's z-buffer stays in L1)
constexpr int kLanes = 8;        // pixels tested together
constexpr int64_t kChunkBlocks = 16;  // triangle blocks a thread sets up at a time
constexpr double kNearZ = 1e-6;  // a triangle's screen bounds are those of its part beyond this depth
constexpr double kSlack = 1e-3;  // pixels of slack on the bounds (the edge functions decide coverage)

struct Camera {
  double fx, fy, cx, cy;
  int W, H;
  double R[9], o[3];  // camera-to-world rotation (row-major) and centre
  double ifx, ify;    // 1 / fx, 1 / fy
};

// A triangle that may cover pixel centres: its three edge functions (opposite vertex 0, 1, 2, times
// the sign of its volume with the camera: all >= 0 inside) and its inverse depth 1 / t, each as
// f = a * px + b * py + c at the centre of pixel (px, py), and its pixel bounds.
struct Setup {
  float a[4], b[4], c[4];
  int32_t x0, x1, y0, y1;
};

// What a pixel that the triangle wins needs, in double precision: u / t, v / t and 1 / t as
// f = a * px + b * py + c (t the z-depth, u, v the barycentrics of vertices 1 and 2), the unit face
// normal (v1 - v0) x (v2 - v0) in world axes and the triangle's index.
struct Resolve {
  double a[3], b[3], c[3];
  float n[3];
  int32_t tri;
};

inline void cross(const double* p, const double* q, double* out) {
  out[0] = p[1] * q[2] - p[2] * q[1];
  out[1] = p[2] * q[0] - p[0] * q[2];
  out[2] = p[0] * q[1] - p[1] * q[0];
}

inline bool before(const double* p, const double* q) {
  if (p[0] != q[0]) return p[0] < q[0];
  if (p[1] != q[1]) return p[1] < q[1];
  return p[2] < q[2];
}

// p x q from the two endpoints in one canonical order, negated for the other: the two triangles
// sharing an edge get exactly opposite edge functions (no cracks, no pixel covered twice) whatever
// the compiler contracts into fused multiply-adds.
inline void edge_cross(const double* p, const double* q, double* out) {
  if (before(p, q)) {
    cross(p, q, out);
  } else {
    cross(q, p, out);
    out[0] = -out[0];
    out[1] = -out[1];
    out[2] = -out[2];
  }
}

// f(px, py) = scale * C . d(px, py) with d = ((px + 0.5 - cx) / fx, (py + 0.5 - cy) / fy, 1): odd in C,
// so opposite edges stay exactly opposite.
template <typename Real>
inline void plane(const double* C, double scale, const Camera& cam, Real& a, Real& b, Real& c) {
  const double ca = C[0] * cam.ifx, cb = C[1] * cam.ify;
  const double cc = C[2] + ca * (0.5 - cam.cx) + cb * (0.5 - cam.cy);
  a = static_cast<Real>(scale * ca);
  b = static_cast<Real>(scale * cb);
  c = static_cast<Real>(scale * cc);
}

inline int clamp_int(double x, int lo, int hi) {
  if (!(x > lo)) return lo;  // also NaN
  if (x > hi) return hi;
  return static_cast<int>(x);
}

// World point -> camera axes: R^T (x - o).
inline void to_camera(const float* w, const Camera& cam, double* out) {
  const double x = w[0] - cam.o[0], y = w[1] - cam.o[1], z = w[2] - cam.o[2];
  const double* R = cam.R;
  out[0] = R[0] * x + R[3] * y + R[6] * z;
  out[1] = R[1] * x + R[4] * y + R[7] * z;
  out[2] = R[2] * x + R[5] * y + R[8] * z;
}

// The world-axis frustum of the pixel centres, one pixel wider: five planes n . x + d >= 0 inside
// (left, right, top, bottom, near).
struct Frustum {
  double n[5][3], d[5];

  explicit Frustum(const Camera& cam) {
    const double umin = -1.0, umax = cam.W + 1.0, vmin = -1.0, vmax = cam.H + 1.0;
    const double nc[5][3] = {{cam.fx, 0.0, cam.cx - umin},
                             {-cam.fx, 0.0, umax - cam.cx},
                             {0.0, cam.fy, cam.cy - vmin},
                             {0.0, -cam.fy, vmax - cam.cy},
                             {0.0, 0.0, 1.0}};
    for (int k = 0; k < 5; ++k) {  // n_world = R n_cam, through the camera centre (near: kNearZ ahead)
      for (int i = 0; i < 3; ++i)
        n[k][i] = cam.R[3 * i] * nc[k][0] + cam.R[3 * i + 1] * nc[k][1] + cam.R[3 * i + 2] * nc[k][2];
      d[k] = -(n[k][0] * cam.o[0] + n[k][1] * cam.o[1] + n[k][2] * cam.o[2]) - (k == 4 ? kNearZ : 0.0);
    }
  }

  // False when the box [lo, hi] lies wholly outside one of the planes.
  bool may_see(const float* lo, const float* hi) const {
    for (int k = 0; k < 5; ++k) {
      double best = d[k];
      for (int i = 0; i < 3; ++i) best += n[k][i] * (n[k][i] > 0.0 ? hi[i] : lo[i]);
      if (best < 0.0) return false;
    }
    return true;
  }
};

// Set up triangle t; false when it covers no pixel centre of the image (behind the camera, off
// screen, degenerate, or edge-on through the camera centre).
bool setup_triangle(const float* vw, const int32_t* tris, int64_t t, const Camera& cam, Setup& s, Resolve& r) {
  const float* w[3] = {vw + 3 * static_cast<int64_t>(tris[3 * t]), vw + 3 * static_cast<int64_t>(tris[3 * t + 1]),
                       vw + 3 * static_cast<int64_t>(tris[3 * t + 2])};
  double p[3][3];
  for (int k = 0; k < 3; ++k) to_camera(w[k], cam, p[k]);
  double umin = std::numeric_limits<double>::infinity(), umax = -umin, vmin = umin, vmax = -umin;
  int n = 0;
  auto add = [&](double x, double y, double z) {
    const double iz = 1.0 / z;
    const double u = cam.fx * x * iz + cam.cx, v = cam.fy * y * iz + cam.cy;
    umin = std::min(umin, u);
    umax = std::max(umax, u);
    vmin = std::min(vmin, v);
    vmax = std::max(vmax, v);
    ++n;
  };
  for (int k = 0; k < 3; ++k) {  // bounds of the part beyond kNearZ (Sutherland-Hodgman, one plane)
    const double* q0 = p[k];
    const double* q1 = p[(k + 1) % 3];
    const bool in0 = q0[2] > kNearZ, in1 = q1[2] > kNearZ;
    if (in0) add(q0[0], q0[1], q0[2]);
    if (in0 != in1) {
      const double f = (kNearZ - q0[2]) / (q1[2] - q0[2]);
      add(q0[0] + f * (q1[0] - q0[0]), q0[1] + f * (q1[1] - q0[1]), kNearZ);
    }
  }
  if (n == 0) return false;
  // pixel centres px + 0.5 in [umin, umax]
  const double x0 = std::ceil(umin - 0.5 - kSlack), x1 = std::floor(umax - 0.5 + kSlack);
  const double y0 = std::ceil(vmin - 0.5 - kSlack), y1 = std::floor(vmax - 0.5 + kSlack);
  if (!(x1 >= 0.0 && y1 >= 0.0 && x0 <= cam.W - 1 && y0 <= cam.H - 1 && x0 <= x1 && y0 <= y1)) return false;
  double e1[3], e2[3], N[3];
  for (int k = 0; k < 3; ++k) {
    e1[k] = p[1][k] - p[0][k];
    e2[k] = p[2][k] - p[0][k];
  }
  cross(e1, e2, N);
  const double D = p[0][0] * N[0] + p[0][1] * N[1] + p[0][2] * N[2];  // 6 x volume with the camera
  if (D == 0.0 || !std::isfinite(D)) return false;
  s.x0 = clamp_int(x0, 0, cam.W - 1);
  s.x1 = clamp_int(x1, 0, cam.W - 1);
  s.y0 = clamp_int(y0, 0, cam.H - 1);
  s.y1 = clamp_int(y1, 0, cam.H - 1);
  const double sign = D > 0.0 ? 1.0 : -1.0, iD = 1.0 / D;
  double C[3];
  for (int k = 0; k < 3; ++k) {  // barycentric of vertex k = t * (d . (p[k+1] x p[k+2])) / D
    edge_cross(p[(k + 1) % 3], p[(k + 2) % 3], C);
    plane(C, sign, cam, s.a[k], s.b[k], s.c[k]);
    if (k > 0) plane(C, iD, cam, r.a[k - 1], r.b[k - 1], r.c[k - 1]);  // u / t, v / t
  }
  plane(N, iD, cam, s.a[3], s.b[3], s.c[3]);  // 1 / t = d . N / D
  plane(N, iD, cam, r.a[2], r.b[2], r.c[2]);
  double f1[3], f2[3], nw[3];
  for (int k = 0; k < 3; ++k) {
    f1[k] = double(w[1][k]) - w[0][k];
    f2[k] = double(w[2][k]) - w[0][k];
  }
  cross(f1, f2, nw);
  const double il = 1.0 / std::sqrt(nw[0] * nw[0] + nw[1] * nw[1] + nw[2] * nw[2]);
  for (int k = 0; k < 3; ++k) r.n[k] = static_cast<float>(nw[k] * il);
  r.tri = static_cast<int32_t>(t);
  return true;
}

// kLanes pixels as one vector (GCC / Clang vector extensions: AVX on x86-64, NEON on aarch64).
typedef float VecF __attribute__((vector_size(4 * kLanes)));
typedef int32_t VecI __attribute__((vector_size(4 * kLanes)));

// Rasterise the setups list[0, count) into one band's z-buffer (inverse depth, 0 = nothing) and
// winners (setup indices), rows ``stride`` >= W + kLanes apart. Pixels go kLanes at a time from a
// multiple of kLanes; lanes outside the triangle's span keep their values; ties go to the first.
void rasterize_band(const Setup* setups, const int32_t* list, int64_t count, int y_begin, int y_end,
                    int64_t stride, float* zbuf, int32_t* winner) {
  VecF lane;
  for (int j = 0; j < kLanes; ++j) lane[j] = static_cast<float>(j);
  const VecF zero = lane - lane;
  for (int64_t k = 0; k < count; ++k) {
    const Setup& s = setups[list[k]];
    const int ya = std::max(s.y0, y_begin), yb = std::min(s.y1, y_end - 1);
    const VecF a0 = zero + s.a[0], a1 = zero + s.a[1], a2 = zero + s.a[2], a3 = zero + s.a[3];
    const VecF xlo = zero + static_cast<float>(s.x0), xhi = zero + static_cast<float>(s.x1);
    const VecI index = (zero > 1.f) + list[k];  // every lane the setup's index
    const int xa = s.x0 & ~(kLanes - 1);
    for (int y = ya; y <= yb; ++y) {
      const float fy = static_cast<float>(y);
      const VecF r0 = zero + (s.b[0] * fy + s.c[0]), r1 = zero + (s.b[1] * fy + s.c[1]);
      const VecF r2 = zero + (s.b[2] * fy + s.c[2]), r3 = zero + (s.b[3] * fy + s.c[3]);
      float* zrow = zbuf + (y - y_begin) * stride;
      int32_t* wrow = winner + (y - y_begin) * stride;
      for (int xb = xa; xb <= s.x1; xb += kLanes) {
        const VecF fx = lane + static_cast<float>(xb);
        const VecF iz = a3 * fx + r3;
        VecF z;
        VecI w;
        std::memcpy(&z, zrow + xb, sizeof z);
        std::memcpy(&w, wrow + xb, sizeof w);
        const VecI in = (fx >= xlo) & (fx <= xhi) & (a0 * fx + r0 >= 0.f) & (a1 * fx + r1 >= 0.f) &
                        (a2 * fx + r2 >= 0.f) & (iz > z);
        const VecI zi = ((VecI)iz & in) | ((VecI)z & ~in);
        w = (index & in) | (w & ~in);
        std::memcpy(zrow + xb, &zi, sizeof zi);
        std::memcpy(wrow + xb, &w, sizeof w);
      }
    }
  }
}

// The hits of one band's winners, written to the outputs at rows [y_begin, y_end).
void resolve_band(const Resolve* resolves, const int32_t* winner, int64_t stride, int y_begin, int y_end, int64_t W,
                  float* o_t, int32_t* o_p, float* o_n, float* o_uv) {
  const float inf = std::numeric_limits<float>::infinity();
  for (int y = y_begin; y < y_end; ++y) {
    const double fy = static_cast<double>(y);
    for (int64_t x = 0; x < W; ++x) {
      const int64_t i = y * W + x;
      const int32_t k = winner[(y - y_begin) * stride + x];
      if (k < 0) {
        o_p[i] = -1;
        o_t[i] = inf;
        o_n[3 * i] = o_n[3 * i + 1] = o_n[3 * i + 2] = 0.f;
        o_uv[2 * i] = o_uv[2 * i + 1] = 0.f;
        continue;
      }
      const Resolve& q = resolves[k];
      const double fx = static_cast<double>(x);
      const double t = 1.0 / (q.a[2] * fx + q.b[2] * fy + q.c[2]);
      double u = (q.a[0] * fx + q.b[0] * fy + q.c[0]) * t;
      double v = (q.a[1] * fx + q.b[1] * fy + q.c[1]) * t;
      u = std::min(std::max(u, 0.0), 1.0);  // a covered centre on an edge: keep it in the triangle
      v = std::min(std::max(v, 0.0), 1.0);
      if (u + v > 1.0) {
        const double sum = u + v;
        u /= sum;
        v /= sum;
      }
      o_p[i] = q.tri;
      o_t[i] = static_cast<float>(t);
      o_uv[2 * i] = static_cast<float>(u);
      o_uv[2 * i + 1] = static_cast<float>(v);
      o_n[3 * i] = q.n[0];
      o_n[3 * i + 1] = q.n[1];
      o_n[3 * i + 2] = q.n[2];
    }
  }
}

inline int workers(int64_t threads) {
  int n = 1;
#ifdef _OPENMP
  n = threads > 0 ? static_cast<int>(threads) : omp_get_max_threads();
#endif
  return std::max(1, n);
}

}  // namespace

// Bounding boxes of blocks of `block` consecutive triangles: [B, 6] float32 (min xyz, max xyz),
// B = ceil(T / block); vertices [V, 3] float32, triangles [T, 3] int32.
torch::Tensor block_bounds(torch::Tensor vertices, torch::Tensor triangles, int64_t block, int64_t threads) {
  TORCH_CHECK(vertices.dtype() == torch::kFloat32 && vertices.is_contiguous() && vertices.dim() == 2 &&
                  vertices.size(1) == 3,
              "block_bounds: vertices float32 [V, 3] contiguous");
  TORCH_CHECK(triangles.dtype() == torch::kInt32 && triangles.is_contiguous() && triangles.dim() == 2 &&
                  triangles.size(1) == 3,
              "block_bounds: triangles int32 [T, 3] contiguous");
  TORCH_CHECK(block > 0, "block_bounds: block > 0");
  const int64_t T = triangles.size(0), B = (T + block - 1) / block;
  auto out = torch::empty({B, 6}, torch::kFloat32);
  const float* vw = vertices.data_ptr<float>();
  const int32_t* tris = triangles.data_ptr<int32_t>();
  float* o = out.data_ptr<float>();
#pragma omp parallel for num_threads(workers(threads)) schedule(static) if (T > 65536)
  for (int64_t b = 0; b < B; ++b) {
    float lo[3] = {std::numeric_limits<float>::infinity(), std::numeric_limits<float>::infinity(),
                   std::numeric_limits<float>::infinity()};
    float hi[3] = {-lo[0], -lo[1], -lo[2]};
    for (int64_t t = b * block; t < std::min(T, (b + 1) * block); ++t)
      for (int k = 0; k < 3; ++k) {
        const float* w = vw + 3 * static_cast<int64_t>(tris[3 * t + k]);
        for (int i = 0; i < 3; ++i) {
          lo[i] = std::min(lo[i], w[i]);
          hi[i] = std::max(hi[i], w[i]);
        }
      }
    for (int i = 0; i < 3; ++i) {
      o[6 * b + i] = lo[i];
      o[6 * b + 3 + i] = hi[i];
    }
  }
  return out;
}

// Cast the pixel-centre rays of a pinhole camera by rasterisation.
//   vertices [V, 3] float32 world positions; triangles [T, 3] int32 vertex indices; bounds [B, 6]
//   float32 boxes of blocks of `block` consecutive triangles (block_bounds); R [3, 3] camera-to-world
//   rotation (OpenCV axes), origin [3] camera centre; fx, fy, cx, cy pixels; width, height; threads
//   (0: OpenMP's default).
// Returns, per pixel in row-major order (P = height * width): t_hit [P] float32 z-depth (the rays are
// R @ [(u + 0.5 - cx) / fx, (v + 0.5 - cy) / fy, 1]; inf on a miss), primitive [P] int32 (-1 on a
// miss), normals [P, 3] float32 unit face normals (v1 - v0) x (v2 - v0) in world axes (0 on a miss),
// uvs [P, 2] float32 barycentric coordinates of vertices 1 and 2 (0 on a miss).
std::vector<torch::Tensor> raster_cast(torch::Tensor vertices, torch::Tensor triangles, torch::Tensor bounds,
                                       int64_t block, torch::Tensor R, torch::Tensor origin, double fx, double fy,
                                       double cx, double cy, int64_t width, int64_t height, int64_t threads) {
  TORCH_CHECK(vertices.dtype() == torch::kFloat32 && vertices.is_contiguous() && vertices.dim() == 2 &&
                  vertices.size(1) == 3,
              "raster_cast: vertices float32 [V, 3] contiguous");
  TORCH_CHECK(triangles.dtype() == torch::kInt32 && triangles.is_contiguous() && triangles.dim() == 2 &&
                  triangles.size(1) == 3,
              "raster_cast: triangles int32 [T, 3] contiguous");
  const int64_t T = triangles.size(0);
  TORCH_CHECK(block > 0 && bounds.dtype() == torch::kFloat32 && bounds.is_contiguous() && bounds.dim() == 2 &&
                  bounds.size(0) == (T + block - 1) / block && bounds.size(1) == 6,
              "raster_cast: bounds float32 [ceil(T / block), 6] contiguous");
  TORCH_CHECK(width > 0 && height > 0 && width < (1 << 24) && height < (1 << 24), "raster_cast: image size");
  Camera cam{fx, fy, cx, cy, static_cast<int>(width), static_cast<int>(height), {}, {}, 1.0 / fx, 1.0 / fy};
  {
    auto Rd = R.to(torch::kFloat64).contiguous();
    auto od = origin.to(torch::kFloat64).contiguous();
    TORCH_CHECK(Rd.numel() == 9 && od.numel() == 3, "raster_cast: R [3, 3], origin [3]");
    std::memcpy(cam.R, Rd.data_ptr<double>(), sizeof cam.R);
    std::memcpy(cam.o, od.data_ptr<double>(), sizeof cam.o);
  }
  const int64_t W = width, H = height, P = W * H, B = bounds.size(0);
  const float* vw = vertices.data_ptr<float>();
  const int32_t* tris = triangles.data_ptr<int32_t>();
  const float* bb = bounds.data_ptr<float>();
  const Frustum frustum(cam);

  auto t_hit = torch::empty({P}, torch::kFloat32);
  auto prim = torch::empty({P}, torch::kInt32);
  auto normals = torch::empty({P, 3}, torch::kFloat32);
  auto uvs = torch::empty({P, 2}, torch::kFloat32);
  float* o_t = t_hit.data_ptr<float>();
  int32_t* o_p = prim.data_ptr<int32_t>();
  float* o_n = normals.data_ptr<float>();
  float* o_uv = uvs.data_ptr<float>();

  const int nt = workers(threads);
  const int n_bands = static_cast<int>((H + kBandRows - 1) / kBandRows);
  const int64_t n_chunks = (B + kChunkBlocks - 1) / kChunkBlocks;
  std::vector<std::vector<Setup>> chunk_setups(n_chunks);
  std::vector<std::vector<Resolve>> chunk_resolves(n_chunks);
  std::vector<Setup> setups;
  std::vector<Resolve> resolves;
  std::vector<int64_t> start(n_bands + 1, 0);
  std::vector<int32_t> list;
  // One parallel region: the threads set up the triangles of chunks of blocks in turn, one thread
  // joins the chunks in triangle order (ties go to the first triangle, whatever the thread count)
  // and bins them into bands (a counting sort, the order kept), then the threads take bands in turn.
#pragma omp parallel num_threads(nt)
  {
#pragma omp for schedule(dynamic, 1)
    for (int64_t c = 0; c < n_chunks; ++c) {
      std::vector<Setup>& out = chunk_setups[c];
      std::vector<Resolve>& out_r = chunk_resolves[c];
      Setup s;
      Resolve r;
      for (int64_t b = c * kChunkBlocks; b < std::min(B, (c + 1) * kChunkBlocks); ++b) {
        if (!frustum.may_see(bb + 6 * b, bb + 6 * b + 3)) continue;
        for (int64_t t = b * block; t < std::min(T, (b + 1) * block); ++t) {
          if (setup_triangle(vw, tris, t, cam, s, r)) {
            out.push_back(s);
            out_r.push_back(r);
          }
        }
      }
    }
#pragma omp single
    {
      size_t total = 0;
      for (const auto& v : chunk_setups) total += v.size();
      setups.reserve(total);
      resolves.reserve(total);
      for (int64_t c = 0; c < n_chunks; ++c) {
        setups.insert(setups.end(), chunk_setups[c].begin(), chunk_setups[c].end());
        resolves.insert(resolves.end(), chunk_resolves[c].begin(), chunk_resolves[c].end());
      }
      for (const Setup& s : setups)
        for (int b = s.y0 / kBandRows; b <= s.y1 / kBandRows; ++b) ++start[b + 1];
      for (int b = 0; b < n_bands; ++b) start[b + 1] += start[b];
      list.resize(start[n_bands]);
      std::vector<int64_t> fill(start.begin(), start.end() - 1);
      for (size_t k = 0; k < setups.size(); ++k)
        for (int b = setups[k].y0 / kBandRows; b <= setups[k].y1 / kBandRows; ++b)
          list[fill[b]++] = static_cast<int32_t>(k);
    }
    const int64_t stride = (W + 2 * kLanes - 1) / kLanes * kLanes;  // room for the last lane group
    std::vector<float> zbuf(kBandRows * stride);
    std::vector<int32_t> winner(kBandRows * stride);
#pragma omp for schedule(dynamic, 1)
    for (int band = 0; band < n_bands; ++band) {
      const int y_begin = band * kBandRows, y_end = static_cast<int>(std::min<int64_t>(y_begin + kBandRows, H));
      std::fill(zbuf.begin(), zbuf.end(), 0.f);
      std::fill(winner.begin(), winner.end(), -1);
      rasterize_band(setups.data(), list.data() + start[band], start[band + 1] - start[band], y_begin, y_end, stride,
                     zbuf.data(), winner.data());
      resolve_band(resolves.data(), winner.data(), stride, y_begin, y_end, W, o_t, o_p, o_n, o_uv);
    }
  }
  return {t_hit, prim, normals, uvs};
}

PYBIND11_MODULE(TORCH_EXTENSION_NAME, m) {
  m.def("block_bounds", &block_bounds, "bounding boxes of blocks of consecutive triangles");
  m.def("raster_cast", &raster_cast, "pixel-centre ray hits of a pinhole camera by z-buffer rasterisation");
}
