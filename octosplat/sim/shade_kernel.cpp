// Fused per-pixel work of the simulator's camera: ray generation and shading of Open3D ray-cast
// hits into RGB, z-depth, instance id and semantic class. One pass over the pixels, OpenMP.
// The pure numpy reference is octosplat/sim/render.py::shade_reference; tests compare the two.
#include <torch/extension.h>

#include <cmath>
#include <cstdint>
#include <cstring>

namespace {

inline float clamp01(float x) { return x < 0.f ? 0.f : (x > 1.f ? 1.f : x); }

// Value in [-0.5, 0.5] of the grid cell holding a point (integer hash, identical in numpy).
inline float cell_noise(double x, double y, double z, double scale) {
  const uint32_t ix = static_cast<uint32_t>(static_cast<int32_t>(std::floor(x / scale)));
  const uint32_t iy = static_cast<uint32_t>(static_cast<int32_t>(std::floor(y / scale)));
  const uint32_t iz = static_cast<uint32_t>(static_cast<int32_t>(std::floor(z / scale)));
  uint32_t h = (ix * 73856093u) ^ (iy * 19349663u) ^ (iz * 83492791u);
  h ^= h >> 13;
  h *= 0x5bd1e995u;
  h ^= h >> 15;
  return static_cast<float>(h & 0xffffu) / 65535.f - 0.5f;
}

// Surface grain: cell noise on a 2 mm grid fixed to the surface, factor in [1 - a, 1 + a].
inline float grain_factor(double x, double y, double z, float amplitude) {
  return 1.f + 2.f * amplitude * cell_noise(x, y, z, 0.002);
}

}  // namespace

// rays [P, 6] = origin, R @ dirs_cam  (dirs_cam [P, 3], R [3, 3] row-major, origin [3])
torch::Tensor make_rays(torch::Tensor dirs_cam, torch::Tensor R, torch::Tensor origin) {
  TORCH_CHECK(dirs_cam.dtype() == torch::kFloat32 && dirs_cam.is_contiguous(), "dirs_cam: float32 [P, 3]");
  const int64_t P = dirs_cam.size(0);  // memory bound: one thread is as fast and never waits on a busy core
  auto Rf = R.to(torch::kFloat32).contiguous();
  auto of = origin.to(torch::kFloat32).contiguous();
  auto rays = torch::empty({P, 6}, torch::kFloat32);
  const float* d = dirs_cam.data_ptr<float>();
  const float* r = Rf.data_ptr<float>();
  const float* o = of.data_ptr<float>();
  float* out = rays.data_ptr<float>();
  for (int64_t i = 0; i < P; ++i) {
    const float x = d[3 * i], y = d[3 * i + 1], z = d[3 * i + 2];
    float* q = out + 6 * i;
    q[0] = o[0];
    q[1] = o[1];
    q[2] = o[2];
    q[3] = r[0] * x + r[1] * y + r[2] * z;
    q[4] = r[3] * x + r[4] * y + r[5] * z;
    q[5] = r[6] * x + r[7] * y + r[8] * z;
  }
  return rays;
}

// x^40 by repeated squaring (std::pow is several times slower and this runs per glossy pixel).
inline float pow40(float x) {
  const float x2 = x * x, x4 = x2 * x2, x8 = x4 * x4, x16 = x8 * x8, x32 = x16 * x16;
  return x32 * x8;
}

inline float as_float(int32_t bits) {
  float f;
  std::memcpy(&f, &bits, sizeof f);
  return f;
}

// Shade every pixel. Inputs per pixel: t_hit [P], prim [P] int32 (-1 = miss), normals [P, 3]
// (Open3D face normals), uvs [P, 2] (barycentric u, v of vertices 1 and 2), rays [P, 6].
// vertex_table [V, 12] float32 per vertex: sky-lit colour (3), sun-lit colour (3), unit normal
// (3), sun visibility, 2 unused. tri_table [T, 8] int32 per triangle: vertices (3), instance,
// class | smooth << 8, and the float bits of translucency, gloss and grain amplitude. Light: sun
// [3], sun_intensity, sky_zenith [3], sky_horizon [3]. One cache line per vertex and at most one
// per triangle keeps the gathers cheap.
// Returns rgb [P, 3] uint8, depth [P] float32 (0 = miss), instances [P] int64 (-1), labels [P] int64.
std::vector<torch::Tensor> shade(torch::Tensor t_hit, torch::Tensor prim, torch::Tensor normals, torch::Tensor uvs,
                                 torch::Tensor rays, torch::Tensor vertex_table, torch::Tensor tri_table,
                                 torch::Tensor sun, double sun_intensity, torch::Tensor sky_zenith,
                                 torch::Tensor sky_horizon) {
  TORCH_CHECK(vertex_table.size(1) == 12 && tri_table.size(1) == 8, "shade: packed tables [V, 12] and [T, 8]");
  const int64_t P = t_hit.size(0);
  auto rgb = torch::empty({P, 3}, torch::kUInt8);
  auto depth = torch::empty({P}, torch::kFloat32);
  auto inst = torch::empty({P}, torch::kInt64);
  auto lab = torch::empty({P}, torch::kInt64);
  const float* th = t_hit.data_ptr<float>();
  const int32_t* pr = prim.data_ptr<int32_t>();
  const float* nn = normals.data_ptr<float>();
  const float* uv = uvs.data_ptr<float>();
  const float* ry = rays.data_ptr<float>();
  const float* vt = vertex_table.data_ptr<float>();
  const int32_t* tt = tri_table.data_ptr<int32_t>();
  const float* L = sun.data_ptr<float>();
  const float* zen = sky_zenith.data_ptr<float>();
  const float* hor = sky_horizon.data_ptr<float>();
  const float sun_i = static_cast<float>(sun_intensity);
  uint8_t* o_rgb = rgb.data_ptr<uint8_t>();
  float* o_d = depth.data_ptr<float>();
  int64_t* o_i = inst.data_ptr<int64_t>();
  int64_t* o_l = lab.data_ptr<int64_t>();
#pragma omp parallel for schedule(dynamic, 2048)
  for (int64_t i = 0; i < P; ++i) {
    const float* q = ry + 6 * i;
    float c[3];
    const int32_t p = pr[i];
    if (p < 0 || !std::isfinite(th[i])) {
      const float len = std::sqrt(q[3] * q[3] + q[4] * q[4] + q[5] * q[5]);
      const float up = std::sqrt(clamp01(q[5] / len));
      for (int k = 0; k < 3; ++k) c[k] = hor[k] + (zen[k] - hor[k]) * up;
      o_d[i] = 0.f;
      o_i[i] = -1;
      o_l[i] = 0;
    } else {
      const int32_t* t = tt + 8 * static_cast<int64_t>(p);
      const float* va = vt + 12 * static_cast<int64_t>(t[0]);
      const float* vb = vt + 12 * static_cast<int64_t>(t[1]);
      const float* ve = vt + 12 * static_cast<int64_t>(t[2]);
      const float transl = as_float(t[5]), gloss = as_float(t[6]), grain = as_float(t[7]);
      const float u = uv[2 * i], v = uv[2 * i + 1], w = 1.f - u - v;
      float n0 = nn[3 * i], n1 = nn[3 * i + 1], n2 = nn[3 * i + 2];
      if (n0 * q[3] + n1 * q[4] + n2 * q[5] > 0.f) {  // two-sided: the side the camera sees
        n0 = -n0;
        n1 = -n1;
        n2 = -n2;
      }
      if (t[4] >> 8) {  // smooth: interpolated vertex normals (closed fruit surfaces)
        const float s0 = w * va[6] + u * vb[6] + v * ve[6];
        const float s1 = w * va[7] + u * vb[7] + v * ve[7];
        const float s2 = w * va[8] + u * vb[8] + v * ve[8];
        const float l = std::sqrt(s0 * s0 + s1 * s1 + s2 * s2);
        if (l > 1e-12f) {
          n0 = s0 / l;
          n1 = s1 / l;
          n2 = s2 / l;
        }
      }
      const float ndotl = n0 * L[0] + n1 * L[1] + n2 * L[2];
      const float light = (ndotl > 0.f ? ndotl : 0.f) + transl * (ndotl < 0.f ? -ndotl : 0.f);
      float f = 1.f;
      if (grain > 0.f) {
        const double th_i = th[i];
        f = grain_factor(q[0] + th_i * q[3], q[1] + th_i * q[4], q[2] + th_i * q[5], grain);
      }
      for (int k = 0; k < 3; ++k) {
        const float ak = w * va[k] + u * vb[k] + v * ve[k];
        const float dk = w * va[3 + k] + u * vb[3 + k] + v * ve[3 + k];
        c[k] = (ak + dk * light) * f;
      }
      if (gloss > 0.f) {  // Blinn-Phong highlight where the sun reaches
        const float len = std::sqrt(q[3] * q[3] + q[4] * q[4] + q[5] * q[5]);
        const float h0 = L[0] - q[3] / len, h1 = L[1] - q[4] / len, h2 = L[2] - q[5] / len;
        const float hl = std::sqrt(h0 * h0 + h1 * h1 + h2 * h2);
        const float nh = hl > 1e-12f ? (n0 * h0 + n1 * h1 + n2 * h2) / hl : 0.f;
        if (nh > 0.f) {
          const float vis = w * va[9] + u * vb[9] + v * ve[9];
          const float spec = gloss * vis * pow40(nh) * sun_i;
          for (int k = 0; k < 3; ++k) c[k] += spec;
        }
      }
      o_d[i] = th[i];
      o_i[i] = t[3];
      o_l[i] = t[4] & 0xff;
    }
    for (int k = 0; k < 3; ++k) {
      const float x = c[k] * 255.f + 0.5f;
      o_rgb[3 * i + k] = static_cast<uint8_t>(x < 0.f ? 0.f : (x > 255.f ? 255.f : x));
    }
  }
  return {rgb, depth, inst, lab};
}

PYBIND11_MODULE(TORCH_EXTENSION_NAME, m) {
  m.def("make_rays", &make_rays, "ray origins and world directions for a pinhole camera");
  m.def("shade", &shade, "shade ray-cast hits into rgb, depth, instances and labels");
}
